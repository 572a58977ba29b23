"""Rough spheres' cost per collision against the smooth scene (issue 35's target).

The paper scene (study A's point: n1 = 525, n2 = 270, the paper's
restitutions and sawtooth base) is run with each law of ``--laws``:

* ``smooth``: the scene as the paper has it (no spins);
* ``constant``: RoughRule(the paper's constant restitutions, ConstantTangential(0.35));
* ``walton``: RoughRule(the same, WaltonFriction(mu 0.1, beta0 0.35));
* ``minus1``: RoughRule(the same, ConstantTangential(-1)): the smooth
  trajectory bit for bit through the whole rough kernel, so its extra cost
  over ``smooth`` is the kernel's overhead alone, without any change of physics.

Every law starts from the same placement and warms up for the same
``--warm`` collisions per sphere (the rough bed settles denser, so the
states then differ: that is the physics of friction, part of what is measured).

Modes:

* ``callgrind``: each law in its own process under ``valgrind --tool=callgrind
  --instr-atstart=no``; after the warm-up ``--cg-warm`` events run
  instrumented (warming the simulated caches), the counts are zeroed, and the
  window of ``--events`` events is counted, for each placement of
  ``--seeds``.  Prints, per law and seed, instructions per collision and per
  event, the events by kind, and the ratio to ``smooth`` (collisions per
  instruction, rough / smooth: the target's figure, free of the machine's
  load), then every seed's window pooled (all instructions over all
  collisions: a bed's state drifts, and one window's ratio with it); with
  ``--functions K`` the K costliest functions' own instructions per
  collision, each law beside the others, and the same split into the parts
  of the loop (the impact, cell crossings, predictions, the rest).
* ``time``: every law in one process, warmed up, then ``--repeats`` rounds of
  a window of ``--window`` collisions per sphere for each law in turn (the
  order reversed every round); prints each law's CPU-time collision rate per
  round and its ratio to ``smooth`` in the same round (median and range).
* ``window``: one law's callgrind window (run by ``callgrind``).

    python benchmarks/rough_speed.py callgrind --functions 25 --seeds 0 1 2
    python benchmarks/rough_speed.py time --repeats 8
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time

LAWS = ("smooth", "constant", "walton", "minus1")
KINDS = ("pair", "wall", "base", "cell", "stale", "recheck", "neighbour_list",
         "wall_stabiliser", "base_stabiliser", "graze")


def scene(law: str, seed: int = 0):
    """The paper scene (study A's point) with ``law`` (see the module doc)."""
    from granular.rough import ConstantTangential, RoughRule, WaltonFriction
    from granular.rules import ConstantRestitution
    from granular.scene import paper_scene

    sc = paper_scene(n1=525, n2=270, seed=seed)
    if law == "smooth":
        return sc
    r = sc.restitution
    normal = ConstantRestitution(r.pair, r.wall, r.base)
    tangential = {"constant": ConstantTangential(0.35), "walton": WaltonFriction(0.1, 0.35),
                  "minus1": ConstantTangential(-1.0)}[law]
    return sc.evolve(rule=RoughRule(normal, tangential))


#: the parts of a collision's cost, by function name (the first that matches)
PARTS = {
    "impact (collide, rough kernel, laws, contact)":
        r"_collide_|_rough_|RoughRule_|call_beta|call_restitution|c_restitution|c_beta|c_contact",
    "cell crossings (_cross_cell)": r"_cross_cell",
    "predictions (pair search, boundaries, crossings)":
        r"fold_candidates|_scan_bits|_predict|c_predict|Base__|floor",
    "the rest (event loop, calendar, Python)": r".",
}


def _part(funcs: dict, part: str) -> float:
    """Instructions per collision of ``funcs`` in ``part`` (see PARTS)."""
    import re

    def first(name):
        return next(p for p, rx in PARTS.items() if re.search(rx, name))

    return sum(v for k, v in funcs.items() if first(k) == part)


def _counts(sim) -> dict:
    c = sim._engine.counters()
    return {k: c[k] for k in ("events", "collisions", *KINDS)}


def cmd_window(args) -> None:
    from fluid_race import count_window

    from granular.simulation import Simulation

    counted = count_window(Simulation(scene(args.laws[0], args.seeds[0])), args.warm, args.cg_warm,
                           args.events, _counts)
    print(json.dumps({"law": args.laws[0], **counted}), flush=True)


def _functions(path: str) -> dict:
    """Own instructions by function name (callgrind_annotate of one dump)."""
    r = subprocess.run(["callgrind_annotate", "--threshold=100", "--auto=no", path],
                       capture_output=True, text=True, check=True)
    out = {}
    for line in r.stdout.splitlines():
        parts = line.split(None, 1)
        if len(parts) != 2 or not parts[0].replace(",", "").isdigit():
            continue
        name = parts[1].split("[", 1)[0].strip()
        if "PROGRAM TOTALS" in name:
            continue
        name = name.split(":", 1)[1] if ":" in name else name
        out[name] = out.get(name, 0) + int(parts[0].replace(",", ""))
    return out


def _window(law: str, seed: int, args) -> tuple[dict, dict]:
    """One law's callgrind window: (its counts and instructions, own
    instructions per collision by function if ``--functions``)."""
    from fluid_race import _totals

    here = os.path.dirname(os.path.abspath(__file__))
    folder = tempfile.mkdtemp(prefix="rough_speed_cg_")
    out = os.path.join(folder, "callgrind.out")
    argv = [sys.executable, os.path.abspath(__file__), "window", "--laws", law, "--seeds", str(seed),
            "--warm", str(args.warm), "--events", str(args.events), "--cg-warm", str(args.cg_warm)]
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [here, os.environ.get("PYTHONPATH")])))
    r = subprocess.run(["valgrind", "--tool=callgrind", "--instr-atstart=no", "--dump-instr=no",
                        f"--callgrind-out-file={out}.%p", *argv], capture_output=True, text=True,
                       check=False, env=env)
    if r.returncode != 0:
        raise RuntimeError(f"callgrind window of {law} failed: {r.stderr[-800:]}")
    row = json.loads([ln for ln in r.stdout.splitlines() if ln.startswith("{")][-1])
    paths = [os.path.join(folder, f) for f in sorted(os.listdir(folder))]
    window = max(paths, key=lambda p: _totals(p).get("Ir", 0))
    ir = _totals(window)["Ir"]
    c, e = row["collisions"], row["events"]
    row.update({"seed": seed, "Ir": ir, "Ir_per_collision": round(ir / c, 1),
                "Ir_per_event": round(ir / e, 1), "events_per_collision": round(e / c, 4)})
    funcs = {k: v / c for k, v in _functions(window).items()} if args.functions else {}
    shutil.rmtree(folder, ignore_errors=True)
    return row, funcs


