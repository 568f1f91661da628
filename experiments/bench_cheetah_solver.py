"""Speed and physics fidelity of the half-cheetah per physics backend and solver.

For each physics backend (``jax``: MJX's JAX implementation; ``warp``: MJX's
MuJoCo Warp implementation, GPU only; ``c``: MuJoCo's C engine through
``jax.pure_callback``; ``c_threads``: the same on ``--threads`` threads) and
constraint-solver setting (``opt.iterations``, ``opt.ls_iterations``):

* **speed**: time per batched control step and per MuJoCo step (a control
  step is ``frame_skip`` of them) at several batch sizes, end to end: ``T``
  steps of uniform random actions run by ``lax.scan`` inside one ``jit``
  (compile time reported apart), so on a GPU the C engine's copies to the
  host and back are counted. For the C engine also ``host_step_ms``, its
  host function alone (NumPy in and out), which leaves those copies out;
* **fidelity** against the same backend's default solver (4 iterations, 50
  line-search steps) on the same random action sequences from the same
  initial states: the episode return and reward per step (so blow-ups show),
  how soon the observation drifts away from the default's, and the one-step
  error (the setting's step taken from the default trajectory's states, so
  chaos cannot amplify it).

The half-cheetah under random actions is chaotic, so free-running trajectories
of *any* two programs drift apart eventually; the row ``default+noise`` (the
default solver, actions perturbed by ``--noise``) shows that floor.

Rows are printed and written to ``--json`` as they are measured; rows that
would start after ``--deadline-s`` are skipped (listed in the JSON).

Usage (CPU: MJX against the C engine at the paper's time scale)::

    python experiments/bench_cheetah_solver.py --backends jax c \\
        --settings default 4,8 --batches 1 10 50 --steps 50 --episodes 0

GPU: ``scripts/gpu_cheetah_bench.sh`` (both XLA command-buffer settings);
the C engine on the host's cores against MJX::

    python experiments/bench_cheetah_solver.py --backends c_threads c jax \
        --threads 16 --settings 1,4 default --batches 1 10 50 256 --episodes 0
"""

from __future__ import annotations

import argparse
import datetime
import importlib.util
import json
import os
import platform
import time

import jax
import jax.numpy as jnp
import numpy as np

from acerjax.envs.cheetah import TIME_SCALES, HalfCheetah

DEFAULT = "default"
DRIFT_THRESHOLD = 0.1  # max |obs - obs_default| counted as "diverged"


def parse_setting(text: str) -> tuple[int | None, int | None]:
    """``"default"`` -> (None, None); ``"1,4"`` -> (1, 4)."""
    if text == DEFAULT:
        return None, None
    iterations, ls = text.split(",")
    return int(iterations), int(ls)


def make_env(args: argparse.Namespace, backend: str, setting: str) -> HalfCheetah:
    iterations, ls = parse_setting(setting)
    threads = args.threads if backend == "c_threads" else 1
    return HalfCheetah.from_time_scale(
        args.time_scale,
        solver_iterations=iterations,
        ls_iterations=ls,
        backend="c" if backend == "c_threads" else backend,
        c_threads=threads,
    )


def make_rollout(env: HalfCheetah):
    """``rollout(state [B], actions [T, B, 6]) -> rewards [T, B]``, one jit."""
    params = env.default_params
    step = jax.vmap(env.step, in_axes=(0, 0, 0, None))

    def rollout(keys, state, actions):
        def env_step(state, action):
            # keys are unused by the deterministic step: reuse them each step.
            _, state, reward, *_ = step(keys, state, action, params)
            return state, reward

        return jax.lax.scan(env_step, state, actions)[1]

    return jax.jit(rollout)


