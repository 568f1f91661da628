"""brax PPO/SAC on our half-cheetah: shim, hyperparameters, results, script.

The end-to-end tests run ``experiments/peers_cheetah.py --size tiny`` (a few
hundred environment steps, tiny networks) on the real environment, with the
solver settings of our sweep (on the CPU: MuJoCo's C engine); most of their
time is XLA compilation of brax's training programs.
"""

from __future__ import annotations

import csv
import importlib.util
import json
import math
import os
import pathlib
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from acerjax.peers import (
    CSV_COLUMNS,
    PUBLISHED,
    TINY,
    BudgetReached,
    EvalPoint,
    EvalRecorder,
    brax_cheetah,
    device_put_replicated,
    env_settings,
    install_device_put_replicated,
    merge_curves_csv,
    merge_summary,
    peer_hyperparameters,
    plot_peer_curves,
    read_ours,
    read_peer_curves,
    save_figure,
)

ROOT = pathlib.Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "experiments" / "peers_cheetah.py"


# --- the device_put_replicated shim ---------------------------------------


def test_shim_gives_what_brax_reads_back():
    tree = {"w": jnp.arange(6.0).reshape(2, 3), "n": 7}
    out = device_put_replicated(tree, jax.local_devices()[:1])
    assert out["w"].shape == (1, 2, 3) and out["n"].shape == (1,)
    # brax's _unpmap: x.addressable_shards[0].data.squeeze(0)
    back = jax.tree.map(lambda x: x.addressable_shards[0].data.squeeze(0), out)
    np.testing.assert_array_equal(back["w"], tree["w"])
    assert int(back["n"]) == 7
    # and pmap (brax's training_epoch) takes it as per-device input.
    doubled = jax.pmap(lambda t: jax.tree.map(lambda x: 2 * x, t))(out)
    np.testing.assert_array_equal(doubled["w"][0], 2 * tree["w"])
    with pytest.raises(ValueError):
        device_put_replicated(tree, [])


def test_shim_installs_only_where_jax_lacks_the_function(monkeypatch):
    install_device_put_replicated()
    assert callable(jax.device_put_replicated)
    assert install_device_put_replicated() is False  # idempotent

    def theirs(x, devices):
        return x

    monkeypatch.setattr(jax, "device_put_replicated", theirs, raising=False)
    assert install_device_put_replicated() is False
    assert jax.device_put_replicated is theirs


# --- hyperparameters ---------------------------------------------------------


def test_published_hyperparameters_are_the_colabs():
    # Copied by hand from brax notebooks/training.ipynb, train_fn['halfcheetah']
    # (ppo.train) and train_fn['hopper'] (sac.train).
    ppo = peer_hyperparameters("ppo")
    assert {k: ppo[k] for k in PUBLISHED["ppo"]} == dict(
        num_timesteps=50_000_000,
        num_evals=20,
        reward_scaling=1,
        episode_length=1000,
        normalize_observations=True,
        action_repeat=1,
        unroll_length=20,
        num_minibatches=32,
        num_updates_per_batch=8,
        discounting=0.95,
        learning_rate=3e-4,
        entropy_cost=1e-3,
        num_envs=2048,
        batch_size=512,
        seed=3,
    )
    sac = peer_hyperparameters("sac")
    assert (sac["reward_scaling"], sac["discounting"], sac["learning_rate"]) == (
        30,
        0.997,
        6e-4,
    )
    assert (sac["num_envs"], sac["batch_size"], sac["grad_updates_per_step"]) == (
        128,
        512,
        64,
    )
    assert (sac["max_replay_size"], sac["min_replay_size"]) == (1048576, 8192)
    # brax's network defaults, recorded explicitly.
    assert ppo["policy_hidden_layer_sizes"] == (32,) * 4
    assert ppo["value_hidden_layer_sizes"] == (256,) * 5
    assert sac["hidden_layer_sizes"] == (256, 256)
    # brax's PPO asserts batch_size * num_minibatches % num_envs == 0.
    for size in ("published", "tiny"):
        hp = peer_hyperparameters("ppo", size=size)
        assert hp["batch_size"] * hp["num_minibatches"] % hp["num_envs"] == 0


