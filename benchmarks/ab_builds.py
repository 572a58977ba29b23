"""A/B of two event loops in one process: the installed ``granular_ext._loop``
(A) against a modified copy of ``_loop.pyx`` (B), compiled under the module
name ``granular_ext._loop_b`` in a scratch folder.

Both simulations start from the same scene and seed and are warmed alike, so
a bit-identical variant processes the same events in every pair of segments;
the segments alternate (A B, B A, ...) a moment apart, so the machine's swings
fall on both.  This resolves differences of a per cent or two on a shared
machine where separate processes minutes apart do not (benchmarks/RESULTS.md).
Prints one JSON line per scene: the median and quartiles of the per-pair
ratios A / B of CPU time per collision (above 1: B is faster), the cheapest
segment of each, and whether the trajectories stayed identical.  Not part of
CI (the build takes a minute or two).

    python benchmarks/ab_builds.py variant_loop.pyx --box 1000 0.3 --box 100000 0.3 --paper
"""
import argparse
import glob
import importlib.util
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time

from granular import Simulation
from granular.bench import box_scene
from granular.scene import paper_scene

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
VARIANT = "_loop_b"


def prepare(variant: str, folder: str) -> str:
    """A build folder holding the package's declarations (.pxd), its
    ``__init__.py`` and the variant as ``granular_ext/_loop_b.pyx``; returns
    the package folder."""
    if not os.path.isfile(variant):
        raise SystemExit(f"variant = {variant!r} is not a file: give a modified copy of "
                         "granular_ext/_loop.pyx")
    pkg = os.path.join(folder, "granular_ext")
    os.makedirs(pkg, exist_ok=True)
    src = os.path.join(REPO, "granular_ext")
    for f in glob.glob(os.path.join(src, "*.pxd")) + [os.path.join(src, "__init__.py")]:
        shutil.copy(f, pkg)
    shutil.copy(variant, os.path.join(pkg, VARIANT + ".pyx"))
    return pkg


def build(variant: str, folder: str):
    """Compile the variant with the repository's setup.py (same flags) and
    load it as ``granular_ext._loop_b``."""
    pkg = prepare(variant, folder)
    env = dict(os.environ, GRANULAR_BUILD_MODULES=VARIANT)
    subprocess.run([sys.executable, os.path.join(REPO, "setup.py"), "-q", "build_ext", "--inplace"],
                   cwd=folder, env=env, check=True)
    so = glob.glob(os.path.join(pkg, VARIANT + ".*.so")) + glob.glob(os.path.join(pkg, VARIANT + ".*.pyd"))
    if not so:
        raise SystemExit(f"the build made no {VARIANT} module in {pkg}")
    spec = importlib.util.spec_from_file_location(f"granular_ext.{VARIANT}", so[0])
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def simulation(loop_module, scene):
    """A Simulation whose engine comes from ``loop_module``."""
    key = "granular_ext._loop"
    original = importlib.import_module(key)
    sys.modules[key] = loop_module
    try:
        return Simulation(scene)
    finally:
        sys.modules[key] = original


def race(a, b, rounds: int, events: int) -> dict:
    ta, tb = [], []
    for r in range(rounds):
        order = ((a, ta), (b, tb)) if r % 2 == 0 else ((b, tb), (a, ta))
        for sim, acc in order:
            c0, t0 = sim.counters["collisions"], time.thread_time()
            sim.run(events=events)
            acc.append((time.thread_time() - t0) / max(1, sim.counters["collisions"] - c0) * 1e9)
    ratios = sorted(x / y for x, y in zip(ta, tb))
    q = len(ratios) // 4
    return {"A_over_B_median": round(statistics.median(ratios), 4),
            "quartiles": [round(ratios[q], 4), round(ratios[-1 - q], 4)],
            "A_min_ns": round(min(ta), 1), "B_min_ns": round(min(tb), 1), "pairs": rounds,
            "same_trajectory": bool((a.positions == b.positions).all()
                                    and (a.velocities == b.velocities).all())}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("variant", help="a modified copy of granular_ext/_loop.pyx")
    p.add_argument("--box", nargs=2, action="append", metavar=("N", "PACKING"), default=[],
                   help="elastic periodic box (repeatable)")
    p.add_argument("--paper", action="store_true", help="the paper's mixture n1 = 525, n2 = 270")
    p.add_argument("--rounds", type=int, default=60, help="pairs of segments per scene")
    p.add_argument("--events", type=int, default=40_000, help="events per segment")
    p.add_argument("--warm", type=float, default=5.0, help="warm-up, collisions per particle")
    p.add_argument("--keep", help="build in this folder (kept) instead of a temporary one")
    args = p.parse_args(argv)
    if args.rounds < 1 or args.events < 1:
        p.error(f"--rounds = {args.rounds}, --events = {args.events}: both must be at least 1")
    scenes = [(f"box_{n}_{eta}", box_scene(int(n), float(eta))) for n, eta in args.box]
    if args.paper:
        scenes.append(("paper_A_525_270", paper_scene(n1=525, n2=270)))
    if not scenes:
        p.error("no scene: give --box N PACKING (repeatable) and/or --paper")
    folder = args.keep or tempfile.mkdtemp(prefix="granular_ab_")
    try:
        b_module = build(args.variant, folder)
        a_module = importlib.import_module("granular_ext._loop")
        for name, scene in scenes:
            a, b = simulation(a_module, scene), simulation(b_module, scene)
            for sim in (a, b):
                sim.run(collisions_per_particle=args.warm)
            row = {"scene": name, "n": scene.n_particles}
            row.update(race(a, b, args.rounds, args.events))
            print(json.dumps(row), flush=True)
    finally:
        if not args.keep:
            shutil.rmtree(folder, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
