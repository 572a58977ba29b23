"""Rough spheres against kinetic theory (granular.cooling, granular.rough, granular.sonine).

The homogeneous cooling state of rough spheres in a periodic box: the ratio
R = T_rot / T_tr, both cooling rates per collision and the fourth cumulants
against the Maxwellian theory of Huthmann & Zippelius (1997) and Luding et
al. (1998) and the first Sonine approximation (granular.sonine), measured in
the engine and, as the reference that separates a theory's own
approximation from the engine, on the Boltzmann equation (DSMC).  The
Maxwellian R is itself about 5 % above the Boltzmann equation's (the
Sonine R within 1.4 %) at beta = 0 and -0.5; the Sonine theory's checks (its
Maxwellian limit, energy balance, Monte Carlo impacts, the smooth limit)
test the computation of its collisional moments, the short runs the
engine and the DSMC against it (docs/theory.rst has the long runs' table).
"""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from granular import cooling, rough, sonine
from granular.errors import ValidationError

#: the state points of docs/theory.rst's table: (e, beta)
POINTS = [(0.9, -0.5), (0.9, 0.0), (0.9, 0.5), (0.8, 1.0)]


@given(e=st.floats(0.0, 1.0), beta=st.floats(-1.0, 1.0), q=st.floats(0.05, 1.0),
       ratio=st.floats(0.0, 10.0))
def test_cooling_coefficients_balance_the_closed_form_loss(e, beta, q, ratio):
    """The energy the coefficients lose per impact, 4 ((B - A) T_tr + (B - C) T_rot),
    equals the closed-form loss of docs/theory.rst averaged over Maxwellian
    contacts of equal spheres (m = 1: m_n = 1/2, m_t = q / (2 (1 + q)),
    <g_n^2> = 4 T_tr, <|g_t|^2> = 4 T_tr + 4 T_rot / q)."""
    A, B, C = rough.cooling_coefficients(e, beta, q)
    T_tr, T_rot = 1.0, ratio
    m_n, m_t = 0.5, q / (2.0 * (1.0 + q))
    closed = -0.5 * m_n * (1 - e * e) * 4 * T_tr - 0.5 * m_t * (1 - beta * beta) * (4 * T_tr + 4 * T_rot / q)
    got = 4 * ((B - A) * T_tr + (B - C) * T_rot)
    assert math.isclose(got, closed, rel_tol=1e-12, abs_tol=1e-13 * (1 + ratio))


def test_limits_of_the_theory():
    """Smooth spheres: no coupling, Haff's rate (1 - e^2)/3; elastic perfectly
    rough spheres: A = B = C, equipartition R = 1 and no cooling."""
    assert rough.cooling_coefficients(0.9, -1.0)[1:] == (0.0, 0.0)
    assert rough.homogeneous_cooling(0.9, -1.0) == (0.0, pytest.approx((1 - 0.81) / 3))
    A, B, C = rough.cooling_coefficients(1.0, 1.0, 0.4)
    assert A == pytest.approx(0.4 / 1.4 ** 2) and B == pytest.approx(A) and C == pytest.approx(A)
    R, gamma = rough.homogeneous_cooling(1.0, 1.0, 0.4)
    assert R == pytest.approx(1.0) and gamma == pytest.approx(0.0, abs=1e-15)


def _moment(e, beta, q, R, psi, term):
    coll = sonine.collisional_moments(e, beta, q)
    return sum(c * math.sqrt(R / q) ** k for k, c in coll[(psi, term)].items())


@settings(deadline=None)  # a new (e, beta, q) builds its moments (~0.06 s)
@given(e=st.floats(0.0, 1.0), beta=st.floats(-1.0, 1.0), q=st.floats(0.05, 1.0), R=st.floats(0.01, 10.0))
def test_sonine_moments_reduce_to_the_maxwellian_theory(e, beta, q, R):
    """At a = 0 the collisional moments per collision are the Maxwellian
    theory's: N[c^2]/N[1] = 2 (-A + B R), N[w^2]/N[1] = 2 (B / R - C), and the
    collision frequency is the hard spheres' 1/sqrt(2 pi) (reduced units)."""
    A, B, C = rough.cooling_coefficients(e, beta, q)
    nu = _moment(e, beta, q, R, "1", "M")
    assert nu == pytest.approx(1.0 / math.sqrt(2.0 * math.pi), rel=1e-14)
    scale = 2.0 * (abs(A) + abs(B) * R + abs(B) / R + abs(C)) + 1e-300
    assert abs(_moment(e, beta, q, R, "c2", "M") / nu - 2.0 * (-A + B * R)) <= 1e-12 * scale
    assert abs(_moment(e, beta, q, R, "w2", "M") / nu - 2.0 * (B / R - C)) <= 1e-12 * scale


