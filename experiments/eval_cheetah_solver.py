"""The policies a half-cheetah sweep learned, scored under two solvers.

Restores the newest checkpoint of a ``cheetah.py`` sweep (the same flags as
the sweep, so that the checkpoint is recognised: ``--out``, ``--ckpt-dir``,
``--size``, ``--chunk-steps``...) and runs each learner's policy for
``--episodes`` episodes twice, with the same reset and action keys: under the
physics it was trained with (the sweep's ``--backend`` and solver flags, e.g.
MJX at (1, 4)) and under MuJoCo's C engine with the model's own solver
settings (``--reference-backend c``, no solver flags: what the cheap solver
approximates). Per setting and over all learners it reports the mean return
under each, and the paired difference (reference − trained-with) with a 95 %
t-interval over learners (n = learners; each learner's episodes averaged
first), with the seconds each evaluation took.

    python experiments/eval_cheetah_solver.py --size paper --time-scale paper \\
        --backend jax --solver-iterations 1 --ls-iterations 4 --chunk-steps 2500 \\
        --out runs/cheetah-paper --ckpt-dir runs/cheetah-paper/ckpt \\
        --episodes 4 --json /tmp/out/solver_eval.json

Actions are the policy's mean (``--stochastic``: samples, as in training).
"""

from __future__ import annotations

import argparse
import datetime
import importlib.util
import json
import pathlib
import time

import numpy as np

EXPERIMENTS = pathlib.Path(__file__).resolve().parent


def load_cheetah():
    """``experiments/cheetah.py`` as a module (its ``SCRIPT`` and ``make_env``)."""
    path = EXPERIMENTS / "cheetah.py"
    spec = importlib.util.spec_from_file_location("cheetah_script", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def paired_summary(reference: np.ndarray, trained: np.ndarray) -> dict:
    """Means and the paired difference ``reference − trained`` over learners.

    Args:
      reference, trained: ``[n]`` per-learner mean returns.

    Returns:
      ``n``, the two means, the mean difference, its standard error and a
      95 % Student-t interval (``None`` for n < 2).
    """
    from scipy import stats

    reference, trained = np.asarray(reference, float), np.asarray(trained, float)
    d = reference - trained
    n = int(d.size)
    out = {
        "n": n,
        "reference_mean": float(reference.mean()),
        "trained_with_mean": float(trained.mean()),
        "difference_mean": float(d.mean()),
        "difference_se": None,
        "difference_ci95": None,
    }
    if n >= 2:
        se = float(d.std(ddof=1) / np.sqrt(n))
        half = float(stats.t.ppf(0.975, n - 1)) * se
        out["difference_se"] = se
        out["difference_ci95"] = [
            out["difference_mean"] - half,
            out["difference_mean"] + half,
        ]
    return out


def make_rollout(env, learner, episodes: int, stochastic: bool):
    """``jit(f)(actor_params [B], acting_opt [B], hparams [B], key) -> returns``.

    ``returns``: ``[B, episodes]`` undiscounted returns of one episode each
    (``env.default_params.max_steps`` steps, no auto-reset); ``diverged``:
    ``[B, episodes]`` whether the physics blew up.
    """
    import jax
    import jax.numpy as jnp

    from acerjax.acer.config import canonicalize_hparams

    params = env.default_params
    policy, nets, rule = learner.policy, learner.networks, learner.config.step_rule
    steps = int(params.max_steps)

    def episode(actor_params, actor_opt, hparams, key):
        hparams = canonicalize_hparams(hparams)
        acting = rule.acting_params(actor_params, actor_opt)
        key_reset, key_run = jax.random.split(key)
        obs, state = env.reset(key_reset, params)

        def step(carry, t):
            obs, state, ret, diverged = carry
            key_act, key_env = jax.random.split(jax.random.fold_in(key_run, t))
            mu = nets.actor_apply(acting, obs)
            action = policy.sample(key_act, mu, hparams)[0] if stochastic else mu
            obs, state, reward, _, _, info = env.step(
                key_env, state, policy.env_action(action), params
            )
            return (obs, state, ret + reward, diverged | info["diverged"]), None

        init = (obs, state, jnp.float32(0.0), jnp.bool_(False))
        (_, _, ret, diverged), _ = jax.lax.scan(
            step, init, jnp.arange(steps, dtype=jnp.int32)
        )
        return ret, diverged

    def run(actor_params, actor_opt, hparams, key):
        num = jax.tree.leaves(hparams)[0].shape[0]
        # Learner i, episode e: the same key under either physics.
        keys = jax.vmap(
            lambda i: jax.random.split(jax.random.fold_in(key, i), episodes)
        )(jnp.arange(num))
        per_episode = jax.vmap(episode, in_axes=(None, None, None, 0))
        return jax.vmap(per_episode)(actor_params, actor_opt, hparams, keys)

    return jax.jit(run), steps


def restore_actors(spec, ckpt_dir: pathlib.Path):
    """``(batch, chunk, state)``: the newest checkpoint's learner states."""
    import jax

    from acerjax.experiment.checkpoint import CheckpointStore
    from acerjax.experiment.sweep import (
        build_batch,
        checkpoint_config,
        compile_programs,
    )

    batch = build_batch(spec, None)
    init_fn, chunk_fn, _ = compile_programs(spec, batch)
    with CheckpointStore(ckpt_dir) as store:
        chunk = store.latest()
        if chunk is None:
            raise SystemExit(f"eval_cheetah_solver: no checkpoint in {ckpt_dir}")
        carry = jax.tree.map(
            lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype), jax.eval_shape(init_fn)
        )
        like = {"carry": carry, "metrics": jax.eval_shape(chunk_fn, carry)[1]}
        saved = store.restore(
            chunk, like, config=checkpoint_config(spec, batch), sharding=batch.sharding
        )
    return batch, chunk, saved["carry"]


