"""Shared fixtures: small raw recordings written by the package itself."""

from __future__ import annotations

import numpy as np
import pytest

from evsteer.data.ddd17 import EVENT_DTYPE


def random_events(n: int, t_start: int, seconds: float, seed: int = 0) -> np.ndarray:
    """Uniformly random, time-sorted events on the sensor."""
    rng = np.random.default_rng(seed)
    ev = np.empty(n, EVENT_DTYPE)
    ev["t"] = np.sort(rng.integers(t_start, t_start + int(seconds * 1e6), n))
    ev["x"] = rng.integers(0, 346, n)
    ev["y"] = rng.integers(0, 260, n)
    ev["p"] = rng.integers(0, 2, n)
    return ev


@pytest.fixture
def make_events():
    return random_events
