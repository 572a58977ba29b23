"""Table I in the paper's convention, the threshold that meets a column, the
T_z minimum on equal-count layers, the base's energy balance and the ETA."""

import math

import attrs
import numpy as np
import pytest

from granular.observables import Estimate
from granular.paper import analysis, table1
from granular.paper.reproduce import expected_time_text
from granular.testing import synthetic_results
from granular.sweep import _eta


@attrs.frozen
class _Species:
    diameter: float
    count: int
    mass: float = 1.0


class _Rates:
    """A stand-in for Results with given per-particle rates (s^-1) and their errors."""

    def __init__(self, rows, counts=(525, 525), d1=5e-3, g=9.81):
        self.rows, self.gravity = rows, g
        self.species = [_Species(d1, n) for n in counts]

    def table_i(self):
        return [dict(r) for r in self.rows]


def _row(intra, inter, wall, base, rel_se=0.01):
    r = {"intra": intra, "inter": inter, "wall": wall, "base": base}
    r.update({k + "_stderr": rel_se * v for k, v in list(r.items())})
    return r


def test_the_papers_convention_is_totals_per_reduced_time_intra_counted_once():
    tau = math.sqrt(5e-3 / 9.81)
    assert table1.tau(5e-3, 9.81) == pytest.approx(0.02258, abs=1e-5)
    assert table1.convention_factor("intra", 525, 5e-3, 9.81) == pytest.approx(525 * tau / 2)
    for k in ("inter", "wall", "base"):
        assert table1.convention_factor(k, 525, 5e-3, 9.81) == pytest.approx(525 * tau)
    with pytest.raises(ValueError, match="column = 'pair'"):
        table1.convention_factor("pair", 525, 5e-3, 9.81)


def test_compare_converts_ours_and_divides_by_the_papers_numbers():
    f = 525 * math.sqrt(5e-3 / 9.81)
    paper = table1.PAPER_TABLE_I[1.0]
    # rates that give exactly the paper's numbers, and twice them
    exact = [_row(2 * p[0] / f, p[1] / f, p[2] / f, p[3] / f) for p in paper]
    rows = table1.compare(_Rates(exact), 1.0)
    for a in range(2):
        for x, p in zip(rows[a], paper[a]):
            assert x["paper"] == p
            assert x["converted"] == pytest.approx(p)
            assert x["ratio"] == pytest.approx(1.0)
            assert x["ratio_se"] == pytest.approx(0.01)
    double = [_row(*(2 * v for v in (r["intra"], r["inter"], r["wall"], r["base"]))) for r in exact]
    assert all(x["ratio"] == pytest.approx(2.0) for x in table1.compare(_Rates(double), 1.0)[1])
    # a size ratio the paper does not have: no ratio, not a made-up one
    assert all(math.isnan(x["ratio"]) for x in table1.compare(_Rates(exact), 0.3)[0])


def test_the_threshold_meeting_a_rate_that_grows_like_one_over_the_threshold():
    ts = [1e-3, 1e-4, 1e-5]
    vs = [2.0 / t for t in ts]                      # 2000, 20000, 200000
    assert table1.matching_threshold(ts, vs, 2.0 / 3e-4) == pytest.approx(3e-4, rel=1e-9)
    assert math.isnan(table1.matching_threshold(ts, vs, 10.0))       # not bracketed
    assert table1.interpolate_rate(ts, vs, 2e-4) == pytest.approx(2.0 / 2e-4, rel=1e-9)
    assert math.isnan(table1.interpolate_rate(ts, vs, 1e-2))
    col = {1.0: {0: (ts, vs, [0, 0, 0], 2.0 / 2e-4), 1: (ts, [3.0 / t for t in ts], [0, 0, 0], 3.0 / 2e-4)}}
    t, ratios = table1.best_threshold(col, lo=1e-5, hi=1e-3, n=401)
    assert t == pytest.approx(2e-4, rel=0.02)
    assert all(r == pytest.approx(1.0, rel=0.02) for r in ratios.values())


def _with_tz(res, T_of_z, error=1e-9):
    """``res`` with T_z(z) of species 0 (every component) replaced by T_of_z and an error ``error`` a layer."""
    z = res.grid.z_centres
    Tz = np.array(res.mean("T_z"), dtype=float)
    Tz[0, :, :] = T_of_z(z)[None, :]
    E = np.full_like(Tz, error)
    n = np.array(res.mean("n_z"), dtype=float)
    n[0] = np.where(z > 0, 1.0, 0.0)
    fields = dict(res.fields)
    fields["T_z"] = Estimate(Tz, E)
    fields["n_z"] = Estimate(n, np.zeros_like(n))
    return attrs.evolve(res, fields=fields)


