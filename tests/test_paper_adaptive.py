"""Sampling as long as a decision needs: granular.sweep.sample_extended and the
policies of granular.paper.adaptive (findings 3-4, the threshold study)."""

import math

import attrs
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from granular import sweep
from granular.grid_fit import GridFit
from granular.paper import adaptive, analysis, findings, points
from granular.sampling import Protocol
from granular.scene import paper_scene
from granular.simulation import Simulation

TINY = Protocol(equilibrate=5, sample_every=5, sample=15)


class _Once:
    """Asks once for ``amount`` more sampling."""

    def __init__(self, amount):
        self.amount, self.asked = amount, 0

    def to_dict(self):
        return {"amount": self.amount}

    def more(self, res, protocol):
        self.asked += 1
        return self.amount if self.asked == 1 else 0.0


def test_an_extended_run_is_the_longer_run_bit_for_bit():
    scene = paper_scene(n1=30, n2=20, seed=3)
    ext, _, stretches = sweep.sample_extended(Simulation(scene), TINY, GridFit(4, 10), scene, _Once(10.0))
    one, _, _ = sweep.sample_extended(Simulation(scene), attrs.evolve(TINY, sample=25), GridFit(4, 10), scene)
    assert stretches == [15.0, 10.0] and ext.n_samples == one.n_samples == 5
    assert ext.protocol.phase("sample") == (25.0, "collisions")
    assert ext.grid == one.grid
    for name in one.fields:
        assert np.array_equal(np.asarray(ext[name].mean), np.asarray(one[name].mean), equal_nan=True), name
        assert np.array_equal(np.asarray(ext[name].stderr), np.asarray(one[name].stderr), equal_nan=True), name
    assert np.array_equal(ext.ledger.count, one.ledger.count)


def test_the_policy_is_part_of_the_cache_key():
    scene = paper_scene(n1=30, n2=20, seed=0)
    plain = sweep.Job(scene, TINY, 4, 10)
    a = sweep.Job(scene, TINY, 4, 10, extend=adaptive.UntilMinimumDecided(step=0.5, cap=1.5))
    b = sweep.Job(scene, TINY, 4, 10, extend=adaptive.UntilMinimumDecided(step=0.5, cap=1.5))
    c = sweep.Job(scene, TINY, 4, 10, extend=adaptive.UntilMinimumDecided(step=0.5, cap=2.0))
    assert a.key == b.key and len({plain.key, a.key, c.key}) == 3


@attrs.frozen
class _Species:
    count: int = 10


class _Res:
    """The parts of Results the policies read."""

    def __init__(self, sampled, unit="collisions", n_species=2, plateau=True):
        self.protocol = Protocol(equilibrate=0, sample_every=1, sample=sampled, unit=unit)
        self.n_species = n_species
        self.species = [_Species()] * n_species
        self.meta = {"T_stderr_plateau": [[plateau] * 4] * n_species}


def test_minimum_policy_extends_only_undecided_profiles(monkeypatch):
    planned = Protocol(equilibrate=0, sample_every=1, sample=100)
    pol = adaptive.UntilMinimumDecided(step=0.5, cap=1.5, seeds=2)
    seen = []

    def decided(res, a, groups=40, se_scale=1.0, **test):
        seen.append(se_scale)
        return {"ok": True if a == 0 else False}

    monkeypatch.setattr(analysis, "tz_minimum", decided)
    assert pol.more(_Res(100), planned) == 0.0
    assert pol.more(_Res(100, plateau=False), planned) == 50.0       # (untrusted error bars decide nothing)
    assert seen and all(math.isclose(s, 1 / math.sqrt(2)) for s in seen)
    monkeypatch.setattr(analysis, "tz_minimum", lambda res, a, groups=40, se_scale=1.0, **test: {"ok": None if a else True})
    assert pol.more(_Res(100), planned) == 50.0
    assert pol.more(_Res(130), planned) == pytest.approx(20.0)       # (never past the cap)
    assert pol.more(_Res(150), planned) == 0.0


