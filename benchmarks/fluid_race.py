"""Cost per collision in fluid states from N = 10^3 to 10^6, beside a peer code.

The box benchmark's packing 0.5 starts from a lattice that stays a superheated
crystal for thousands of collisions per sphere (benchmarks/RESULTS.md), and
melting a large box takes 5 400 collisions per sphere.  So a fluid state of
N = 1 000 k^3 spheres is built by melting one box of 1 000 spheres (until its
collision frequency is the fluid's: 5 400 collisions per sphere at packing
0.5, 120 at 0.3) and tiling it k x k x k times; a periodic copy has no
overlaps across the tiles' faces, and fresh Maxwell velocities plus
``--warm`` collisions per sphere of each code's own make the copies diverge
(:func:`granular.bench.fluid_box_scene`).  The vibrated bed (``bed``) is a
layer about eight diameters deep in a box periodic in x and y on a
sinusoidal base (Gamma = 4), its width growing as sqrt(N).

Modes (one JSON line per size and code):

* ``time``: our loop's CPU time per collision, in segments of
  ``--segment-collisions`` collisions, the cheapest segment and the median;
  with ``--peer CMD`` the peer's segments alternate with ours, the peer reading
  the same fluid state from an ``.sph`` file (``N``, the box lengths, then
  ``a x y z radius`` lines: Smallenburg's EDMD's format) and called as
  ``CMD file peer_warm_per_sphere segment_per_sphere 1``; it must print one JSON
  line with ``collisions`` and ``cpu_seconds`` of its event loop alone.
* ``window``: run under ``valgrind --tool=callgrind --instr-atstart=no``: the
  set-up and the warm-up run uninstrumented, then ``--cg-warm`` events warm
  the simulated caches and ``--events`` events are counted; prints the
  events of the window by kind.  ``callgrind`` runs this under valgrind
  itself (``--cache-sim=yes``) and adds the instructions, D1 and LL misses per
  collision and per event from callgrind's totals.

    python benchmarks/fluid_race.py time --n 1000 8000 64000 --eta 0.3 0.5 [--peer CMD]
    python benchmarks/fluid_race.py callgrind --n 1000 4000 --eta 0.5 --events 200000
    python benchmarks/fluid_race.py time --scene bed --n 1000 1000000

Sizes of the box are best 1 000 k^3 (any other size is melted whole, which
takes long above 10 000).  The melted boxes are cached as ``.npz`` files in
``--cache`` (default: the system's temporary folder).
"""
from __future__ import annotations

import argparse
import ctypes
import json
import math
import os
import statistics
import subprocess
import sys
import sysconfig
import tempfile
import time

import numpy as np

KINDS = ("pair", "wall", "base", "cell", "stale", "recheck", "neighbour_list",
         "wall_stabiliser", "base_stabiliser", "graze")


def fluid_box(n: int, eta: float, seed: int = 1, cache: str | None = None):
    """The fluid box of :func:`granular.bench.fluid_box_scene`, its
    positions and side (for the peer's file)."""
    from granular.bench import fluid_box_scene

    sc = fluid_box_scene(n, eta, seed, cache_dir=cache or tempfile.gettempdir())
    return sc, np.asarray(sc.initial.positions), float(sc.container.lengths[0])


def vibrated_bed(n: int, seed: int = 1):
    """A bed about eight diameters deep (fill packing 0.5) of ``n`` spheres
    (diameter 5 mm, the paper's restitutions 0.91 / 0.88) in a box periodic in
    x and y on a sinusoidal base: amplitude 0.5 d, 20 Hz, Gamma = 4.0."""
    from granular.drives import SinusoidalDrive
    from granular.scene import (
        Box,
        RandomInitial,
        Restitution,
        Scene,
        Species,
        Stabilisers,
    )

    d = 5e-3
    side = d * math.sqrt(n * math.pi / (6.0 * 8.0 * 0.5))
    return Scene(species=(Species("glass", diameter=d, count=n, density=2500.0),),
                 restitution=Restitution(pair=((0.91,),), wall=(1.0,), base=(0.88,)),
                 container=Box((side, side, 40 * d), periodic=(True, True, False)),
                 gravity=(0.0, 0.0, -9.81), base=SinusoidalDrive(0.5 * d, 20.0),
                 stabilisers=Stabilisers(),
                 initial=RandomInitial(seed=seed, speed=0.3, fill_height=16 * d))


def _scene(args, n, eta):
    if args.scene == "bed":
        return vibrated_bed(n, args.seed), None, None
    return fluid_box(n, eta, args.seed, args.cache)


def _write_sph(path: str, pos: np.ndarray, side: float) -> None:
    with open(path, "w") as f:
        f.write(f"{len(pos)}\n{side:.15g} {side:.15g} {side:.15g}\n")
        np.savetxt(f, pos, fmt="a %.15g %.15g %.15g 0.5")


