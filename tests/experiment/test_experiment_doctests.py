"""The docstring examples of acerjax.experiment run and hold."""

import doctest

import pytest

from acerjax.experiment import (
    checkpoint,
    csvlog,
    fingerprint,
    progress,
    runner,
)


@pytest.mark.parametrize("module", [checkpoint, csvlog, fingerprint, progress, runner])
def test_docstring_examples(module):
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS)
    assert result.attempted > 0
    assert result.failed == 0
