"""The event loop's own rough impact is RoughRule.c_pair / c_boundary's, bit for bit.

An exact RoughRule's impacts run inline in the loop (Engine._rough_pair,
_rough_boundary): the shipped laws read directly, the per-species factors
(m_t, m_n / m_t, r / I, I / 2) from tables while every particle has its
species' mass and radius, computed per impact otherwise.  A subclass of
RoughRule takes the rule's own c_pair / c_boundary instead, so a run with
one and the same run with the other must agree to the last bit: positions,
velocities, spins, the ledger's counts, translational and rotational sums.
"""

from __future__ import annotations

import copy
import warnings

import numpy as np
import pytest
from test_engine_digests import PyConstantRule

import granular
from granular.rough import ConstantTangential, RoughRule, TangentialLaw, WaltonFriction
from granular.rules import ConstantRestitution, ViscoelasticRestitution


class ThroughRule(RoughRule):
    """RoughRule itself, as a subclass: the loop calls its c_pair / c_boundary."""


class PyRising(TangentialLaw):
    """A plain-Python beta that grows with the slip (any law the loop must call)."""

    def beta(self, kind, i, j, species_i, species_j, restitution, normal_speed, tangential_speed,
             mass_ratio):
        return -0.5 + 0.5 * tangential_speed / (tangential_speed + normal_speed)


NORMALS = {
    "constant": lambda r: ConstantRestitution(r.pair, r.wall, r.base),
    "viscoelastic": lambda r: ViscoelasticRestitution(r.pair, r.wall, r.base),
    "python": PyConstantRule,
}
LAWS = {
    "constant": lambda: ConstantTangential(0.35, wall=-0.2, base=0.6),
    "walton": lambda: WaltonFriction(0.1, 0.35, wall=(0.3, 0.0), base=(0.05, 0.5)),
    "python": PyRising,
}
CASES = [("constant", "constant"), ("constant", "walton"), ("viscoelastic", "walton"),
         ("python", "constant"), ("constant", "python")]


def _scene(rule_type, normal, law):
    scene = granular.paper_scene(n1=150, n2=80, seed=2)
    rule = rule_type(NORMALS[normal](scene.restitution), LAWS[law](), inertia=(0.4, 2 / 3))
    return scene.evolve(rule=rule)


def _outcome(sim):
    eng = sim._engine
    count, energy = eng.ledger_arrays()
    return {"positions": sim.positions, "velocities": sim.velocities, "spins": eng.spin_array(),
            "count": count, "energy": energy, "rotation": eng.rotation_ledger(),
            "collisions": eng.particle_collision_counts(), "time": np.array([sim.time])}


def _assert_same(a, b):
    for key in a:
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)


def _simulation(scene, state=None):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")     # (the plain-Python laws' PythonPathWarning)
        if state is None:
            return granular.Simulation(scene)
        return granular.Simulation.from_state(scene, state, masses="state")


@pytest.mark.parametrize("normal, law", CASES, ids=[f"{n}-{t}" for n, t in CASES])
def test_the_inline_impact_is_the_rules_own_bit_for_bit(normal, law):
    inline = _simulation(_scene(RoughRule, normal, law))
    through = _simulation(_scene(ThroughRule, normal, law))
    assert inline._engine.has_spin and through._engine.has_spin
    for sim in (inline, through):
        sim.run(events=60_000)
    assert min(inline.counters[k] for k in ("pair", "wall", "base")) > 300
    assert np.any(inline._engine.rotation_ledger() != 0.0)
    _assert_same(_outcome(inline), _outcome(through))


@pytest.mark.parametrize("law", ["constant", "walton"])
def test_masses_per_particle_take_the_factors_per_impact_bit_for_bit(law):
    """Masses set per particle (through a state) leave the per-species tables
    unused: the factors are computed per impact, as c_pair computes them."""
    runs = []
    for rule_type in (RoughRule, ThroughRule):
        sim = _simulation(_scene(rule_type, "constant", law))
        sim.run(events=5_000)
        state = copy.deepcopy(sim.get_state())
        m = np.array(state["mass"], dtype=float)
        m[::4] *= 1.5
        state["mass"] = m
        runs.append(_simulation(_scene(rule_type, "constant", law), state))
    inline, through = runs
    assert not inline._engine.mass_by_species
    for sim in runs:
        sim.run(events=40_000)
    assert inline.counters["pair"] > 500
    _assert_same(_outcome(inline), _outcome(through))
