"""Soak benchmark (issue "Reliability", item 3): at least 1e8 events of the
paper's scene (study A, n1 = 525, n2 = 270), checking after every chunk that
no pair overlaps, nobody leaves the cylinder or goes below the base, nothing
is NaN, and that the energy ledger closes.  Prints one JSON line per chunk and
a summary line.  Not part of CI (about a minute per 1e8 events).

    python benchmarks/soak.py --events 1e8
"""
import argparse
import json
import time

from granular import Simulation
from granular.scene import paper_scene


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--events", type=float, default=1e8)
    p.add_argument("--chunk", type=float, default=5e6)
    p.add_argument("--seed", type=int, default=7)
    a = p.parse_args(argv)
    sim = Simulation(paper_scene(n1=525, n2=270, seed=a.seed))
    e0 = sim.kinetic_energy() + sim.potential_energy()
    t0 = time.perf_counter()
    worst = 0.0
    while sim.counters["events"] < a.events:
        sim.run(events=int(a.chunk))
        sim.check()                      # overlaps, escapes, NaN: raises on failure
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


if __name__ == "__main__":
    main()
