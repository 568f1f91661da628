"""docs/gymnasium.md: every ```python block runs, in order, in one namespace."""

import pathlib
import re

import pytest

pytest.importorskip("gymnasium")

DOC = pathlib.Path(__file__).resolve().parents[2] / "docs" / "gymnasium.md"


def test_gymnasium_md_examples_run(capsys):
    blocks = re.findall(r"```python\n(.*?)```", DOC.read_text(), flags=re.S)
    assert len(blocks) == 2
    namespace: dict = {"__name__": "docs_gymnasium_md"}
    for i, block in enumerate(blocks):
        exec(compile(block, f"docs/gymnasium.md[block {i}]", "exec"), namespace)  # noqa: S102
    single, vector = capsys.readouterr().out.splitlines()[-2:]
    assert single.startswith("float32 (12,) 20 ") and single.endswith(" (400, 400, 3)")
    assert vector == "(8, 12) (8,) bool"