def test_overrides_and_their_errors():
    hp = peer_hyperparameters(
        "sac", size="tiny", overrides={"num_timesteps": 999, "hidden_layer_sizes": [4]}
    )
    assert hp["num_timesteps"] == 999 and hp["hidden_layer_sizes"] == (4,)
    assert hp["reward_scaling"] == 30  # tiny shrinks sizes, not the learning setup
    assert set(TINY["sac"]) <= set(hp)
    with pytest.raises(ValueError, match="num_minibatches"):
        peer_hyperparameters("sac", overrides={"num_minibatches": 4})  # a PPO key
    with pytest.raises(ValueError, match="progress_fn"):
        peer_hyperparameters("ppo", overrides={"progress_fn": print})
    with pytest.raises(ValueError):
        peer_hyperparameters("td3")


# --- the evaluation recorder and its time budget -----------------------------


def test_recorder_records_points_and_stops_at_the_budget():
    ticks = iter([100.0, 101.5, 104.0, 111.0])
    seen = []
    rec = EvalRecorder(
        time_budget_s=10.0,
        clock=lambda: next(ticks),
        on_point=lambda pts: seen.append(len(pts)),
    )
    rec.start()
    rec(0, {"eval/episode_reward": -3.0, "eval/episode_reward_std": 1.0})
    rec(
        640,
        {
            "eval/episode_reward": 12.5,
            "eval/episode_reward_std": 2.0,
            "training/walltime": 2.0,
            "eval/walltime": 0.5,
            "training/sps": 320.0,
        },
    )
    with pytest.raises(BudgetReached):
        rec(1280, {"eval/episode_reward": 20.0})
    assert [p.env_steps for p in rec.points] == [0, 640, 1280]
    assert [p.wall_clock_s for p in rec.points] == [1.5, 4.0, 11.0]
    assert rec.points[1].training_sps == 320.0
    assert math.isnan(rec.points[0].train_walltime_s)  # no training yet
    assert math.isnan(rec.points[2].eval_return_std)  # missing metric -> NaN
    assert seen == [1, 2, 3]


def test_recorder_needs_start():
    with pytest.raises(RuntimeError):
        EvalRecorder()(0, {})


# --- results files and the figure --------------------------------------------


def _point(steps, ret):
    return EvalPoint(steps, 1.0 + steps / 100, ret, 1.0, math.nan, 0.1, math.nan)


def _write_ours(path):
    # Two seeds, three 1000-step episodes, as experiments/cheetah.py writes them.
    cols = ["chunk", "setting", "seed", "episode", "return", "length", "success"]
    cols += ["actor_step_size", "critic_step_size"]
    returns = {0: [-10.0, 0.0, 10.0], 1: [-30.0, -20.0, 30.0]}
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(cols)
        for seed, rs in returns.items():
            for ep, r in enumerate(rs):
                w.writerow([0, "fixed_point", seed, ep, r, 1000, False, 1e-5, 1e-3])
                w.writerow([0, "const_1e-05", seed, ep, 999.0, 1000, False, 1, 1])


def test_curves_csv_merges_per_method_and_seed(tmp_path):
    path = tmp_path / "curves.csv"
    merge_curves_csv(path, "ppo", 3, [_point(0, -1.0), _point(500, 4.0)])
    merge_curves_csv(path, "sac", 1, [_point(0, -2.0)])
    merge_curves_csv(path, "ppo", 3, [_point(0, -1.0), _point(900, 9.0)])  # rerun
    rows = read_peer_curves(path)
    assert tuple(rows[0]) == CSV_COLUMNS
    assert [(r["method"], r["env_steps"]) for r in rows] == [
        ("sac", 0),
        ("ppo", 0),
        ("ppo", 900),
    ]
    assert rows[-1]["eval_return"] == 9.0 and math.isnan(rows[-1]["training_sps"])


