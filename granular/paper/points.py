"""The paper's state points and protocols (Krouskop & Talbot Secs. II-III).

State points (all: 145 mm cylinder, saw-tooth base 50 Hz / 1.74 mm, g = 9.81,
c = 0.91, c_w = 0.68, c_b = 0.88; component 1 = 5 mm glass, 2500 kg/m^3):

* Study A: d2/d1 = 0.8, m2/m1 = 0.512, (n1, n2) = (525, 270), (350, 540), (175, 810)
* Study B: d2/d1 = 1, n1 = n2 = 525, m2/m1 = 0.01, 0.125, 0.25, 0.5, 1.0
* Study C: m2/m1 = 1, n1 = n2 = 525, d2/d1 = 1.0, 0.8, 0.5, 0.1
* the wall-stabiliser threshold study W: study C's four size ratios at
  wall_speed = 1e-3 ... 1e-6 m/s (:data:`THRESHOLDS`), in equal simulated
  time, down to :data:`LOWEST_THRESHOLD` of each size ratio

:func:`build_jobs` turns them into the sweep's jobs (one per point and seed).
B at m2/m1 = 1 and C at d2/d1 = 1 are the same scene: it runs once (the sweep
cache is keyed by scene digest).
"""

from __future__ import annotations

import attrs

__all__ = ["WALL_SAMPLE", "MINIMUM_EXTENSION", "STUDY_A", "MASS_RATIOS", "SIZE_RATIOS", "WALL_SPEEDS", "THRESHOLDS", "LOWEST_THRESHOLD", "SKIPPED_THRESHOLDS",
           "STUDY_TITLES", "StatePoint", "paper_points", "wall_points", "full_protocol", "quick_protocol",
           "build_jobs"]

STUDY_A = ((525, 270), (350, 540), (175, 810))
MASS_RATIOS = (0.01, 0.125, 0.25, 0.5, 1.0)
SIZE_RATIOS = (1.0, 0.8, 0.5, 0.1)
#: the wall stabiliser's thresholds of the threshold study W (m/s)
THRESHOLDS = (1e-3, 5e-4, 2e-4, 1e-4, 1e-5, 1e-6)
#: the lowest threshold run at each size ratio: a grazing sphere's wall impacts
#: grow like 1 / threshold, and with them the cost (d2/d1 = 0.1 at 1e-5 m/s:
#: 31 wall seconds per simulated second, 80 times its cost at 1e-3)
LOWEST_THRESHOLD = {1.0: 1e-6, 0.8: 1e-6, 0.5: 1e-5, 0.1: 1e-4}
#: thresholds not run at a size ratio (d2/d1 = 0.1 at 5e-4 m/s: its costliest
#: point but one, between two that bracket it)
SKIPPED_THRESHOLDS = {0.1: (5e-4,)}
#: the thresholds of the study W (kept for callers of the earlier name)
WALL_SPEEDS = THRESHOLDS
STUDY_TITLES = {"A": "Study A: composition (d2/d1 = 0.8, m2/m1 = 0.512)",
                "B": "Study B: mass ratio (d2/d1 = 1, n1 = n2 = 525)",
                "C": "Study C: size ratio (m2/m1 = 1, n1 = n2 = 525)",
                "W": "Wall-stabiliser threshold (study C's size ratios, 1e-3 to 1e-6 m/s)"}



def _protocol(equilibrate, sample, every=10.0):
    from ..sampling import Protocol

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

    @property
    def size_ratio(self):
        return float(self.kwargs["size_ratio"])

    def scene(self, seed=0, d1=5e-3, scale_particles=1.0):
        from ..scene import Stabilisers, paper_scene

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
    """The threshold study W: study C's size ratios at each of :data:`THRESHOLDS`
    down to :data:`LOWEST_THRESHOLD`, less :data:`SKIPPED_THRESHOLDS` (``value`` =
    the threshold, m/s)."""
    return [StatePoint("W", ws, f"d2/d1 = {d:g}, wall_speed = {ws:g} m/s",
                       dict(n1=525, n2=525, size_ratio=d, mass_ratio=1.0), wall_speed=ws)
            for d in SIZE_RATIOS for ws in THRESHOLDS
            if ws >= LOWEST_THRESHOLD[d] * (1 - 1e-9) and ws not in SKIPPED_THRESHOLDS.get(d, ())]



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
    equilibrate 2 s, sample 4 s every 0.0524 s, extended to 8 s while its
    observables need it (:func:`_wall_extension`; quick: 1 + 3 s), i.e.
    2.618 periods of the scene's drive at ``frequency`` (50 Hz), so that the
    samples spread over its cycle (0.05 s, 2.5 periods, took them at two
    phases only); below ``scale`` 0.1 (tests), 0.0076 s, 1 / 2.618 periods."""
    from ..sampling import Protocol, phase_spread_interval

    eq, sa = (1.0, 3.0) if quick else (2.0, WALL_SAMPLE[0])
    every = phase_spread_interval(frequency, 0.05 if scale >= 0.1 else 0.01)
    return Protocol(equilibrate=0.0, unit="seconds", sample=sa * scale, sample_every=every,
                    equilibrate_time=eq * scale, sample_time=sa * scale, sample_every_time=every)


#: the threshold study's sampling (s): planned, the step of its extensions
#: and their cap (:class:`.adaptive.UntilThresholdPrecise`)
WALL_SAMPLE = (4.0, 2.0, 8.0)
#: a main run's extensions while a T_z minimum is undecided (findings 3-4):
#: steps of this share of the planned sampling, up to this multiple of it
#: (a cap of 1.0: off).  Judged on each run alone with errors / sqrt(seeds),
#: only the runs of thin beds whose decision is open sample on (two of the
#: 22 main runs in the full reproduction, 10-20 CPU-s each)
MINIMUM_EXTENSION = (0.5, 2.0)


def _wall_extension(quick, scale):
    """The threshold study's extension policy (None for --quick: 3 s)."""
    from .adaptive import UntilThresholdPrecise
    from .findings import STABILISER_TOLERANCE

    if quick:
        return None
    _, step, cap = WALL_SAMPLE
    return UntilThresholdPrecise(tolerance=STABILISER_TOLERANCE, step=step * scale, cap=cap * scale)


