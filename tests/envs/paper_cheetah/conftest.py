"""Every paper half-cheetah test runs in float64, as the simulator does."""

import jax
import pytest


@pytest.fixture(scope="module", autouse=True)
def x64():
    """float64 for the whole module, without flipping the global flag."""
    with jax.enable_x64(True):
        yield
