"""Benchmark: the replay of one environment step, fused kernel vs XLA vs the floor.

Per environment step (``comp_steps`` replay steps: 100 octopus, 30
half-cheetah), vmapped over 1, 10, 50 and 100 learners, each timed as a
``lax.scan`` of ``--env-steps`` environment steps inside one jit:

* ``xla``: the learner's replay loop, a scan of
  :func:`acerjax.acer.make_replay_step` with the backend's default window
  (:func:`acerjax.acer.replay_step.default_window_block`: the whole window
  on a GPU); ``xla_block8``: the same with the window in blocks of 8 rows
  (the CPU's default).
* ``fused``: :func:`acerjax.kernels.replay.fused_replay` on the kernel's own
  state layout (what a learner carrying that layout pays), the (i, K) draws
  in XLA.
* ``fused_convert``: :func:`acerjax.kernels.replay_layout.fused_replay_loop`,
  the drop-in that converts the learner's ``AgentState`` in and out each
  environment step (timed at the first learner count only, one environment
  step per call).
* ``chunked_CxW``: :func:`acerjax.kernels.replay_chunked.chunked_replay_loop`
  (the drop-in, conversions included) with C hidden units per program and W
  warps, one entry per ``--chunked`` setting.
* ``floor``: ``comp_steps`` bare two-gradient SGD updates of the same
  perceptrons (actor −ln π(a|s), critic ½(V(s) − r)²) on one sample each.

At the first learner count of each preset, one environment step of
``fused_convert`` and of the first ``chunked_CxW`` is compared with ``xla``
from the same state (``max_scaled_diff``, ``chunked_CxW_max_scaled_diff``:
max |kernel − xla| / (1 + |xla|) over the learners' parameters and
fixed-point states: the GPU kernel's arithmetic, TF32 or
not, shows here). Achieved FLOP/s and bytes/s of the fused kernel
use the budget of :mod:`acerjax.kernels.replay` with the rows the draws
actually evaluate. Rows are written to ``--json`` as they are measured; a
``--deadline`` (seconds) starts nothing new once passed. A program compiles
in about a minute on a loaded CPU host (Triton and ptxas on the kernel),
so rows go by learner count first, both presets at each.

Usage (one device call, ≤ 9 minutes)::

    python experiments/bench_fused_replay.py --json $OUT/fused_replay.json \\
        --deadline 500
    python experiments/bench_fused_replay.py --interpret --learners 1 \\
        --presets octopus --env-steps 1 --repeats 1   # CPU smoke run
"""

from __future__ import annotations

import argparse
import datetime
import json
import math
import os
import platform
import time

# Deviceless compiles on a machine without CUDA libraries: the CUDA
# plugin's start-up check of cuDNN/cuBLAS would disable it, and compiling
# needs neither.
os.environ.setdefault("JAX_SKIP_CUDA_CONSTRAINTS_CHECK", "1")

import jax
import jax.numpy as jnp
import numpy as np
from bench_replay import PRESETS, Sizes  # the presets' sizes, one table

from acerjax.acer import (
    AcerHParams,
    ReplayStepSpec,
    TransitionLayout,
    agent_init,
    canonicalize_hparams,
    k_max_for_tail,
    make_acer_networks,
    make_policy,
    make_replay_step,
    replay_bits,
)
from acerjax.acer.replay import ReplayBuffer
from acerjax.acer.replay_step import WINDOW_BLOCK
from acerjax.envs.base import DiscreteActions
from acerjax.kernels.replay import fused_replay
from acerjax.kernels.replay_chunked import chunked_replay_loop, make_chunked_spec
from acerjax.kernels.replay_layout import (
    fused_replay_loop,
    hyper_vector,
    make_spec,
    pack_agent,
    replay_draws,
)

# H100 SXM peaks (NVIDIA datasheet): FP32 non-tensor FLOP/s, HBM3 bytes/s.
PEAK_FLOPS, PEAK_BYTES = 67e12, 3.35e12


