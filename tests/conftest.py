from __future__ import annotations

import numpy as np
import pytest

from trtm_bench.cloth.templates import square


@pytest.fixture(scope="session")
def small_square():
    """An 11x11 square of 0.20 m: the simulator's behaviour at a quarter of the paper's cost."""
    return square(0.20, 11, "small_square")


@pytest.fixture
def rng():
    return np.random.default_rng(0)
