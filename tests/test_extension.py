"""Extension points: the Python path against the compiled path (issue "Engine", item 2).

A plain-Python CollisionRule returning the same constants and a plain-Python
Boundary doing the compiled PlaneWall's arithmetic give the compiled
trajectory bit for bit, with one PythonPathWarning per Python object on
attach; the Cython example (examples/cython_rule) builds, runs with no
warning at full speed, and with slope 0 reproduces ConstantRestitution.
"""

from __future__ import annotations

import importlib.util
import math
import os
import sys
import time
import warnings

import numpy as np
import pytest

import granular
from granular.boundaries import CylinderWall, PlaneWall
from granular.errors import PythonPathWarning, ValidationError
from granular.rules import CollisionRule, ConstantRestitution
from granular.scene import Cylinder, GivenInitial

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
EXAMPLES = os.path.join(ROOT, "examples")


def _load(path, name):
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


python_boundary = _load(os.path.join(EXAMPLES, "python_boundary.py"), "example_python_boundary")
Lid = python_boundary.Lid


class PyConstantRule(CollisionRule):
    """The paper's constant coefficients, in plain Python."""

    def __init__(self, pair, wall, base):
        super().__init__()
        self.pair = [list(map(float, row)) for row in pair]
        self.wall = list(map(float, wall))
        self.base = list(map(float, base))

    def restitution(self, kind, i, j, species_i, species_j, normal_speed, time):
        if kind == 0:
            return self.pair[species_i][species_j]
        if kind == 1:
            return self.wall[species_i]
        return self.base[species_i]


class SuperCylinder(CylinderWall):
    """A Python subclass of the compiled side wall that defers to it."""

    def predict(self, t, position, velocity, radius):
        return super().predict(t, position, velocity, radius)

    def contact(self, t, position, velocity, radius):
        return super().contact(t, position, velocity, radius)


def _python_path_warnings(record):
    return [w for w in record if issubclass(w.category, PythonPathWarning)]


def build_sim(scene, expect_warnings):
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        sim = granular.Simulation(scene)
    got = _python_path_warnings(rec)
    assert len(got) == expect_warnings, [str(w.message) for w in got]
    return sim, got


def run_quiet(sim, **kw):
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        sim.run(**kw)
    assert not _python_path_warnings(rec), "PythonPathWarning emitted while running"


def assert_same_run(a, b):
    np.testing.assert_array_equal(a.positions, b.positions)
    np.testing.assert_array_equal(a.velocities, b.velocities)
    assert a.time == b.time
    ca, cb = a.counters, b.counters
    for k in ("events", "pair", "wall", "base", "cell", "recheck", "stale", "wall_stabiliser",
              "base_stabiliser", "graze"):
        assert ca[k] == cb[k], k
    np.testing.assert_array_equal(a.ledger.count, b.ledger.count)
    np.testing.assert_array_equal(a.ledger.energy, b.ledger.energy)


EVENTS = 50_000


def small_paper(**kw):
    return granular.paper_scene(n1=150, n2=80, **kw)


def test_python_rule_matches_compiled_rule_bit_for_bit():
    scene = small_paper()
    r = scene.restitution
    ref, _ = build_sim(scene, 0)
    with pytest.warns(PythonPathWarning, match="PyConstantRule"):
        granular.Simulation(scene.evolve(rule=PyConstantRule(r.pair, r.wall, r.base)))
    py, got = build_sim(scene.evolve(rule=PyConstantRule(r.pair, r.wall, r.base)), 1)
    assert "CollisionRule" in str(got[0].message)
    run_quiet(ref, events=EVENTS)
    run_quiet(py, events=EVENTS)
    assert ref.counters["pair"] > 500 and ref.counters["base"] > 100
    assert_same_run(ref, py)


def test_python_boundary_matches_compiled_plane_wall_bit_for_bit():
    """The example's plain-Python Lid against the compiled PlaneWall at the same height."""
    H = 0.03
    ref, _ = build_sim(small_paper().evolve(boundaries=(PlaneWall((0, 0, H), (0, 0, -1.0)),)), 0)
    with pytest.warns(PythonPathWarning, match="Lid is a plain-Python Boundary"):
        granular.Simulation(small_paper().evolve(boundaries=(Lid(H),)))
    py, _ = build_sim(small_paper().evolve(boundaries=(Lid(H),)), 1)
    run_quiet(ref, events=EVENTS)
    run_quiet(py, events=EVENTS)
    top = ref.positions[:, 2] + ref.radii
    assert top.max() <= H * (1 + 1e-12)
    assert ref.counters["wall"] > 200
    assert_same_run(ref, py)
    py.check()