def _minimum_extension(quick, n_seeds):
    """The main runs' extension policy (None for --quick)."""
    from .adaptive import UntilMinimumDecided

    if quick:
        return None
    step, cap = MINIMUM_EXTENSION
    if cap <= 1.0:
        return None
    return UntilMinimumDecided(step=step, cap=cap, seeds=n_seeds)


def build_jobs(quick=False, seeds=None, scale=1.0, wall_study=True, scale_particles=1.0,
               r_bins=20, z_bins=60):
    """(jobs, plan): the sweep jobs of the reproduction and, per state point,
    the indices of its jobs (one per seed) in ``jobs``."""
    from ..sweep import Job

    protocol = _scaled(_quick() if quick else _full(), scale)
    if seeds is None:
        seeds = 1 if quick else 2
    seeds = list(range(int(seeds))) if isinstance(seeds, int) else list(seeds)
    jobs, plan = [], []
    minimum = _minimum_extension(quick, len(seeds))
    for pt in paper_points():
        idx = []
        for s in seeds:
            scene = pt.scene(seed=s, scale_particles=scale_particles)
            cost = (protocol.equilibrate + protocol.sample) * _cost_factor(pt) * scale_particles
            zb, zm = _grid_height(pt, z_bins)
            jobs.append(Job(scene, protocol, r_bins, zb, zm, label=f"{pt.study}: {pt.label} (seed {s})",
                            tags={"study": pt.study, "value": pt.value, "seed": s}, cost=cost, extend=minimum))
            idx.append(len(jobs) - 1)
        plan.append((pt, idx))
    if wall_study:
        for pt in wall_points():
            scene = pt.scene(seed=0, scale_particles=scale_particles)
            wp = _wall_protocol(quick, scale, scene.base.frequency)
            cost = (wp.equilibrate_time + (WALL_SAMPLE[2] * scale if not quick else wp.sample_time)) \
                * _wall_cost(pt) * scale_particles
            zb, zm = _grid_height(pt, z_bins)
            jobs.append(Job(scene, wp, r_bins, zb, zm, label=f"W: {pt.label}",
                            tags={"study": "W", "value": pt.value, "seed": 0}, cost=cost,
                            extend=_wall_extension(quick, scale)))
            plan.append((pt, [len(jobs) - 1]))
    return jobs, plan


def _wall_cost(pt):
    """Estimated wall seconds per simulated second of a threshold-study run
    (one core; measured 0.1 at d2/d1 = 1 and 1e-3 m/s, 0.65 at 1e-6; 0.38, 1.5,
    3.0 at d2/d1 = 0.1 and 1e-3, 2e-4, 1e-4): 0.1 + k / threshold.  Only used to
    submit the longest jobs first."""
    k = {1.0: 5e-7, 0.8: 1e-6, 0.5: 3e-5, 0.1: 3e-4}.get(pt.size_ratio, 1e-5)
    return 0.1 + k / float(pt.value)


def _grid_height(pt, z_bins):
    """(z_bins, z_max) of a point's grid: z_max None, a grid fitted to the heights
    of the point's equilibration (:class:`granular.grid_fit.GridFit`: 2.5 mm
    layers for d1 = 5 mm, up to 1.1 x the height below which 99.8 % of every
    species lay, wider layers past 240).  A fixed grid lost the dilute top that
    decides findings 3-4: 3.8 % of study A's small spheres lay above 30
    diameters, 6.5-7.8 % of study B's lightest above 0.45 m."""
    return z_bins, None


#: the present engine's cost of studies A-C relative to the table of :func:`_cost_factor`
ENGINE_SPEEDUP = 0.6


def _cost_factor(pt):
    """Estimated wall seconds per collision per particle of a point (one core).

    Measured on this engine (seconds per 1000 collisions per particle, one
    core, wall_speed 1e-3): A 1.3 / 1.5 / 1.8; B 0.7 (m2/m1 = 0.01), 1.4,
    1.8, 1.6, 1.6; C 1.8 (0.8), 2.0 (0.5), 0.7 (0.1), on an earlier engine:
    studies A-C in 4 min 42 s on two quiet cores put the present one at
    :data:`ENGINE_SPEEDUP` of these.  Used to submit the longest jobs first and
    for the expected time that ``granular reproduce`` announces.
    """
    table = {("A", 525.0): 1.3, ("A", 350.0): 1.5, ("A", 175.0): 1.8,
             ("B", 0.01): 0.7, ("B", 0.125): 1.4, ("B", 0.25): 1.8, ("B", 0.5): 1.6, ("B", 1.0): 1.6,
             ("C", 1.0): 1.6, ("C", 0.8): 1.8, ("C", 0.5): 2.0, ("C", 0.1): 0.7}
    return ENGINE_SPEEDUP * table.get((pt.study, float(pt.value)), 1.6) / 1000.0
