"""The notebooks run top to bottom at their default CPU size, as stored.

Each notebook is executed with ``nbclient`` (``_build.execute``, the builder's
own path) in a fresh temporary working directory with ``JAX_PLATFORMS=cpu``
and no ``ACERJAX_NOTEBOOK_SIZE``: the size a notebook picks when opened on a
CPU. The kernel inherits this process's environment, JAX compilation cache
included, so a second run skips most compiles. The committed notebooks hold
outputs (a repository viewer shows the figures); their cells must be the ones
``_build.py`` writes.
"""

from __future__ import annotations

import importlib.util
import pathlib

import jax
import nbformat
import pytest
from PIL import Image

NOTEBOOKS = pathlib.Path(__file__).resolve().parents[1] / "notebooks"


def _build_module():
    spec = importlib.util.spec_from_file_location("_build", NOTEBOOKS / "_build.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _execute(name: str, workdir: pathlib.Path, monkeypatch) -> nbformat.NotebookNode:
    monkeypatch.delenv("ACERJAX_NOTEBOOK_SIZE", raising=False)
    monkeypatch.setenv("JAX_PLATFORMS", "cpu")
    cache = jax.config.jax_compilation_cache_dir
    if cache:
        monkeypatch.setenv("JAX_COMPILATION_CACHE_DIR", str(cache))
    build = _build_module()
    nb = build.execute(nbformat.read(NOTEBOOKS / name, as_version=4), workdir)
    assert "size: small (JAX backend: cpu)" in _stdout(nb), name
    return nb


def _stdout(nb: nbformat.NotebookNode) -> str:
    return "".join(
        out.get("text", "")
        for cell in nb.cells
        if cell.cell_type == "code"
        for out in cell.get("outputs", [])
        if out.get("output_type") == "stream" and out.get("name") == "stdout"
    )


def _has_image(nb: nbformat.NotebookNode, mime: str) -> bool:
    return any(
        mime in out.get("data", {})
        for cell in nb.cells
        if cell.cell_type == "code"
        for out in cell.get("outputs", [])
    )


def _sources(nb: nbformat.NotebookNode) -> list[tuple[str, str, str]]:
    return [(c.cell_type, c.id, c.source) for c in nb.cells]


@pytest.mark.parametrize(
    "name", ["quickstart.ipynb", "fixed_point_optax.ipynb", "sweeps.ipynb"]
)
def test_committed_notebooks_are_generated_and_hold_small_size_outputs(name):
    build = _build_module()
    assert name in build.NOTEBOOKS
    committed = nbformat.read(NOTEBOOKS / name, as_version=4)
    assert _sources(committed) == _sources(build.build(name)), (
        f"rerun python notebooks/_build.py ({name})"
    )
    assert committed.metadata["kernelspec"]["name"] == "python3"
    code = [c for c in committed.cells if c.cell_type == "code"]
    assert all(c.execution_count is not None for c in code), f"{name}: not run"
    assert _has_image(committed, "image/png"), name  # a figure to show
    assert "size: small (JAX backend: cpu)" in _stdout(committed), name
    assert not any(out.get("name") == "stderr" for c in code for out in c.outputs), name


def test_notebooks_open_with_an_install_cell_then_only_import_acerjax():
    build = _build_module()
    for name in build.NOTEBOOKS:
        nb = nbformat.read(NOTEBOOKS / name, as_version=4)
        first_code = next(c for c in nb.cells if c.cell_type == "code")
        assert 'find_spec("acerjax") is None' in first_code.source, name
        assert "pip" in first_code.source, name


def _size_cell(monkeypatch, backend: str, env: str | None) -> dict:
    if env is None:
        monkeypatch.delenv("ACERJAX_NOTEBOOK_SIZE", raising=False)
    else:
        monkeypatch.setenv("ACERJAX_NOTEBOOK_SIZE", env)
    monkeypatch.setattr(jax, "default_backend", lambda: backend)
    namespace: dict = {}
    exec(_build_module().SIZE, namespace)  # noqa: S102
    return namespace


def test_the_default_size_is_small_on_a_cpu_and_medium_on_a_gpu(monkeypatch):
    for backend, size in (("cpu", "small"), ("gpu", "medium"), ("tpu", "medium")):
        ns = _size_cell(monkeypatch, backend, None)
        assert ns["SIZE"] == size
        assert ns["sized"](1, 2, 3) == {"small": 1, "medium": 2, "full": 3}[size]
    assert _size_cell(monkeypatch, "cpu", "full")["SIZE"] == "full"
    with pytest.raises(ValueError, match="ACERJAX_NOTEBOOK_SIZE must be one of"):
        _size_cell(monkeypatch, "cpu", "huge")


def test_every_notebook_says_at_the_top_how_to_get_the_full_run():
    build = _build_module()
    for name in build.NOTEBOOKS:
        intro = build.build(name).cells[0]
        assert intro.cell_type == "markdown", name
        assert "ACERJAX_NOTEBOOK_SIZE=full" in intro.source, name
        assert 'SIZE = "full"' in intro.source, name
        assert "sized(" in "".join(c.source for c in build.build(name).cells)


def test_quickstart(tmp_path, monkeypatch):
    nb = _execute("quickstart.ipynb", tmp_path, monkeypatch)
    out = _stdout(nb)
    gif = tmp_path / "quickstart_arm.gif"
    with Image.open(gif) as image:
        assert image.format == "GIF" and image.n_frames > 1
    assert (tmp_path / "quickstart_curves.png").stat().st_size > 0
    assert _has_image(nb, "image/png") and _has_image(nb, "image/gif")
    # Ten seeds, each started at β₀ = 1 and halved on instability at least once
    # within the small budget (printed by the step-size cell).
    assert out.count("seed ") >= 10
    max_beta = float(out.split("max step-size:")[1].split()[0])
    assert 0.0 < max_beta < 1.0


def test_fixed_point_optax(tmp_path, monkeypatch):
    nb = _execute("fixed_point_optax.ipynb", tmp_path, monkeypatch)
    out = _stdout(nb)
    beta = float(out.split("fixed-point β =")[1].split()[0])
    assert 0.0 < beta < 1.0  # halved from β₀ = 1 for this problem
    assert "test accuracy" in out
    assert "FixedPointState restored bit for bit: True" in out
    assert (tmp_path / "fixed_point_ckpt" / "opt_state").is_dir()
    assert _has_image(nb, "image/png")
    # Clipping: optax.chain clips g but not g* and halves β far more often
    # than chain_at_anchor, which clips both.
    plain = float(out.split("optax.chain β =")[1].split()[0])
    fair = float(out.split("chain_at_anchor β =")[1].split()[0])
    assert 0 < plain < 0.1 * fair
    # One fixed point per group of multi_transform, each with its own β.
    assert out.count("MaskedState.inner_state: β =") == 2
    # inject_hyperparams: α₀ changed mid-run.
    assert "alpha0 now 0.6" in out
    for name in ("nnx β =", "linen TrainState: step"):
        assert name in out, name
    accuracy = float(out.split("moons accuracy")[1].split()[0])
    assert accuracy > 0.6  # two classes; chance is 0.5


def test_sweeps(tmp_path, monkeypatch):
    nb = _execute("sweeps.ipynb", tmp_path, monkeypatch)
    out = _stdout(nb)
    assert "chunks run: 2 | resumed from: None" in out
    # The second call restored chunk 1 (the first run's last) and ran 2 more.
    assert "chunks run: 2 | resumed from chunk: 1" in out
    assert "duplicates: 0" in out
    csv = tmp_path / "sweep_out" / "octopus_curves.csv"
    assert csv.read_text().startswith("chunk,setting,seed,episode")
    assert (tmp_path / "sweep_out" / "figures" / "octopus_return.png").exists()
    # The octopus paper-size section reads the committed full sweep and
    # prints one verdict per constant and stage (4 constants × 4 stages).
    verdicts = [line for line in out.splitlines() if line.startswith("fixed point vs")]
    assert len(verdicts) == 16
    assert sum("diverged" in v for v in verdicts) == 4  # β = 10⁻¹, every stage
    assert (tmp_path / "octopus_paper_figures" / "octopus_efficiency.png").exists()
    # The half-cheetah section plots the full run if present, else the small
    # CPU run that the repository holds, and says which.
    results = NOTEBOOKS.parent / "docs" / "results"
    if (results / "cheetah_curves.csv").exists():
        assert "(full GPU run)" in out
    else:
        assert "small_cpu/cheetah_curves.csv (small CPU run" in out
    assert "fixed_point " in out and (tmp_path / "cheetah_figures").is_dir()
    assert any((tmp_path / "cheetah_figures").glob("cheetah_return*.png"))
