"""Benchmark: one ACER replay step next to the bare two-gradient MLP update.

Both are timed in the same run, on the current backend, as a ``lax.scan`` of
``--steps`` sequential steps inside one jit (so per-step launch latency is
paid as in the learner), vmapped over 1, 10 and 100 learners:

* ``replay``: :func:`acerjax.acer.make_replay_step` — one database index and
  K, the K_max window gather, actor at (θ, θ*) and critic at (ν, ν*) forward
  and backward, the actor at θ' for the critic's ratios, both fixed-point
  modules and the constant rule (selected by ``jnp.where``).
* ``floor``: one ``value_and_grad`` of the actor (−ln π(a|s)) and one of the
  critic (½(V(s) − r)²) on one sample of the same sizes, plus an SGD apply.

Printed: µs per step, replay/floor, and N-learner/1-learner time ratios. The
floor is one program whatever the build, so it is compiled and timed once
per learner count (at the first build's turn) and shared by every build's row.
Targets on a GPU: replay ≤ 2× floor; 100 learners ≤ 1.5× one learner.

Usage::

    python experiments/bench_replay.py                    # octopus sizes
    python experiments/bench_replay.py --preset cheetah --steps 500 --json out.json
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import pathlib
import platform
import time

import jax
import jax.numpy as jnp

from acerjax.acer import (
    AcerHParams,
    FixedPointSettings,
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
from acerjax.acer.carry_packing import scan_with_packed_scalars
from acerjax.envs.base import BoxActions, DiscreteActions
from acerjax.profiling import kernel_summary, loop_body_kernels


@dataclasses.dataclass(frozen=True)
class Sizes:
    """Network and database sizes of a preset (paper, spec §4)."""

    observation_size: int
    action_space: DiscreteActions | BoxActions
    actor_hidden: int
    critic_hidden: int
    buffer_size: int
    rho: float


PRESETS = {
    "octopus": Sizes(12, DiscreteActions(6), 50, 100, 10_000, 0.8),
    "cheetah": Sizes(17, BoxActions(6, -1.0, 1.0), 160, 160, 100_000, 0.9),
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


@dataclasses.dataclass(frozen=True)
class Variant:
    """A replay-step build: parameter layout, gradient path, contraction, packing.

    ``(flat|tree)/(sample|window|explicit)[/reduce][/unpacked]``; the
    learner's build is ``flat/sample`` (its replay loop carries the
    fixed-point scalars packed, :mod:`acerjax.acer.carry_packing`);
    ``/reduce`` writes the explicit perceptron's layers as summed broadcast
    products instead of matmuls; ``/unpacked`` carries the scalars as
    separate leaves, as sessions 1–2 did.
    """

    flat_params: bool
    gradient_from: str
    packed: bool = True
    contraction: str = "dot"

    @property
    def name(self) -> str:
        layout = "flat" if self.flat_params else "tree"
        return (
            f"{layout}/{self.gradient_from}"
            + ("/reduce" if self.contraction == "reduce" else "")
            + ("" if self.packed else "/unpacked")
        )

    @classmethod
    def parse(cls, text: str) -> Variant:
        layout, gradient_from, *rest = text.split("/")
        ok = (
            layout in ("flat", "tree")
            and gradient_from in ("sample", "window", "explicit")
            and rest in ([], ["reduce"], ["unpacked"], ["reduce", "unpacked"])
            and (gradient_from == "explicit") >= ("reduce" in rest)
            and (layout == "flat") >= (gradient_from == "explicit")
        )
        if not ok:
            raise ValueError(
                "variant must be (flat|tree)/(sample|window)[/unpacked] or"
                f" flat/explicit[/reduce][/unpacked]: {text!r}"
            )
        return cls(
            layout == "flat",
            gradient_from,
            packed="unpacked" not in rest,
            contraction="reduce" if "reduce" in rest else "dot",
        )


def make_benchmarks(sizes: Sizes, num_steps: int, variant: Variant, unroll: int = 1):
    """``(replay_fn, floor_fn, make_inputs)``: jitted scans of ``num_steps`` steps.

    The floor always uses the plain flax parameter trees (what a user would
    write); ``variant`` sets the replay step's layout and gradient path.
    """
    policy = make_policy(sizes.action_space)
    nets = make_acer_networks(
        sizes.observation_size,
        policy.output_size,
        actor_hidden=sizes.actor_hidden,
        critic_hidden=sizes.critic_hidden,
        flat_params=variant.flat_params,
    )
    k_max = k_max_for_tail(sizes.rho)
    settings = FixedPointSettings()
    replay_step = make_replay_step(
        ReplayStepSpec(
            networks=nets,
            policy=policy,
            k_max=k_max,
            fixed_point=settings,
            gradient_from=variant.gradient_from,
            contraction=variant.contraction,
        )
    )
    hp = canonicalize_hparams(AcerHParams(rho=sizes.rho, use_fixed_point=True))

    def replay_scan(agent, buffer, key):
        bits = replay_bits(key, num_steps)  # as the learner: one draw for all

        def replay_body(agent, j):
            agent, _ = replay_step(agent, buffer, bits[j], jnp.bool_(True), hp)
            return agent

        steps = jnp.arange(num_steps)
        if variant.packed:  # as the learner's replay loop
            return scan_with_packed_scalars(replay_body, agent, steps, unroll=unroll)
        agent, _ = jax.lax.scan(
            lambda a, j: (replay_body(a, j), None), agent, steps, unroll=unroll
        )
        return agent

    def floor_scan(agent, buffer, key):
        del key
        layout = buffer.layout
        pp = hp.policy_params()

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
        params, _ = jax.lax.scan(
            floor_body, params, jnp.arange(num_steps), unroll=unroll
        )
        return params

    def make_inputs(num_learners: int, seed: int = 0):
        keys = jax.random.split(jax.random.key(seed), 3 * num_learners)
        keys = keys.reshape(num_learners, 3)
        count = min(sizes.buffer_size, 5000)
        agents = jax.vmap(lambda k: agent_init(nets, k, hp, settings))(keys[:, 0])
        buffers = jax.jit(jax.vmap(lambda k: _filled_buffer(sizes, policy, k, count)))(
            keys[:, 1]
        )
        return agents, buffers, keys[:, 2]

    replay_fn = jax.jit(jax.vmap(replay_scan))
    floor_fn = jax.jit(jax.vmap(floor_scan))
    return replay_fn, floor_fn, make_inputs


def compile_call(fn, args):
    """``(compiled, kernel counts of its scan body)``."""
    compiled = fn.lower(*args).compile()
    return compiled, loop_body_kernels(compiled.as_text())


def time_call(fn, args, repeats: int) -> float:
    """Best wall time of ``fn(*args)`` over ``repeats`` calls (after a warm-up)."""
    jax.block_until_ready(fn(*args))  # warm-up
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(fn(*args))
        best = min(best, time.perf_counter() - start)
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--preset", choices=sorted(PRESETS), default="octopus")
    parser.add_argument("--learners", default="1,10,100")
    parser.add_argument("--steps", type=int, default=200, help="scan length")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument(
        "--variants",
        default="flat/sample/unpacked,flat/sample",
        help="comma-separated builds: (flat|tree)/(sample|window)[/unpacked],"
        " flat/explicit[/reduce][/unpacked]",
    )
    parser.add_argument("--unroll", type=int, default=1, help="scan unroll (both)")
    parser.add_argument("--json", default=None, help="write the results here")
    parser.add_argument(
        "--dump-hlo",
        default=None,
        help="folder: write the optimized HLO of each variant (largest batch)",
    )
    args = parser.parse_args()

    sizes = PRESETS[args.preset]
    learners = [int(n) for n in args.learners.split(",")]
    variants = [Variant.parse(v) for v in args.variants.split(",")]
    device = jax.devices()[0]
    print(
        f"# bench_replay  preset={args.preset}  backend={jax.default_backend()}  "
        f"device={device.device_kind}  steps={args.steps}  repeats={args.repeats}  "
        f"unroll={args.unroll}  K_max={k_max_for_tail(sizes.rho)}  "
        f"jax={jax.__version__}"
    )
    rows, kernels = [], {}
    meta = dict(
        preset=args.preset,
        backend=jax.default_backend(),
        device=device.device_kind,
        steps=args.steps,
        repeats=args.repeats,
        unroll=args.unroll,
        jax=jax.__version__,
        host=platform.node(),
        date=datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        kernels=kernels,
    )

    def save():
        """Rewrite ``--json`` with the rows so far (a run cut short keeps them)."""
        if args.json:
            with open(args.json, "w") as f:
                json.dump(dict(meta=meta, rows=rows), f, indent=2)

    floors = {}  # learners -> floor seconds: the floor is the same for every build
    for variant in variants:
        replay_fn, floor_fn, make_inputs = make_benchmarks(
            sizes, args.steps, variant, args.unroll
        )
        for n in learners:
            inputs = make_inputs(n)
            replay_c, replay_k = compile_call(replay_fn, inputs)
            if n not in floors:
                floor_c, floor_k = compile_call(floor_fn, inputs)
                kernels["floor"] = kernel_summary(floor_k)
                floors[n] = time_call(floor_c, inputs, args.repeats) / args.steps
                if args.dump_hlo and n == max(learners):
                    folder = pathlib.Path(args.dump_hlo)
                    folder.mkdir(parents=True, exist_ok=True)
                    (folder / f"floor_{n}.hlo.txt").write_text(floor_c.as_text())
            if args.dump_hlo and n == max(learners):
                folder = pathlib.Path(args.dump_hlo)
                folder.mkdir(parents=True, exist_ok=True)
                tag = variant.name.replace("/", "_")
                (folder / f"replay_{tag}_{n}.hlo.txt").write_text(replay_c.as_text())
            kernels[variant.name] = kernel_summary(replay_k)
            t_replay = time_call(replay_c, inputs, args.repeats) / args.steps
            t_floor = floors[n]
            rows.append(
                dict(
                    variant=variant.name,
                    learners=n,
                    replay_s=t_replay,
                    floor_s=t_floor,
                    replay_kernels=sum(replay_k.values()),
                    floor_kernels=sum(floor_k.values()),
                )
            )
            # As measured, so a run cut short still reports what it timed.
            print(
                f"# {variant.name} learners={n}: replay {1e6 * t_replay:.1f} µs,"
                f" floor {1e6 * t_floor:.1f} µs, {kernel_summary(replay_k)}",
                flush=True,
            )
            save()

    print("# kernels per scan step (instructions of the compiled loop body):")
    for name, summary in kernels.items():
        print(f"#   {name:12s} {summary}")
    header = (
        f"{'variant':>12}  {'learners':>8}  {'replay µs':>10}  {'floor µs':>9}  "
        f"{'replay/floor':>12}  {'replay N/1':>10}  {'floor N/1':>9}"
    )
    print(header)
    for r in rows:
        base = next(b for b in rows if b["variant"] == r["variant"])
        r["replay_over_floor"] = r["replay_s"] / r["floor_s"]
        r["replay_scaling"] = r["replay_s"] / base["replay_s"]
        r["floor_scaling"] = r["floor_s"] / base["floor_s"]
        print(
            f"{r['variant']:>12}  {r['learners']:>8}  {1e6 * r['replay_s']:>10.1f}  "
            f"{1e6 * r['floor_s']:>9.1f}  {r['replay_over_floor']:>12.2f}  "
            f"{r['replay_scaling']:>10.2f}  {r['floor_scaling']:>9.2f}"
        )
    save()


if __name__ == "__main__":
    main()