def evaluate(args, sweep_argv: list[str]) -> dict:
    import jax

    from acerjax.experiment.sharding import unpad

    cheetah = load_cheetah()
    sweep_args, spec, out = cheetah.SCRIPT.parse(sweep_argv)
    ckpt = pathlib.Path(sweep_args.ckpt_dir or out / "checkpoints" / spec.name)
    batch, chunk, state = restore_actors(spec, ckpt)
    time_scale = sweep_args.time_scale or cheetah.SIZES[sweep_args.size]["time_scale"]
    trained_env = spec.config.env
    from acerjax.envs.cheetah import HalfCheetah

    reference_env = HalfCheetah.from_time_scale(
        time_scale, backend=args.reference_backend
    )
    key = jax.random.key(args.seed)
    inputs = (state.agent.actor_params, state.agent.actor_opt, batch.hparams, key)
    result = {}
    for name, env in (("reference", reference_env), ("trained_with", trained_env)):
        rollout, steps = make_rollout(
            env, batch.learner, args.episodes, args.stochastic
        )
        compiled = rollout.lower(*inputs).compile()
        start = time.perf_counter()
        returns, diverged = jax.block_until_ready(compiled(*inputs))
        seconds = time.perf_counter() - start
        result[name] = {
            "backend": env.backend,
            "solver": [env.solver_iterations, env.ls_iterations],
            "returns": unpad(np.asarray(returns), batch.num),
            "diverged": unpad(np.asarray(diverged), batch.num),
            "seconds": seconds,
            "ms_per_step": 1e3 * seconds / steps,
        }
    ref, got = result["reference"], result["trained_with"]
    names = np.asarray(batch.names)
    fault = unpad(np.asarray(state.fault.flag), batch.num)
    ref_mean, got_mean = ref["returns"].mean(axis=1), got["returns"].mean(axis=1)
    per_setting = {
        setting: paired_summary(ref_mean[names == setting], got_mean[names == setting])
        for setting in dict.fromkeys(batch.names)
    }
    device = jax.devices()[0]
    return {
        "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="minutes"),
        "device": str(getattr(device, "device_kind", device.platform)),
        "sweep_flags": sweep_argv,
        "checkpoint": str(ckpt),
        "chunk": chunk,
        "env_steps_per_learner": int(np.max(unpad(np.asarray(state.steps), batch.num))),
        "episodes_per_learner": args.episodes,
        "episode_steps": steps,
        "actions": "sampled" if args.stochastic else "mean",
        "faulted_learners": names[fault].tolist(),
        "engines": {
            k: {f: v[f] for f in ("backend", "solver", "seconds", "ms_per_step")}
            for k, v in result.items()
        },
        "diverged_episodes": {k: int(v["diverged"].sum()) for k, v in result.items()},
        "all": paired_summary(ref_mean, got_mean),
        "per_setting": per_setting,
        "returns": {
            "names": names.tolist(),
            "reference": ref["returns"].tolist(),
            "trained_with": got["returns"].tolist(),
        },
    }


def report(result: dict) -> str:
    e = result["engines"]
    lines = [
        f"{result['checkpoint']} chunk {result['chunk']} "
        f"({result['env_steps_per_learner']} env steps per learner), "
        f"{result['episodes_per_learner']} episodes × {result['episode_steps']} "
        f"steps per learner, {result['actions']} actions, {result['device']}",
        f"reference:    {e['reference']['backend']} solver {e['reference']['solver']}, "
        f"{e['reference']['ms_per_step']:.2f} ms per step of the batch",
        f"trained with: {e['trained_with']['backend']} solver "
        f"{e['trained_with']['solver']}, {e['trained_with']['ms_per_step']:.2f} ms",
        f"diverged episodes: {result['diverged_episodes']}",
        "",
        "| setting | n | return (reference) | return (trained with) | "
        "difference | 95 % CI |",
        "|---|---:|---:|---:|---:|---|",
    ]
    for setting, s in {**result["per_setting"], "all": result["all"]}.items():
        ci = s["difference_ci95"]
        ci = "n < 2" if ci is None else f"[{ci[0]:.1f}, {ci[1]:.1f}]"
        lines.append(
            f"| {setting} | {s['n']} | {s['reference_mean']:.1f} | "
            f"{s['trained_with_mean']:.1f} | {s['difference_mean']:+.1f} | {ci} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(
        description=__doc__.splitlines()[0],
        epilog="Other flags go to cheetah.py: give the sweep's own.",
    )
    p.add_argument("--episodes", type=int, default=4, help="episodes per learner")
    p.add_argument("--stochastic", action="store_true", help="sample the actions")
    p.add_argument("--reference-backend", choices=("c", "jax"), default="c")
    p.add_argument("--seed", type=int, default=0, help="reset and action keys")
    p.add_argument("--json", default=None, help="where to write the result")
    args, sweep_argv = p.parse_known_args(argv)
    if args.episodes < 1:
        p.error("--episodes must be >= 1")
    result = evaluate(args, sweep_argv)
    print(report(result), flush=True)
    if args.json:
        path = pathlib.Path(args.json)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(result, indent=1))
    return result


if __name__ == "__main__":
    main()
