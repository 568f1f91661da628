"""Shared, compiled-once toy learners for the ACER tests.

Compiling the learner dominates the test time on CPU, so the batched
``run`` of each toy configuration is built once per session and shared by
the train, fault-isolation and learning tests (same shapes ⇒ no recompiles).
Helpers live in ``acer_toy_setup`` (a uniquely named module: test modules
must not ``import conftest``, which is ambiguous across test folders).
"""

import pytest
from acer_toy_setup import ToySetup, make_setup


@pytest.fixture(scope="session")
def discrete_setup() -> ToySetup:
    return make_setup(True)


@pytest.fixture(scope="session")
def continuous_setup() -> ToySetup:
    return make_setup(False)


@pytest.fixture(scope="session")
def discrete_clean_run(discrete_setup):
    """States after one and two chunks of the clean discrete batch."""
    s = discrete_setup
    state0 = s.init()
    state1, metrics1 = s.run(state0, s.hparams)
    state2, metrics2 = s.run(state1, s.hparams)
    return dict(
        state0=state0,
        state1=state1,
        state2=state2,
        metrics1=metrics1,
        metrics2=metrics2,
    )
