"""The cost of the extension paths: one scene, three restitution laws.

    python benchmarks/extension_speed.py [--events 200000] [--rounds 5] [--n1 525 --n2 270]

The paper's mixture (study A, n1 = 525, n2 = 270 by default) run with the
same coefficients through

- ``ConstantRestitution`` (built in),
- ``LinearRestitution`` with slope 0 (examples/cython_rule, compiled here
  against the shipped .pxd files: a user's Cython rule),
- a plain-Python ``CollisionRule`` subclass returning the same constants
  (the generic path, with its PythonPathWarning).

All three give the same trajectory (tests/test_extension.py); what differs is
the cost of the call per impact.  The three run round-robin in one process,
``--rounds`` segments of ``--events`` events each, so a slow moment of the
shared machine hits all three alike; printed is one JSON line per segment and
then, per law, the median collisions/s (pair, wall and base impacts) and its ratio to ``ConstantRestitution``
(the claim: a compiled user rule runs at the built-in law's speed; a Python
rule pays one Python call per impact).  2026-12-22, 08:20 UTC, 5 rounds:
1.007 for the Cython rule, 0.741 for the Python rule (0.98 M collisions/s
built in).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import statistics
import sys
import tempfile
import time
import warnings

HERE = os.path.dirname(os.path.abspath(__file__))
EXAMPLE = os.path.join(os.path.dirname(HERE), "examples", "cython_rule", "build_and_run.py")


def _example():
    spec = importlib.util.spec_from_file_location("example_cython_rule", EXAMPLE)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def main(argv=None):
    import granular
    from granular.errors import PythonPathWarning
    from granular.rules import CollisionRule

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--events", type=int, default=200_000, help="events per segment")
    ap.add_argument("--rounds", type=int, default=5, help="segments per law")
    ap.add_argument("--n1", type=int, default=525)
    ap.add_argument("--n2", type=int, default=270)
    ap.add_argument("--warm", type=float, default=30.0, help="collisions per sphere before timing")
    ap.add_argument("--python-events", type=int, default=None,
                    help="events per segment for the Python rule (default: --events / 10)")
    args = ap.parse_args(argv)
    for name in ("events", "rounds"):
        if getattr(args, name) < 1:
            ap.error(f"--{name} = {getattr(args, name)} is invalid: must be >= 1")
    py_events = args.python_events or max(1, args.events // 10)

    scene = granular.paper_scene(n1=args.n1, n2=args.n2)
    r = scene.restitution

    class PyConstant(CollisionRule):
        """The paper's constants in plain Python (the generic path)."""

        def __init__(self):
            super().__init__()
            self.pair = [list(map(float, row)) for row in r.pair]
            self.wall, self.base = list(map(float, r.wall)), list(map(float, r.base))

        def restitution(self, kind, i, j, si, sj, vn, t):
            return self.pair[si][sj] if kind == 0 else (self.wall[si] if kind == 1 else self.base[si])

    t0 = time.perf_counter()
    my_rule = _example().build(tempfile.mkdtemp(prefix="granular_ext_speed_"))
    build_s = time.perf_counter() - t0

    laws = {"ConstantRestitution": None,
            "LinearRestitution (Cython, slope 0)": my_rule.LinearRestitution(r.pair, r.wall, r.base),
            "Python CollisionRule": PyConstant()}
    sims = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", PythonPathWarning)
        for name, rule in laws.items():
            sims[name] = granular.Simulation(scene if rule is None else scene.evolve(rule=rule))
    for sim in sims.values():                       # warm up: into the driven steady state
        sim.run(collisions_per_particle=args.warm)
    rates = {name: [] for name in sims}
    for k in range(args.rounds):
        for name, sim in sims.items():
            n = py_events if name.startswith("Python") else args.events
            stats = sim.run(events=n)
            rates[name].append(stats.collisions_per_s)
            print(json.dumps({"round": k, "rule": name, "events": stats.events,
                              "collisions": stats.collisions, "seconds": round(stats.wall_seconds, 4),
                              "events_per_s": round(stats.events_per_s),
                              "collisions_per_s": round(stats.collisions_per_s)}), flush=True)
    ref = statistics.median(rates["ConstantRestitution"])
    for name, rs in rates.items():
        med = statistics.median(rs)
        print(json.dumps({"summary": name, "median_collisions_per_s": round(med),
                          "ratio_to_constant": round(med / ref, 3),
                          "rounds": len(rs), "n": scene.n_particles}), flush=True)
    print(json.dumps({"cython_build_seconds": round(build_s, 1)}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