def test_summary_json_keeps_other_runs(tmp_path):
    path = tmp_path / "s.json"
    merge_summary(path, {"method": "ppo", "seed": 3, "status": "started"})
    merge_summary(path, {"method": "sac", "seed": 1, "status": "finished"})
    merge_summary(path, {"method": "ppo", "seed": 3, "status": "finished"})
    runs = json.loads(path.read_text())["runs"]
    assert runs == {
        "ppo-seed3": {"method": "ppo", "seed": 3, "status": "finished"},
        "sac-seed1": {"method": "sac", "seed": 1, "status": "finished"},
    }


def test_ours_and_the_figure(tmp_path):
    ours_path = tmp_path / "cheetah_curves.csv"
    _write_ours(ours_path)
    ours = read_ours(ours_path)
    np.testing.assert_array_equal(ours["env_steps"], [1000, 2000, 3000])
    # Mean of the two seeds' returns, by hand: (-10-30)/2, (0-20)/2, (10+30)/2.
    np.testing.assert_allclose(ours["return_mean"], [-20.0, -10.0, 20.0])
    assert ours["seeds"] == 2
    assert read_ours(tmp_path / "missing.csv") is None
    assert read_ours(ours_path, setting="nope") is None

    curves = tmp_path / "c.csv"
    merge_curves_csv(curves, "ppo", 3, [_point(0, -1.0), _point(5000, 40.0)])
    merge_curves_csv(curves, "sac", 1, [_point(0, -2.0), _point(3000, 70.0)])
    fig = plot_peer_curves(read_peer_curves(curves), ours, title="t")
    steps_ax, wall_ax = fig.axes
    labels = [line.get_label() for line in steps_ax.get_lines()]
    assert len(labels) == 3 and labels[-1].startswith("ours, fixed point")
    assert len(wall_ax.get_lines()) == 2  # ours has no wall clock
    # log x axes: brax's step-0 evaluation cannot be drawn; linear axes keep it.
    np.testing.assert_array_equal(steps_ax.get_lines()[0].get_xdata(), [5000])
    linear = plot_peer_curves(read_peer_curves(curves), log_x=False).axes[0]
    np.testing.assert_array_equal(linear.get_lines()[0].get_xdata(), [0, 5000])
    png = save_figure(fig, tmp_path / "fig" / "p.png")
    assert png.read_bytes()[:4] == b"\x89PNG"


# --- the environment ---------------------------------------------------------


def test_brax_env_has_our_solver_settings():
    env = brax_cheetah(solver_iterations=4, ls_iterations=8)
    s = env_settings(env)
    assert (s["solver_iterations"], s["ls_iterations"]) == (4, 8)
    assert (s["backend"], s["observation_size"], s["action_size"]) == ("c", 17, 6)
    assert s["dt"] == pytest.approx(0.05) and s["frame_skip"] == 5
    other = brax_cheetah(solver_iterations=2, ls_iterations=3, time_scale="paper")
    opt = other.cheetah.mj_model.opt
    assert (opt.iterations, opt.ls_iterations) == (2, 3)
    assert env_settings(other)["dt"] == pytest.approx(0.02)


def test_brax_env_steps_our_cheetah():
    """brax's interface over our env: same obs and reward, brax's metrics."""
    env = brax_cheetah(time_scale="paper")
    cheetah, params = env.cheetah, env.cheetah.default_params
    key = jax.random.PRNGKey(3)  # brax's trainers hand raw keys
    state = env.reset(key)
    obs, ours = cheetah.reset(key, params)
    np.testing.assert_array_equal(state.obs, obs)
    action = jnp.linspace(-1.0, 1.0, 6)
    nxt = env.step(state, action)
    obs, ours, reward, *_, info = cheetah.step(key, ours, action, params)
    np.testing.assert_array_equal(nxt.obs, obs)
    np.testing.assert_array_equal(nxt.reward, reward)
    assert float(nxt.done) == 0.0
    assert float(nxt.metrics["reward_run"]) == float(info["forward_reward"])
    assert float(nxt.metrics["reward_ctrl"]) == -float(info["ctrl_cost"])
    assert not np.allclose(nxt.obs, state.obs)


# --- the script, end to end, on the real environment --------------------------