def filled_buffers(sizes: Sizes, layout: TransitionLayout, key, learners: int):
    """``[L]`` databases of 5000 random tuples (episodes of ≈ 100 steps)."""
    count = min(sizes.buffer_size, 5000)
    k_obs, k_act, k_rew, k_end = jax.random.split(key, 4)
    shape = (learners, count)
    obs = jax.random.normal(k_obs, shape + (sizes.observation_size,))
    if isinstance(sizes.action_space, DiscreteActions):
        actions = jax.random.randint(k_act, shape, 0, sizes.action_space.n)
        actions = actions[..., None].astype(jnp.float32)
    else:
        actions = jax.random.normal(k_act, shape + (sizes.action_space.dim,))
    ends = jax.random.bernoulli(k_end, 0.01, shape).astype(jnp.float32)[..., None]
    rows = jnp.concatenate(
        [
            obs,
            actions,
            jnp.full(shape + (1,), -1.5),
            jax.random.normal(k_rew, shape + (1,)),
            jnp.roll(obs, -1, axis=1),
            ends,
            jnp.zeros(shape + (1,)),
        ],
        axis=-1,
    )
    data = jnp.zeros((learners, sizes.buffer_size, layout.row_size))
    data = data.at[:, :count].set(rows)
    fill = jnp.full((learners,), count, jnp.int32)
    return ReplayBuffer(
        data=data, position=fill % sizes.buffer_size, size=fill, layout=layout
    )


def make_programs(
    sizes: Sizes,
    learners: int,
    env_steps: int,
    interpret: bool,
    chunked: tuple[tuple[int, int], ...] = (),
):
    """Jitted scans over ``env_steps`` environment steps, and their inputs.

    ``chunked``: ``(chunk, num_warps)`` settings of the chunked replay.
    """
    policy = make_policy(sizes.action_space)
    nets = make_acer_networks(
        sizes.observation_size,
        policy.output_size,
        actor_hidden=sizes.actor_hidden,
        critic_hidden=sizes.critic_hidden,
    )
    k_max = k_max_for_tail(sizes.rho)
    S = sizes.comp_steps
    hp = canonicalize_hparams(AcerHParams(rho=sizes.rho, use_fixed_point=True))
    hps = jax.tree.map(lambda x: jnp.broadcast_to(x, (learners,)), hp)
    # The backend's default window (whole window on a GPU) and blocks of 8.
    steps = {
        name: make_replay_step(
            ReplayStepSpec(networks=nets, policy=policy, k_max=k_max, window_block=b)
        )
        for name, b in (("xla", None), ("xla_block8", WINDOW_BLOCK))
    }
    spec = make_spec(nets, policy, k_max=k_max, capacity=sizes.buffer_size, num_steps=S)
    discrete = isinstance(sizes.action_space, DiscreteActions)
    layout = TransitionLayout(sizes.observation_size, policy.action_shape(), discrete)
    k_agents, k_data, k_bits = jax.random.split(jax.random.key(0), 3)
    agents = jax.vmap(lambda k: agent_init(nets, k, hp))(
        jax.random.split(k_agents, learners)
    )
    buffers = filled_buffers(sizes, layout, k_data, learners)
    bits = jax.vmap(jax.vmap(lambda k: replay_bits(k, S)))(
        jax.random.split(k_bits, (env_steps, learners))
    )  # [E, L, S, 2]
    num = jnp.full((learners,), S, jnp.int32)

    def make_xla(step):
        def xla_loop(agent, buffer, bits_l, h):
            def body(agent, b):
                return step(agent, buffer, b, jnp.bool_(True), h)[0], None

            return jax.lax.scan(body, agent, bits_l)[0]

        def xla(agents, buffers, bits):
            def env_step(agents, b):
                return jax.vmap(xla_loop)(agents, buffers, b, hps), None

            return jax.lax.scan(env_step, agents, bits)[0]

        return jax.jit(xla)

    def fused_convert(agents, buffers, bits):
        def env_step(agents, b):
            out, _ = fused_replay_loop(
                spec, nets, agents, buffers, b, num, hps, interpret=interpret
            )
            return out, None

        return jax.lax.scan(env_step, agents, bits)[0]

    hyper = jax.vmap(hyper_vector)(hps)
    oldest = (buffers.position - buffers.size) % sizes.buffer_size
    meta = jnp.stack([oldest, buffers.size, num, 0 * num], -1).astype(jnp.int32)

    def fused(state, buffers, bits):
        def env_step(state, b):
            offsets, truncations = jax.vmap(
                lambda buf, x, rho: replay_draws(buf, x, rho, k_max)
            )(buffers, b, hps.rho)
            state, _ = fused_replay(
                spec,
                state,
                buffers.data,
                meta,
                offsets,
                truncations,
                hyper,
                interpret=interpret,
            )
            return state, None

        return jax.lax.scan(env_step, state, bits)[0]

    pp = hp

    def floor(agents, buffers, bits):
        del bits

        def one(actor, critic, data):
            def body(params, j):
                actor, critic = params
                t = layout.unpack(jax.lax.dynamic_index_in_dim(data, j, 0, False))

                def actor_loss(p):
                    return -policy.log_prob(nets.actor_apply(p, t.obs), t.action, pp)

                def critic_loss(q):
                    return 0.5 * (nets.critic_apply(q, t.obs) - t.reward) ** 2

                actor = actor - 1e-3 * jax.grad(actor_loss)(actor)
                critic = critic - 1e-3 * jax.grad(critic_loss)(critic)
                return (actor, critic), None

            return jax.lax.scan(body, (actor, critic), jnp.arange(S))[0]

        params = (agents.actor_params, agents.critic_params)

        def env_step(params, _):
            return jax.vmap(one)(*params, buffers.data), None

        return jax.lax.scan(env_step, params, None, length=env_steps)[0]

    def make_chunked(chunk, warps):
        cspec = make_chunked_spec(
            nets,
            policy,
            k_max=k_max,
            capacity=sizes.buffer_size,
            num_steps=S,
            chunk=chunk,
            num_warps=warps,
        )

        def run(agents, buffers, bits):
            def env_step(agents, b):
                out, _ = chunked_replay_loop(
                    cspec, nets, agents, buffers, b, num, hps, interpret=interpret
                )
                return out, None

            return jax.lax.scan(env_step, agents, bits)[0]

        return jax.jit(run)

    fused_state = jax.jit(jax.vmap(lambda a: pack_agent(spec, nets, a)))(agents)
    programs = {
        **{
            name: (make_xla(step), (agents, buffers, bits))
            for name, step in steps.items()
        },
        "fused": (jax.jit(fused), (fused_state, buffers, bits)),
        "fused_convert": (jax.jit(fused_convert), (agents, buffers, bits)),
        "floor": (jax.jit(floor), (agents, buffers, bits)),
        **{
            f"chunked_{c}x{w}": (make_chunked(c, w), (agents, buffers, bits))
            for c, w in chunked
        },
    }
    rows_per_step = _rows_evaluated(bits, buffers, hps.rho, k_max, spec.block_rows)
    return programs, spec, rows_per_step


