"""Collision and prediction kernels (issue "Engine", "How it is checked", item 1).

Two kinds of tests:

* one impact through the real engine (a 2-sphere or 1-sphere scene run until
  the first collision), compared with Eqs. (1)-(4) of Krouskop & Talbot:
  momentum, the energy loss of Eq. (2), the ledger entries, and the wall /
  base laws v' = v - (1 + c) [(v - v_w) . n] n with the base velocity at the
  instant of impact;
* the boundaries' ``predict`` kernels called directly: the declared contact
  time is a root of the gap (gap ~ 0 there) and no earlier contact exists
  (the gap, sampled on a fine grid before it, is never negative beyond
  rounding), over hypothesis-drawn states including zero gravity, zero
  velocity, touching at t = 0 and grazing.
"""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, example, given, settings
from hypothesis import strategies as st

import granular
from granular.boundaries import CylinderWall, PlaneWall, SawtoothBase, SinusoidalBase
from granular.ledger import BASE, PAIR, WALL
from granular.scene import (
    Box, Cylinder, GivenInitial, Restitution, SawtoothDrive, Scene, SinusoidalDrive, Species,
    Stabilisers,
)

SETTINGS = settings(max_examples=60, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
NO_STAB = Stabilisers(wall_speed=None, base_rest_speed=None)

#: finite, normal floats only (subnormal speeds trip a known engine livelock, tested in
#: test_engine.py::test_subnormal_speed_on_a_cell_face_does_not_livelock)
F = functools.partial(st.floats, allow_nan=False, allow_infinity=False, allow_subnormal=False)
unit_vectors = st.tuples(*[F(-1, 1)] * 3).map(np.array).filter(
    lambda u: np.linalg.norm(u) > 0.1).map(lambda u: u / np.linalg.norm(u))
restitutions = st.one_of(st.sampled_from([0.0, 0.5, 0.91, 1.0]), F(0.0, 1.0))
log_mass = F(-2.0, 2.0).map(lambda e: 10.0 ** e)


def _no_tiny(q: float) -> float:
    """Speeds below 1e-9 m/s become 0: their contacts lie ~1e7 s or more ahead, where
    absolute times have lost the precision a contact needs."""
    return q if abs(q) > 1e-9 else 0.0


def _perp(e: np.ndarray, w: np.ndarray) -> np.ndarray:
    """A unit vector perpendicular to e, built from w (or any if w is parallel)."""
    p = w - (w @ e) * e
    if np.linalg.norm(p) < 1e-3:
        p = np.cross(e, [1.0, 0.0, 0.0])
        if np.linalg.norm(p) < 1e-3:
            p = np.cross(e, [0.0, 1.0, 0.0])
    return p / np.linalg.norm(p)


# =========================================================================== pair impacts


def collision_course(draw, sigma: float, centre: np.ndarray):
    """Positions and velocities of two spheres (contact distance sigma) that collide."""
    e = draw(unit_vectors)
    p = _perp(e, draw(unit_vectors))
    b = draw(F(0.0, 0.97)) * sigma            # impact parameter
    gap = draw(F(1e-6, 3.0)) * sigma
    w = draw(F(0.05, 5.0))                      # approach speed
    v0 = np.array(draw(st.tuples(*[F(-3.0, 3.0)] * 3)))
    x0 = centre
    x1 = x0 + (sigma + gap) * e + b * p
    v1 = v0 - w * e
    return np.array([x0, x1]), np.array([v0, v1])


def two_sphere_scene(x, v, d, m, c, *, same_species=False, gravity=(0.0, 0.0, 0.0), walls=False):
    if same_species:
        species = (Species("a", d[0], 2, mass=m[0]),)
        rest = Restitution.uniform(1, pair=c, wall=1.0, base=1.0)
    else:
        species = (Species("a", d[0], 1, mass=m[0]), Species("b", d[1], 1, mass=m[1]))
        rest = Restitution.uniform(2, pair=c, wall=1.0, base=1.0)
    box = Box((40.0, 40.0, 40.0), periodic=(not walls,) * 3)
    return Scene(species=species, restitution=rest, container=box, gravity=gravity,
                 initial=GivenInitial(x, v), stabilisers=NO_STAB)


@st.composite
def pair_cases(draw, gravity=False):
    same = draw(st.booleans())
    d0 = draw(F(0.5, 2.0))
    d1 = d0 if same else draw(F(0.5, 2.0))
    m0 = draw(log_mass)
    m1 = m0 if same else draw(log_mass)
    c = draw(restitutions)
    sigma = 0.5 * (d0 + d1)
    centre = np.array(draw(st.tuples(*[F(15.0, 20.0)] * 3)))
    x, v = collision_course(draw, sigma, centre)
    g = (np.array(draw(st.tuples(*[F(-10.0, 10.0)] * 3)))
         if gravity else np.zeros(3))
    return dict(x=x, v=v, d=(d0, d1), m=(m0, m1), c=c, same=same, g=g)


def run_one_pair(case, walls=False):
    sc = two_sphere_scene(case["x"], case["v"], case["d"], case["m"], case["c"],
                          same_species=case["same"], gravity=tuple(case["g"]), walls=walls)
    sim = granular.Simulation(sc)
    sim.run(collisions_per_particle=1.0, events=100_000)
    return sim


def check_pair_impact(case, sim):
    cnt = sim.counters
    assert cnt["pair"] == 1, cnt
    assert cnt["wall"] == 0 and cnt["base"] == 0
    m = np.array(case["m"])
    T = sim.time
    L = np.array(sim.scene.container.lengths)
    # pre-collision velocities at the contact time (free flight under gravity)
    v_pre = case["v"] + case["g"] * T
    v_post = sim.velocities
    x = sim.positions
    dx = x[1] - x[0]
    if all(sim.scene.container.periodic):
        dx -= L * np.round(dx / L)
    dist = np.linalg.norm(dx)
    sigma = 0.5 * sum(case["d"])
    assert dist == pytest.approx(sigma, rel=1e-9), "not at contact"
    n = dx / dist
    vscale = np.abs(v_pre).max() + 1.0
    # momentum (Eqs. 1a, 1b conserve it)
    p_pre = m @ v_pre
    p_post = m @ v_post
    pscale = float(np.sum(m[:, None] * np.abs(v_pre)))
    np.testing.assert_allclose(p_post, p_pre, rtol=0, atol=1e-12 * pscale + 1e-300)
    # Eq. (1) directly
    c = case["c"]
    u = (v_pre[0] - v_pre[1]) @ n
    assert u > 0
    expect0 = v_pre[0] - m[1] / m.sum() * (1 + c) * u * n
    expect1 = v_pre[1] + m[0] / m.sum() * (1 + c) * u * n
    np.testing.assert_allclose(v_post[0], expect0, rtol=0, atol=1e-12 * vscale)
    np.testing.assert_allclose(v_post[1], expect1, rtol=0, atol=1e-12 * vscale)
    # Eq. (2): Delta E = -1/2 mu (1 - c^2) (v_ij . n)^2
    mu = m[0] * m[1] / m.sum()
    dE_formula = -0.5 * mu * (1 - c * c) * u * u
    ke_pre = 0.5 * m * np.einsum("ij,ij->i", v_pre, v_pre)
    ke_post = 0.5 * m * np.einsum("ij,ij->i", v_post, v_post)
    dE = ke_post - ke_pre
    ke_scale = ke_pre.sum() + 0.5 * mu * u * u
    slack = 1e-13 * ke_scale
    assert abs(dE.sum() - dE_formula) <= 1e-9 * abs(dE_formula) + slack, (dE.sum(), dE_formula)
    if c == 1.0:
        assert abs(dE.sum()) <= slack
    # ledger: kind pair, species a/b, energies per participant
    led = sim.ledger
    if case["same"]:
        assert led.count[PAIR, 0, 0] == 2
        assert led.energy[PAIR, 0, 0] == pytest.approx(dE.sum(), rel=1e-9, abs=slack)
    else:
        assert led.count[PAIR, 0, 1] == 1 and led.count[PAIR, 1, 0] == 1
        assert led.count[PAIR, 0, 0] == 0 and led.count[PAIR, 1, 1] == 0
        assert led.energy[PAIR, 0, 1] == pytest.approx(dE[0], rel=1e-9, abs=slack)
        assert led.energy[PAIR, 1, 0] == pytest.approx(dE[1], rel=1e-9, abs=slack)
    assert led.count[1:].sum() == 0
    assert led.energy[1:].sum() == 0.0


@SETTINGS
@given(pair_cases())
def test_pair_impact_periodic_zero_gravity(case):
    check_pair_impact(case, run_one_pair(case))


@SETTINGS
@given(pair_cases(gravity=True))
def test_pair_impact_walled_box_with_gravity(case):
    sim = run_one_pair(case, walls=True)
    assume(sim.counters["wall"] == 0)   # the pair must meet before either hits a wall
    check_pair_impact(case, sim)


def test_pair_impact_elastic_head_on_exchanges_velocities():
    x = np.array([[10.0, 10.0, 10.0], [13.0, 10.0, 10.0]])
    v = np.array([[1.0, 0.0, 0.0], [-2.0, 0.0, 0.0]])
    sim = granular.Simulation(two_sphere_scene(x, v, (1.0, 1.0), (1.0, 1.0), 1.0))
    sim.run(collisions_per_particle=1.0)
    assert sim.time == pytest.approx(2.0 / 3.0, rel=1e-14)
    np.testing.assert_allclose(sim.velocities, v[::-1], rtol=0, atol=1e-15)


# =========================================================================== wall / base impacts


def one_sphere(container, x, v, *, d, c_wall=0.68, c_base=0.88, gravity=(0.0, 0.0, -9.81),
               base=None, stabilisers=NO_STAB, boundaries=()):
    return Scene(species=(Species("a", d, 1, mass=1e-3),),
                 restitution=Restitution.uniform(1, pair=1.0, wall=c_wall, base=c_base),
                 container=container, gravity=gravity, base=base,
                 initial=GivenInitial(np.array([x], float), np.array([v], float)),
                 stabilisers=stabilisers, boundaries=boundaries)


@SETTINGS
@given(x=st.tuples(*[F(2.0, 8.0)] * 3), v=st.tuples(*[F(-5.0, 5.0)] * 3),
       g=st.tuples(*[F(-10.0, 10.0)] * 3), c=restitutions, zero_g=st.booleans())
def test_plane_wall_impact_eq3(x, v, g, c, zero_g):
    """A sphere in a walled box: its first impact follows Eq. (3) on the wall it touches."""
    g = (0.0, 0.0, 0.0) if zero_g else g
    v = np.array(v)
    assume(np.abs(v).max() > 0.05 or np.abs(g).max() > 0.05)
    L = 10.0
    r = 0.25
    sc = one_sphere(Box((L, L, L), periodic=(False, False, False)), x, v, d=2 * r, c_wall=c,
                    gravity=g)
    sim = granular.Simulation(sc)
    sim.run(collisions_per_particle=1.0, events=10_000)
    assert sim.counters["wall"] == 1
    T = sim.time
    xT = sim.positions[0]
    v_pre = v + np.array(g) * T
    gaps = np.concatenate([xT - r, L - r - xT])       # faces x=0,y=0,z=0, x=L,y=L,z=L
    k = int(np.argmin(np.abs(gaps)))
    assert abs(gaps[k]) <= 1e-12 * L
    n = np.zeros(3)
    n[k % 3] = -1.0 if k < 3 else 1.0                 # outward normal
    u = v_pre @ n
    assert u > 0
    expect = v_pre - (1 + c) * u * n
    scale = np.abs(v_pre).max() + 1.0
    np.testing.assert_allclose(sim.velocities[0], expect, rtol=0, atol=1e-12 * scale)
    led = sim.ledger
    dE = 0.5 * 1e-3 * (expect @ expect - v_pre @ v_pre)
    assert led.count[WALL, 0, 0] == 1 and led.count.sum() == 1
    assert led.energy[WALL, 0, 0] == pytest.approx(dE, rel=1e-9, abs=1e-15 * (v_pre @ v_pre))


@SETTINGS
@given(rho=F(0.0, 0.99), phi=F(0, 2 * math.pi), z=F(0.05, 0.2),
       v=st.tuples(*[F(-2.0, 2.0)] * 3), c=restitutions, zero_g=st.booleans())
def test_cylinder_wall_impact_eq3(rho, phi, z, v, c, zero_g):
    R, r = 0.0725, 2.5e-3
    v = np.array(v)
    assume(math.hypot(v[0], v[1]) > 1e-3)
    x = ((R - r) * rho * math.cos(phi), (R - r) * rho * math.sin(phi), z)
    g = (0.0, 0.0, 0.0) if zero_g else (0.0, 0.0, -9.81)
    sim = granular.Simulation(one_sphere(Cylinder(R), x, v, d=2 * r, c_wall=c, gravity=g))
    sim.run(collisions_per_particle=1.0, events=10_000)
    assert sim.counters["wall"] == 1
    T = sim.time
    xT = sim.positions[0]
    rhoT = math.hypot(xT[0], xT[1])
    assert rhoT == pytest.approx(R - r, rel=1e-12)
    n = np.array([xT[0] / rhoT, xT[1] / rhoT, 0.0])
    v_pre = v + np.array(g) * T
    u = v_pre @ n
    assert u > 0
    expect = v_pre - (1 + c) * u * n
    np.testing.assert_allclose(sim.velocities[0], expect, rtol=0, atol=1e-12 * (np.abs(v_pre).max() + 1))
    assert sim.ledger.count[WALL, 0, 0] == 1


def _sawtooth_spec(A, nu, phase, t):
    """The documented saw-tooth: between -A and +A at speed 4 A nu, at -A rising at phase 0."""
    s = np.mod(np.asarray(t) * nu + phase, 1.0)
    return np.where(s < 0.5, -A + 4 * A * s, A - 4 * A * (s - 0.5))


@SETTINGS
@given(A=F(1e-4, 4e-3), nu=F(10.0, 100.0), phase=F(0.0, 0.999),
       h=F(0.0, 0.03), vz=F(-1.5, 1.5), c=restitutions,
       drive=st.sampled_from(["sawtooth", "sinusoidal"]))
def test_base_impact_eq4(A, nu, phase, h, vz, c, drive):
    """First impact on a driven base: v_z' = -c v_z + (1 + c) v_b(t_impact) (Eq. 4)."""
    r = 2.5e-3
    Drive = SawtoothDrive if drive == "sawtooth" else SinusoidalDrive
    Base = SawtoothBase if drive == "sawtooth" else SinusoidalBase
    base = Base(A, nu, phase)
    base.attach((0.0, 0.0, -9.81))
    z = A + r + h
    box = Box((0.05, 0.05, 1.0), periodic=(True, True, False))
    v = np.array([0.1, -0.2, vz])
    sim = granular.Simulation(one_sphere(box, (0.025, 0.025, z), v, d=2 * r, c_base=c,
                                         base=Drive(A, nu, phase)))
    sim.run(collisions_per_particle=1.0, events=100_000)
    assert sim.counters["base"] == 1, sim.counters
    T = sim.time
    xT = sim.positions[0]
    gap = xT[2] - r - base.height(T)
    tol = 1e-12 if drive == "sawtooth" else 1e-10 + 1e-12
    assert -1e-12 <= gap <= tol
    if drive == "sawtooth":
        assert base.height(T) == pytest.approx(float(_sawtooth_spec(A, nu, phase, T)), abs=1e-15)
    vb = base.velocity(T)
    vzT = vz - 9.81 * T
    assert vzT < vb
    expect = -c * vzT + (1 + c) * vb
    assert sim.velocities[0, 2] == pytest.approx(expect, abs=1e-12)
    np.testing.assert_array_equal(sim.velocities[0, :2], v[:2])
    led = sim.ledger
    assert led.count[BASE, 0, 0] == 1 and led.count.sum() == 1
    dE = 0.5 * 1e-3 * (expect ** 2 - vzT ** 2)
    assert led.energy[BASE, 0, 0] == pytest.approx(dE, rel=1e-9, abs=1e-15)


def test_sawtooth_height_and_velocity_follow_the_spec():
    A, nu = 1.74e-3, 50.0
    for phase in (0.0, 0.3, 0.75):
        b = SawtoothBase(A, nu, phase)
        t = np.linspace(0.0, 0.1, 2001)
        h = np.array([b.height(x) for x in t])
        np.testing.assert_allclose(h, _sawtooth_spec(A, nu, phase, t), rtol=0, atol=1e-15)
        s = np.mod(t * nu + phase, 1.0)
        mid = (np.abs(s - 0.5) > 1e-6) & (s > 1e-6) & (s < 1 - 1e-6)
        vel = np.array([b.velocity(x) for x in t])
        np.testing.assert_array_equal(vel[mid], np.where(s[mid] < 0.5, 4 * A * nu, -4 * A * nu))
    assert SawtoothBase(A, nu).height(0.0) == -A
    assert SawtoothBase(A, nu).velocity(0.0) == 4 * A * nu


# =========================================================================== predict kernels


def _flight_x(x0, v0, g, dt):
    return x0 + v0 * dt + 0.5 * g * dt * dt


def predict_chain(b, t, x, v, r, g, hops=20):
    """b.predict, following recheck answers ((time, True)) as the loop does.

    Returns (time, t_safe): the contact time (inf = never) and the time up to
    which the answers guarantee no contact (= time, or the last recheck time
    if the chain did not resolve within ``hops``)."""
    x = np.asarray(x, float)
    v = np.asarray(v, float)
    g = np.asarray(g, float)
    tt, xx, vv = t, x, v
    for _ in range(hops):
        res = b.predict(tt, xx, vv, r)
        if not isinstance(res, tuple):
            assert res >= tt
            return res, res
        tc, re = res
        assert re and tc >= tt
        assert tc > tt or tt == t, "a recheck chain that does not advance"
        dt = tc - t
        tt, xx, vv = tc, _flight_x(x, v, g, dt), v + g * dt
    return math.inf, tt


EPS = np.finfo(float).eps


def rounding(t, tc, x, v, g=0.0):
    """Rounding scale of a gap evaluated at the absolute time tc (positions x,
    speeds v, accelerations g): the terms' magnitudes times a few ulps, plus the
    error of representing the time tc itself."""
    tau = (tc - t) if math.isfinite(tc) else 0.0
    x, v, g = (float(np.max(np.abs(q))) for q in (x, v, g))
    return 8 * EPS * (x + v * tau + g * tau * tau + (v + g * tau) * abs(tc if math.isfinite(tc) else t))


def check_prediction(gap, t, tc, horizon, tol, n=20001, root_tol=None):
    """gap(times) -> array.  tc: predicted absolute contact time (inf = never).
    A contact too far ahead for its gap to be evaluated in floating point (a
    normal gravity component of 1e-195 brings a sphere back after 1e195 s:
    g dt^2 overflows) is checked only for no contact within the horizon."""
    far = math.isfinite(tc) and tc - t > 1e100
    end = tc if math.isfinite(tc) and not far else t + horizon
    if end > t:
        ts = np.linspace(t, end, n)
        if math.isfinite(tc) and not far:
            ts = ts[:-1]
        gs = gap(ts)
        assert gs.min() >= -tol, f"missed an earlier contact: gap {gs.min()!r} at t = {ts[gs.argmin()]!r}"
    if math.isfinite(tc) and not far:
        g_c = float(gap(np.array([tc]))[0])
        rt = tol if root_tol is None else root_tol
        assert -tol <= g_c <= rt, f"gap at the declared contact: {g_c!r}"


def plane_gap(x, v, g, p, nrm, r, t):
    nrm = np.asarray(nrm) / np.linalg.norm(nrm)

    def gap(ts):
        dt = (ts - t)[:, None]
        with np.errstate(over="ignore"):     # far samples of an escaping flight: +-inf is fine
            pos = x + v * dt + 0.5 * np.asarray(g) * dt * dt
        return (pos - p) @ nrm - r
    return gap


def cylinder_gap(x, v, R, r, t):
    def gap(ts):
        dt = ts - t
        return (R - r) - np.hypot(x[0] + v[0] * dt, x[1] + v[1] * dt)
    return gap


def base_gap(x, v, gz, r, t, height):
    def gap(ts):
        dt = ts - t
        return x[2] + v[2] * dt + 0.5 * gz * dt * dt - r - height(ts)
    return gap


@SETTINGS
@given(rho=F(0.0, 1.0), phi=F(0, 2 * math.pi),
       v=st.tuples(F(-3, 3), F(-3, 3), F(-3, 3)),
       t=F(0.0, 100.0), zero_v=st.booleans(), gz=st.sampled_from([0.0, -9.81]))
def test_cylinder_predict(rho, phi, v, t, zero_v, gz):
    R, r = 0.0725, 2.5e-3
    b = CylinderWall(R)
    b.attach((0.0, 0.0, gz))
    x = np.array([(R - r) * rho * math.cos(phi), (R - r) * rho * math.sin(phi), 0.1])
    v = np.zeros(3) if zero_v else np.array(v)
    tc = b.predict(t, x, v, r)
    assert tc >= t
    if math.hypot(v[0], v[1]) == 0.0:
        assert tc == math.inf
        return
    if math.hypot(v[0], v[1]) > 1e-100:
        assert math.isfinite(tc)
    check_prediction(cylinder_gap(x, v, R, r, t), t, tc, 1.0, tol=1e-14 + rounding(t, tc, R, v))


@pytest.mark.parametrize("speed", [1.0, 1e-99, 1e-101, 4.0293053215153884e-162, 1e-200, 1e-300])
@pytest.mark.parametrize("x0", [(0.0, 0.0), (0.03, 0.01)])
def test_cylinder_predict_very_slow(speed, x0):
    """However slow the radial motion (a normal float), the contact is where
    the sphere meets the wall: below |u| of about 1e-100 the root is solved
    with u scaled, since |u|^2 underflows (hypothesis found a sphere on the
    axis at 4e-162 declared touching at once)."""
    R, r, t = 0.0725, 2.5e-3, 2.0
    b = CylinderWall(R)
    b.attach((0.0, 0.0, -9.81))
    x = np.array([x0[0], x0[1], 0.1])
    e = np.array([0.6, -0.8, 0.0])
    v = speed * e
    tc = b.predict(t, x, v, r)
    # |rho + u tau| = R - r along the unit direction e, at distance tau |u|
    rho = x[:2]
    p = rho @ e[:2]
    dist = -p + math.sqrt(p * p - (rho @ rho - (R - r) ** 2))
    assert tc - t == pytest.approx(dist / speed, rel=1e-12)
    assert b.predict(t, x, np.zeros(3), r) == math.inf


@pytest.mark.parametrize("phi", [0.0, 1.0, 2.5, 4.0])
def test_cylinder_predict_touching_at_t0(phi):
    R, r, t = 0.0725, 2.5e-3, 3.0
    b = CylinderWall(R)
    b.attach((0.0, 0.0, -9.81))
    e = np.array([math.cos(phi), math.sin(phi), 0.0])
    x = (R - r) * e + np.array([0, 0, 0.1])
    tangent = np.array([-e[1], e[0], 0.0])
    # approaching: contact now (within rounding of the touching position)
    tc = b.predict(t, x, 0.5 * e + 0.3 * tangent, r)
    assert t <= tc <= t + 1e-15
    # separating: the chord to the opposite side, 2 |rho . u| / |u|^2
    u = -0.5 * e + 0.3 * tangent
    tc = b.predict(t, x, u, r)
    chord = 2 * abs(x[:2] @ u[:2]) / (u[:2] @ u[:2])
    assert tc - t == pytest.approx(chord, rel=1e-9)
    check_prediction(cylinder_gap(x, u, R, r, t), t, tc, 1.0, tol=1e-14)
    # sliding tangentially along the wall: it is already touching -> 0 or inf-ish, never negative
    tc = b.predict(t, x, 0.3 * tangent, r)
    assert tc >= t


@SETTINGS
@given(x=st.tuples(*[F(-1.0, 1.0)] * 3), v=st.tuples(*[F(-3.0, 3.0)] * 3),
       g=st.tuples(*[F(-10.0, 10.0).map(lambda q: q if abs(q) > 1e-3 else 0.0)] * 3),
       nrm=unit_vectors, t=F(0.0, 50.0),
       zero_g=st.booleans(), zero_v=st.booleans(), h=F(0.0, 1.0))
@example(x=(0, 0, 0), v=(0, 0, 0), g=(0, 0, -9.81), nrm=np.array([0.0, 0.0, 1.0]), t=0.0,
         zero_g=False, zero_v=True, h=0.5)
def test_plane_predict(x, v, g, nrm, t, zero_g, zero_v, h):
    r = 0.1
    g = np.zeros(3) if zero_g else np.array(g)
    v = np.zeros(3) if zero_v else np.array(v)
    p = np.zeros(3)
    x = np.array(x)
    x = x - (x @ nrm) * nrm + (r + h) * nrm   # on the domain side, gap h
    b = PlaneWall(p, nrm)
    b.attach(g)
    tc = b.predict(t, x, v, r)
    assert tc >= t
    w, a = v @ nrm, 0.5 * (g @ nrm)
    if w >= 0 and a >= 0:
        assert tc == math.inf
    gap = plane_gap(x, v, g, p, nrm, r, t)
    check_prediction(gap, t, tc, 5.0, tol=1e-12 + rounding(t, tc, 1 + h, v, g))
    if zero_v and not zero_g and a < 0 and h > 1e-6:
        assert tc - t == pytest.approx(math.sqrt(h / -a), rel=1e-9)


def test_plane_predict_touching_at_t0():
    r = 0.1
    b = PlaneWall((0, 0, 0), (0, 0, 1))
    x = np.array([0.3, 0.2, r])
    b.attach((0.0, 0.0, 0.0))
    assert b.predict(2.0, x, (0.1, 0, -1.0), r) == 2.0          # approaching: now
    assert b.predict(2.0, x, (0.1, 0, 1.0), r) == math.inf      # separating, no gravity: never
    assert b.predict(2.0, x, (0.1, 0, 0.0), r) == math.inf      # sliding, no gravity: never
    assert b.predict(2.0, x, (0.0, 0, 0.0), r) == math.inf      # at rest, no gravity: never
    b.attach((0.0, 0.0, -9.81))
    assert b.predict(2.0, x, (0.1, 0, -1.0), r) == 2.0
    assert b.predict(2.0, x, (0.1, 0, 1.0), r) == pytest.approx(2.0 + 2.0 / 9.81, rel=1e-14)
    assert b.predict(2.0, x, (0.0, 0, 0.0), r) == 2.0           # resting under gravity: now
    # grazing: a parabola whose apex just reaches the wall from above
    b2 = PlaneWall((0, 0, 1.0), (0, 0, -1))                     # ceiling at z = 1
    b2.attach((0.0, 0.0, -9.81))
    for eps in (1e-6, 1e-9, 0.0):
        vz = math.sqrt(2 * 9.81 * (1.0 - r - 0.5 - eps))
        x0 = np.array([0.0, 0.0, 0.5])
        tc = b2.predict(0.0, x0, (0.0, 0.0, vz), r)
        check_prediction(plane_gap(x0, np.array([0, 0, vz]), (0, 0, -9.81), (0, 0, 1.0),
                                   (0, 0, -1), r, 0.0), 0.0, tc, 1.0, tol=1e-12)


@SETTINGS
@given(A=st.one_of(st.just(0.0), F(1e-4, 5e-3)), nu=F(5.0, 200.0),
       phase=F(0.0, 0.999), t=F(0.0, 2.0), h=F(0.0, 0.05),
       vz=F(-2.0, 2.0).map(_no_tiny), gz=st.sampled_from([0.0, -9.81, -1.0]), zero_v=st.booleans())
def test_sawtooth_predict(A, nu, phase, t, h, vz, gz, zero_v):
    r = 2.5e-3
    b = SawtoothBase(A, nu, phase)
    b.attach((0.0, 0.0, gz))
    zb = b.height(t)
    x = np.array([0.0, 0.0, zb + r + h])
    v = np.array([0.0, 0.0, 0.0 if zero_v else vz])
    tc, t_safe = predict_chain(b, t, x, v, r, (0, 0, gz))
    assert tc >= t
    gap = base_gap(x, v, gz, r, t, lambda ts: _sawtooth_spec(A, nu, phase, ts))
    period = 1.0 / nu
    horizon = 4 * period if t_safe == tc else t_safe - t
    n = 20001 if not math.isfinite(tc) or tc - t < 50 * period else 200001
    check_prediction(gap, t, tc, horizon, tol=1e-12 + rounding(t, tc, 0.1, abs(vz) + 4 * A * nu, gz), n=n)
    if gz < 0:
        assert math.isfinite(tc)


def test_sawtooth_predict_touching_at_t0():
    A, nu, r = 1.74e-3, 50.0, 2.5e-3
    b = SawtoothBase(A, nu, 0.0)
    b.attach((0.0, 0.0, -9.81))
    t = 0.001                                  # base rising at 0.348 m/s
    z = b.height(t) + r
    vb = b.velocity(t)
    x = np.array([0.0, 0.0, z])
    assert b.predict(t, x, (0, 0, vb - 0.1), r) == t          # approaching: now
    tc = b.predict(t, x, (0, 0, vb + 1.0), r)                # separating: later
    assert tc > t
    check_prediction(base_gap(x, np.array([0, 0, vb + 1.0]), -9.81, r, t,
                              lambda ts: _sawtooth_spec(A, nu, 0.0, ts)), t, tc, 1.0, tol=1e-12)


SIN_TOL = 1e-10


def _sin_spec(A, nu, phase, ts):
    return A * np.sin(2 * np.pi * nu * ts + 2 * np.pi * phase)


@SETTINGS
@given(A=F(1e-4, 5e-3), nu=F(5.0, 200.0), phase=F(0.0, 0.999),
       t=F(0.0, 2.0), h=st.one_of(F(0.0, 0.05), F(0.0, 1e-9)),
       vz=F(-2.0, 2.0).map(_no_tiny), gz=st.sampled_from([0.0, -9.81]), zero_v=st.booleans())
def test_sinusoidal_predict(A, nu, phase, t, h, vz, gz, zero_v):
    r = 2.5e-3
    b = SinusoidalBase(A, nu, phase, SIN_TOL)
    b.attach((0.0, 0.0, gz))
    zb = b.height(t)
    x = np.array([0.0, 0.0, zb + r + h])
    v = np.array([0.0, 0.0, 0.0 if zero_v else vz])
    tc, t_safe = predict_chain(b, t, x, v, r, (0, 0, gz))
    assert tc >= t
    gap = base_gap(x, v, gz, r, t, lambda ts: _sin_spec(A, nu, phase, ts))
    horizon = 4.0 / nu if t_safe == tc else t_safe - t
    n = 20001 if not math.isfinite(tc) or tc - t < 50 / nu else 200001
    rt = 1e-12 + rounding(t, tc, 0.1, abs(vz) + 2 * math.pi * A * nu, abs(gz) + A * (2 * math.pi * nu) ** 2)
    check_prediction(gap, t, tc, horizon, tol=rt, n=n, root_tol=SIN_TOL + rt)
    if math.isfinite(tc):
        # closing (or at rest relative to the base) at the declared contact
        dt = tc - t
        w = v[2] + gz * dt - b.velocity(tc)
        assert w <= 1e-9


@pytest.mark.parametrize("eps", [1e-6, 1e-9, 5e-11, 0.0, -1e-11, -1e-9, -1e-7])
@pytest.mark.parametrize("gz", [-9.81, 0.0])
def test_sinusoidal_predict_grazing_near_turning_point(eps, gz):
    """A free-flight parabola tangent to the base (offset by eps) near the base's top,
    where the base decelerates faster than gravity: the gap has a minimum of eps.
    eps >= 0: no contact is required, but none may be declared with a gap above the
    tolerance and no negative gap may be passed; eps < 0: a shallow real crossing
    that must be found before the sphere enters the base."""
    A, nu, r = 1.74e-3, 50.0, 2.5e-3
    w0 = 2 * math.pi * nu
    b = SinusoidalBase(A, nu, 0.0, SIN_TOL)
    b.attach((0.0, 0.0, gz))
    for ts in (0.25 / nu, 0.25 / nu + 1e-4, 0.25 / nu - 2e-4):
        # tangent at ts: position = base height + eps, velocity = base velocity
        t = ts - 1e-3
        zb, vb = A * math.sin(w0 * ts), A * w0 * math.cos(w0 * ts)
        vz = vb - gz * (ts - t)
        z = zb + r + eps - vz * (ts - t) - 0.5 * gz * (ts - t) ** 2
        x = np.array([0.0, 0.0, z])
        v = np.array([0.0, 0.0, vz])
        gap = base_gap(x, v, gz, r, t, lambda q: _sin_spec(A, nu, 0.0, q))
        assert gap(np.array([t]))[0] > 1e-7
        tc, t_safe = predict_chain(b, t, x, v, r, (0, 0, gz))
        assert t_safe == tc
        check_prediction(gap, t, tc, 2.0 / nu, tol=1e-12, n=200001, root_tol=SIN_TOL + 1e-12)
        if eps < -1e-12:
            assert tc <= ts, "a real (shallow) crossing near the turning point was missed"


# ---------------------------------------------------------------------------
# may_touch: the per-cell culling of boundary predictions must be conservative
# ---------------------------------------------------------------------------

def _boxes_and_points(rng, m, span):
    """m random boxes (some sides infinite) and a random point in each."""
    a = rng.uniform(-span, span, (m, 3))
    b = a + rng.uniform(0.0, 0.5 * span, (m, 3))
    pts = a + rng.uniform(0.0, 1.0, (m, 3)) * (b - a)
    lo, hi = a.copy(), b.copy()
    lo[rng.random((m, 3)) < 0.1] = -math.inf
    hi[rng.random((m, 3)) < 0.1] = math.inf
    return lo, hi, pts


@SETTINGS
@given(seed=st.integers(0, 2**32 - 1), r=F(1e-4, 5e-3))
def test_may_touch_is_conservative(seed, r):
    """Where a built-in boundary says a box is out of reach, no sphere centred
    in the box touches it (and some boxes are out of reach: it culls)."""
    rng = np.random.default_rng(seed)
    R, A = 0.05, 1.7e-3
    nrm = rng.normal(size=3)
    nrm /= np.linalg.norm(nrm)
    p0 = rng.uniform(-0.02, 0.02, 3)
    cases = [
        (CylinderWall(R), lambda x: np.hypot(x[:, 0], x[:, 1]) + r >= R),
        (PlaneWall(p0, nrm), lambda x: (x - p0) @ nrm <= r),
        (SawtoothBase(A, 50.0, 0.3), lambda x: x[:, 2] - r <= A),
        (SinusoidalBase(A, 50.0, 0.3), lambda x: x[:, 2] - r <= A),
    ]
    lo, hi, pts = _boxes_and_points(rng, 400, 0.06)
    for b, touches in cases:
        near = np.asarray(b.may_touch(lo, hi, r))
        assert near.shape == (400,) and near.dtype == bool
        assert not np.any(touches(pts) & ~near), type(b).__name__
        # the 8 corners of a finite box out of reach are out of reach too
        fin = np.all(np.isfinite(lo) & np.isfinite(hi), axis=1)
        for bits in range(8):
            c = np.where([(bits >> k) & 1 for k in range(3)], hi, lo)[fin]
            assert not np.any(touches(c) & ~near[fin]), type(b).__name__
        # an infinite box reaches everything; a small box far inside reaches nothing
        assert b.may_touch(np.full((1, 3), -math.inf), np.full((1, 3), math.inf), r)[0]
    inner = np.array([[-0.001, -0.001, 0.02]]), np.array([[0.001, 0.001, 0.021]])
    assert not CylinderWall(R).may_touch(*inner, r)[0]
    assert not SawtoothBase(A, 50.0).may_touch(*inner, r)[0]


def test_default_may_touch_culls_nothing():
    class Anything(granular.Boundary):
        def predict(self, t, position, velocity, radius):
            return math.inf

        def contact(self, t, position, velocity, radius):
            return np.array([0.0, 0.0, -1.0]), np.zeros(3)

    lo = np.zeros((5, 3))
    assert Anything().may_touch(lo, lo + 1.0, 1e-3).tolist() == [True] * 5
