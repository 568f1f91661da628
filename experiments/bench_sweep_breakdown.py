"""Where a sweep's environment step goes: each part as its own jitted program.

Builds the learner batch of a sweep script (``cheetah`` or ``octopus``, with
that script's own flags: ``--size paper --time-scale paper`` is the paper's
half-cheetah sweep, 50 learners), runs the sweep's own chunk program for
``--steps`` steps (the end-to-end time, and a database to replay from), then
times on that same batch, each as a separately jitted ``vmap``ped ``lax.scan``
of ``--steps`` steps:

* ``physics``: the environment's step alone (MJX or the C engine, at the
  script's solver flags), replaying actions the policy drew;
* ``env_with_reset``: the same through the learner's auto-reset wrapper
  (``auto_reset = env_with_reset - physics``);
* ``acting``: the step key, the actor's forward pass and the policy's sample;
* ``database``: registering one tuple per step;
* ``replay``: the replay loop alone (``comp_steps`` replay steps, all active);
* ``bookkeeping``: step-sizes, the episode table, the fault tests and the
  commit select of the learner state;

and, on the host, per chunk of the script's ``--chunk-steps``: ``host`` (the
metrics' host copy and the CSV rows, as the sweep does them) and
``checkpoint`` (one orbax save of the whole carry, amortised over the
wall-clock cadence ``--checkpoint-every-s`` at the end-to-end speed).
``unaccounted = end_to_end - (env_with_reset + acting + database + replay +
bookkeeping)``: what fusing the parts into one program saves or costs.

    python experiments/bench_sweep_breakdown.py cheetah --size paper \\
        --time-scale paper --backend jax --solver-iterations 1 --ls-iterations 4 \\
        --steps 200 --json /tmp/out/breakdown.json          # on a GPU
    python experiments/bench_sweep_breakdown.py octopus --size paper --steps 200
    python experiments/bench_sweep_breakdown.py cheetah --seeds 1 --constants 1e-5 \\
        --comp-steps 1 --buffer-size 64 --backend c --steps 4 --repeats 1  # CPU smoke

Prints ms per environment step (all learners together) and writes them with
the device, date and flags to ``--json``.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import importlib.util
import json
import pathlib
import tempfile
import time

EXPERIMENTS = pathlib.Path(__file__).resolve().parent
SWEEPS = ("cheetah", "octopus")
# The device programs whose sum is compared with the end-to-end step.
DEVICE_PARTS = ("env_with_reset", "acting", "database", "replay", "bookkeeping")


def load_script(name: str):
    """The ``SweepScript`` of ``experiments/{name}.py``."""
    spec = importlib.util.spec_from_file_location(
        f"{name}_script", EXPERIMENTS / f"{name}.py"
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.SCRIPT


def best_seconds(fn, args, repeats: int) -> tuple[float, float]:
    """``(compile + first call, best of repeats)`` seconds of ``fn(*args)``."""
    import jax

    start = time.perf_counter()
    jax.block_until_ready(fn(*args))
    first = time.perf_counter() - start
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(fn(*args))
        best = min(best, time.perf_counter() - start)
    return first, best


def part_programs(learner, steps: int):
    """``{part: jit(vmap(f))}``, each ``f`` a ``steps``-long scan of one part.

    Every program reads one learner's state (and per-step inputs ``xs`` made
    by :func:`step_inputs`) and returns a carry that depends on every step,
    so XLA can neither drop nor hoist the part out of the loop.
    """
    import jax
    import jax.numpy as jnp
    from optax.tree_utils import tree_where

    from acerjax.acer.config import canonicalize_hparams
    from acerjax.acer.episodes import record_step
    from acerjax.acer.faults import all_finite, update_faults
    from acerjax.acer.replay import buffer_add
    from acerjax.envs.wrappers import LEARNER_AXIS

    cfg, policy, nets = learner.config, learner.policy, learner.networks
    rule = cfg.step_rule
    raw_env = learner.env.env

    def scan(body, carry, xs):
        return jax.lax.scan(body, carry, xs, length=steps)[0]

    def physics(state, hparams, xs):
        def body(env_state, x):
            _, env_state, reward, *_ = raw_env.step(
                x["key"], env_state, x["env_action"], state.env_params
            )
            return env_state, None

        return scan(body, state.env_state.env_state, xs)

    def env_with_reset(state, hparams, xs):
        def body(env_state, x):
            _, env_state, *_ = learner.env.step(
                x["key"], env_state, x["env_action"], state.env_params
            )
            return env_state, None

        return scan(body, state.env_state, xs)

    def acting(state, hparams, xs):
        hparams = canonicalize_hparams(hparams)
        params = rule.acting_params(state.agent.actor_params, state.agent.actor_opt)

        def body(total, x):
            key = jax.random.fold_in(state.key, x["t"])
            key_act, _, _ = jax.random.split(key, 3)
            mu = nets.actor_apply(params, x["obs"])
            action, log_prob = policy.sample(key_act, mu, hparams)
            return total + log_prob + jnp.sum(policy.env_action(action)), None

        return scan(body, jnp.float32(0.0), xs)

    def database(state, hparams, xs):
        def body(buffer, x):
            return buffer_add(buffer, x["transition"], valid=True), None

        return scan(body, state.buffer, xs)

    def replay(state, hparams, xs):
        hparams = canonicalize_hparams(hparams)

        def body(agent, x):
            key = jax.random.fold_in(state.key, x["t"])
            agent, _ = learner.replay_loop(
                agent, state.buffer, key, jnp.int32(cfg.comp_steps), hparams
            )
            return agent, None

        return scan(body, state.agent, xs)

    def bookkeeping(state, hparams, xs):
        # train.Learner.env_step after the replays, but for the database write.
        hparams = canonicalize_hparams(hparams)
        agent = state.agent

        def body(s, x):
            transition = x["transition"]
            done = transition.terminated | transition.truncated
            step_sizes = rule.step_sizes(agent.actor_opt, agent.critic_opt, hparams)
            episode, table = record_step(
                s.episode,
                s.table,
                transition.reward,
                done,
                x["success"],
                step_sizes,
                hparams,
            )
            ok = (
                all_finite(
                    (
                        agent.actor_params,
                        agent.critic_params,
                        transition,
                        x["obs"],
                        s.env_state,
                    )
                )
                & rule.state_ok(agent.actor_opt)
                & rule.state_ok(agent.critic_opt)
            )
            candidate = s.replace(
                obs=x["obs"], steps=s.steps + 1, episode=episode, table=table
            )
            s = tree_where(ok & ~s.fault.flag, candidate, s)
            return s.replace(fault=update_faults(s.fault, ok, s.steps)), None

        return scan(body, state.replace(buffer=None), xs)

    parts = dict(
        physics=physics,
        env_with_reset=env_with_reset,
        acting=acting,
        database=database,
        replay=replay,
        bookkeeping=bookkeeping,
    )
    return {
        name: jax.jit(jax.vmap(f, axis_name=LEARNER_AXIS)) for name, f in parts.items()
    }


def step_inputs(learner, steps: int):
    """``jit(vmap(f))(state, hparams) -> xs``: what the parts read per step.

    The actions the policy draws at the learner's observation (for the
    physics), observations near it (for acting), and tuples of them (for the
    database and the bookkeeping), ``[B, steps, ...]``.
    """
    import jax
    import jax.numpy as jnp

    from acerjax.acer.config import canonicalize_hparams
    from acerjax.acer.replay import Transition
    from acerjax.envs.wrappers import LEARNER_AXIS

    policy, nets = learner.policy, learner.networks

    def one(state, hparams):
        hparams = canonicalize_hparams(hparams)
        t = state.steps + jnp.arange(steps, dtype=jnp.int32)
        keys = jax.vmap(lambda i: jax.random.fold_in(state.key, i))(t)
        key_obs, key_act, key_env = (
            jax.vmap(lambda k, i=i: jax.random.split(k, 3)[i])(keys) for i in range(3)
        )
        noise = jax.vmap(lambda k: jax.random.normal(k, state.obs.shape))(key_obs)
        obs = state.obs + 0.01 * noise
        mu = jax.vmap(nets.actor_apply, in_axes=(None, 0))(
            state.agent.actor_params, obs
        )
        action, log_prob = jax.vmap(policy.sample, in_axes=(0, 0, None))(
            key_act, mu, hparams
        )
        zeros = jnp.zeros((steps,), jnp.float32)
        # Episodes cut at the environment's length, as the sweep's are.
        length = getattr(learner.config.env.default_params, "max_steps", 250)
        cut = (t + 1) % length == 0
        transition = Transition(
            obs=obs,
            action=action,
            log_prob=log_prob,
            reward=zeros + 0.5,
            next_obs=obs,
            terminated=jnp.zeros((steps,), bool),
            truncated=cut,
        )
        return {
            "t": t,
            "key": key_env,
            "obs": obs,
            "env_action": jax.vmap(policy.env_action)(action),
            "transition": transition,
            "success": jnp.zeros((steps,), bool),
        }

    return jax.jit(jax.vmap(one, axis_name=LEARNER_AXIS))


def measure(sweep: str, sweep_argv: list[str], *, steps: int, repeats: int) -> dict:
    """The breakdown of ``sweep`` (its script's flags ``sweep_argv``)."""
    _, spec, _ = load_script(sweep).parse(sweep_argv)
    result = measure_spec(spec, steps=steps, repeats=repeats)
    return {"sweep": sweep, "sweep_flags": sweep_argv, **result}


def measure_spec(spec, *, steps: int, repeats: int) -> dict:
    """The breakdown of the sweep ``spec`` (a ``SweepSpec``) on this device."""
    import jax

    from acerjax.experiment.checkpoint import CheckpointStore
    from acerjax.experiment.sweep import (
        build_batch,
        checkpoint_config,
        compile_programs,
        log_chunk,
        open_log,
    )

    batch = build_batch(spec, None)
    learner = batch.learner
    compile_s, ms = {}, {}

    # --- the sweep's own chunk program, `steps` long: end to end.
    bench_spec = dataclasses.replace(spec, chunk_steps=steps)
    init_fn, chunk_fn, observe = compile_programs(bench_spec, batch)
    state = init_fn()
    start = time.perf_counter()
    state, metrics = chunk_fn(state)
    jax.block_until_ready(state)
    compile_s["end_to_end"] = time.perf_counter() - start
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        state, metrics = chunk_fn(state)  # donates: go on from its output
        jax.block_until_ready((state, metrics))
        best = min(best, time.perf_counter() - start)
    ms["end_to_end"] = 1e3 * best / steps

    # --- each part alone, on the state the sweep reached.
    xs = step_inputs(learner, steps)(state, batch.hparams)
    for name, program in part_programs(learner, steps).items():
        compile_s[name], best = best_seconds(
            program, (state, batch.hparams, xs), repeats
        )
        ms[name] = 1e3 * best / steps
    ms["auto_reset"] = ms["env_with_reset"] - ms["physics"]

    # --- the host, per chunk of the sweep's --chunk-steps: the host copy and
    # the CSV rows of one chunk, and one checkpoint of the whole carry.
    with tempfile.TemporaryDirectory() as tmp:
        log = open_log(spec, pathlib.Path(tmp))
        log.rewind(0)
        host = float("inf")
        for c in range(max(repeats, 2)):
            start = time.perf_counter()
            log_chunk(log, spec, batch, c, observe(metrics))
            host = min(host, time.perf_counter() - start)
        save = float("inf")
        with CheckpointStore(pathlib.Path(tmp) / "ckpt", keep=1) as store:
            for c in range(2):  # the first also sets orbax up
                start = time.perf_counter()
                store.save(
                    c,
                    {"carry": state, "metrics": metrics},
                    config=checkpoint_config(spec, batch),
                )
                save = min(save, time.perf_counter() - start)
    ms["host"] = 1e3 * host / spec.chunk_steps
    every = spec.checkpoint_every_s
    # Steps between saves at the end-to-end speed (at least one chunk).
    steps_per_save = max(every / (ms["end_to_end"] / 1e3), spec.chunk_steps)
    ms["checkpoint"] = 1e3 * save / steps_per_save
    ms["checkpoint_every_chunk"] = 1e3 * save / spec.chunk_steps
    device_sum = sum(ms[p] for p in DEVICE_PARTS)
    ms["unaccounted"] = ms["end_to_end"] - device_sum
    ms["total"] = ms["end_to_end"] + ms["host"] + ms["checkpoint"]

    device = jax.devices()[0]
    return {
        "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="minutes"),
        "device": str(getattr(device, "device_kind", device.platform)),
        "backend": jax.default_backend(),
        "jax": jax.__version__,
        "sweep": spec.name,
        "learners": batch.num,
        "comp_steps": spec.config.comp_steps,
        "buffer_size": spec.config.buffer_size,
        "steps": steps,
        "repeats": repeats,
        "chunk_steps": spec.chunk_steps,
        "checkpoint_every_s": every,
        "ms_per_env_step": ms,
        "seconds": {
            "checkpoint_save": save,
            "host_per_chunk": host,
            "compile_and_first_call": compile_s,
        },
    }


def report(result: dict) -> str:
    """The breakdown as a table: ms per environment step and share of the whole."""
    ms = result["ms_per_env_step"]
    whole = ms["end_to_end"]
    lines = [
        f"{result['sweep']}: {result['learners']} learners, comp_steps "
        f"{result['comp_steps']}, {result['device']} ({result['backend']}), "
        f"{result['steps']}-step scans, best of {result['repeats']}",
        "ms per environment step, all learners together:",
    ]
    rows = [
        ("end_to_end", "the sweep's chunk program"),
        ("physics", "environment step alone"),
        ("auto_reset", "its auto-reset wrapper"),
        ("acting", "key, actor, sample"),
        ("database", "one tuple written"),
        ("replay", f"{result['comp_steps']} replay steps"),
        ("bookkeeping", "episode table, faults, commit"),
        ("unaccounted", "end_to_end - the device parts"),
        ("host", f"host copy + CSV per {result['chunk_steps']}-step chunk"),
        ("checkpoint", f"one save per {result['checkpoint_every_s']:g} s"),
        ("checkpoint_every_chunk", "(one save per chunk instead)"),
        ("total", "end_to_end + host + checkpoint"),
    ]
    for key, what in rows:
        lines.append(f"  {key:23s} {ms[key]:9.4f}  {ms[key] / whole:7.1%}  {what}")
    s = result["seconds"]
    lines.append(
        f"checkpoint save {s['checkpoint_save']:.2f} s, host per chunk "
        f"{s['host_per_chunk']:.3f} s"
    )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(
        description=__doc__.splitlines()[0],
        epilog="Other flags go to the sweep script (see its --help).",
    )
    p.add_argument("sweep", choices=SWEEPS)
    p.add_argument("--steps", type=int, default=200, help="steps per timed scan")
    p.add_argument("--repeats", type=int, default=2, help="timed calls (best)")
    p.add_argument("--json", default=None, help="where to write the result")
    args, sweep_argv = p.parse_known_args(argv)
    if args.steps < 1 or args.repeats < 1:
        p.error("--steps and --repeats must be >= 1")
    result = measure(args.sweep, sweep_argv, steps=args.steps, repeats=args.repeats)
    print(report(result), flush=True)
    if args.json:
        path = pathlib.Path(args.json)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(result, indent=1))
    return result


if __name__ == "__main__":
    main()