def cmd_callgrind(args) -> None:
    rows, funcs = {}, {}
    for seed in args.seeds:
        for law in args.laws:
            row, f = _window(law, seed, args)
            rows[law, seed] = row
            for k, v in f.items():       # (pooled over the seeds, per collision)
                funcs.setdefault(law, {}).setdefault(k, 0.0)
                funcs[law][k] += v * row["collisions"]
            print(json.dumps(row), flush=True)
        if "smooth" in args.laws:
            base = rows["smooth", seed]["Ir_per_collision"]
            print(json.dumps({"seed": seed, **{law: round(base / rows[law, seed]["Ir_per_collision"], 4)
                                               for law in args.laws}}), flush=True)
    # every seed's window pooled: all its instructions over all its collisions
    pooled = {law: (sum(rows[law, s]["Ir"] for s in args.seeds),
                    sum(rows[law, s]["collisions"] for s in args.seeds)) for law in args.laws}
    per = {law: ir / c for law, (ir, c) in pooled.items()}
    print(json.dumps({"pooled_Ir_per_collision": {law: round(v, 1) for law, v in per.items()},
                      "seeds": args.seeds}), flush=True)
    if "smooth" in per:
        print(json.dumps({"pooled_collisions_per_instruction_vs_smooth":
                          {law: round(per["smooth"] / v, 4) for law, v in per.items()}}), flush=True)
    if funcs:
        laws = list(funcs)
        f = {law: {k: v / pooled[law][1] for k, v in funcs[law].items()} for law in laws}
        top = {}
        for law in laws:
            for k, v in f[law].items():
                top[k] = max(top.get(k, 0.0), v)
        print("\nown instructions per collision (every seed's window pooled)")
        print(f"{'function':60s}" + "".join(f"{law:>10s}" for law in laws))
        for name in sorted(top, key=top.get, reverse=True)[:args.functions]:
            short = name.split("_loop_6Engine_", 1)[-1] if "_loop_6Engine_" in name else name
            print(f"{short[-60:]:60s}" + "".join(f"{f[law].get(name, 0.0):10.1f}" for law in laws))
        print(f"{'(all)':60s}" + "".join(f"{per[law]:10.1f}" for law in laws))
        print("\nthe same, by part of the loop")
        for part in PARTS:
            print(f"{part:60s}" + "".join(f"{_part(f[law], part):10.1f}" for law in laws))


def cmd_time(args) -> None:
    from granular.simulation import Simulation

    sims = {}
    for law in args.laws:
        sims[law] = Simulation(scene(law, args.seeds[0]))
        sims[law].run(collisions_per_particle=args.warm)
    rates = {law: [] for law in args.laws}
    order = list(args.laws)
    for k in range(args.repeats):
        for law in order:
            sim = sims[law]
            c0 = sim._engine.counters()["collisions"]
            t0 = time.process_time()
            sim.run(collisions_per_particle=args.window)
            dt = time.process_time() - t0
            rates[law].append((sim._engine.counters()["collisions"] - c0) / dt)
        order.reverse()
        print(json.dumps({"round": k, **{law: round(v[-1]) for law, v in rates.items()}}), flush=True)
    if "smooth" in rates:
        for law in args.laws:
            ratios = [a / b for a, b in zip(rates[law], rates["smooth"])]
            print(json.dumps({"law": law, "collisions_per_cpu_s_median": round(statistics.median(rates[law])),
                              "ratio_to_smooth_median": round(statistics.median(ratios), 4),
                              "ratio_min": round(min(ratios), 4), "ratio_max": round(max(ratios), 4),
                              "rounds": len(ratios), "load": os.getloadavg()[0]}), flush=True)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("mode", choices=("time", "window", "callgrind"))
    p.add_argument("--laws", nargs="+", choices=LAWS, default=list(LAWS))
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2],
                   help="placements (callgrind: one window each, then pooled; time: the first)")
    p.add_argument("--warm", type=float, default=500.0,
                   help="collisions per sphere before measuring (granular bench's paper warm-up)")
    p.add_argument("--events", type=int, default=1_000_000, help="events in a callgrind window")
    p.add_argument("--cg-warm", type=int, default=50_000, help="events warming the simulated caches")
    p.add_argument("--functions", type=int, default=0, help="callgrind: the K costliest functions")
    p.add_argument("--repeats", type=int, default=8, help="time: rounds")
    p.add_argument("--window", type=float, default=100.0, help="time: collisions per sphere a window")
    a = p.parse_args(argv)
    {"time": cmd_time, "window": cmd_window, "callgrind": cmd_callgrind}[a.mode](a)
    return 0


if __name__ == "__main__":
    sys.exit(main())