def _counts(sim) -> dict:
    c = sim.counters
    return {k: c.get(k, 0) for k in ("events", "collisions") + KINDS}


def _diff(a: dict, b: dict) -> dict:
    return {k: b[k] - a[k] for k in a}


def _peer(cmd: str, sph: str, warm: float, per: float) -> dict:
    # (in the file's folder: a peer may write files of its own where it runs)
    out = subprocess.run([*cmd.split(), sph, str(warm), str(per), "1"], capture_output=True,
                         text=True, check=False, cwd=os.path.dirname(sph))
    if out.returncode != 0:
        raise RuntimeError(f"peer {cmd} failed (exit {out.returncode}): {out.stderr[-300:]}")
    rows = [json.loads(l) for l in out.stdout.splitlines() if l.startswith("{")]
    return rows[-1]


def _shell(args) -> None:
    """``--shell``: the neighbour lists' shell in diameters (Simulation.SHELL)."""
    if args.shell is not None:
        from granular.simulation import Simulation

        Simulation.SHELL = args.shell


def cmd_time(args) -> None:
    from granular.simulation import Simulation

    _shell(args)

    for eta in args.eta:
        for n in args.n:
            sc, pos, side = _scene(args, n, eta)
            t0 = time.perf_counter()
            sim = Simulation(sc)
            setup = time.perf_counter() - t0
            sim.run(collisions_per_particle=args.warm)
            sph = None
            if args.peer and pos is not None:
                sph = os.path.join(tempfile.gettempdir(), f"fluid_race_{os.getpid()}_{n}.sph")
                _write_sph(sph, pos, side)
            per = 2.0 * args.segment_collisions / n
            ours, peer, ev = [], [], []
            a = _counts(sim)
            for _ in range(args.repeats):
                c0 = sim.counters["collisions"]
                t = time.thread_time()
                sim.run(collisions_per_particle=per)
                cpu = time.thread_time() - t
                ours.append(cpu / (sim.counters["collisions"] - c0))
                if sph:
                    p = _peer(args.peer, sph, args.peer_warm, per)
                    peer.append(p["cpu_seconds"] / p["collisions"])
                    ev.append(p)
            d = _diff(a, _counts(sim))
            row = {"scene": args.scene, "n": n, "packing_fraction": eta if args.scene == "box" else None,
                   "load": os.getloadavg()[0], "setup_seconds": round(setup, 2),
                   "ns_per_collision": round(min(ours) * 1e9, 1),
                   "ns_per_collision_median": round(statistics.median(ours) * 1e9, 1),
                   "events_per_collision": round(d["events"] / d["collisions"], 4),
                   "by_kind_per_collision": {k: round(d[k] / d["collisions"], 4) for k in KINDS if d[k]}}
            if peer:
                ratios = [q / o for o, q in zip(ours, peer)]
                row.update({"peer_ns_per_collision": round(min(peer) * 1e9, 1),
                            "peer_ns_per_collision_median": round(statistics.median(peer) * 1e9, 1),
                            "ours_over_peer_speed": round(statistics.median(ratios), 3),
                            "ratio_range": [round(min(ratios), 3), round(max(ratios), 3)],
                            "peer_events_per_collision": round(
                                sum(p["ev_collision"] + p["ev_neighbour_list"] for p in ev)
                                / sum(p["collisions"] for p in ev), 4),
                            "peer_stale_per_collision": round(
                                sum(p["ev_stale"] for p in ev) / sum(p["collisions"] for p in ev), 4),
                            "peer_list_per_collision": round(
                                sum(p["ev_neighbour_list"] for p in ev) / sum(p["collisions"] for p in ev), 4)})
                os.unlink(sph)
            print(json.dumps(row), flush=True)
            del sim


_SHIM = r"""
#include <valgrind/callgrind.h>
void cg_start(void) { CALLGRIND_START_INSTRUMENTATION; }
void cg_zero(void) { CALLGRIND_ZERO_STATS; }
void cg_dump(void) { CALLGRIND_DUMP_STATS; }
void cg_stop(void) { CALLGRIND_STOP_INSTRUMENTATION; }
"""


def _shim():
    folder = tempfile.mkdtemp(prefix="fluid_race_cg_")
    src, lib = os.path.join(folder, "cg.c"), os.path.join(folder, "cg.so")
    with open(src, "w") as f:
        f.write(_SHIM)
    cc = (sysconfig.get_config_var("CC") or "cc").split()
    subprocess.run([*cc, "-O1", "-shared", "-fPIC", src, "-o", lib], check=True)
    return ctypes.CDLL(lib)


def cmd_window(args) -> None:
    from granular.simulation import Simulation

    _shell(args)
    (eta,), (n,) = args.eta, args.n
    sc, _, _ = _scene(args, n, eta)
    counted = count_window(Simulation(sc), args.warm, args.cg_warm, args.events, _counts)
    print(json.dumps({"scene": args.scene, "n": n, "packing_fraction": eta, **counted}), flush=True)


