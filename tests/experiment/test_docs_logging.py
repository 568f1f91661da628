"""docs/logging.md: its sweep command runs, and its read-back block shows the CSV.

The ```bash block's first command is run as a user would (from a scratch
folder, W&B offline); then the ```python block runs there and its printed
TensorBoard values are checked against the CSV it prints beside them.
"""

import os
import pathlib
import re
import shlex
import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("tensorboard")
pytest.importorskip("wandb")

REPO = pathlib.Path(__file__).resolve().parents[2]
DOC = REPO / "docs" / "logging.md"


def _block(kind: str) -> str:
    (block,) = re.findall(rf"```{kind}\n(.*?)```", DOC.read_text(), flags=re.S)
    return block


@pytest.mark.slow
def test_the_documented_sweep_logs_to_both_and_reads_back(
    tmp_path, monkeypatch, capsys
):
    command = _block("bash").split("\ntensorboard ")[0].replace("\\\n", " ")
    words = shlex.split(command)
    assert words[0] == "WANDB_MODE=offline" and words[1] == "python"
    script = REPO / words[2]  # experiments/octopus.py, run from the scratch folder
    # No WANDB_* of this process: an in-process wandb.init (another test)
    # leaves its service's address there, which the sweep would join.
    env = {k: v for k, v in os.environ.items() if not k.startswith("WANDB_")}
    env.update(WANDB_MODE="offline", JAX_PLATFORMS="cpu", PYTHONPATH=str(REPO))
    env.setdefault("ACERJAX_JAX_CACHE", str(REPO / ".jax_cache"))
    proc = subprocess.run(
        [sys.executable, str(script), *words[3:]],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        env=env,
        timeout=900,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "curves:  runs/octopus-demo/octopus_curves.csv" in proc.stdout

    monkeypatch.chdir(tmp_path)
    namespace: dict = {"__name__": "docs_logging_md"}
    exec(compile(_block("python"), "docs/logging.md", "exec"), namespace)  # noqa: S102
    lines = capsys.readouterr().out.splitlines()
    rows = namespace["rows"]
    assert len(rows) == 2  # two settings × one seed × one episode
    for r, line in zip(rows, lines, strict=False):
        setting, episode, csv_value, tb_value = line.split()
        assert (setting, episode) == (r["setting"], r["episode"])
        assert np.float32(csv_value) == np.float32(tb_value)  # TensorBoard: float32
    want = {f"{r['setting']}/seed{r['seed']}/return": float(r["return"]) for r in rows}
    assert namespace["returns"] == want  # W&B keeps the CSV's float64
