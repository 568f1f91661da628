"""The README's Python example runs and does what it says."""

import pathlib
import re

import numpy as np

README = pathlib.Path(__file__).resolve().parents[1] / "README.md"


def test_readme_optax_example_learns_the_weights():
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)
    assert blocks, "README has no python example"
    namespace: dict = {}
    exec(compile(blocks[0], "README.md", "exec"), namespace)  # noqa: S102
    # The example's data come from w = [1, -2, 0.5] with noise 0.1.
    np.testing.assert_allclose(namespace["params"]["w"], [1.0, -2.0, 0.5], atol=0.1)
    # Started blindly at β₀ = 1 (unstable for this problem), β was halved.
    assert 0.0 < float(namespace["state"].step_size) < 1.0


def test_readme_opening_says_what_it_is_the_python_version_and_how_to_install():
    text = README.read_text()
    opening = text[: text.index("```bash")]
    assert "acerjax is a JAX library" in opening
    pyproject = (README.parent / "pyproject.toml").read_text()
    minimum = re.search(r'requires-python = ">=(\d+\.\d+)"', pyproject).group(1)
    assert f"Python {minimum} or newer" in opening
    assert "clone" in opening and "pip install -e ." in opening
    assert "<" not in opening  # no placeholder such as <repository URL>


def test_readme_defines_efficiency_where_the_headline_uses_it():
    headline = README.read_text().split("Headline result")[1].split("\n\n")[0]
    assert "efficiency" in headline and "reached the goal" in headline