def test_python_rule_and_boundary_together_warn_once_each():
    H = 0.03
    scene = small_paper()
    r = scene.restitution
    ref, _ = build_sim(scene.evolve(boundaries=(PlaneWall((0, 0, H), (0, 0, -1.0)),)), 0)
    py, got = build_sim(scene.evolve(rule=PyConstantRule(r.pair, r.wall, r.base),
                                     boundaries=(Lid(H),)), 2)
    assert {("Boundary" in str(w.message)) for w in got} == {True, False}
    for _ in range(4):                  # several run() calls: still no further warning
        run_quiet(ref, events=EVENTS // 4)
        run_quiet(py, events=EVENTS // 4)
    assert_same_run(ref, py)


def _inner_cylinder_scene(boundary, R_inner):
    """The small paper scene with an extra side wall of radius R_inner inside the container."""
    base = small_paper()
    inner = base.evolve(container=Cylinder(R_inner))
    x, v = inner.initial_state()
    return base.evolve(initial=GivenInitial(x, v), boundaries=(boundary,))


def test_python_boundary_forwarding_to_a_cylinder_wall_matches_compiled():
    """Python boundary overriding nothing compiled: a Boundary that forwards to a
    CylinderWall held as a member (composition) equals the compiled wall."""
    R_in = 0.05

    class Forward(granular.Boundary):
        def __init__(self, radius):
            super().__init__("wall")
            self.inner = CylinderWall(radius)

        def attach(self, gravity):
            super().attach(gravity)
            self.inner.attach(gravity)

        def predict(self, t, position, velocity, radius):
            return self.inner.predict(t, position, velocity, radius)

        def contact(self, t, position, velocity, radius):
            return self.inner.contact(t, position, velocity, radius)

        def may_touch(self, lo, hi, radius):
            return self.inner.may_touch(lo, hi, radius)

    ref, _ = build_sim(_inner_cylinder_scene(CylinderWall(R_in), R_in), 0)
    py, _ = build_sim(_inner_cylinder_scene(Forward(R_in), R_in), 1)
    run_quiet(ref, events=EVENTS)
    run_quiet(py, events=EVENTS)
    rho = np.hypot(ref.positions[:, 0], ref.positions[:, 1])
    assert (rho + ref.radii).max() <= R_in * (1 + 1e-12)
    assert_same_run(ref, py)


def test_python_subclass_of_compiled_cylinder_wall_takes_the_python_path():
    R_in = 0.05
    with pytest.warns(PythonPathWarning, match="SuperCylinder"):
        sim = granular.Simulation(_inner_cylinder_scene(SuperCylinder(R_in), R_in))
    assert any(type(b) is SuperCylinder for b in sim.boundaries)


def test_python_subclass_of_constant_restitution_is_honoured():
    class Elastic(ConstantRestitution):
        def restitution(self, kind, i, j, species_i, species_j, normal_speed, time):
            return 1.0

    scene = small_paper()
    r = scene.restitution
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", PythonPathWarning)
        sim = granular.Simulation(scene.evolve(rule=Elastic(r.pair, r.wall, r.base)))
    sim.run(events=5000)
    assert sim.ledger.energy[granular.PAIR].sum() == pytest.approx(0.0, abs=1e-15)


def test_python_subclass_of_compiled_wall_same_trajectory():
    """Whatever path it takes, a CylinderWall subclass that defers to super() must
    give the compiled trajectory bit for bit."""
    R_in = 0.05
    ref, _ = build_sim(_inner_cylinder_scene(CylinderWall(R_in), R_in), 0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", PythonPathWarning)
        py = granular.Simulation(_inner_cylinder_scene(SuperCylinder(R_in), R_in))
    ref.run(events=EVENTS)
    py.run(events=EVENTS)
    assert_same_run(ref, py)


class Recheck(granular.Boundary):
    """A boundary no sphere ever touches that asks for a re-check every
    ``dt``: it must not change the physics."""

    def __init__(self, dt):
        super().__init__("wall")
        self.dt = float(dt)

    def predict(self, t, position, velocity, radius):
        return (t + self.dt, True)

    def contact(self, t, position, velocity, radius):
        raise AssertionError("a re-check boundary was touched")

    def inside(self, positions, radii):
        return np.ones(len(positions), dtype=bool)

    def to_dict(self):
        return {"dt": self.dt}

    @classmethod
    def from_dict(cls, d):
        return cls(d["dt"])


@pytest.mark.parametrize("kind", ["box_cells", "box_lists", "bed"])
def test_re_checks_do_not_hide_pair_collisions(kind):
    """A re-check re-predicts the boundaries alone, so a pair search behind
    one must not stop at it (engine 0.1.0+loop13 did: its candidates later
    than the re-check were dropped and never searched again, and the box's
    spheres overlapped within 20 000 events).  Through 10 000 re-checks the
    scene sees the same collisions as without the boundary; the positions
    differ by the rounding of the re-checks' clock advances."""
    from granular.bench import box_scene
    if kind == "bed":
        scene, dt, t_end, pairs = small_paper(), 0.002, 0.1, 250
    else:
        scene, dt, t_end, pairs = box_scene(300, 0.3 if kind == "box_cells" else 0.45), 0.01, 0.4, 400
    ref = granular.Simulation(scene)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", PythonPathWarning)
        sim = granular.Simulation(scene.evolve(boundaries=(Recheck(dt),)))
    assert sim._engine.use_nl == (kind == "box_lists")
    ref.run(time=t_end)
    sim.run(time=t_end)
    assert sim.counters["recheck"] > 10_000
    for k in ("pair", "wall", "base"):
        assert sim.counters[k] == ref.counters[k], k
    assert sim.counters["pair"] > pairs
    np.testing.assert_allclose(sim.positions, ref.positions, rtol=0, atol=1e-9)
    sim.check()


def test_python_boundary_errors_are_reported():
    class BadNormal(Lid):
        def contact(self, t, position, velocity, radius):
            return np.array([0.0, 0.0, 2.0]), np.zeros(3)

    class Past(Lid):
        def predict(self, t, position, velocity, radius):
            return t - 1.0

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", PythonPathWarning)
        sim = granular.Simulation(small_paper().evolve(boundaries=(BadNormal(0.02),)))
        with pytest.raises(ValueError, match="normal of length"):
            sim.run(events=500_000)

        class PastEverywhere(Past):
            def may_touch(self, lo, hi, radius):
                return np.ones(len(lo), dtype=bool)

        # predicted for every sphere at the start
        with pytest.raises(ValueError, match="earlier than the current time"):
            granular.Simulation(small_paper().evolve(boundaries=(PastEverywhere(0.03),)))
        # out of every sphere's reach at the start: reported once one comes near
        sim = granular.Simulation(small_paper().evolve(boundaries=(Past(0.03),)))
        with pytest.raises(ValueError, match="earlier than the current time"):
            sim.run(events=500_000)


def test_python_rule_out_of_range_is_reported():
    class Bad(CollisionRule):
        def restitution(self, *args):
            return 1.5

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", PythonPathWarning)
        sim = granular.Simulation(small_paper().evolve(rule=Bad()))
    with pytest.raises(ValueError, match="must lie in"):
        sim.run(events=10_000)


# --------------------------------------------------------------------------- the Cython example


@pytest.fixture(scope="module")
def my_rule(tmp_path_factory):
    example = _load(os.path.join(EXAMPLES, "cython_rule", "build_and_run.py"), "example_cython_rule")
    t0 = time.perf_counter()
    mod = example.build(str(tmp_path_factory.mktemp("cython_rule")))
    mod.build_seconds = time.perf_counter() - t0
    return mod


@pytest.mark.build
def test_cython_rule_example_builds_and_matches_constant_restitution(my_rule):
    scene = small_paper()
    r = scene.restitution
    rule = my_rule.LinearRestitution(r.pair, r.wall, r.base)
    cy, _ = build_sim(scene.evolve(rule=rule), 0)          # compiled: no PythonPathWarning
    ref, _ = build_sim(scene, 0)
    run_quiet(cy, events=EVENTS)
    run_quiet(ref, events=EVENTS)
    assert_same_run(ref, cy)


@pytest.mark.build
def test_cython_rule_example_too_few_species_is_refused_by_the_scene(my_rule):
    """The example says which table limits its species (species_table()), so
    a two-species scene refuses a one-species rule when it is built."""
    scene = small_paper()
    with pytest.raises(ValidationError, match="rule.pair"):
        scene.evolve(rule=my_rule.LinearRestitution([[0.9]], [0.7], [0.8]))


@pytest.mark.build
def test_cython_rule_example_runs_on_the_compiled_path(my_rule):
    """The compiled rule is called through its cdef kernel, not the Python
    face: no PythonPathWarning and no Python override.  (Its speed against
    ConstantRestitution and a Python rule: benchmarks/extension_speed.py.)"""
    from granular_ext._rules import overrides_in_python

    r = small_paper().restitution
    rule = my_rule.LinearRestitution(r.pair, r.wall, r.base)
    assert not overrides_in_python(rule, ("restitution",))
    assert overrides_in_python(PyConstantRule(r.pair, r.wall, r.base), ("restitution",))
    with warnings.catch_warnings():
        warnings.simplefilter("error", PythonPathWarning)
        sim = granular.Simulation(small_paper().evolve(rule=rule))
    sim.run(events=1_000)


BAD_RULE = """
# cython: language_level=3
from granular_ext._rules cimport CollisionRule

cdef class FixedRestitution(CollisionRule):
    cdef double value

    def __init__(self, double value):
        CollisionRule.__init__(self)
        self.value = value

    cdef double c_restitution(self, int kind, int i, int j, int si, int sj,
                              double vn, double t) except? -1.0:
        return self.value
"""


@pytest.fixture(scope="module")
def fixed_rule(tmp_path_factory):
    example = sys.modules.get("example_cython_rule") or _load(
        os.path.join(EXAMPLES, "cython_rule", "build_and_run.py"), "example_cython_rule")
    d = tmp_path_factory.mktemp("fixed_rule")
    src = d / "fixed_rule.pyx"
    src.write_text(BAD_RULE)
    return example.build(str(d / "build"), source=str(src))


@pytest.mark.build
@pytest.mark.parametrize("value", [1.5, -0.25, math.nan])
def test_compiled_rule_outside_zero_one_is_refused_at_its_first_impact(fixed_rule, value):
    """A compiled rule's coefficient is checked like a Python rule's: a value
    outside [0, 1] (or NaN) stops the run with the rule's name and the value,
    before the impact changes any velocity."""
    sim = granular.Simulation(small_paper().evolve(rule=fixed_rule.FixedRestitution(value)))
    v0 = sim.velocities.copy()
    with pytest.raises(ValueError, match=r"FixedRestitution\.c_restitution returned .*must lie in \[0, 1\]"):
        sim.run(events=10_000)
    assert sim.ledger.count.sum() == 0          # (no impact was made)
    assert np.all(np.isfinite(sim.velocities)) and v0.shape == sim.velocities.shape


@pytest.mark.build
def test_compiled_rule_inside_zero_one_runs(fixed_rule):
    sim = granular.Simulation(small_paper().evolve(rule=fixed_rule.FixedRestitution(1.0)))
    sim.run(events=5_000)
    sim.check()
    assert sim.ledger.count.sum() > 0


@pytest.mark.build
def test_cython_rule_slope_changes_the_physics(my_rule):
    scene = small_paper()
    r = scene.restitution
    sim = granular.Simulation(scene.evolve(
        rule=my_rule.LinearRestitution(r.pair, r.wall, r.base, slope=0.5, c_min=0.5)))
    sim.run(events=EVENTS)
    sim.check()
    led = sim.ledger
    ref = granular.Simulation(scene)
    ref.run(events=EVENTS)
    assert not np.array_equal(sim.velocities, ref.velocities)
    # the rule is called once per impact with the normal speed: c = max(0.5, c0 - 0.5 vn)
    assert my_rule.LinearRestitution(r.pair, r.wall, r.base, 0.5, 0.5).restitution(
        0, 0, 1, 0, 0, 0.2, 0.0) == pytest.approx(0.91 - 0.1)
    assert my_rule.LinearRestitution(r.pair, r.wall, r.base, 0.5, 0.5).restitution(
        2, 0, -1, 0, 0, 10.0, 0.0) == 0.5
    assert led.count.sum() > 0
