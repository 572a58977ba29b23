"""The sampling protocol's own arguments (granular.sampling)."""

import math

import pytest

from granular.errors import ValidationError
from granular.observables import Grid
from granular.sampling import Protocol, ToySimulation, sample_run


def test_zero_equilibration_is_allowed_in_either_unit():
    assert Protocol(equilibrate=0).phase("equilibrate") == (0.0, "collisions")
    assert Protocol(equilibrate_time=0.0).phase("equilibrate") == (0.0, "seconds")
    for bad in (-1.0, math.nan, math.inf, "1"):
        with pytest.raises(ValidationError, match="Protocol.equilibrate_time"):
            Protocol(equilibrate_time=bad)


@pytest.mark.parametrize("bad", [0, -1.0, math.nan, math.inf, True, "10", [10]])
def test_snapshot_every_must_be_positive_and_finite(bad):
    sim = ToySimulation(seed=1)
    grid = Grid(sim.radius, r_bins=2, z_max=0.04, z_bins=4)
    with pytest.raises(ValidationError, match="snapshot_every"):
        sample_run(sim, Protocol(equilibrate=0, sample_every=10, sample=20), grid, snapshot_every=bad)