# Less XLA optimisation for the toy runs: 105 instead of 175 CPU-seconds for the
# PPO run on a cold compilation cache (this project's shared 2-core CPU machine,
# 2026-12-14). It changes float rounding, so the returns differ from a default
# build's; nothing here compares them to a reference value.
_FAST_COMPILE = (
    "--xla_backend_optimization_level=0 --xla_llvm_disable_expensive_passes=true"
)


def _run_script(args: list[str], cwd: pathlib.Path) -> None:
    """``python experiments/peers_cheetah.py ARGS`` in a fresh process.

    A subprocess, because XLA_FLAGS are read once per process; it shares this
    session's persistent compilation cache (tests/conftest.py).
    """
    env = dict(os.environ)
    env["XLA_FLAGS"] = f"{env.get('XLA_FLAGS', '')} {_FAST_COMPILE}".strip()
    env["JAX_PLATFORMS"] = "cpu"
    cache = jax.config.jax_compilation_cache_dir
    if cache:
        env["JAX_COMPILATION_CACHE_DIR"] = str(cache)
        env["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0.2"
        env["JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES"] = "0"
    result = subprocess.run(
        [sys.executable, str(SCRIPT), *args],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=1200,
    )
    assert result.returncode == 0, result.stdout[-4000:] + result.stderr[-4000:]


def _load_script():
    spec = importlib.util.spec_from_file_location("peers_cheetah", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.slow
@pytest.mark.parametrize("method", ["ppo", "sac"])
def test_script_tiny_run_end_to_end(method, tmp_path):
    # One evaluation (num_evals=1: brax skips its step-0 evaluation) of
    # 100-step episodes: each jitted program containing the batched MJX step
    # is compiled once, which is most of this test's time.
    script = _load_script()
    ours_path = tmp_path / "ours.csv"
    _write_ours(ours_path)
    out = tmp_path / "out"
    argv = ["--size", "tiny", "--method", method, "--out", str(out)]
    argv += ["--num-evals", "1", "--set", "episode_length=100"]
    _run_script([*argv, "--ours", str(ours_path)], cwd=tmp_path)

    rows = read_peer_curves(out / script.CSV_NAME)
    seed = PUBLISHED[method]["seed"]
    assert [(r["method"], r["seed"]) for r in rows] == [(method, seed)]
    (row,) = rows
    assert row["env_steps"] >= TINY[method]["num_timesteps"]
    assert row["wall_clock_s"] > row["train_walltime_s"] > 0
    assert row["training_sps"] > 0 and row["eval_walltime_s"] > 0
    # 100-step episodes of a barely trained policy: finite, and bounded by the
    # control cost (|a| <= 1: >= -0.6 per step) and a few m/s of speed.
    assert np.isfinite(row["eval_return"]) and abs(row["eval_return"]) < 500
    assert np.isfinite(row["eval_return_std"]) and row["eval_return_std"] >= 0

    run = json.loads((out / script.JSON_NAME).read_text())["runs"][
        f"{method}-seed{seed}"
    ]
    assert run["status"] == "finished" and run["evaluations"] == 1
    assert run["final_env_steps"] == row["env_steps"]
    assert (run["env"]["solver_iterations"], run["env"]["ls_iterations"]) == (4, 8)
    hp = run["hyperparameters"]
    assert hp["num_envs"] == TINY[method]["num_envs"] and hp["episode_length"] == 100
    assert hp["reward_scaling"] == PUBLISHED[method]["reward_scaling"]
    assert run["device"].startswith("cpu") and run["versions"]["brax"] == "0.14.2"
    # jax >= 0.10 has no device_put_replicated of its own.
    jax_minor = tuple(int(v) for v in jax.__version__.split(".")[:2])
    assert run["device_put_replicated_shim"] is (jax_minor >= (0, 10))
    assert (out / script.FIGURE_NAME).read_bytes()[:4] == b"\x89PNG"

    # --plot-only redraws from the files alone (in this process: no jax work).
    (out / script.FIGURE_NAME).unlink()
    script.main(["--plot-only", "--out", str(out), "--ours", str(ours_path)])
    assert (out / script.FIGURE_NAME).exists()
