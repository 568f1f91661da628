"""The learner's replay loop through the fused kernel: layouts in and out.

:func:`fused_replay_loop` is the drop-in for the learner's replay loop over
a batch of learners (``jax.vmap(Learner.replay_loop)``): it draws (i, K) of
every replay step from the same bits and with the same functions as the
reference replay step (``offset_from_bits``, ``truncation_from_bits``),
packs the learners' :class:`~acerjax.acer.AgentState` into the kernel's
padded tiles (:class:`~acerjax.kernels.replay.FusedState`), runs
:func:`~acerjax.kernels.replay.fused_replay` and unpacks the result.

The learner's database is handed over as it is (``[L, N, D]``); only the
parameters and fixed-point states are re-laid out (padded to powers of two:
zeros that stay zero).
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

from acerjax.acer.config import AcerHParams
from acerjax.acer.estimators import truncation_from_bits
from acerjax.acer.networks import AcerNetworks
from acerjax.acer.policies import Policy, SoftmaxPolicy
from acerjax.acer.replay import ReplayBuffer, offset_from_bits
from acerjax.acer.replay_step import AgentState
from acerjax.kernels import replay_math as rm
from acerjax.kernels.replay import (
    HYPER_FIELDS,
    NUM_HYPER_SLOTS,
    NUM_SCALAR_SLOTS,
    FusedReplaySpec,
    FusedState,
    fused_replay,
)
from acerjax.optim.fixed_point import FixedPointState

_INT_SCALARS = ("count", "num_periods", "num_halvings")


def make_spec(
    networks: AcerNetworks,
    policy: Policy,
    *,
    k_max: int,
    capacity: int,
    num_steps: int,
    block_rows: int = 8,
    num_warps: int | None = None,
) -> FusedReplaySpec:
    """The kernel's static spec for a learner's networks, policy and sizes.

    ``num_warps`` defaults to 8 where a padded hidden layer has ≥ 256 units
    and 4 otherwise: the carried tiles are spread over more threads. For the
    half-cheetah's 160-unit perceptrons ptxas (deviceless, H100) reports a
    8.9 KB stack frame per thread with 8 warps against 18 KB with 4; the
    octopus kernel with 4 warps uses 255 registers and a 1072-byte frame
    (docs/kernels.md, "Fused replay").
    """
    if num_warps is None:
        widest = max(networks.actor.hidden, networks.critic.hidden)
        num_warps = 8 if widest > 128 else 4
    return FusedReplaySpec(
        observation_size=networks.observation_size,
        action_size=policy.output_size,
        discrete=isinstance(policy, SoftmaxPolicy),
        actor_hidden=networks.actor.hidden,
        critic_hidden=networks.critic.hidden,
        activation=networks.actor.activation,
        k_max=k_max,
        capacity=capacity,
        num_steps=num_steps,
        block_rows=block_rows,
        num_warps=num_warps,
    )


def _pad(x: jax.Array, shape: tuple[int, ...]) -> jax.Array:
    return jnp.pad(x, [(0, s - n) for s, n in zip(shape, x.shape, strict=True)])


def pack_params(tree: Any, shapes: rm.Perceptron, critic: bool) -> rm.Perceptron:
    """A flax perceptron tree (or a sum with its structure) → padded tiles."""
    hidden, output = tree["params"]["hidden"], tree["params"]["output"]
    w2 = output["kernel"].T if critic else output["kernel"]  # critic: a row
    leaves = (hidden["kernel"], hidden["bias"][None], w2, output["bias"][None])
    return rm.Perceptron(
        *(
            _pad(jnp.asarray(x, jnp.float32), s)
            for x, s in zip(leaves, shapes, strict=True)
        )
    )


def unpack_params(tiles: rm.Perceptron, like: Any, critic: bool) -> Any:
    """Padded tiles → the flax tree ``like`` (shapes and dtypes from it)."""
    hidden, output = like["params"]["hidden"], like["params"]["output"]
    o, h = hidden["kernel"].shape
    a = output["bias"].shape[0]
    w2 = tiles.w2[:1, :h].T if critic else tiles.w2[:h, :a]
    new = {
        "hidden": {"kernel": tiles.w1[:o, :h], "bias": tiles.b1[0, :h]},
        "output": {"kernel": w2, "bias": tiles.b2[0, :a]},
    }
    return jax.tree.map(lambda n, old: n.astype(old.dtype), {"params": new}, like)


def _flat(networks: AcerNetworks, actor: bool):
    """(to_tree, from_tree) for one network's flat parameter vector."""
    to_tree = networks.actor_tree if actor else networks.critic_tree

    def from_tree(tree, like):
        leaves = jax.tree.leaves(tree)
        return jnp.concatenate([jnp.ravel(x) for x in leaves]).astype(like.dtype)

    return to_tree, from_tree