@settings(deadline=None)  # a new (e, beta, q) builds its moments (~0.06 s)
@given(q=st.floats(0.05, 1.0), R=st.floats(0.01, 10.0))
def test_sonine_moments_conserve_energy_when_elastic_and_perfectly_rough(q, R):
    """e = beta = 1 conserves each impact's energy, so for every term of the
    distribution N[c^2] T_tr + N[w^2] T_rot = 0, i.e. N[c^2] + R N[w^2] = 0."""
    for term in sonine.TERMS:
        a, b = _moment(1.0, 1.0, q, R, "c2", term), _moment(1.0, 1.0, q, R, "w2", term)
        assert abs(a + R * b) <= 1e-12 * (abs(a) + abs(R * b) + 1.0), (term, a, b)


@pytest.mark.parametrize("e, beta, q, R", [(0.9, 0.0, 0.4, 0.55), (0.7, 0.5, 0.4, 1.1), (0.8, -0.5, 2 / 3, 0.9)])
def test_sonine_moments_against_monte_carlo_impacts(e, beta, q, R):
    """Every collisional moment and term against a Monte Carlo average of the
    impact in physical units (m = 1, r = 1/2, T_tr = 1, T_rot = R, a random
    normal, the effective masses of granular.rough), within 5 standard errors."""
    rng = np.random.default_rng(7)
    n = 200_000
    c1, c2, w1, w2 = (rng.normal(scale=math.sqrt(0.5), size=(n, 3)) for _ in range(4))
    nv = rng.normal(size=(n, 3))
    nv /= np.linalg.norm(nv, axis=1)[:, None]
    inertia = q / 4.0
    v1, v2 = math.sqrt(2.0) * c1, math.sqrt(2.0) * c2
    sw = math.sqrt(2.0 * R / inertia)
    o1, o2 = sw * w1, sw * w2
    u = np.einsum("ij,ij->i", v1 - v2, nv)
    m_n, m_t = rough.effective_masses(1.0, 1.0, q, q)
    g = v1 - v2 + np.cross(0.5 * (o1 + o2), nv)
    g_t = g - np.einsum("ij,ij->i", g, nv)[:, None] * nv
    J = -m_n * (1.0 + e) * u[:, None] * nv - m_t * (1.0 + beta) * g_t
    c1p = (v1 + J) / math.sqrt(2.0)
    w1p = (o1 + 0.5 / inertia * np.cross(nv, J)) / sw
    sq = lambda x: np.sum(x * x, axis=1)  # noqa: E731
    C0, W0, C1, W1 = sq(c1), sq(w1), sq(c1p), sq(w1p)
    change = {"1": np.ones(n), "c2": C1 - C0, "w2": W1 - W0, "c4": C1 ** 2 - C0 ** 2, "w4": W1 ** 2 - W0 ** 2,
              "c2w2": C1 * W1 - C0 * W0}
    s2 = lambda x: 0.5 * x * x - 2.5 * x + 15.0 / 8.0  # noqa: E731
    s1 = lambda x: 1.5 - x  # noqa: E731
    C2, W2 = sq(c2), sq(w2)
    weight = {"M": np.ones(n), "a20": s2(C0) + s2(C2), "a02": s2(W0) + s2(W2),
              "a11": s1(C0) * s1(W0) + s1(C2) * s1(W2)}
    rate = np.maximum(u / math.sqrt(2.0), 0.0)
    for psi in sonine.MOMENTS:
        for term in sonine.TERMS:
            x = rate * weight[term] * change[psi]
            mc, se = float(np.mean(x)), float(np.std(x)) / math.sqrt(n)
            want = _moment(e, beta, q, R, psi, term)
            assert abs(mc - want) <= 5.0 * se + 1e-12, (psi, term, mc, want, se)


