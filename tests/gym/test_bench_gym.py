"""experiments/bench_gym.py: the documented command's flags, run at a tiny size."""

import importlib.util
import json
import pathlib
import re
import shlex

import pytest

pytest.importorskip("gymnasium")

REPO = pathlib.Path(__file__).resolve().parents[2]
DOC = REPO / "docs" / "gymnasium.md"


def _bench():
    path = REPO / "experiments" / "bench_gym.py"
    spec = importlib.util.spec_from_file_location("bench_gym_script", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_documented_bench_runs_and_writes_its_record(tmp_path):
    blocks = re.findall(r"```bash\n(.*?)```", DOC.read_text(), flags=re.S)
    (command,) = [b for b in blocks if "bench_gym.py" in b]
    words = shlex.split(command.replace("\\\n", " "))
    assert words[:2] == ["python", "experiments/bench_gym.py"]
    argv = words[2:]
    # The documented flags, at a size a test affords.
    argv[argv.index("--steps") + 1] = "3"
    start = argv.index("--num-envs") + 1
    argv[start : argv.index("--device-label")] = ["2"]
    argv[argv.index("--out") + 1] = str(tmp_path / "bench.json")
    result = _bench().main(argv)
    record = json.loads((tmp_path / "bench.json").read_text())
    assert record == result
    assert [(r["wrapper"], r["num_envs"]) for r in record["rows"]] == [
        ("single", 1),
        ("vector", 2),
    ]
    assert all(r["steps_per_s"] > 0 for r in record["rows"])
    assert record["device"] == "2-core CPU (shared with other jobs)"
    # The committed record has the rows the docs' table quotes.
    committed = json.loads(
        (REPO / "docs" / "results" / "gym_cpu" / "bench_gym.json").read_text()
    )
    text = DOC.read_text()
    for r in committed["rows"]:
        assert f"| {r['num_envs']} | {round(r['steps_per_s'])} |" in text


def test_the_sb3_run_the_docs_describe_is_the_committed_one():
    # The PPO run needs PyTorch (not in CI): its committed record is checked
    # against what docs/gymnasium.md says of it.
    record = json.loads(
        (REPO / "docs" / "results" / "gym_cpu" / "sb3_ppo_octopus.json").read_text()
    )
    lengths = [e["length"] for e in record["episodes"]]
    cut = [e for e in record["episodes"] if e["length"] == 500]
    text = " ".join(DOC.read_text().split())
    assert f"{record['timesteps']} steps in {round(record['wall_seconds'])} s" in text
    assert f"finished {len(lengths)} episodes: {len(cut)} cut at 500 steps" in text
    early = sorted(n for n in lengths if n < 500)
    assert (
        f"{len(early)} that terminated earlier (lengths {early[0]} to {early[-1]}"
        in text
    )
    assert all(-500 < e["return"] < -497 for e in cut)  # "returns about −498"
    assert sum(lengths) <= record["timesteps"]
