"""Reproduce Krouskop & Talbot: the three studies, in parallel, one command, one report.

    granular reproduce -o report/            # the paper's protocol (5000 + 24000 coll/particle)
    granular reproduce --quick -o report/    # 300 + 1500 coll/particle, one seed (CI)

State points (all: 145 mm cylinder, saw-tooth base 50 Hz / 1.74 mm, g = 9.81,
c = 0.91, c_w = 0.68, c_b = 0.88; component 1 = 5 mm glass, 2500 kg/m^3):

* Study A: d2/d1 = 0.8, m2/m1 = 0.512, (n1, n2) = (525, 270), (350, 540), (175, 810)
* Study B: d2/d1 = 1, n1 = n2 = 525, m2/m1 = 0.01, 0.125, 0.25, 0.5, 1.0
* Study C: m2/m1 = 1, n1 = n2 = 525, d2/d1 = 1.0, 0.8, 0.5, 0.1

B at m2/m1 = 1 and C at d2/d1 = 1 are the same scene: it runs once (the
sweep cache is keyed by scene digest).  Every point runs with ``seeds``
independent initial states; the seeds are combined (:func:`combine_results`)
with error bars that are the larger of the combined block-average error and
the seed-to-seed standard error.  A wall-stabiliser study (the d2/d1 = 0.1
point at wall_speed = 1e-2, 1e-3, 1e-4 m/s, shorter protocol) runs in the
same sweep.  :mod:`granular.report` then writes report/index.html.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time as _time
from pathlib import Path

import attrs
import numpy as np

from .errors import ValidationError

__all__ = ["StatePoint", "paper_points", "full_protocol", "quick_protocol", "WALL_SPEEDS",
           "combine_results", "build_jobs", "check_report_dir", "reproduce", "add_parser", "run"]

STUDY_A = ((525, 270), (350, 540), (175, 810))
MASS_RATIOS = (0.01, 0.125, 0.25, 0.5, 1.0)
SIZE_RATIOS = (1.0, 0.8, 0.5, 0.1)
WALL_SPEEDS = (1e-2, 1e-3, 1e-4)
STUDY_TITLES = {"A": "Study A: composition (d2/d1 = 0.8, m2/m1 = 0.512)",
                "B": "Study B: mass ratio (d2/d1 = 1, n1 = n2 = 525)",
                "C": "Study C: size ratio (m2/m1 = 1, n1 = n2 = 525)",
                "W": "Wall-stabiliser threshold (d2/d1 = 0.1, m2/m1 = 1)"}



def _protocol(equilibrate, sample, every=10.0):
    from .sampling import Protocol

    return Protocol(equilibrate=float(equilibrate), sample_every=float(every), sample=float(sample))


def _full():
    return _protocol(5000, 24000)


def _quick():
    return _protocol(300, 1500)


def full_protocol():
    """The paper's protocol: equilibrate 5000, sample 24000, every 10 collisions per particle."""
    return _full()


def quick_protocol():
    """--quick: equilibrate 300, sample 1500, every 10 collisions per particle."""
    return _quick()


@attrs.frozen
class StatePoint:
    """One of the paper's state points: ``study`` "A"/"B"/"C" (or "W" for the
    wall-threshold study), the varied ``value`` (n1 for A, m2/m1 for B, d2/d1
    for C, wall speed for W) and the :func:`granular.paper_scene` arguments."""

    study: str
    value: float
    label: str
    kwargs: dict = attrs.field(eq=False, hash=False)
    wall_speed: float | None = 1e-3

    def scene(self, seed=0, d1=5e-3, scale_particles=1.0):
        from .scene import Stabilisers, paper_scene

        kw = dict(self.kwargs)
        if scale_particles != 1.0:
            kw["n1"] = max(1, int(round(kw["n1"] * scale_particles)))
            kw["n2"] = max(1, int(round(kw["n2"] * scale_particles)))
        s = paper_scene(d1=d1, seed=int(seed), **kw)
        if self.wall_speed != 1e-3:
            s = s.evolve(stabilisers=Stabilisers(wall_speed=self.wall_speed,
                                                 base_rest_speed=s.stabilisers.base_rest_speed))
        return s


