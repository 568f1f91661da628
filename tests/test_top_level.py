"""The top-level ``acerjax`` namespace: what docs/api.md calls ``acerjax.X``."""

import pathlib
import re

import acerjax
import acerjax.acer

API = pathlib.Path(__file__).resolve().parents[1] / "docs" / "api.md"


def test_every_exported_name_exists():
    missing = [name for name in acerjax.__all__ if not hasattr(acerjax, name)]
    assert not missing, missing


def test_every_preset_of_the_learner_is_exported_at_the_top():
    presets = [n for n in acerjax.acer.__all__ if n.endswith("_preset")]
    assert len(presets) >= 3  # octopus, half-cheetah, paper half-cheetah
    for name in presets:
        assert name in acerjax.__all__, name
        assert getattr(acerjax, name) is getattr(acerjax.acer, name), name
    assert acerjax.paper_half_cheetah_preset is acerjax.acer.paper_half_cheetah_preset


def test_the_names_docs_api_md_calls_at_the_top_exist():
    used = set(re.findall(r"\bacerjax\.([a-z_][A-Za-z0-9_]*)\b\(", API.read_text()))
    submodules = {"optim", "acer", "envs", "experiment", "analysis", "peers"}
    missing = sorted(n for n in used - submodules if not hasattr(acerjax, n))
    assert not missing, missing
