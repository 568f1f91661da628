"""Every ```python block of docs/api.md runs on its own, as a reader pastes it.

Each block is executed alone in a fresh namespace (no names from an earlier
block), and each ends with a ``print`` whose output the test requires, so a
reader who pastes one block sees a result to judge.
"""

from __future__ import annotations

import ast
import pathlib
import re

import matplotlib
import pytest

matplotlib.use("Agg")

API = pathlib.Path(__file__).resolve().parents[1] / "docs" / "api.md"


def _blocks() -> list[str]:
    return re.findall(r"```python\n(.*?)```", API.read_text(), flags=re.S)


def test_api_md_has_examples():
    assert len(_blocks()) >= 8


@pytest.mark.parametrize("i", range(len(_blocks())))
def test_api_md_block_ends_with_a_print(i):
    last = ast.parse(_blocks()[i]).body[-1]
    if isinstance(last, ast.For | ast.If | ast.With):
        last = last.body[-1]  # a loop whose body prints, one line per case
    assert (
        isinstance(last, ast.Expr)
        and isinstance(last.value, ast.Call)
        and getattr(last.value.func, "id", None) == "print"
    ), f"docs/api.md block {i} does not end with print(...)"


@pytest.mark.parametrize("i", range(len(_blocks())))
def test_api_md_block_runs_alone(i, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)  # examples write only to temporary folders
    namespace: dict = {"__name__": f"docs_api_md_block_{i}"}
    exec(compile(_blocks()[i], f"docs/api.md[block {i}]", "exec"), namespace)  # noqa: S102
    assert capsys.readouterr().out.strip(), f"block {i} printed nothing"
