"""Random scenes run and checked (issue "Engine", "Invariants over long random runs").

``granular.testing`` draws scenes of three kinds (the paper's bed with random
parameters, boxes with random periodic axes, vibrated boxes) and checks after
each chunk that nothing overlaps or escapes, the calendar is consistent, the
counters add up and the ledger closes on the mechanical energy.  Here
hypothesis draws the generator seeds; ``python benchmarks/soak.py random``
runs the same soak for hours.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import granular
from granular.scene import Stabilisers
from granular.testing import KINDS, assert_same_run, check_run, random_scene, soak_one

seeds = st.integers(0, 2 ** 63 - 1)


@pytest.mark.slow
@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=seeds)
def test_random_scenes_keep_every_invariant(seed):
    result = soak_one(np.random.default_rng(seed), events=(10_000, 100_000), max_particles=1000)
    assert result.outcome in ("ok", "collapse", "refused")
    if result.outcome == "ok":
        assert result.events >= 10_000


@settings(max_examples=20, deadline=None)
@given(seed=seeds, kind=st.sampled_from(KINDS))
def test_random_scene_is_valid_and_a_function_of_its_seed(seed, kind):
    a = random_scene(np.random.default_rng(seed), kind=kind, max_particles=500)
    b = random_scene(np.random.default_rng(seed), kind=kind, max_particles=500)
    assert a.digest() == b.digest()
    assert 1 <= a.n_particles <= 500
    assert granular.Scene.from_dict(a.to_dict()).digest() == a.digest()


def test_each_kind_builds_and_runs():
    for k, kind in enumerate(KINDS):
        sim = granular.Simulation(random_scene(np.random.default_rng(k), kind=kind,
                                               max_particles=200))
        e0 = sim.kinetic_energy() + sim.potential_energy()
        p0 = (sim.masses[:, None] * sim.velocities).sum(axis=0)
        sim.run(events=3_000)
        check_run(sim, e0, p0)


def test_unknown_kind_is_refused():
    with pytest.raises(ValueError, match="kind = 'slab'.*bed"):
        random_scene(np.random.default_rng(0), kind="slab")


def test_check_run_sees_a_ledger_that_does_not_close():
    # (this draw has the stabilisers off: its c_w = 0.6 wall collapses, as the paper's would)
    scene = random_scene(np.random.default_rng(3), kind="bed", max_particles=100)
    sim = granular.Simulation(scene.evolve(stabilisers=Stabilisers()))
    e0 = sim.kinetic_energy() + sim.potential_energy()
    sim.run(events=2_000)
    check_run(sim, e0)
    with pytest.raises(AssertionError, match="ledger does not close"):
        check_run(sim, e0 * 1.01 + 1e-3)


def test_check_run_sees_momentum_lost_in_an_elastic_periodic_box():
    rng = np.random.default_rng(0)
    for _ in range(200):                # the first elastic, fully periodic box
        scene = random_scene(rng, kind="box", max_particles=200)
        r = scene.restitution
        if all(scene.container.periodic) and all(c == 1.0 for row in r.pair for c in row):
            break
    else:
        pytest.fail("no elastic periodic box drawn")
    sim = granular.Simulation(scene)
    e0 = sim.kinetic_energy()
    p0 = (sim.masses[:, None] * sim.velocities).sum(axis=0)
    sim.run(events=2_000)
    check_run(sim, e0, p0)
    with pytest.raises(AssertionError, match="momentum"):
        check_run(sim, e0, p0 + 1.0)


def test_assert_same_run_sees_a_difference():
    scene = random_scene(np.random.default_rng(4), kind="box", max_particles=100)
    a, b = granular.Simulation(scene), granular.Simulation(scene)
    a.run(events=1_000)
    b.run(events=1_000)
    assert_same_run(a, b)
    b.run(events=1)
    with pytest.raises(AssertionError, match="differ"):
        assert_same_run(a, b)