def pack_agent(spec: FusedReplaySpec, networks: AcerNetworks, agent: AgentState):
    """One learner's :class:`AgentState` (fixed-point rule) → unbatched FusedState."""
    shapes = spec.tile_shapes()
    nets = []
    scalars = []
    for n, (params, opt) in enumerate(
        ((agent.actor_params, agent.actor_opt), (agent.critic_params, agent.critic_opt))
    ):
        to_tree, _ = _flat(networks, actor=n == 0)
        points = [
            pack_params(to_tree(x), shapes[n], critic=n == 1)
            for x in (params, opt.anchor, opt.grad_sum, opt.anchor_grad_sum)
        ]
        nets.append(
            rm.Perceptron(*(jnp.stack(leaves) for leaves in zip(*points, strict=True)))
        )
        values = [
            jnp.asarray(getattr(opt, f), jnp.float32)
            for f in rm.FixedPointScalars._fields
        ]
        values += [jnp.float32(0.0)] * (NUM_SCALAR_SLOTS - len(values))
        scalars.append(jnp.stack(values))
    return FusedState(actor=nets[0], critic=nets[1], scalars=jnp.stack(scalars))


def unpack_agent(
    networks: AcerNetworks, fused: FusedState, like: AgentState
) -> AgentState:
    """Unbatched FusedState → :class:`AgentState` with ``like``'s structure."""
    nets = []
    for n, (params, opt, tiles) in enumerate(
        (
            (like.actor_params, like.actor_opt, fused.actor),
            (like.critic_params, like.critic_opt, fused.critic),
        )
    ):
        to_tree, from_tree = _flat(networks, actor=n == 0)
        template = to_tree(params)

        def point(
            i,
            like_leaf,
            tiles=tiles,
            template=template,
            from_tree=from_tree,
            critic=n == 1,
        ):
            tiles_i = rm.Perceptron(*(x[i] for x in tiles))
            return from_tree(unpack_params(tiles_i, template, critic), like_leaf)

        scalars = {
            f: fused.scalars[n, k].astype(
                jnp.int32 if f in _INT_SCALARS else jnp.float32
            )
            for k, f in enumerate(rm.FixedPointScalars._fields)
        }
        new_opt = FixedPointState(
            anchor=point(1, opt.anchor),
            grad_sum=point(2, opt.grad_sum),
            anchor_grad_sum=point(3, opt.anchor_grad_sum),
            **scalars,
        )
        nets.append((point(0, params), new_opt))
    (actor, actor_opt), (critic, critic_opt) = nets
    return AgentState(actor, critic, actor_opt, critic_opt)


def hyper_vector(hparams: AcerHParams) -> jax.Array:
    """One learner's numeric leaves in :data:`HYPER_FIELDS` order, ``[64]`` f32.

    The fixed-point options go in as their codes: each learner (and each of
    its two networks) has its own.
    """
    values = {name: getattr(hparams, name) for name in HYPER_FIELDS[:10]}
    fps = (
        ("actor", hparams.actor_fixed_point.coded()),
        ("critic", hparams.critic_fixed_point.coded()),
    )
    for net, fp in fps:
        for field in rm.FixedPointLeaves._fields:
            values[f"{net}_{field}"] = getattr(fp, field)
    column = [jnp.asarray(values[name], jnp.float32) for name in HYPER_FIELDS]
    column += [jnp.float32(0.0)] * (NUM_HYPER_SLOTS - len(column))
    return jnp.stack(column)


def replay_draws(
    buffer: ReplayBuffer, bits: jax.Array, rho: jax.Array, k_max: int
) -> tuple[jax.Array, jax.Array]:
    """``(offsets [S], truncations [S])`` from ``bits [S, 2]``, as the reference."""
    offsets = jax.vmap(lambda b: offset_from_bits(buffer, b))(bits[:, 0])
    truncations = jax.vmap(lambda b: truncation_from_bits(b, rho, k_max))(bits[:, 1])
    return offsets, truncations