def paper_points():
    """The paper's 12 state points (A: 3, B: 5, C: 4), in the paper's order."""
    pts = []
    for n1, n2 in STUDY_A:
        pts.append(StatePoint("A", float(n1), f"n1 = {n1}, n2 = {n2}",
                              dict(n1=n1, n2=n2, size_ratio=0.8, mass_ratio=0.512)))
    for m in MASS_RATIOS:
        pts.append(StatePoint("B", m, f"m2/m1 = {m:g}", dict(n1=525, n2=525, size_ratio=1.0, mass_ratio=m)))
    for d in SIZE_RATIOS:
        pts.append(StatePoint("C", d, f"d2/d1 = {d:g}", dict(n1=525, n2=525, size_ratio=d, mass_ratio=1.0)))
    return pts


def wall_points():
    return [StatePoint("W", ws, f"wall_speed = {ws:g} m/s",
                       dict(n1=525, n2=525, size_ratio=0.1, mass_ratio=1.0), wall_speed=ws)
            for ws in WALL_SPEEDS]


# --------------------------------------------------------------------------
# combining seeds
# --------------------------------------------------------------------------

def combine_results(runs):
    """Combine independent runs (different seeds) of one scene into one Results.

    Means are averaged; the error of each element is the larger of
    sqrt(sum se_i^2) / n (the runs' own block-average errors) and the
    seed-to-seed standard error std(ddof=1) / sqrt(n).  Ledgers and sample
    counts add.  One run is returned unchanged.
    """
    from .observables import Estimate, LedgerData
    from .sampling import Results

    runs = [getattr(r, "results", r) for r in runs]
    if len(runs) == 1:
        return runs[0]
    n = len(runs)
    first = runs[0]
    fields = {}
    import warnings

    for name in first.fields:
        if not all(name in r.fields for r in runs):
            continue
        means = np.stack([np.asarray(r[name].mean, dtype=float) for r in runs])
        ses = np.stack([np.asarray(r[name].stderr, dtype=float) for r in runs])
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            mean = np.nanmean(means, axis=0)
            k = np.sum(np.isfinite(means), axis=0)
            within = np.sqrt(np.nansum(ses ** 2, axis=0)) / np.maximum(k, 1)
            between = np.nanstd(means, axis=0, ddof=1) / np.sqrt(np.maximum(k, 1))
            se = np.fmax(within, np.where(k > 1, between, np.nan))
        fields[name] = Estimate(mean, se)
    led = None
    if all(r.ledger is not None for r in runs):
        led = LedgerData(sum(np.asarray(r.ledger.count) for r in runs),
                         sum(np.asarray(r.ledger.energy) for r in runs),
                         sum(float(r.ledger.time) for r in runs), first.ledger.n_per_species)
    counters = {}
    for k in first.counters:
        vals = [r.counters.get(k) for r in runs]
        if all(isinstance(v, (int, float)) for v in vals):
            counters[k] = (sum(vals) / n) if k.endswith("_per_s") else sum(vals)
    meta = dict(first.meta)
    # (per-run diagnostics over every run, not the first's: a plateau only if
    # each run reached it, the highest sphere of any, every run's warnings)
    metas = [r.meta for r in runs]
    for key, join in (("T_stderr_plateau", np.logical_and.reduce), ("z_highest", np.maximum.reduce)):
        if all(m.get(key) is not None for m in metas):
            try:
                meta[key] = join([np.asarray(m[key]) for m in metas]).tolist()
            except ValueError:                       # (shapes differ: not one scene)
                meta.pop(key, None)
        else:
            meta.pop(key, None)
    meta["warnings"] = [f"seed {r.seed}: {w}" for r in runs for w in (r.meta.get("warnings") or ())]
    meta["combined_seeds"] = [r.seed for r in runs]
    meta["combined_wall_seconds"] = [float(r.meta.get("job_wall_seconds", r.meta.get("wall_seconds", 0.0)))
                                     for r in runs]
    return Results(grid=first.grid, species=first.species, fields=fields,
                   n_samples=sum(r.n_samples for r in runs), elapsed=sum(r.elapsed for r in runs),
                   gravity=first.gravity, restitution_pair=first.restitution_pair, ledger=led,
                   counters=counters, protocol=first.protocol, scene_toml=first.scene_toml,
                   seed=first.seed, series={}, snapshots=None, meta=meta)