def time_setting(env: HalfCheetah, batch: int, steps: int, repeats: int) -> dict:
    """Compile time and best-of-``repeats`` ms per control and MuJoCo step."""
    key_reset, key_act = jax.random.split(jax.random.key(0))
    keys = jax.random.split(key_reset, batch)
    params = jax.tree.map(lambda x: jnp.full((batch,), x), env.default_params)
    _, state = jax.jit(jax.vmap(env.reset))(keys, params)
    actions = jax.random.uniform(key_act, (steps, batch, 6), minval=-1, maxval=1)
    rollout = make_rollout(env)
    t0 = time.perf_counter()
    jax.block_until_ready(rollout(keys, state, actions))
    compile_s = time.perf_counter() - t0
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(rollout(keys, state, actions))
        best = min(best, time.perf_counter() - t0)
    step_ms = 1e3 * best / steps
    row = {
        "compile_s": compile_s,
        "step_ms": step_ms,
        "mujoco_step_ms": step_ms / env.frame_skip,
    }
    if env.c_engine is not None:
        row["host_step_ms"] = time_host_step(env, state, actions, repeats)
    return row


def time_host_step(env: HalfCheetah, state, actions: jax.Array, repeats: int) -> float:
    """Best-of-``repeats`` ms per control step of the C engine's host function.

    The same states and actions as the scan, NumPy in and out: what the
    callback costs without the trip from the device and back.
    """
    engine = env.c_engine
    start = tuple(np.asarray(a) for a in (state.qpos, state.qvel, state.qacc_warmstart))
    ctrls = np.asarray(jnp.clip(actions, -1.0, 1.0))
    engine.host_step(*start, ctrls[0])  # makes the thread pool, if any
    best = np.inf
    for _ in range(repeats):
        qpos, qvel, warm = start
        t0 = time.perf_counter()
        for ctrl in ctrls:
            qpos, qvel, warm, _ = engine.host_step(qpos, qvel, warm, ctrl)
        best = min(best, time.perf_counter() - t0)
    return 1e3 * best / len(ctrls)


def make_fidelity(env: HalfCheetah, ref: HalfCheetah):
    """Per-step comparison of ``env`` (free-running and one-step) with ``ref``.

    Returns ``fidelity(keys [E], actions [T, E, 6], alt_actions [T, E, 6])``
    giving a dict of ``[T, E]`` arrays: rewards and forward speeds of both,
    the free-running drift ``max|obs - obs_ref|``, the one-step error
    ``max|env.step(ref_state) - ref.step(ref_state)|`` and the reference's own
    per-step change ``max|obs_ref(t+1) - obs_ref(t)|`` to scale it.
    """
    params = ref.default_params
    step = jax.vmap(env.step, in_axes=(0, 0, 0, None))
    ref_step = jax.vmap(ref.step, in_axes=(0, 0, 0, None))

    def fidelity(keys, actions, alt_actions):
        # The initial state does not depend on the solver: start both alike.
        ref_obs, ref_state = jax.vmap(ref.reset, in_axes=(0, None))(keys, params)

        def compare_step(carry, inputs):
            ref_obs, ref_state, state = carry
            action, alt_action = inputs
            ref_next_obs, ref_next, ref_r, _, _, ref_info = ref_step(
                keys, ref_state, action, params
            )
            obs, state, r, _, _, info = step(keys, state, alt_action, params)
            one_obs = step(keys, ref_state, alt_action, params)[0]
            out = {
                "ref_reward": ref_r,
                "reward": r,
                "ref_speed": ref_info["forward_reward"],
                "speed": info["forward_reward"],
                "drift": jnp.max(jnp.abs(obs - ref_next_obs), axis=-1),
                "one_step": jnp.max(jnp.abs(one_obs - ref_next_obs), axis=-1),
                "ref_change": jnp.max(jnp.abs(ref_next_obs - ref_obs), axis=-1),
                "diverged": info["diverged"],
            }
            return (ref_next_obs, ref_next, state), out

        init = (ref_obs, ref_state, ref_state)
        return jax.lax.scan(compare_step, init, (actions, alt_actions))[1]

    return jax.jit(fidelity)