def loop_inputs(
    spec: FusedReplaySpec,
    buffers: ReplayBuffer,
    bits: jax.Array,
    num_replays: jax.Array,
    hparams: AcerHParams,
) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    """The kernels' per-learner inputs: ``(hyper, meta, offsets, truncations)``.

    ``hyper`` ``[L, 64]`` (:func:`hyper_vector`), ``meta`` ``[L, 4]`` int32
    (oldest row, size, ν clipped to S, 0), and the (i, K) draws ``[L, S]``
    of every replay step from ``bits`` ``[L, S, 2]``, as the reference.
    """
    hyper = jax.vmap(hyper_vector)(hparams)
    offsets, truncations = jax.vmap(
        lambda b, x, rho: replay_draws(b, x, rho, spec.k_max)
    )(buffers, bits, hparams.rho)
    oldest = (buffers.position - buffers.size) % buffers.data.shape[-2]
    num_replays = jnp.minimum(num_replays, bits.shape[1])  # j < S always
    meta = jnp.stack(
        [oldest, buffers.size, num_replays, jnp.zeros_like(oldest)], axis=-1
    ).astype(jnp.int32)
    return hyper, meta, offsets, truncations


def fused_replay_loop(
    spec: FusedReplaySpec,
    networks: AcerNetworks,
    agents: AgentState,
    buffers: ReplayBuffer,
    bits: jax.Array,
    num_replays: jax.Array,
    hparams: AcerHParams,
    *,
    interpret: bool = False,
) -> tuple[AgentState, jax.Array]:
    """ν replay steps of every learner, as ``vmap(Learner.replay_loop)``, fused.

    Args:
      spec: from :func:`make_spec`.
      networks: the learner's networks (tree or flat parameters).
      agents: ``[L]``-batched :class:`AgentState` of the fixed-point rule.
      buffers: ``[L]``-batched databases.
      bits: ``[L, S, 2]`` uint32, ``acerjax.acer.replay_bits(key, S)`` per
        learner.
      num_replays: ``[L]`` int32, ν (replay step j runs iff j < ν; 0 for a
        frozen learner).
      hparams: ``[L]``-batched canonical :class:`AcerHParams`.
      interpret: Pallas interpret mode (off a GPU).

    Returns:
      ``(agents, ok [L])``; ``ok`` is the learner's fault test of the new
      parameters and step-rule states (``all_finite`` and ``state_ok``).
    """
    hyper, meta, offsets, truncations = loop_inputs(
        spec, buffers, bits, num_replays, hparams
    )
    fused = jax.vmap(lambda a: pack_agent(spec, networks, a))(agents)
    fused, ok = fused_replay(
        spec,
        fused,
        buffers.data,
        meta,
        offsets,
        truncations,
        hyper,
        interpret=interpret,
    )
    new_agents = jax.vmap(lambda f, a: unpack_agent(networks, f, a))(fused, agents)
    return new_agents, ok


def fused_replay_one(
    spec: FusedReplaySpec,
    networks: AcerNetworks,
    agent: AgentState,
    buffer: ReplayBuffer,
    bits: jax.Array,
    num_replays: jax.Array,
    hparams: AcerHParams,
    *,
    interpret: bool = False,
) -> tuple[AgentState, jax.Array]:
    """:func:`fused_replay_loop` for one learner (unbatched), for use under ``vmap``.

    The learner's replay loop runs per learner inside ``jax.vmap``; vmapping
    a ``pallas_call`` adds a grid axis, so the batch is still one launch.
    ``bits`` is ``[S, 2]``, ``num_replays`` a scalar; returns
    ``(agent, ok)`` with ``ok`` a bool scalar.
    """
    args = (agent, buffer, bits, num_replays, hparams)
    return one_learner(fused_replay_loop, spec, networks, *args, interpret=interpret)


def one_learner(loop, spec, networks, agent, buffer, bits, num_replays, hparams, **kw):
    """A batched drop-in ``loop`` called for one learner (a batch of one)."""
    batched = jax.tree.map(lambda x: x[None], (agent, buffer, bits, num_replays))
    hp = jax.tree.map(lambda x: jnp.asarray(x)[None], hparams)
    agents, ok = loop(spec, networks, *batched, hp, **kw)
    return jax.tree.map(lambda x: x[0], agents), ok[0]
