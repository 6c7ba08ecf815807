import os

import numpy as np
import pytest

# plotting must never need a screen
os.environ.setdefault("MPLBACKEND", "Agg")


@pytest.fixture
def strict_numpy():
    """Floating-point errors raise inside the test (docs/design.md §3.7)."""
    old = np.seterr(all="raise")
    yield
    np.seterr(**old)


@pytest.fixture
def rng():
    return np.random.default_rng(20261213)