def summarise_fidelity(out: dict) -> dict:
    """Episode-level numbers (means over episodes) from ``[T, E]`` arrays.

    Episodes in which the setting's physics blew up (``info["diverged"]``) are
    counted and left out of the other numbers, which they would turn to NaN.
    """
    out = jax.tree.map(np.asarray, out)
    # The reference's own numbers use all episodes (it is the default solver).
    ref_ret_all = out["ref_reward"].sum(0)
    ref_speed_all = out["ref_speed"].mean(0)
    diverged = out["diverged"].any(0)
    n_diverged = int(diverged.sum())
    out = jax.tree.map(lambda x: x[:, ~diverged], out)
    n_steps = out["drift"].shape[0]
    drifted = out["drift"] > DRIFT_THRESHOLD
    first = np.where(drifted.any(0), drifted.argmax(0) + 1, n_steps)
    ret, ref_ret = out["reward"].sum(0), out["ref_reward"].sum(0)
    return {
        "diverged_episodes": n_diverged,
        "return": float(ret.mean()),
        "return_std": float(ret.std()),
        "ref_return": float(ref_ret_all.mean()),
        "ref_return_std": float(ref_ret_all.std()),
        "ref_speed": float(ref_speed_all.mean()),
        "ref_speed_std": float(ref_speed_all.std()),
        "abs_return_diff": float(np.abs(ret - ref_ret).mean()),
        "speed": float(out["speed"].mean()),
        "speed_std": float(out["speed"].mean(0).std()),
        "abs_speed_diff": float(np.abs(out["speed"] - out["ref_speed"]).mean()),
        "drift_step_median": float(np.median(first)),
        "one_step_rel": float(out["one_step"].mean() / out["ref_change"].mean()),
    }


def _row_writer(args: argparse.Namespace, results: dict):
    """Writes the results JSON after every row (a killed run keeps its rows)."""

    def write() -> None:
        if args.json:
            with open(args.json, "w") as f:
                json.dump(results, f, indent=1, default=str)

    return write


def _past_deadline(args: argparse.Namespace, t_start: float) -> bool:
    return args.deadline_s > 0 and time.perf_counter() - t_start > args.deadline_s


def run_speed(args, results, write, t_start) -> None:
    """Time every (backend, setting) at every batch size, row by row."""
    print("\nspeed: ms per MuJoCo step, per control step, C host only (compile s)")
    print(
        f"{'backend':>9} {'setting':>8} {'B':>4} {'MuJoCo':>9} {'control':>9} "
        f"{'host':>9}"
    )
    for backend in args.backends:
        for setting in args.settings:
            env = make_env(args, backend, setting)
            for batch in args.batches:
                name = f"{backend}/{setting}/B={batch}"
                if _past_deadline(args, t_start):
                    results["skipped"].append("speed " + name)
                    continue
                row = time_setting(env, batch, args.steps, args.repeats)
                row |= {"backend": backend, "setting": setting, "batch": batch}
                row |= {
                    "iterations": env.solver_iterations,
                    "ls_iterations": env.ls_iterations,
                    "threads": env.c_engine.threads if env.c_engine else None,
                }
                results["speed"].append(row)
                write()
                host = row.get("host_step_ms")
                print(
                    f"{backend:>9} {setting:>8} {batch:>4} "
                    f"{row['mujoco_step_ms']:9.4f} {row['step_ms']:9.4f} "
                    f"{'' if host is None else f'{host:9.4f}':>9} "
                    f"({row['compile_s']:.0f} s)",
                    flush=True,
                )


