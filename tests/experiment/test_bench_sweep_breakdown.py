"""experiments/bench_sweep_breakdown.py at toy size: every part is timed and reported.

The timings themselves are the card's business; here the parts must run as
programs of their own on a sweep's batch and add up to a report and a JSON
record. The half-cheetah's flags are parsed (no program compiled) to check
that the paper size reaches the benchmark as the sweep's 50 learners.
"""

import importlib.util
import json
import math
import pathlib
import sys

import pytest

REPO = pathlib.Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO / "tests" / "acer"))
from acer_toy_setup import toy_sweep_spec  # noqa: E402


@pytest.fixture(scope="module")
def bench():
    path = REPO / "experiments" / "bench_sweep_breakdown.py"
    spec = importlib.util.spec_from_file_location("bench_sweep_breakdown", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_every_part_is_timed_on_the_sweeps_batch(bench, tmp_path):
    spec = toy_sweep_spec(env_steps=400, chunk=100)
    result = bench.measure_spec(spec, steps=3, repeats=1)
    ms = result["ms_per_env_step"]
    for part in (*bench.DEVICE_PARTS, "end_to_end", "physics", "host", "checkpoint"):
        assert math.isfinite(ms[part]) and ms[part] > 0, part
    # The derived entries are what they say.
    assert ms["auto_reset"] == pytest.approx(ms["env_with_reset"] - ms["physics"])
    device = sum(ms[p] for p in bench.DEVICE_PARTS)
    assert ms["unaccounted"] == pytest.approx(ms["end_to_end"] - device)
    assert ms["total"] == pytest.approx(
        ms["end_to_end"] + ms["host"] + ms["checkpoint"]
    )
    # A save every 180 s costs less per step than one every 100-step chunk
    # unless a chunk already takes longer than 180 s.
    assert ms["checkpoint"] <= ms["checkpoint_every_chunk"]
    assert result["learners"] == 6 and result["chunk_steps"] == 100
    json.dumps(result)
    text = bench.report(result)
    assert text.count("\n") >= 12 and "replay" in text and "checkpoint" in text


def test_the_paper_half_cheetah_reaches_it_as_50_learners(bench):
    _, spec, _ = bench.load_script("cheetah").parse(
        ["--size", "paper", "--time-scale", "paper", "--backend", "c"]
    )
    assert spec.seeds * (1 + len(spec.constants)) == 50
    assert spec.config.comp_steps == 30 and spec.config.buffer_size == 100_000