def count_window(sim, warm, cg_warm, events, counts) -> dict:
    """Callgrind's window of a run under ``--instr-atstart=no``: ``warm``
    collisions per particle uninstrumented, ``cg_warm`` events instrumented
    (warming the simulated caches), the counts zeroed, then ``events`` events
    counted and dumped; returns how ``counts(sim)`` (a dict) moved in the window."""
    cg = _shim()
    sim.run(collisions_per_particle=warm)
    cg.cg_start()
    sim.run(events=cg_warm)
    cg.cg_zero()
    a = counts(sim)
    sim.run(events=events)
    cg.cg_dump()
    cg.cg_stop()
    return _diff(a, counts(sim))


def _totals(path: str) -> dict:
    events = totals = None
    with open(path) as f:
        for line in f:
            if line.startswith("events:"):
                events = line.split()[1:]
            elif line.startswith(("totals:", "summary:")):
                totals = [int(x) for x in line.split()[1:]]
    return dict(zip(events, totals))


def cmd_callgrind(args) -> None:
    for eta in args.eta:
        for n in args.n:
            folder = tempfile.mkdtemp(prefix="fluid_race_out_")
            out = os.path.join(folder, "callgrind.out")
            argv = [sys.executable, os.path.abspath(__file__), "window", "--scene", args.scene,
                    "--n", str(n), "--eta", str(eta), "--seed", str(args.seed), "--warm", str(args.warm),
                    "--events", str(args.events), "--cg-warm", str(args.cg_warm)]
            if args.cache:
                argv += ["--cache", args.cache]
            if args.shell is not None:
                argv += ["--shell", str(args.shell)]
            ll = [f"--LL={args.ll}"] if args.ll else []
            ll += ["--branch-sim=yes"] if args.branch_sim else []
            r = subprocess.run(["valgrind", "--tool=callgrind", "--instr-atstart=no", "--cache-sim=yes", *ll,
                                f"--callgrind-out-file={out}.%p", *argv], capture_output=True, text=True, check=False)
            if r.returncode != 0:
                raise RuntimeError(f"callgrind window failed: {r.stderr[-500:]}")
            row = json.loads([l for l in r.stdout.splitlines() if l.startswith("{")][-1])
            files = sorted(os.listdir(folder))
            # the dump of the window (the first file with the window's counts in it)
            tot = max((_totals(os.path.join(folder, f)) for f in files), key=lambda t: t.get("Ir", 0))
            c, e = row["collisions"], row["events"]
            row.update({"Ir_per_collision": round(tot["Ir"] / c, 1), "Ir_per_event": round(tot["Ir"] / e, 1),
                        "D1_misses_per_collision": round((tot["D1mr"] + tot["D1mw"]) / c, 2),
                        "LL_misses_per_collision": round((tot["DLmr"] + tot["DLmw"]) / c, 3),
                        **({"mispredicted_branches_per_collision": round((tot["Bcm"] + tot["Bim"]) / c, 2)}
                           if "Bcm" in tot else {}),
                        "events_per_collision": round(e / c, 4)})
            print(json.dumps(row), flush=True)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("mode", choices=("time", "window", "callgrind"))
    p.add_argument("--scene", choices=("box", "bed"), default="box")
    p.add_argument("--n", type=int, nargs="+", default=[1000, 8000, 64000])
    p.add_argument("--eta", type=float, nargs="+", default=[0.3, 0.5])
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--warm", type=float, default=10.0, help="collisions per sphere before timing")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--segment-collisions", type=int, default=200_000)
    p.add_argument("--peer", help="command of the peer code (see above)")
    p.add_argument("--peer-warm", type=float, default=5.0,
                   help="collisions per sphere the peer runs before each of its segments")
    p.add_argument("--ll", default=None, help="callgrind's simulated last-level cache, bytes,ways,line "
                   "(default: callgrind's guess from the host)")
    p.add_argument("--events", type=int, default=200_000, help="events in a callgrind window")
    p.add_argument("--cg-warm", type=int, default=100_000, help="events warming the simulated caches")
    p.add_argument("--branch-sim", action="store_true", help="callgrind: count mispredicted branches too")
    p.add_argument("--cache", default=None, help="folder of the melted boxes")
    p.add_argument("--shell", type=float, default=None,
                   help="the neighbour lists' shell in diameters (default: Simulation.SHELL, 0.7)")
    a = p.parse_args(argv)
    if a.scene == "bed":
        a.eta = [0.0]
    {"time": cmd_time, "window": cmd_window, "callgrind": cmd_callgrind}[a.mode](a)
    return 0


if __name__ == "__main__":
    sys.exit(main())