@settings(deadline=None)  # a new (e, beta, q) builds its moments (~0.06 s)
@given(e=st.floats(0.0, 1.0))
def test_sonine_smooth_limit_is_van_noije_and_ernst(e):
    """beta = -1: the cumulant a20 is smooth spheres' a2 (van Noije & Ernst
    1998, linear scheme), the collision frequency 1 - a2/16 times the
    Maxwellian one, R = 0."""
    st_ = sonine.sonine_cooling(e, -1.0)
    a2 = sonine.smooth_a2(e)
    assert st_.R == 0.0 and st_.a02 == 0.0 and st_.a11 == 0.0
    assert abs(st_.a20 - a2) <= 1e-12 * (1.0 + abs(a2))
    assert abs(st_.frequency - (1.0 - a2 / 16.0)) <= 1e-12


def test_sonine_limits_and_errors():
    """Elastic perfectly rough spheres: equipartition, Maxwellian, no cooling;
    a stationary balance at the Sonine R; bad input names the field."""
    st_ = sonine.sonine_cooling(1.0, 1.0, 0.4)
    assert st_.R == pytest.approx(1.0, abs=1e-12) and st_.gamma == pytest.approx(0.0, abs=1e-12)
    assert max(abs(st_.a20), abs(st_.a02), abs(st_.a11)) < 1e-12
    for e, beta in POINTS:
        st_ = sonine.sonine_cooling(e, beta)
        balance, a, _ = sonine._balance(e, beta, 0.4, st_.R)
        assert abs(balance) < 1e-12 and np.allclose(a, (st_.a20, st_.a02, st_.a11), rtol=1e-9, atol=1e-12)
    for kw, field in (({"e": 1.2}, "e"), ({"beta": -1.5}, "beta"), ({"q": 0.0}, "q"), ({"q": "x"}, "q")):
        args = {"e": 0.9, "beta": 0.0, "q": 0.4, **kw}
        with pytest.raises(ValidationError, match=f"^{field} = "):
            sonine.sonine_cooling(**args)


