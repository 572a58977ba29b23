"""Rough-sphere trajectories, pinned bit for bit.

Each case runs a short deterministic rough simulation and hashes what it
produces: positions, velocities, spins, the five fixed ledger rows (counts,
translational and rotational energies), the counters and every particle's
collision count.  The compiled laws (constant beta and Walton's friction,
one q and one q per species, a velocity-dependent normal law) and the
plain-Python faces of both seams (a Python normal rule, a Python tangential
law) each take their own path through the rough impact; a change to the
impact kernel that alters any of them by one ulp fails here, and then needs
a new ENGINE_VERSION (granular/simulation.py) and new digests.

The digests hold for x86-64 builds with the flags of setup.py
(-ffp-contract=off); elsewhere the test is skipped.
"""

from __future__ import annotations

import platform
import warnings

import numpy as np
import pytest
from test_engine_digests import PyConstantRule, arrays_digest

import granular
from granular.rough import ConstantTangential, RoughRule, TangentialLaw, WaltonFriction
from granular.rules import ConstantRestitution, ViscoelasticRestitution


class PyWalton(TangentialLaw):
    """Walton's beta in plain Python (the generic tangential path)."""

    def __init__(self, mu, beta0):
        super().__init__()
        self.mu, self.beta0 = mu, beta0

    def beta(self, kind, i, j, species_i, species_j, restitution, normal_speed, tangential_speed,
             mass_ratio):
        if tangential_speed <= 0.0:
            return self.beta0
        return min(self.beta0, -1.0 + self.mu * (1.0 + restitution) * mass_ratio * normal_speed
                   / tangential_speed)


def _paper(normal, tangential, inertia=0.4, n1=525, n2=270):
    scene = granular.paper_scene(n1=n1, n2=n2)
    r = scene.restitution
    return scene.evolve(rule=RoughRule(normal(r), tangential, inertia))


def _constant(r):
    return ConstantRestitution(r.pair, r.wall, r.base)


def _viscoelastic(r):
    return ViscoelasticRestitution(r.pair, r.wall, r.base)


# name: (scene, events)
CASES = {
    "paper-constant-beta": (lambda: _paper(_constant, ConstantTangential(0.35)), 60_000),
    "paper-walton": (lambda: _paper(_constant, WaltonFriction(0.1, 0.35)), 60_000),
    "paper-walton-per-kind-q-per-species": (
        lambda: _paper(_constant, WaltonFriction(0.2, 0.5, wall=(0.05, 0.1), base=(0.3, -0.2)),
                       inertia=(0.4, 2 / 3)), 60_000),
    "paper-viscoelastic-constant-beta": (
        lambda: _paper(_viscoelastic, ConstantTangential(0.6, wall=-0.3, base=0.0), inertia=(0.5, 0.3)),
        40_000),
    "python-normal-and-tangential": (
        lambda: _paper(PyConstantRule, PyWalton(0.1, 0.35), inertia=(0.4, 2 / 3), n1=150, n2=80), 20_000),
}

DIGESTS = {
    "paper-constant-beta": "b9fd4de84bfd06b4fecfdebc74ad97064f777190018e4f43f1bb08cd85a231d8",
    "paper-walton": "3994872aab861b6730d2fa465d3fcea0b75455d8b95a32838283bc7f99654f33",
    "paper-walton-per-kind-q-per-species": "cf1f211601abae52d217543d4e246f8cbca5a4cba57f0606a3250573983a9db0",
    "paper-viscoelastic-constant-beta": "886db179c78adfd89db888bdb80dbf66e8c1d33778bcad6be812180c82cbf6a2",
    "python-normal-and-tangential": "43434734e208809cd7ec675e0aaa012a4cd192fe8425c82b7500816f5d2b7017",
}


def run_digest(name: str) -> str:
    """sha256 of what the case's run produces (see the module docstring)."""
    make, events = CASES[name]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")     # (the Python laws' PythonPathWarning)
        sim = granular.Simulation(make())
    sim.run(events=events)
    eng = sim._engine
    count, energy = eng.ledger_arrays()
    rotation = eng.rotation_ledger()
    counters = eng.counters()
    return arrays_digest(sim.positions, sim.velocities, eng.spin_array(), count[:5], energy[:5], rotation[:5],
                         eng.particle_collision_counts(),
                         np.array([counters[k] for k in sorted(counters)], dtype=np.int64),
                         np.array([sim.time]))


@pytest.mark.skipif(platform.machine() not in ("x86_64", "AMD64"),
                    reason="the digests were recorded on x86-64")
@pytest.mark.parametrize("name", list(CASES))
def test_rough_trajectory_is_bit_for_bit_the_recorded_one(name):
    assert run_digest(name) == DIGESTS[name]
