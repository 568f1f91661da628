"""The docstring examples of acerjax.acer run and hold."""

import doctest

import pytest

from acerjax.acer import (
    config,
    estimators,
    faults,
    intensity,
    networks,
    policies,
    replay,
    sweep,
)
from acerjax.envs import wrappers


@pytest.mark.parametrize(
    "module", [config, estimators, faults, intensity, networks, policies, replay, sweep]
)
def test_docstring_examples(module):
    result = doctest.testmod(
        module, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE
    )
    assert result.attempted > 0
    assert result.failed == 0


def test_wrapper_module_doctests_do_not_fail():
    # Its example needs an environment instance and is marked +SKIP.
    assert doctest.testmod(wrappers).failed == 0