def test_threshold_policy_asks_for_the_precision_of_the_tolerance(monkeypatch):
    pol = adaptive.UntilThresholdPrecise(tolerance=0.02, step=2.0, cap=8.0)
    target = 0.02 / (2 * math.sqrt(2))
    values = {"T1": (1.0, 0.9 * target), "wall rate 1": (10.0, 5.0), "<dE1>wall": (1.0, 1.0),
              "inter rate 1": (0.0, 1.0)}
    monkeypatch.setattr(findings, "threshold_observables", lambda r: values)
    assert pol.imprecise(_Res(4.0)) == [] and pol.more(_Res(4.0, "seconds"), None) == 0.0
    assert pol.more(_Res(4.0, "seconds", plateau=False), None) == 2.0
    values["T1"] = (1.0, 1.1 * target)
    assert pol.imprecise(_Res(4.0)) == ["T1"]
    assert pol.more(_Res(4.0, "seconds"), None) == 2.0
    assert pol.more(_Res(7.0, "seconds"), None) == pytest.approx(1.0)
    assert pol.more(_Res(8.0, "seconds"), None) == 0.0
    values["T1"] = (1.0, float("nan"))                               # (no error bar: not precise)
    assert pol.imprecise(_Res(4.0)) == ["T1"]


@settings(deadline=None)            # (a loaded machine's timing says nothing about the policy)
@given(planned=st.floats(1.0, 1e5), step=st.floats(0.05, 2.0), cap=st.floats(1.0, 4.0))
def test_extensions_stop_at_the_cap(planned, step, cap):
    """Whatever the decisions, the stretches of an always-undecided run add up to the cap."""
    import unittest.mock as mock

    pol = adaptive.UntilMinimumDecided(step=step, cap=cap)
    protocol = Protocol(equilibrate=0, sample_every=planned / 10, sample=planned)
    total, n = planned, 0
    with mock.patch.object(analysis, "tz_minimum", lambda *a, **k: {"ok": None}):
        while (more := pol.more(_Res(total), protocol)) > 0:
            assert more <= step * planned * (1 + 1e-12)
            total += more
            n += 1
            assert n <= math.ceil((cap - 1) / step) + 1
    assert total <= cap * planned * (1 + 1e-9) and total >= cap * planned * (1 - 1e-9)


def test_the_reproductions_policies():
    jobs, _ = points.build_jobs(quick=False)
    main = [j for j in jobs if j.tags["study"] != "W"]
    wall = [j for j in jobs if j.tags["study"] == "W"]
    if points.MINIMUM_EXTENSION[1] > 1.0:       # (a cap of 1.0: the main runs' extension is off)
        assert all(isinstance(j.extend, adaptive.UntilMinimumDecided) and j.extend.seeds == 2 for j in main)
    else:
        assert main and all(j.extend is None for j in main)
    assert all(isinstance(j.extend, adaptive.UntilThresholdPrecise) for j in wall)
    planned, step, cap = points.WALL_SAMPLE
    assert all(j.protocol.phase("sample") == (planned, "seconds") and j.extend.cap == cap for j in wall)
    assert wall[0].extend.tolerance == findings.STABILISER_TOLERANCE
    qjobs, _ = points.build_jobs(quick=True)                         # (--quick: as planned, no extension)
    assert all(j.extend is None for j in qjobs)


def test_the_sweeps_schedule_from_the_runs_records():
    from granular.paper.reproduce import sweep_schedule

    class R:
        def __init__(self, start, wall, cpu, pid):
            self.meta = {"job_started_unix": start, "job_wall_seconds": wall, "job_cpu_seconds": cpu, "pid": pid}

    runs = [R(100.0, 50.0, 40.0, 1), R(100.0, 30.0, 25.0, 2), R(130.0, 10.0, 8.0, 2), None]
    s = sweep_schedule(runs)
    assert s == {"runs_cpu_seconds": 73.0, "runs_span_seconds": 50.0, "idle_tail_seconds": 10.0,
                 "run_processes": 2}
    assert sweep_schedule([None]) == {}
