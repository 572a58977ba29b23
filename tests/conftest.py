"""Shared pytest configuration of the engine tests: markers and fixtures only."""

from __future__ import annotations

import pytest


def pytest_configure(config):
    # ``slow`` is also declared in pyproject.toml; declaring it here keeps the
    # tests self-contained when run from another rootdir.
    config.addinivalue_line("markers", "slow: long-running physics validation (run in CI)")
    config.addinivalue_line("markers", "build: compiles a Cython extension in a temporary directory")


@pytest.fixture
def rng():
    """A seeded NumPy generator (deterministic test data)."""
    import numpy as np

    return np.random.default_rng(20240601)
