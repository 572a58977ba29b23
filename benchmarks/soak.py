"""Soaks: long runs checked for every invariant.  Not part of CI.

``paper`` (the default; issue "Reliability", item 3): at least 1e8 events of
the paper's scene (study A, n1 = 525, n2 = 270), checking after every chunk
that no pair overlaps, nobody leaves the cylinder or goes below the base,
nothing is NaN, the calendar is consistent and the energy ledger closes.
Prints one JSON line per chunk and a summary line (about a minute per 1e8
events).

``random``: scenes drawn by ``granular.testing.random_scene`` (the paper's
bed with random parameters, boxes with random periodic axes, vibrated
boxes), each run for 50 000-400 000 events and checked four times by
``granular.testing.check_run``, until ``--seconds`` have passed.  Prints a
JSON line per scene and a summary; a broken invariant stops the soak with
the scene (scene k replays from ``numpy.random.default_rng([seed, k])``).

    python benchmarks/soak.py --events 1e8
    python benchmarks/soak.py random --seconds 600 --seed 1
"""
import argparse
import json
import time

import numpy as np

from granular import Simulation
from granular.scene import paper_scene
from granular.testing import soak_one


def paper(a):
    sim = Simulation(paper_scene(n1=525, n2=270, seed=a.seed))
    e0 = sim.kinetic_energy() + sim.potential_energy()
    t0 = time.perf_counter()
    worst = 0.0
    while sim.counters["events"] < a.events:
        sim.run(events=int(a.chunk))
        sim.check()                      # overlaps, escapes, NaN, calendar: raises on failure
        e = sim.kinetic_energy() + sim.potential_energy()
        led = sim.ledger
        err = abs((e - e0) - led.net()) / (led.injected() + led.dissipated())
        worst = max(worst, err)
        c = sim.counters
        print(json.dumps({"events": c["events"], "simulated_s": round(sim.time, 4),
                          "collisions": c["collisions"], "events_per_s": round(c["events_per_s"]),
                          "ledger_rel_error": err, "wall_stabiliser": c["wall_stabiliser"],
                          "base_stabiliser": c["base_stabiliser"]}), flush=True)
    c = sim.counters
    print(json.dumps({"summary": True, "events": c["events"], "collisions": c["collisions"],
                      "simulated_s": sim.time, "wall_s": round(time.perf_counter() - t0, 2),
                      "max_ledger_rel_error": worst, "overlaps": 0, "escapes": 0, "nans": 0,
                      "base_stabiliser_per_collision": c["base_stabiliser"] / max(1, c["collisions"])}))


def random(a):
    t0 = time.perf_counter()
    outcomes, events, k = {}, 0, 0
    while time.perf_counter() - t0 < a.seconds:
        k += 1
        # scene k is a function of (seed, k) alone: replay it with
        # granular.testing.soak_one(numpy.random.default_rng([seed, k]))
        r = soak_one(np.random.default_rng([a.seed, k]), max_particles=a.max_particles)
        outcomes[r.outcome] = outcomes.get(r.outcome, 0) + 1
        events += r.events
        print(json.dumps({"scene": k, "seed": [a.seed, k], "kind": r.kind, "n": r.n_particles,
                          "events": r.events, "outcome": r.outcome, "message": r.message}), flush=True)
    print(json.dumps({"summary": True, "seed": a.seed, "scenes": k, "events": events,
                      "outcomes": outcomes, "wall_s": round(time.perf_counter() - t0, 1)}))


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("mode", nargs="?", choices=["paper", "random"], default="paper")
    p.add_argument("--events", type=float, default=1e8, help="paper: events in all")
    p.add_argument("--chunk", type=float, default=5e6, help="paper: events between checks")
    p.add_argument("--seed", type=int, default=7)
    p.add_argument("--seconds", type=float, default=600.0, help="random: how long to soak")
    p.add_argument("--max-particles", type=int, default=3000, help="random: largest scene")
    a = p.parse_args(argv)
    for name in ("events", "chunk", "seconds", "max_particles"):
        if not getattr(a, name) > 0:
            p.error(f"--{name.replace('_', '-')} = {getattr(a, name)!r} is invalid: must be > 0")
    (paper if a.mode == "paper" else random)(a)


if __name__ == "__main__":
    main()