# --------------------------------------------------------------------------
# jobs
# --------------------------------------------------------------------------

def _scaled(protocol, scale):
    if scale == 1.0:
        return protocol
    return _protocol(protocol.equilibrate * scale, protocol.sample * scale,
                     max(1.0, protocol.sample_every * min(1.0, scale * 10)))


def _wall_protocol(quick, scale, frequency):
    """Wall-threshold study: equal simulated time for every threshold (the
    threshold changes the collisions per simulated second several-fold):
    equilibrate 5 s, sample 15 s every 0.0524 s (quick: 1 + 3 s), i.e.
    2.618 periods of the scene's drive at ``frequency`` (50 Hz), so that the
    samples spread over its cycle (0.05 s, 2.5 periods, took them at two
    phases only); below ``scale`` 0.1 (tests), 0.0076 s, 1 / 2.618 periods."""
    from .sampling import Protocol, phase_spread_interval

    eq, sa = (1.0, 3.0) if quick else (5.0, 15.0)
    every = phase_spread_interval(frequency, 0.05 if scale >= 0.1 else 0.01)
    return Protocol(equilibrate=0.0, unit="seconds", sample=sa * scale, sample_every=every,
                    equilibrate_time=eq * scale, sample_time=sa * scale, sample_every_time=every)


def build_jobs(quick=False, seeds=None, scale=1.0, wall_study=True, scale_particles=1.0,
               r_bins=20, z_bins=60):
    """(jobs, plan): the sweep jobs of the reproduction and, per state point,
    the indices of its jobs (one per seed) in ``jobs``."""
    from .sweep import Job

    protocol = _scaled(_quick() if quick else _full(), scale)
    if seeds is None:
        seeds = 1 if quick else 2
    seeds = list(range(int(seeds))) if isinstance(seeds, int) else list(seeds)
    jobs, plan = [], []
    for pt in paper_points():
        idx = []
        for s in seeds:
            scene = pt.scene(seed=s, scale_particles=scale_particles)
            cost = (protocol.equilibrate + protocol.sample) * _cost_factor(pt) * scale_particles
            zb, zm = _grid_height(pt, z_bins)
            jobs.append(Job(scene, protocol, r_bins, zb, zm, label=f"{pt.study}: {pt.label} (seed {s})",
                            tags={"study": pt.study, "value": pt.value, "seed": s}, cost=cost))
            idx.append(len(jobs) - 1)
        plan.append((pt, idx))
    if wall_study:
        for pt in wall_points():
            scene = pt.scene(seed=0, scale_particles=scale_particles)
            wp = _wall_protocol(quick, scale, scene.base.frequency)
            # wall seconds per simulated second measured: 0.2 / 0.5 / 1.3 (1e-2 / 1e-3 / 1e-4 m/s)
            per_s = {1e-2: 0.2, 1e-3: 0.5, 1e-4: 1.3}.get(pt.value, 1.0)
            cost = (wp.equilibrate_time + wp.sample_time) * per_s * scale_particles
            zb, zm = _grid_height(pt, z_bins)
            jobs.append(Job(scene, wp, r_bins, zb, zm, label=f"W: {pt.label}",
                            tags={"study": "W", "value": pt.value, "seed": 0}, cost=cost))
            plan.append((pt, [len(jobs) - 1]))
    return jobs, plan


