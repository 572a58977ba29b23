"""The event loop's trajectories, pinned bit for bit.

Each case runs a short deterministic simulation and hashes what a run
produces: positions, velocities, the five fixed ledger rows (counts and
energies), the counters and every particle's collision count.  The digests
were recorded from the event loop before it was split into its parts
(_calendar, _cells, _neighbours, _pairs, _impacts, _ledger): a change to
the loop that alters any trajectory by one ulp fails here, and then needs a
new ENGINE_VERSION (granular/simulation.py) and new digests.

The digests hold for x86-64 builds with the flags of setup.py
(-ffp-contract=off); elsewhere the test is skipped.
"""

from __future__ import annotations

import hashlib
import importlib.util
import os
import platform
import warnings

import numpy as np
import pytest

import granular
from granular.bench import box_scene
from granular.rules import CollisionRule

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


class PyConstantRule(CollisionRule):
    """The scene's constant coefficients, in plain Python (the generic path)."""

    def __init__(self, restitution):
        super().__init__()
        self.pair = [list(map(float, row)) for row in restitution.pair]
        self.wall = list(map(float, restitution.wall))
        self.base = list(map(float, restitution.base))

    def restitution(self, kind, i, j, species_i, species_j, normal_speed, time):
        if kind == 0:
            return self.pair[species_i][species_j]
        return self.wall[species_i] if kind == 1 else self.base[species_i]


def _python_lid_scene():
    spec = importlib.util.spec_from_file_location("example_python_boundary_digests",
                                                  os.path.join(ROOT, "examples", "python_boundary.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    scene = granular.paper_scene(n1=150, n2=80)
    return scene.evolve(boundaries=(mod.Lid(0.03),), rule=PyConstantRule(scene.restitution))


# name: (scene, Simulation options, events)
CASES = {
    "paper-sawtooth": (lambda: granular.paper_scene(), {}, 30_000),
    "paper-sinusoidal": (lambda: granular.paper_scene(drive="sinusoidal"), {}, 30_000),
    "box-0.3-cells": (lambda: box_scene(1000, 0.3), {"neighbour_list": False}, 30_000),
    "box-0.5-lists": (lambda: box_scene(1000, 0.5), {"neighbour_list": True}, 30_000),
    "box-0.5-cells": (lambda: box_scene(1000, 0.5), {"neighbour_list": False}, 20_000),
    "python-lid-and-rule": (_python_lid_scene, {}, 10_000),
}

DIGESTS = {
    "paper-sawtooth": "fb658bd251fa8dd866908ee982b7408a082c25cfd5bfaaae812fcd174db39de2",
    "paper-sinusoidal": "8c99a91732508c4e6839a80749d2fb482abfb86852b8062d2a3d54285fcd31fb",
    "box-0.3-cells": "f4decd9049d95d2dc8ffa0b9ff42ee8f6449595b0f3e81e55173b5f61ec2e4d1",
    "box-0.5-lists": "a07476251703464785ad2c0e534128dfd979878d9febba40610b449425788e38",
    "box-0.5-cells": "75bd4acc8aa0ea26d8e989d611c514176ce439aa16aeae87113dcd8857bda7e5",
    "python-lid-and-rule": "7be3ea7bfcdde1afa20723fcab565c58849f518d2885c02883f01cf5b898b54b",
}


def run_digest(name: str) -> str:
    """sha256 of what the case's run produces (see the module docstring)."""
    make, options, events = CASES[name]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")     # (the Python lid's and rule's PythonPathWarning)
        sim = granular.Simulation(make(), **options)
    sim.run(events=events)
    eng = sim._engine
    count, energy = eng.ledger_arrays()
    counters = eng.counters()
    return arrays_digest(sim.positions, sim.velocities, count[:5], energy[:5], eng.particle_collision_counts(),
                         np.array([counters[k] for k in sorted(counters)], dtype=np.int64),
                         np.array([sim.time]))


def arrays_digest(*arrays):
    """sha256 of the arrays' dtypes, shapes and bytes, in order (the digests'
    one recipe, shared by the other digest tests)."""
    h = hashlib.sha256()
    for a in arrays:
        a = np.ascontiguousarray(a)
        h.update(str((a.dtype.str, a.shape)).encode())
        h.update(a.tobytes())
    return h.hexdigest()


@pytest.mark.skipif(platform.machine() not in ("x86_64", "AMD64"),
                    reason="the digests were recorded on x86-64")
@pytest.mark.parametrize("name", list(CASES))
def test_trajectory_is_bit_for_bit_the_recorded_one(name):
    assert run_digest(name) == DIGESTS[name]