@pytest.mark.parametrize("e, beta", POINTS)
def test_predicted_temperatures_solve_the_equations(e, beta):
    """The matrix exponential solves the linear equations (central differences)
    and keeps the HCS ratio R, decaying at gamma."""
    A, B, C = rough.cooling_coefficients(e, beta, 0.4)
    tau = np.linspace(0.0, 20.0, 2001)
    T_tr, T_rot = cooling.predicted_temperatures(e, beta, 0.4, (1.0, 0.0), tau)
    h = tau[1] - tau[0]
    d_tr = (T_tr[2:] - T_tr[:-2]) / (2 * h)
    d_rot = (T_rot[2:] - T_rot[:-2]) / (2 * h)
    np.testing.assert_allclose(d_tr, 4 / 3 * (-A * T_tr[1:-1] + B * T_rot[1:-1]), rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(d_rot, 4 / 3 * (B * T_tr[1:-1] - C * T_rot[1:-1]), rtol=1e-4, atol=1e-6)
    R, gamma = rough.homogeneous_cooling(e, beta, 0.4)
    a, b = cooling.predicted_temperatures(e, beta, 0.4, (1.0, R), tau)
    np.testing.assert_allclose(b / a, R, rtol=1e-12)
    np.testing.assert_allclose(a, np.exp(-gamma * tau), rtol=1e-10)


@pytest.mark.parametrize("e, beta", POINTS)
def test_boltzmann_equation_against_the_sonine_theory(e, beta):
    """DSMC of the Boltzmann equation (2e4 particles, rounds of 0.005
    collisions per particle): both cooling rates within 2 % of the first
    Sonine approximation's, R within 2.5 % (the theory's own error, up to
    1.4 % in the long runs, plus this run's noise, about 0.7 %); where the
    Maxwellian R misses by about 5 % (beta = -0.5, 0) the DSMC's R is nearer
    the Sonine one."""
    m = cooling.boltzmann_cooling(e, beta, n=20_000, collisions=40.0, start=15.0, samples=40, seed=3, step=0.005)
    d, dm = m.deviations("sonine"), m.deviations("maxwell")
    assert abs(d["gamma_tr"]) < 0.02 and abs(d["gamma_rot"]) < 0.02, d
    assert abs(d["R"]) < 0.025, d
    if beta <= 0.0:
        assert abs(d["R"]) < abs(dm["R"]), (d, dm)


@pytest.mark.parametrize("e, beta", POINTS)
def test_engine_homogeneous_cooling_state(e, beta):
    """The engine's cooling rough gas (4000 spheres, packing 0.02, Enskog
    chi = 1.052; two seeds averaged) against the first Sonine approximation:
    both cooling rates per collision within 2 %, R within 2.5 % (a seed's R
    scatters by about 1.5 % over this window), the collision frequency
    within 2 % of Enskog's times 1 - a20/16; at beta <= 0 R nearer the Sonine
    value than the Maxwellian."""
    runs = [cooling.measure_cooling(e, beta, n=4000, packing=0.02, collisions=40.0, start=10.0, samples=40,
                                    seed=s) for s in (1, 2)]
    d = {k: np.mean([r.deviations("sonine")[k] for r in runs]) for k in ("R", "gamma_tr", "gamma_rot", "enskog")}
    dm = np.mean([r.deviations("maxwell")["R"] for r in runs])
    assert abs(d["gamma_tr"]) < 0.02 and abs(d["gamma_rot"]) < 0.02, d
    assert abs(d["R"]) < 0.025, d
    assert abs(d["enskog"]) < 0.02, d
    if beta <= 0.0:
        assert abs(d["R"]) < abs(dm), (d, dm)


def test_elastic_perfectly_rough_gas_relaxes_to_equipartition():
    """e = 1, beta = 1, from T_rot = 0: the total energy stays constant to
    rounding while T_rot rises to T_tr at the theory's rate,
    T_tr - T_rot ~ exp(-(8/3) A tau)."""
    from granular.simulation import Simulation

    scene = cooling.rough_gas_scene(3000, 0.02, 1.0, 1.0, 0.4, seed=2)
    sim = Simulation(scene)
    E0 = sim.kinetic_energy() + sim.rotational_energy()
    q, m = 0.4, 1.0
    inertia = q * m * 0.25
    v = sim.velocities
    T0 = float(np.mean((v - v.mean(axis=0)) ** 2))
    taus, gaps = [], []
    for _ in range(8):
        sim.run(collisions_per_particle=0.5)
        E = sim.kinetic_energy() + sim.rotational_energy()
        assert abs(E - E0) <= 1e-12 * E0 * max(1.0, math.sqrt(sim.counters["collisions"]) / 100), (E, E0)
        v, w = sim.velocities, sim.spins
        T_tr, T_rot = float(np.mean((v - v.mean(axis=0)) ** 2)), inertia * float(np.mean(w * w))
        taus.append(sim.collisions_per_particle)
        gaps.append((T_tr - T_rot) / T0)
    want_tr, want_rot = cooling.predicted_temperatures(1.0, 1.0, q, (1.0, 0.0), np.array(taus))
    np.testing.assert_allclose(gaps, want_tr - want_rot, atol=0.03)
    rate = -np.polyfit(taus[:5], np.log(gaps[:5]), 1)[0]
    A = rough.cooling_coefficients(1.0, 1.0, q)[0]
    assert rate == pytest.approx(8 / 3 * A, rel=0.05), (rate, 8 / 3 * A)


def test_rough_cooling_example_small(tmp_path):
    """examples/rough_cooling.py in its CI size prints its four tables (values,
    deviations from both theories, cumulants), a row per state point."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(root)] + sys.path))
    r = subprocess.run([sys.executable, str(root / "examples/rough_cooling.py"), "--small"], cwd=tmp_path,
                       env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    rows = [line for line in r.stdout.splitlines() if line.startswith("| 0.")]
    assert len(rows) == 4 * 6, r.stdout
    assert all("nan" not in line for line in rows), r.stdout
