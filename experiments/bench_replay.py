"""Benchmark: one ACER replay step next to the bare two-gradient MLP update.

Both are timed in the same run, on the current backend, as a ``lax.scan`` of
``--steps`` sequential steps inside one jit (as in the learner), vmapped over
1, 10 and 100 learners:

* ``replay``: :func:`acerjax.acer.make_replay_step` — one database index and
  K, the actor at (θ, θ*) and the critic at ν on the window rows up to K (in
  blocks of ``--blocks`` rows), the one-state gradients at both points, the
  actor's step, then the critic at (ν, ν*) with the updated actor, the
  critic's step; both fixed-point modules and the constant rule (selected by
  ``jnp.where``).
* ``floor``: one ``value_and_grad`` of the actor (−ln π(a|s)) and one of the
  critic (½(V(s) − r)²) on one sample of the same sizes, plus an SGD apply.

Printed: µs per step (wall, and this process's CPU time), replay/floor, and
N-learner/1-learner time ratios. The floor does not depend on the block, so
it is timed once per learner count.

Usage::

    python experiments/bench_replay.py                    # octopus sizes
    python experiments/bench_replay.py --learners 1,6,10 --blocks 4,8,16,42
    python experiments/bench_replay.py --preset cheetah --steps 500 --json out.json
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import platform
import time

import jax
import jax.numpy as jnp

from acerjax.acer import (
    AcerHParams,
    ReplayStepSpec,
    Transition,
    TransitionLayout,
    agent_init,
    buffer_add,
    buffer_init,
    canonicalize_hparams,
    k_max_for_tail,
    make_acer_networks,
    make_policy,
    make_replay_step,
    replay_bits,
)
from acerjax.acer.replay_step import WINDOW_BLOCK
from acerjax.envs.base import BoxActions, DiscreteActions


@dataclasses.dataclass(frozen=True)
class Sizes:
    """Network and database sizes of a preset (the paper's, docs/algorithm.md §6)."""

    observation_size: int
    action_space: DiscreteActions | BoxActions
    actor_hidden: int
    critic_hidden: int
    buffer_size: int
    rho: float
    comp_steps: int  # replay steps per environment step


PRESETS = {
    "octopus": Sizes(12, DiscreteActions(6), 50, 100, 10_000, 0.8, 100),
    "cheetah": Sizes(17, BoxActions(6, -1.0, 1.0), 160, 160, 100_000, 0.9, 30),
}


def _filled_buffer(sizes: Sizes, policy, key: jax.Array, count: int):
    """A database holding ``count`` random tuples (episodes of ≈ 100 steps)."""
    discrete = isinstance(sizes.action_space, DiscreteActions)
    layout = TransitionLayout(sizes.observation_size, policy.action_shape(), discrete)
    buf = buffer_init(sizes.buffer_size, layout)
    k_obs, k_act, k_rew, k_end = jax.random.split(key, 4)
    obs = jax.random.normal(k_obs, (count + 1, sizes.observation_size))
    if discrete:
        actions = jax.random.randint(k_act, (count,), 0, sizes.action_space.n)
    else:
        actions = jax.random.normal(k_act, (count, sizes.action_space.dim))
    transitions = Transition(
        obs=obs[:-1],
        action=actions,
        log_prob=jnp.full((count,), -1.5),
        reward=jax.random.normal(k_rew, (count,)),
        next_obs=obs[1:],
        terminated=jax.random.bernoulli(k_end, 0.01, (count,)),
        truncated=jnp.zeros((count,), bool),
    )

    def add(buf, t):
        return buffer_add(buf, t), None

    buf, _ = jax.lax.scan(add, buf, transitions)
    return buf


def make_benchmarks(sizes: Sizes, num_steps: int, window_block: int = WINDOW_BLOCK):
    """``(replay_fn, floor_fn, make_inputs)``: jitted scans of ``num_steps`` steps.

    The floor uses the plain flax parameter trees (what a user would write).
    """
    policy = make_policy(sizes.action_space)
    nets = make_acer_networks(
        sizes.observation_size,
        policy.output_size,
        actor_hidden=sizes.actor_hidden,
        critic_hidden=sizes.critic_hidden,
    )
    replay_step = make_replay_step(
        ReplayStepSpec(
            networks=nets,
            policy=policy,
            k_max=k_max_for_tail(sizes.rho),
            window_block=window_block,
        )
    )
    hp = canonicalize_hparams(AcerHParams(rho=sizes.rho, use_fixed_point=True))

    def replay_scan(agent, buffer, key):
        bits = replay_bits(key, num_steps)  # as the learner: one draw for all

        def replay_body(agent, bits_j):
            agent, _ = replay_step(agent, buffer, bits_j, jnp.bool_(True), hp)
            return agent, None

        return jax.lax.scan(replay_body, agent, bits)[0]

    def floor_scan(agent, buffer, key):
        del key
        layout = buffer.layout
        pp = hp

        def floor_body(params, j):
            actor, critic = params
            t = layout.unpack(jax.lax.dynamic_index_in_dim(buffer.data, j, 0, False))

            def actor_loss(p):
                return -policy.log_prob(nets.actor.apply(p, t.obs), t.action, pp)

            def critic_loss(q):
                return 0.5 * (nets.critic.apply(q, t.obs)[0] - t.reward) ** 2

            _, g_actor = jax.value_and_grad(actor_loss)(actor)
            _, g_critic = jax.value_and_grad(critic_loss)(critic)
            sgd = lambda p, g: p - 1e-3 * g  # noqa: E731
            actor = jax.tree.map(sgd, actor, g_actor)
            critic = jax.tree.map(sgd, critic, g_critic)
            return (actor, critic), None

        params = (
            nets.actor_tree(agent.actor_params),
            nets.critic_tree(agent.critic_params),
        )
        params, _ = jax.lax.scan(floor_body, params, jnp.arange(num_steps))
        return params

    def make_inputs(num_learners: int, seed: int = 0):
        keys = jax.random.split(jax.random.key(seed), 3 * num_learners)
        keys = keys.reshape(num_learners, 3)
        count = min(sizes.buffer_size, 5000)
        agents = jax.vmap(lambda k: agent_init(nets, k, hp))(keys[:, 0])
        buffers = jax.jit(jax.vmap(lambda k: _filled_buffer(sizes, policy, k, count)))(
            keys[:, 1]
        )
        return agents, buffers, keys[:, 2]

    replay_fn = jax.jit(jax.vmap(replay_scan))
    floor_fn = jax.jit(jax.vmap(floor_scan))
    return replay_fn, floor_fn, make_inputs


def time_call(fn, args, repeats: int) -> tuple[float, float]:
    """Best wall and process CPU time of ``fn(*args)`` over ``repeats`` calls.

    After a warm-up call. The CPU time (all threads of this process) moves
    less than the wall time when other jobs share the machine.
    """
    jax.block_until_ready(fn(*args))  # warm-up
    best_wall = best_cpu = float("inf")
    for _ in range(repeats):
        wall, cpu = time.perf_counter(), time.process_time()
        jax.block_until_ready(fn(*args))
        best_wall = min(best_wall, time.perf_counter() - wall)
        best_cpu = min(best_cpu, time.process_time() - cpu)
    return best_wall, best_cpu


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--preset", choices=sorted(PRESETS), default="octopus")
    parser.add_argument("--learners", default="1,10,100")
    parser.add_argument("--steps", type=int, default=200, help="scan length")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument(
        "--blocks",
        default=str(WINDOW_BLOCK),
        help="comma-separated window blocks (ReplayStepSpec.window_block)",
    )
    parser.add_argument("--json", default=None, help="write the results here")
    args = parser.parse_args()

    sizes = PRESETS[args.preset]
    learners = [int(n) for n in args.learners.split(",")]
    blocks = [int(b) for b in args.blocks.split(",")]
    device = jax.devices()[0]
    print(
        f"# bench_replay  preset={args.preset}  backend={jax.default_backend()}  "
        f"device={device.device_kind}  steps={args.steps}  repeats={args.repeats}  "
        f"K_max={k_max_for_tail(sizes.rho)}  jax={jax.__version__}"
    )
    rows = []
    meta = dict(
        preset=args.preset,
        backend=jax.default_backend(),
        device=device.device_kind,
        steps=args.steps,
        repeats=args.repeats,
        jax=jax.__version__,
        host=platform.node(),
        date=datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
    )

    def save():
        """Rewrite ``--json`` with the rows so far (a run cut short keeps them)."""
        if args.json:
            with open(args.json, "w") as f:
                json.dump(dict(meta=meta, rows=rows), f, indent=2)

    floors = {}  # learners -> floor (wall, cpu) seconds, the same for every block
    for block in blocks:
        replay_fn, floor_fn, make_inputs = make_benchmarks(sizes, args.steps, block)
        for n in learners:
            inputs = make_inputs(n)
            if n not in floors:
                floor_c = floor_fn.lower(*inputs).compile()
                wall, cpu = time_call(floor_c, inputs, args.repeats)
                floors[n] = (wall / args.steps, cpu / args.steps)
            replay_c = replay_fn.lower(*inputs).compile()
            wall, cpu = time_call(replay_c, inputs, args.repeats)
            row = dict(
                window_block=block,
                learners=n,
                replay_s=wall / args.steps,
                replay_cpu_s=cpu / args.steps,
                floor_s=floors[n][0],
                floor_cpu_s=floors[n][1],
            )
            rows.append(row)
            # As measured, so a run cut short still reports what it timed.
            print(
                f"# block={block} learners={n}: replay {1e6 * row['replay_s']:.1f} µs"
                f" (cpu {1e6 * row['replay_cpu_s']:.1f}),"
                f" floor {1e6 * row['floor_s']:.1f} µs",
                flush=True,
            )
            save()

    header = (
        f"{'block':>5}  {'learners':>8}  {'replay µs':>10}  {'cpu µs':>8}  "
        f"{'floor µs':>9}  {'replay/floor':>12}  {'replay N/1':>10}  {'floor N/1':>9}"
    )
    print(header)
    for r in rows:
        base = next(b for b in rows if b["window_block"] == r["window_block"])
        r["replay_over_floor"] = r["replay_s"] / r["floor_s"]
        r["replay_scaling"] = r["replay_s"] / base["replay_s"]
        r["floor_scaling"] = r["floor_s"] / base["floor_s"]
        print(
            f"{r['window_block']:>5}  {r['learners']:>8}  "
            f"{1e6 * r['replay_s']:>10.1f}  {1e6 * r['replay_cpu_s']:>8.1f}  "
            f"{1e6 * r['floor_s']:>9.1f}  "
            f"{r['replay_over_floor']:>12.2f}  {r['replay_scaling']:>10.2f}  "
            f"{r['floor_scaling']:>9.2f}"
        )
    save()


if __name__ == "__main__":
    main()