def _rows_evaluated(bits, buffers, rho, k_max, block_rows) -> float:
    """Mean window rows the kernel evaluates per replay step (blocks up to K)."""
    truncations = jax.vmap(
        jax.vmap(lambda buf, x, r: replay_draws(buf, x, r, k_max)[1]),
        in_axes=(None, 0, None),
    )(buffers, bits, rho)
    blocks = np.asarray(truncations) // block_rows + 1
    return float(blocks.mean() * block_rows)


def flops_per_replay_step(spec, rows: float) -> tuple[float, int]:
    """``(FLOP, padded parameters)``: the kernel docstring's budget per replay step.

    Padded sizes, ``rows`` window rows evaluated.
    """
    o, ha, a, hc = (
        spec.obs_pad,
        spec.actor_hidden_pad,
        spec.action_pad,
        spec.critic_hidden_pad,
    )
    actor, critic = o * ha + ha * a, o * hc + hc
    window = 2 * rows * (3 * actor + 6 * critic) - 4 * spec.block_rows * critic
    gradients = 8 * spec.block_rows * (actor + critic)
    params = sum(math.prod(s) for s in spec.tile_shapes()[0]) + sum(
        math.prod(s) for s in spec.tile_shapes()[1]
    )
    return window + gradients + 30 * params, params


def _params(agents):
    """The parameters and anchors (finite in a healthy learner)."""
    return (
        agents.actor_params,
        agents.critic_params,
        agents.actor_opt.anchor,
        agents.critic_opt.anchor,
    )


def time_call(fn, args, repeats: int) -> float:
    """Best wall time over ``repeats`` calls, after one warm-up."""
    jax.block_until_ready(fn(*args))
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(fn(*args))
        best = min(best, time.perf_counter() - start)
    return best


