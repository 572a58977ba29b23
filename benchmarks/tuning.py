"""Tuning benchmark: the measurements behind the engine's automatic choices,
to repeat them on another machine.

* ``modes``: cells against neighbour lists in the elastic periodic box, per N
  and packing fraction (``Simulation(neighbour_list="auto")`` takes lists from
  packing 0.35);
* ``prefetch``: the next-event prefetches on against off, per N, packing
  fraction and mode (the engine switches them on from ``PREFETCH_MIN_N_LISTS``
  spheres with lists and ``PREFETCH_MIN_N_CELLS`` with cells, derived from the
  core's L2 cache size);
* ``candidates``: requesting both partners' listed neighbours at the start
  of a pair event, on against off, with neighbour lists at every packing
  (the engine does it from ``PREFETCH_MIN_N_CANDIDATES`` spheres with lists,
  derived from the L3 cache size).

Every variant of a case is built and warmed first, then timed in
``--rounds`` round-robin segments of about ``--collisions`` collisions each
(CPU time of this thread), so that the machine's swings spread over all of
them; each prints one JSON line with the median cost per collision of every
variant and their ratios.  Not part of CI (a few minutes).

    python benchmarks/tuning.py modes --n 1000 10000 --eta 0.3 0.35 0.4
    python benchmarks/tuning.py prefetch --n 2000 3000 5000 --eta 0.3 0.5
    python benchmarks/tuning.py candidates --n 10000 30000 100000 --eta 0.3 0.5
"""
import argparse
import json
import statistics
import time

from granular import Simulation
from granular.bench import box_scene


def _race(sims, rounds, collisions):
    """Median CPU ns per collision of each simulation, round-robin."""
    costs = {k: [] for k in sims}
    for _ in range(rounds):
        for k, sim in sims.items():
            c0 = sim.counters["collisions"]
            t0 = time.thread_time()
            sim.run(collisions_per_particle=collisions / sim.n_particles)
            dc = sim.counters["collisions"] - c0
            costs[k].append((time.thread_time() - t0) / max(dc, 1) * 1e9)
    return {k: round(statistics.median(v), 1) for k, v in costs.items()}


def modes(n, eta, args):
    sims = {"cells": Simulation(box_scene(n, eta, seed=args.seed), neighbour_list=False),
            "lists": Simulation(box_scene(n, eta, seed=args.seed), neighbour_list=True)}
    auto = Simulation._choose_shell(box_scene(n, eta, seed=args.seed), "auto") > 0.0
    for sim in sims.values():
        sim.run(collisions_per_particle=args.warm)
    ns = _race(sims, args.rounds, args.collisions)
    return {"case": "modes", "n": n, "packing_fraction": eta, "ns_per_collision": ns,
            "lists_over_cells": round(ns["lists"] / ns["cells"], 3),
            "auto": "lists" if auto else "cells"}


def _on_off(n, eta, args, lists, switch):
    """Race the box with the engine's boolean property ``switch`` on and off:
    (median ns per collision of each, the engine's default)."""
    sims = {}
    for on in (False, True):
        sim = Simulation(box_scene(n, eta, seed=args.seed), neighbour_list=lists)
        default = getattr(sim._engine, switch)
        setattr(sim._engine, switch, on)
        sim.run(collisions_per_particle=args.warm)
        sims["on" if on else "off"] = sim
    return _race(sims, args.rounds, args.collisions), default


def _on_off_row(case, n, eta, lists, ns, default, threshold):
    return {"case": case, "n": n, "packing_fraction": eta,
            "mode": "lists" if lists else "cells", "ns_per_collision": ns,
            "on_over_off": round(ns["on"] / ns["off"], 3), "default": "on" if default else "off",
            "threshold": threshold}


def prefetch(n, eta, args):
    from granular_ext import _loop
    out = []
    for lists in (False, True):
        ns, default = _on_off(n, eta, args, lists, "prefetch_next")
        out.append(_on_off_row("prefetch", n, eta, lists, ns, default,
                               _loop.PREFETCH_MIN_N_LISTS if lists else _loop.PREFETCH_MIN_N_CELLS))
    return out


def candidates(n, eta, args):
    from granular_ext import _loop
    ns, default = _on_off(n, eta, args, True, "prefetch_candidates")
    return _on_off_row("candidates", n, eta, True, ns, default, _loop.PREFETCH_MIN_N_CANDIDATES)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("what", choices=["modes", "prefetch", "candidates"])
    p.add_argument("--n", type=int, nargs="+", default=[1000, 10000])
    p.add_argument("--eta", type=float, nargs="+", default=[0.3, 0.5])
    p.add_argument("--rounds", type=int, default=4)
    p.add_argument("--collisions", type=float, default=500_000,
                   help="collisions per timed segment (default 500 000)")
    p.add_argument("--warm", type=float, default=5.0, help="collisions per sphere before timing")
    p.add_argument("--seed", type=int, default=1)
    args = p.parse_args(argv)
    for eta in args.eta:
        for n in args.n:
            rows = {"modes": modes, "prefetch": prefetch, "candidates": candidates}[args.what](n, eta, args)
            for row in rows if isinstance(rows, list) else [rows]:
                print(json.dumps(row), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
