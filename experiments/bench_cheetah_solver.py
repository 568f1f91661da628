"""Speed and physics fidelity of the MJX half-cheetah per constraint-solver setting.

For each solver setting (``opt.iterations``, ``opt.ls_iterations``):

* **speed**: time per batched env step at several batch sizes, ``T`` steps run
  by ``lax.scan`` inside one ``jit`` (compile time reported apart);
* **fidelity** against the default solver (4 iterations, 50 line-search
  steps) on the same random action sequences from the same initial states:
  the free-running episode (return, forward speed, how soon the observation
  drifts away from the default's) and the one-step error (the setting's step
  taken from the default trajectory's states, so chaos cannot amplify it).

The half-cheetah under random actions is chaotic, so free-running trajectories
of *any* two programs drift apart eventually; the row ``default+noise`` (the
default solver, actions perturbed by ``--noise``) shows that floor.

Usage (CPU, short)::

    python experiments/bench_cheetah_solver.py --steps 20 --episodes 4

GPU: the same command without flags (200-step timing, 16 episodes of 1000).
"""

from __future__ import annotations

import argparse
import datetime
import json
import platform
import time

import jax
import jax.numpy as jnp
import numpy as np

from acerjax.envs.cheetah import HalfCheetah

DEFAULT = "default"
DRIFT_THRESHOLD = 0.1  # max |obs - obs_default| counted as "diverged"


def parse_setting(text: str) -> tuple[int | None, int | None]:
    """``"default"`` -> (None, None); ``"1,4"`` -> (1, 4)."""
    if text == DEFAULT:
        return None, None
    iterations, ls = text.split(",")
    return int(iterations), int(ls)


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
    """Compile time and best-of-``repeats`` seconds per batched step."""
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
    return {"compile_s": compile_s, "step_ms": 1e3 * best / steps}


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


def run_speed(envs: dict[str, HalfCheetah], args: argparse.Namespace) -> dict:
    """Time every setting at every batch size; print one row per setting."""
    print("\nspeed: ms per batched env step (compile s)")
    print(
        f"{'setting':>10} {'iter':>4} {'ls':>3} "
        + " ".join(f"{'B=' + str(b):>16}" for b in args.batches)
    )
    results = {}
    for name, env in envs.items():
        row = {b: time_setting(env, b, args.steps, args.repeats) for b in args.batches}
        results[name] = row
        cells = " ".join(
            f"{r['step_ms']:8.3f} ({r['compile_s']:4.0f}s)" for r in row.values()
        )
        it, ls = env.solver_iterations, env.ls_iterations
        print(f"{name:>10} {it:>4} {ls:>3} {cells}", flush=True)
    return results


def run_fidelity(envs: dict[str, HalfCheetah], args: argparse.Namespace) -> dict:
    """Compare every non-default setting (and a noisy default) with the default."""
    ref = HalfCheetah()
    key_reset, key_act, key_noise = jax.random.split(jax.random.key(1), 3)
    keys = jax.random.split(key_reset, args.episodes)
    shape = (args.episode, args.episodes, 6)
    actions = jax.random.uniform(key_act, shape, minval=-1.0, maxval=1.0)
    noisy = actions + args.noise * jax.random.normal(key_noise, shape)
    rows = {n: (e, actions) for n, e in envs.items() if n != DEFAULT}
    rows["default+noise"] = (ref, noisy)
    print(
        f"\nfidelity vs default: {args.episodes} episodes x {args.episode} "
        "steps of uniform random actions (means over episodes)"
    )
    cols = ("blown", "return", "std", "|dR|", "speed", "std", "|dv|", "drift@")
    cols += ("1-step",)
    print(f"{'setting':>14} " + " ".join(f"{c:>9}" for c in cols))
    results = {}
    for name, (env, alt) in rows.items():
        r = summarise_fidelity(make_fidelity(env, ref)(keys, actions, alt))
        if not results:  # the reference's own episodes, once
            results[DEFAULT] = {
                k: r["ref_" + k] for k in ("return", "return_std", "speed", "speed_std")
            }
            print(
                f"{DEFAULT:>14} {0:9d} {r['ref_return']:9.2f} "
                f"{r['ref_return_std']:9.2f} {'':>9} {r['ref_speed']:9.3f} "
                f"{r['ref_speed_std']:9.3f}"
            )
        results[name] = r
        print(
            f"{name:>14} {r['diverged_episodes']:9d} "
            f"{r['return']:9.2f} {r['return_std']:9.2f} "
            f"{r['abs_return_diff']:9.2f} {r['speed']:9.3f} {r['speed_std']:9.3f} "
            f"{r['abs_speed_diff']:9.3f} {r['drift_step_median']:9.0f} "
            f"{r['one_step_rel']:9.2e}",
            flush=True,
        )
    legend = (
        "blown: episodes whose physics blew up (info['diverged']), left out below;",
        "std: over episodes; |dR|: mean |return - default's|;",
        "speed: mean forward velocity (m/s); |dv|: mean |v - v_default| per step;",
        f"drift@: median first step with max|obs - obs_default| > {DRIFT_THRESHOLD};",
        "1-step: mean one-step error from the default's states / mean obs change.",
    )
    print("\n".join(legend))
    return results


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--settings", nargs="+", default=[DEFAULT, "1,4", "2,6", "4,8"])
    parser.add_argument(
        "--batches", nargs="*", type=int, default=[1, 10, 100], help="none: no timing"
    )
    parser.add_argument("--steps", type=int, default=200, help="timed scan length")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--episode", type=int, default=1000, help="fidelity length")
    parser.add_argument("--episodes", type=int, default=16, help="0: no fidelity")
    parser.add_argument("--noise", type=float, default=1e-4, help="action noise")
    parser.add_argument("--cache", default=".jax_cache", help="'' disables")
    parser.add_argument("--json", default=None, help="write results here")
    args = parser.parse_args()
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
        "args": vars(args),
    }
    print(json.dumps(header))
    envs = {s: HalfCheetah(*parse_setting(s)) for s in args.settings}
    results = {"header": header, "speed": {}, "fidelity": {}}
    if args.batches:
        results["speed"] = run_speed(envs, args)
    if args.episodes > 0:
        results["fidelity"] = run_fidelity(envs, args)

    if args.json:
        with open(args.json, "w") as f:
            json.dump(results, f, indent=1, default=str)


if __name__ == "__main__":
    main()