def max_scaled_diff(a, b) -> float:
    """max |a − b| / (1 + |b|) over the float leaves; NaN if either has a NaN.

    Equal values count as 0 (also +inf == +inf: n′ before the first period).
    """
    worst = jnp.float32(0.0)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        if jnp.issubdtype(x.dtype, jnp.floating):
            diff = jnp.where(x == y, 0.0, jnp.abs(x - y) / (1.0 + jnp.abs(y)))
            worst = jnp.maximum(worst, jnp.max(diff))  # NaN propagates
    return float(worst)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--presets", default="octopus,cheetah")
    parser.add_argument("--learners", default="50,1,10,100")
    parser.add_argument("--env-steps", type=int, default=5)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument(
        "--programs", default="fused,xla,xla_block8,floor,fused_convert"
    )
    parser.add_argument(
        "--chunked",
        default="32x4",
        help="chunked replay settings CxW (hidden units per program x warps)",
    )
    parser.add_argument("--deadline", type=float, default=float("inf"))
    parser.add_argument("--interpret", action="store_true")
    parser.add_argument("--json", default=None)
    args = parser.parse_args()

    start = time.perf_counter()
    device = jax.devices()[0]
    meta = dict(
        backend=jax.default_backend(),
        device=device.device_kind,
        jax=jax.__version__,
        host=platform.node(),
        env_steps=args.env_steps,
        repeats=args.repeats,
        interpret=args.interpret,
        date=datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        peak_flops=PEAK_FLOPS,
        peak_bytes=PEAK_BYTES,
    )
    print(f"# bench_fused_replay {meta}", flush=True)
    rows = []

    def save():
        if args.json:
            with open(args.json, "w") as f:
                json.dump(dict(meta=meta, rows=rows), f, indent=2)

    chunked = tuple(
        tuple(int(v) for v in setting.split("x")) for setting in args.chunked.split(",")
    )
    names = []  # "chunked" stands for its settings, in the order given
    for name in args.programs.split(","):
        names += (
            [f"chunked_{c}x{w}" for c, w in chunked] if name == "chunked" else [name]
        )
    # Compared with xla after one environment step: the fused drop-in and
    # the first chunked setting.
    first_chunked = [n for n in names if n.startswith("chunked_")][:1]
    drop_ins = [n for n in names if n == "fused_convert"] + first_chunked

    def timed(row, name, fn, inputs, env_steps):
        """Compile, time, record ``{name}_s`` per environment step; the output."""
        t0 = time.perf_counter()
        compiled = fn.lower(*inputs).compile()
        row[f"{name}_compile_s"] = time.perf_counter() - t0
        seconds = time_call(compiled, inputs, args.repeats) / env_steps
        row[f"{name}_s"] = seconds
        print(
            f"# {row['preset']} learners={row['learners']} {name}:"
            f" {1e6 * seconds:.1f} µs per environment step",
            flush=True,
        )
        return compiled(*inputs)

    learners = [int(x) for x in args.learners.split(",")]
    # Learner counts outermost: the first count of every preset comes first
    # (a run cut by the deadline still has both presets' main rows).
    for n in learners:
        for preset in args.presets.split(","):
            sizes = PRESETS[preset]
            if time.perf_counter() - start > args.deadline:
                print(f"# deadline: skipping {preset} learners={n}", flush=True)
                continue
            programs, spec, rows_eval = make_programs(
                sizes, n, args.env_steps, args.interpret, chunked
            )
            row = dict(preset=preset, learners=n, comp_steps=sizes.comp_steps)
            row["rows_per_replay_step"] = rows_eval
            for name in names:
                if time.perf_counter() - start > args.deadline:
                    break
                if name == "fused_convert":
                    continue  # at the first learner count only, below
                fn, inputs = programs[name]
                timed(row, name, fn, inputs, args.env_steps)
            late = time.perf_counter() - start > args.deadline
            if drop_ins and n == learners[0] and not late:
                # One environment step of each drop-in and of the reference
                # from the same state: their difference (and the fused
                # drop-in's time, conversions included).
                one, _, _ = make_programs(sizes, n, 1, args.interpret, chunked)
                ref = one["xla"][0](*one["xla"][1])
                row["xla_state_finite"] = bool(
                    all(bool(jnp.all(jnp.isfinite(x))) for x in _params(ref))
                )
                for name in drop_ins:
                    fn, inputs = one[name]
                    if name == "fused_convert":
                        got = timed(row, name, fn, inputs, 1)
                        row["max_scaled_diff"] = max_scaled_diff(got, ref)
                    else:
                        got = fn(*inputs)
                        row[f"{name}_max_scaled_diff"] = max_scaled_diff(got, ref)
            if "fused_s" in row:
                flops, params = flops_per_replay_step(spec, rows_eval)
                total = flops * sizes.comp_steps * n
                # State in and out once per launch; database rows twice.
                moved = n * (2 * 16 * params + 2 * rows_eval * spec.row_size * 4)
                row["fused_flops_per_s"] = total / row["fused_s"]
                row["fused_bytes_per_s"] = moved / row["fused_s"]
            for name in (p for p in names if p != "floor"):
                if f"{name}_s" in row and "floor_s" in row:
                    row[f"{name}_over_floor"] = row[f"{name}_s"] / row["floor_s"]
            rows.append(row)
            save()
    print(json.dumps(rows, indent=1))
    save()


if __name__ == "__main__":
    main()
