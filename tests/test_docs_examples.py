"""Every ```python block of docs/api.md runs, in order, in one namespace."""

from __future__ import annotations

import pathlib
import re

import matplotlib

matplotlib.use("Agg")

API = pathlib.Path(__file__).resolve().parents[1] / "docs" / "api.md"


def _blocks() -> list[str]:
    return re.findall(r"```python\n(.*?)```", API.read_text(), flags=re.S)


def test_api_md_has_examples():
    assert len(_blocks()) >= 8


def test_api_md_examples_run(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # examples write only to temporary folders
    namespace: dict = {"__name__": "docs_api_md"}
    for i, block in enumerate(_blocks()):
        exec(compile(block, f"docs/api.md[block {i}]", "exec"), namespace)  # noqa: S102