def _grid_height(pt, z_bins):
    """(z_bins, z_max) of a point's grid: the default (30 diameters, 2.5 mm bins
    for d1 = 5 mm) for study A, whose maps are Figs. 2, 3, 5; 0.45 m for studies B
    and C (3 x the bins, same width): the lightest component of B (m2/m1 = 0.01,
    scale height T2 / (m2 g) ~ 0.14 m) needs it, and C shares its d2/d1 = 1 point
    with B (one scene, one grid, one run); 0.45 m for the wall study too, whose
    small spheres (d2/d1 = 0.1) rise like C's: 13 % of them were above 30
    diameters.  Above 0.45 m remain 6.5-7.8 % of B's lightest spheres (their
    99th percentile is at about 0.9 m) and about 2-4 % of A's small ones above
    its 0.148 m (every run's ``outside_grid`` and warnings say how many)."""
    if pt.study in ("B", "C", "W"):
        return 3 * z_bins, 0.45 - 1.74e-3
    return z_bins, None


def _cost_factor(pt):
    """Estimated wall seconds per collision per particle of a point (one core).

    Measured on this engine (seconds per 1000 collisions per particle, one
    core, wall_speed 1e-3): A 1.3 / 1.5 / 1.8; B 0.7 (m2/m1 = 0.01), 1.4,
    1.8, 1.6, 1.6; C 1.8 (0.8), 2.0 (0.5), 0.7 (0.1).  Only used to submit
    the longest jobs first.
    """
    table = {("A", 525.0): 1.3, ("A", 350.0): 1.5, ("A", 175.0): 1.8,
             ("B", 0.01): 0.7, ("B", 0.125): 1.4, ("B", 0.25): 1.8, ("B", 0.5): 1.6, ("B", 1.0): 1.6,
             ("C", 1.0): 1.6, ("C", 0.8): 1.8, ("C", 0.5): 2.0, ("C", 0.1): 0.7}
    return table.get((pt.study, float(pt.value)), 1.6) / 1000.0


# --------------------------------------------------------------------------
# the whole reproduction
# --------------------------------------------------------------------------

def _loadavg():
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:  # pragma: no cover - not on every platform
        return None


def check_report_dir(path, field="out_dir"):
    """Check, before anything runs, that the report directory ``path`` can be
    written (:func:`granular.io.check_output_dir`); returns the path."""
    from .io import check_output_dir

    return check_output_dir(path, field, "a directory for the report")


def reproduce(out_dir="report", quick=False, seeds=None, scale=1.0, cache_dir=None, workers=None,
              scheduler=None, progress=True, wall_study=True, scale_particles=1.0, log=None):
    """Run (or fetch from the cache) every state point and write the report.

    Returns a dict: ``index`` (path of index.html), ``findings`` (list of
    dicts), ``timing``.  ``scale`` shrinks the protocol further (tests);
    ``scale_particles`` shrinks the particle numbers (tests only: the report
    says so).
    """
    from . import report as _report
    from .sweep import run_sweep

    check_report_dir(out_dir, "out_dir")      # (before the sweep: it could take hours)
    t0 = _time.perf_counter()
    load0 = _loadavg()
    jobs, plan = build_jobs(quick=quick, seeds=seeds, scale=scale, wall_study=wall_study,
                            scale_particles=scale_particles)
    sweep = run_sweep(jobs, cache_dir=cache_dir, workers=workers, scheduler=scheduler,
                      progress=progress, desc="state points", log=log)
    t_sweep = _time.perf_counter() - t0
    points = []
    for pt, idx in plan:
        prs = [sweep[i] for i in idx]
        ok = [p for p in prs if p.ok]
        combined = combine_results([p.results for p in ok]) if ok else None
        points.append({"point": pt, "runs": prs, "results": combined,
                       "per_seed": [p.results for p in ok]})
    timing = {"sweep_seconds": t_sweep, "n_jobs": len(jobs), "n_distinct": len({j.key for j in jobs}),
              "n_run": sweep.n_run, "n_cached": sweep.n_cached, "n_failed": sweep.n_failed,
              "where": sweep.where, "cpu_count": os.cpu_count(), "workers": workers,
              "scheduler": scheduler, "loadavg_start": load0, "loadavg_end": _loadavg()}
    protocol = jobs[0].protocol
    settings = {"quick": quick, "scale": scale, "scale_particles": scale_particles,
                "seeds": len(plan[0][1]), "protocol": protocol,
                "wall_protocol": jobs[-1].protocol if wall_study else None}
    nproc = 1 if (workers == 0 and scheduler is None) else (os.cpu_count() or 1) if workers is None \
        else max(1, min(int(workers), os.cpu_count() or 1))
    out = _report.write_report(out_dir, points, timing, settings, processes=nproc)
    timing["total_seconds"] = _time.perf_counter() - t0
    _report.write_timing_footer(out["index"], timing)
    out["timing"] = timing
    return out


