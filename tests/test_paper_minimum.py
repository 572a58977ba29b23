"""The T_z minimum test of findings 3-4 (granular.paper.minimum) on synthetic
profiles: how often it claims a minimum where there is none, whether it finds
a clear one, when it excludes one, and its refusals of bad input."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from granular.errors import ValidationError
from granular.paper.minimum import MINIMUM_ALPHA, MINIMUM_DEPTH, flat_critical_value, minimum_test

G = 30
Z = np.linspace(0.005, 0.15, G)
T0 = 40.0
NOISE = 0.01 * T0                                 # a group's error: 1 %, as the paper's protocol gives
FALL = T0 + 1.5 * T0 * np.exp(-Z / 0.008)         # hot at the base, falling into the bed


def _ramp(depth, z0=0.06):
    """A rise of ``depth`` * T0 from z0 to the top."""
    return depth * T0 * np.clip((Z - z0) / (Z[-1] - z0), 0.0, None)


PROFILES = {
    "falls then flat": FALL,
    "flat": np.full(G, T0),
    "falling": T0 * (1.5 - 2.5 * Z),
    "rising": T0 * (0.8 + 2.5 * Z),
    "a maximum": T0 * (1 - 50 * (Z - 0.07) ** 2),
}


def _verdicts(T, n=1000, seed=11, E=NOISE):
    """The share of ``n`` noisy draws of T judged resolved, excluded and undecided."""
    rng = np.random.default_rng(seed)
    E = np.full(G, E)
    out = {True: 0, False: 0, None: 0}
    for _ in range(n):
        out[minimum_test(Z, T + rng.normal(size=G) * E, E)["ok"]] += 1
    return {k: v / n for k, v in out.items()}


# the binomial slack of a rate of 2.5 % measured on 1000 draws: 2 of its standard errors
SLACK = 2 * math.sqrt(MINIMUM_ALPHA * (1 - MINIMUM_ALPHA) / 1000)


@pytest.mark.parametrize("name", sorted(PROFILES))
def test_no_minimum_is_claimed_where_there_is_none_more_often_than_alpha(name):
    assert _verdicts(PROFILES[name])[True] <= MINIMUM_ALPHA + SLACK


def test_the_scan_needs_more_than_two_se():
    """Scanning the splits raises the bar above 2 SE (the largest of ~25 t's of a flat profile)."""
    c = flat_critical_value(Z, np.full(G, NOISE))
    assert 2.3 < c < 3.2
    assert flat_critical_value(Z, np.full(G, 7 * NOISE)) == c          # only the errors' ratios matter


def test_a_clear_minimum_is_found_and_a_shallow_one_often():
    assert _verdicts(FALL + _ramp(0.10))[True] >= 0.99
    assert _verdicts(FALL + _ramp(0.03))[True] >= 0.90
    assert _verdicts(FALL + _ramp(0.03, z0=0.12))[True] >= 0.85      # a rise in the top fifth only


def test_a_minimum_of_the_stated_depth_is_rarely_excluded():
    """A rise of exactly MINIMUM_DEPTH: excluded at most as often as 2 SE allow."""
    assert _verdicts(FALL + _ramp(MINIMUM_DEPTH))[False] <= MINIMUM_ALPHA + SLACK


def test_a_flat_or_falling_top_is_excluded_when_precise_enough():
    assert _verdicts(FALL, n=200, E=0.002 * T0)[False] >= 0.95
    assert _verdicts(PROFILES["falling"], n=200)[False] >= 0.95


def test_the_numbers_of_a_resolved_minimum():
    E = np.full(G, 1e-3 * T0)
    T = FALL + _ramp(0.10)
    m = minimum_test(Z, T, E)
    assert m["ok"] is True and m["t_up"] > m["critical"] and m["t_dn"] > m["critical"]
    assert abs(m["z_min"] - 0.06) <= 0.011                # where the rise starts (a group is 5 mm)
    assert m["rise"] == pytest.approx(0.10 * T0, rel=0.1)
    assert m["rise_se"] > 0 and m["z_min_se"] >= 0
    assert m["bound"] > MINIMUM_DEPTH


def test_seeds_that_disagree_widen_the_errors():
    E = np.full(G, NOISE)
    T = FALL + _ramp(0.04)
    alone = minimum_test(Z, T, E)
    same = minimum_test(Z, T, E, seeds=[(T, E), (T, E)])
    apart = minimum_test(Z, T, E, seeds=[(T + _ramp(0.06), E), (T - _ramp(0.06), E)])
    assert same["t_up"] == pytest.approx(alone["t_up"])
    assert apart["t_up"] < alone["t_up"] and apart["rise_se"] > alone["rise_se"]
    # a seed without the top groups gives no scatter there (NaN groups are skipped, not zeros)
    short = np.where(Z > 0.12, np.nan, T)
    assert minimum_test(Z, T, E, seeds=[(short, E), (short, E)])["t_up"] == pytest.approx(alone["t_up"])


@settings(deadline=None)
@given(steps=st.lists(st.floats(0.0, 5.0), min_size=G - 1, max_size=G - 1),
       errors=st.lists(st.floats(0.05, 3.0), min_size=G, max_size=G), top=st.floats(1.0, 100.0))
def test_a_non_increasing_profile_is_never_a_resolved_minimum(steps, errors, top):
    """Without noise a profile that never rises has no positive upper slope, whatever its errors."""
    T = top + np.concatenate([[0.0], np.cumsum(steps)])[::-1]
    m = minimum_test(Z, T, np.array(errors))
    assert m["ok"] is not True
    # the rise of a line fitted to a non-increasing profile is <= 0, to rounding of |T|
    assert m["rise"] <= 1e-12 * float(np.max(np.abs(T))) * G


@settings(deadline=None)
@given(depth=st.floats(0.2, 1.0), scale=st.floats(1e-7, 1e3), noise=st.floats(1e-4, 1e-2), seed=st.integers(0, 2 ** 16))
def test_the_verdict_does_not_depend_on_units(depth, scale, noise, seed):
    """T and E in other units (times ``scale``): the same verdict and t's; a deep minimum is resolved."""
    rng = np.random.default_rng(seed)
    E = np.full(G, noise * T0)
    T = FALL + _ramp(depth) + rng.normal(size=G) * E
    a, b = minimum_test(Z, T, E), minimum_test(Z, T * scale, E * scale)
    assert a["ok"] is True and b["ok"] is True
    assert b["t_up"] == pytest.approx(a["t_up"], rel=1e-9) and b["critical"] == pytest.approx(a["critical"], rel=1e-12)
    assert b["z_min"] == a["z_min"]


@pytest.mark.parametrize("args, field", [
    ((Z, FALL, np.full(G - 1, NOISE)), "z, T, E"),
    ((Z[:5], FALL[:5], np.full(5, NOISE)), "z"),
    ((Z, FALL, np.where(Z > 0.1, 0.0, NOISE)), "T, E"),
    ((Z, np.where(Z > 0.1, np.nan, FALL), np.full(G, NOISE)), "T, E"),
    ((Z[::-1], FALL, np.full(G, NOISE)), "z"),
])
def test_bad_profiles_are_refused_naming_the_field(args, field):
    with pytest.raises(ValidationError, match=f"^{field} = "):
        minimum_test(*args)