def test_equal_count_layers_and_the_tz_minimum():
    res = synthetic_results(n_samples=20, seed=1)
    zc = float(np.median(res.grid.z_centres[res.grid.z_centres > 0]))
    dip = _with_tz(res, lambda z: 1e-5 * (1 + ((z - zc) / zc) ** 2))
    z, T, se, share = analysis.equal_count_profile(dip, 0, groups=8)
    assert len(z) == 8 and share.sum() == pytest.approx(1.0)
    assert np.all(np.diff(z) > 0)
    m = analysis.tz_minimum(dip, 0, groups=8)
    assert m["ok"] is True and abs(m["z_min"] - zc) < 0.25 * zc
    assert "µJ" in m["text"] and "uJ" not in m["text"]
    falling = _with_tz(res, lambda z: 1e-5 * (2 - z / z.max()))
    assert analysis.tz_minimum(falling, 0, groups=8)["ok"] is False      # excluded: still falling at the top
    rising = _with_tz(res, lambda z: 1e-5 * (1 + z / z.max()))
    assert analysis.tz_minimum(rising, 0, groups=8)["ok"] is False       # lowest at the bottom


def test_the_seeds_of_a_tz_minimum_bound_its_errors():
    """tz_minimum with the seeds combined into a profile: seeds that agree change
    nothing; seeds whose rises differ widen the errors and can undecide it."""
    res = synthetic_results(n_samples=20, seed=1)
    zc = float(np.median(res.grid.z_centres[res.grid.z_centres > 0]))
    top = float(res.grid.z_centres.max())
    ramp = lambda k: (lambda z: 1e-5 * (1 + 0.5 * np.exp(-4 * z / zc)          # noqa: E731 (falls, then rises by k)
                                        + k * np.clip((z - zc) / (top - zc), 0, None)))
    combined = _with_tz(res, ramp(0.04), error=2e-8)
    alone = analysis.tz_minimum(combined, 0, groups=16)
    assert alone["ok"] is True
    same = analysis.tz_minimum(combined, 0, groups=16, per_seed=[combined, combined])
    assert same["t_up"] == pytest.approx(alone["t_up"]) and same["ok"] is True
    apart = analysis.tz_minimum(combined, 0, groups=16,
                                per_seed=[_with_tz(res, ramp(0.08), 2e-8), _with_tz(res, ramp(0.0), 2e-8)])
    assert apart["rise_se"] > 2 * alone["rise_se"] and apart["ok"] is not True
    # a seed on another grid (other radial bins) is not used
    other = attrs.evolve(combined, grid=attrs.evolve(combined.grid, r_bins=combined.grid.r_bins + 1))
    assert analysis.tz_minimum(combined, 0, groups=16, per_seed=[other, other])["t_up"] == pytest.approx(alone["t_up"])


def test_the_gain_limit_of_a_sawtooth_base():
    """<dE> of base.u_star is zero: the mean over the two half-cycles of the
    collision law v' = -c (v - V) + V, weighted by the relative speed."""
    V, c, m = 0.348, 0.88, 1.0

    def mean_gain(u):
        out = []
        for Vb in (V, -V):
            w = u + Vb                          # (relative approach speed: the hit rate)
            v_out = c * u + (1 + c) * Vb
            out.append((w, 0.5 * m * (v_out ** 2 - u ** 2)))
        return sum(w * e for w, e in out) / sum(w for w, _ in out)

    u_star = V * math.sqrt((1 + 3 * c) / (1 - c))
    assert mean_gain(u_star) == pytest.approx(0.0, abs=1e-12)
    assert mean_gain(0.9 * u_star) > 0 > mean_gain(1.1 * u_star)
    u = 1.5
    formula = 0.5 * m * (1 + c) * ((1 + 3 * c) * V ** 2 - (1 - c) * u ** 2)
    assert mean_gain(u) == pytest.approx(formula)


def test_eta_and_the_expected_time():
    assert _eta(60.0, 1.0, 4.0) == "3:00"
    assert _eta(0.0, 0.0, 4.0) == "?"

    @attrs.frozen
    class J:
        cost: float

        def estimated_cost(self):
            return self.cost

    text = expected_time_text([J(80.0), J(60.0), J(40.0)], workers=2, n_jobs=5)
    assert text.startswith("expecting about 1 min 30 s for 3 runs (of 5 jobs, the rest cached) on 2 workers")
    assert "1 min 40 s" in expected_time_text([J(100.0)], workers=2)     # the longest job bounds it
    assert "cache" in expected_time_text([], workers=2)


def test_reproduce_says_what_it_expects_before_it_starts(tmp_path, monkeypatch, capsys):
    import granular.sweep
    from granular.paper import reproduce as rep

    class Stop(Exception):
        pass

    def fake_sweep(jobs, announce=None, **kw):
        announce(jobs[:3])
        raise Stop

    monkeypatch.setattr(granular.sweep, "run_sweep", fake_sweep)
    with pytest.raises(Stop):
        rep.reproduce(tmp_path / "r", workers=2, progress=True)
    err = capsys.readouterr().err
    assert err.startswith("expecting about ") and "for 3 runs" in err and "on 2 workers" in err
