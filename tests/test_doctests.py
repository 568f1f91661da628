"""Every ``>>>`` docstring example of the package is executed by some test.

The per-package doctest tests listed in :data:`COVERED_ELSEWHERE` run most
modules; this test runs the doctests of every other module of ``acerjax``
whose source holds a ``>>>`` example, so a new module's examples are run
without anyone adding it to a list.
"""

from __future__ import annotations

import doctest
import importlib
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "acerjax"

# module -> the test file that already runs its doctests.
COVERED_ELSEWHERE = {
    "acerjax.acer.config": "tests/acer/test_acer_doctests.py",
    "acerjax.acer.estimators": "tests/acer/test_acer_doctests.py",
    "acerjax.acer.faults": "tests/acer/test_acer_doctests.py",
    "acerjax.acer.intensity": "tests/acer/test_acer_doctests.py",
    "acerjax.acer.networks": "tests/acer/test_acer_doctests.py",
    "acerjax.acer.policies": "tests/acer/test_acer_doctests.py",
    "acerjax.acer.replay": "tests/acer/test_acer_doctests.py",
    "acerjax.acer.sweep": "tests/acer/test_acer_doctests.py",
    "acerjax.envs.wrappers": "tests/acer/test_acer_doctests.py",
    "acerjax.envs.cheetah": "tests/envs/test_cheetah.py",
    "acerjax.envs.cheetah_c": "tests/envs/test_cheetah.py",
    "acerjax.envs.cheetah_model": "tests/envs/test_cheetah.py",
    "acerjax.envs.octopus.env": "tests/envs/test_octopus_env.py",
    "acerjax.envs.octopus.physics": "tests/envs/test_octopus_env.py",
    "acerjax.experiment.checkpoint": "tests/experiment/test_experiment_doctests.py",
    "acerjax.experiment.csvlog": "tests/experiment/test_experiment_doctests.py",
    "acerjax.experiment.fingerprint": "tests/experiment/test_experiment_doctests.py",
    "acerjax.experiment.progress": "tests/experiment/test_experiment_doctests.py",
    "acerjax.experiment.runner": "tests/experiment/test_experiment_doctests.py",
    "acerjax.optim.fixed_point": "tests/optim/test_fixed_point_transform.py",
}


def _modules_with_examples() -> list[str]:
    names = []
    for path in sorted(PACKAGE.rglob("*.py")):
        if ">>>" in path.read_text():
            parts = path.relative_to(ROOT).with_suffix("").parts
            names.append(".".join(p for p in parts if p != "__init__"))
    return names


UNCOVERED = [m for m in _modules_with_examples() if m not in COVERED_ELSEWHERE]


def test_the_listed_doctest_tests_exist_and_name_their_modules():
    for module, test_file in COVERED_ELSEWHERE.items():
        source = (ROOT / test_file).read_text()
        assert "doctest" in source, test_file
        assert module.rsplit(".", 1)[1] in source, (module, test_file)


@pytest.mark.parametrize("name", UNCOVERED)
def test_docstring_examples(name):
    module = importlib.import_module(name)
    result = doctest.testmod(
        module, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE
    )
    assert result.attempted > 0 and result.failed == 0, name