def run_fidelity(args, results, write, t_start) -> None:
    """Compare every non-default setting (and a noisy default) with the default."""
    key_reset, key_act, key_noise = jax.random.split(jax.random.key(1), 3)
    keys = jax.random.split(key_reset, args.episodes)
    episode = args.episode or TIME_SCALES[args.time_scale].max_steps
    shape = (episode, args.episodes, 6)
    actions = jax.random.uniform(key_act, shape, minval=-1.0, maxval=1.0)
    noisy = actions + args.noise * jax.random.normal(key_noise, shape)
    print(
        f"\nfidelity vs default: {args.episodes} episodes x {episode} "
        "steps of uniform random actions (means over episodes)"
    )
    cols = ("blown", "return", "std", "|dR|", "r/step", "speed", "|dv|", "drift@")
    cols += ("1-step",)
    print(f"{'backend':>8} {'setting':>14} " + " ".join(f"{c:>9}" for c in cols))
    for backend in args.backends:
        ref = make_env(args, backend, DEFAULT)
        rows = {s: (make_env(args, backend, s), actions) for s in args.settings}
        rows.pop(DEFAULT, None)
        rows["default+noise"] = (ref, noisy)
        for name, (env, alt) in rows.items():
            if _past_deadline(args, t_start):
                results["skipped"].append(f"fidelity {backend}/{name}")
                continue
            r = summarise_fidelity(make_fidelity(env, ref)(keys, actions, alt))
            r |= {"backend": backend, "setting": name, "episode_steps": episode}
            r["reward_per_step"] = r["return"] / episode
            r["ref_reward_per_step"] = r["ref_return"] / episode
            results["fidelity"].append(r)
            write()
            print(
                f"{backend:>8} {name:>14} {r['diverged_episodes']:9d} "
                f"{r['return']:9.2f} {r['return_std']:9.2f} "
                f"{r['abs_return_diff']:9.2f} {r['reward_per_step']:9.3f} "
                f"{r['speed']:9.3f} {r['abs_speed_diff']:9.3f} "
                f"{r['drift_step_median']:9.0f} {r['one_step_rel']:9.2e}  "
                f"(default: return {r['ref_return']:.2f}, "
                f"speed {r['ref_speed']:.3f})",
                flush=True,
            )
    legend = (
        "blown: episodes whose physics blew up (info['diverged']), left out;",
        "std: over episodes; |dR|: mean |return - default's|; r/step: return",
        "per control step; speed: mean forward velocity (m/s); |dv|: mean",
        "|v - v_default| per step; drift@: median first step with max|obs -",
        f"obs_default| > {DRIFT_THRESHOLD}; 1-step: mean one-step error from the",
        "default's states / mean obs change.",
    )
    print("\n".join(legend))


def main(argv: list[str] | None = None) -> dict:
    """Run the benchmark; ``argv`` as on the command line (None: sys.argv)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--time-scale", choices=sorted(TIME_SCALES), default="paper")
    parser.add_argument(
        "--backends",
        nargs="+",
        default=["jax"],
        choices=("jax", "warp", "c", "c_threads"),
        help="warp is dropped (and noted) where warp-lang is not installed",
    )
    parser.add_argument(
        "--threads",
        type=int,
        default=os.cpu_count(),
        help="threads of c_threads (default: this machine's cores)",
    )
    parser.add_argument("--settings", nargs="+", default=[DEFAULT, "4,8", "1,4"])
    parser.add_argument(
        "--batches",
        nargs="*",
        type=int,
        default=[1, 10, 50, 100],
        help="none: no timing",
    )
    parser.add_argument("--steps", type=int, default=200, help="timed scan length")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument(
        "--episode", type=int, default=0, help="fidelity length (0: the time scale's)"
    )
    parser.add_argument("--episodes", type=int, default=16, help="0: no fidelity")
    parser.add_argument("--noise", type=float, default=1e-4, help="action noise")
    parser.add_argument(
        "--deadline-s", type=float, default=0.0, help="skip rows after this (0: none)"
    )
    parser.add_argument("--label", default="", help="free text kept in the JSON")
    parser.add_argument("--cache", default=".jax_cache", help="'' disables")
    parser.add_argument("--json", default=None, help="write results here")
    args = parser.parse_args(argv)
    if args.threads < 1:
        parser.error(f"--threads must be >= 1, got {args.threads}")
    t_start = time.perf_counter()
    if args.cache:
        # Reruns on the same machine then skip MJX's long compiles.
        jax.config.update("jax_compilation_cache_dir", args.cache)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)

    device = jax.devices()[0]
    header = {
        "date": datetime.date.today().isoformat(),
        "jax": jax.__version__,
        "device": f"{device.platform}: {device.device_kind}",
        "host": platform.node(),
        "cpu_count": os.cpu_count(),
        "time_scale": vars(TIME_SCALES[args.time_scale]),
        "args": vars(args),
    }
    results = {"header": header, "speed": [], "fidelity": [], "skipped": []}
    if "warp" in args.backends and importlib.util.find_spec("warp") is None:
        args.backends = [b for b in args.backends if b != "warp"]
        results["skipped"].append("backend warp: warp-lang is not installed")
    print(json.dumps(header))
    write = _row_writer(args, results)
    write()
    if args.batches:
        run_speed(args, results, write, t_start)
    if args.episodes > 0:
        run_fidelity(args, results, write, t_start)
    if results["skipped"]:
        print("skipped:", "; ".join(results["skipped"]))
    write()
    return results


if __name__ == "__main__":
    main()