# --------------------------------------------------------------------------
# command line
# --------------------------------------------------------------------------

def add_parser(subparsers):
    from .sweep import add_common_run_options

    p = subparsers.add_parser(
        "reproduce", help="reproduce Krouskop & Talbot (three studies, one HTML report)",
        description="Run the paper's 12 state points (studies A, B, C; the shared point once) "
                    "with the paper's protocol (equilibrate 5000, sample 24000 collisions per "
                    "particle every 10) on a dask cluster, cache each finished run, and write "
                    "an HTML report with Figs. 2-12, Table I and a table of the paper's findings "
                    "checked against our numbers.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="examples:\n  granular reproduce -o report/\n  granular reproduce --quick -o report/\n"
               "  granular reproduce --seeds 4 --scheduler tcp://host:8786 -o report/")
    p.add_argument("-o", "--output", default="report", metavar="DIR", help="report directory (default report/)")
    p.add_argument("--quick", action="store_true",
                   help="short runs (300 + 1500 collisions per particle), one seed (for CI)")
    p.add_argument("--seeds", type=int, metavar="N",
                   help="independent seeds per point (default 2, or 1 with --quick)")
    p.add_argument("--no-wall-study", action="store_true", help="skip the wall-stabiliser threshold study")
    p.add_argument("--scale", type=float, default=1.0, help=argparse.SUPPRESS)            # tests only
    p.add_argument("--scale-particles", type=float, default=1.0, help=argparse.SUPPRESS)  # tests only
    add_common_run_options(p)
    p.set_defaults(func=run)
    return p


def run(args):
    check_report_dir(args.output, "-o/--output")
    if not (args.scale > 0 and math.isfinite(args.scale)):
        raise ValidationError("--scale", args.scale, "a positive number")
    if args.seeds is not None and args.seeds < 1:
        raise ValidationError("--seeds", args.seeds, "an integer >= 1")
    out = reproduce(args.output, quick=args.quick, seeds=args.seeds, scale=args.scale,
                    cache_dir=args.cache, workers=args.workers, scheduler=args.scheduler,
                    progress=not args.no_progress, wall_study=not args.no_wall_study,
                    scale_particles=args.scale_particles,
                    log=lambda m: print(m, file=sys.stderr) if args.no_progress else None)
    t = out["timing"]
    n_rep = sum(1 for f in out["findings"] if f["status"] == "reproduced")
    print(f"wrote {out['index']}: {n_rep}/{len(out['findings'])} findings reproduced; "
          f"{t['n_run']} runs, {t['n_cached']} cached, {t['n_failed']} failed; "
          f"{t['total_seconds']:.1f} s total ({t['where']})")
    return 1 if t["n_failed"] else 0
