"""The replay database: a per-learner ring buffer of the N most recent tuples.

Each tuple is ⟨s, a, ln π(a|s) at acting time, r, s′, terminated, truncated⟩
(Algorithm 2, line 11; the density is stored as its logarithm, so density
ratios are exact differences of logs). ``s′`` is the true next state, also at
the end of an episode (the auto-reset wrapper hands it over).

Layout for the GPU: all fields of a tuple are packed into one float32 row, so
the database is one ``[N, D]`` array; writing a tuple is one
``dynamic_update_slice`` and reading an estimator's window of W consecutive
tuples is **one** gather, whatever the number of fields. Discrete actions are
stored as floats (exact below 2²⁴), booleans as 0/1.

Indices: tuples are addressed by their *logical* offset u ∈ [0, size) from the
oldest stored tuple; the physical row is (oldest + u) mod N, so a window may
wrap around the end of the array. Rows of a window past the newest tuple are
flagged invalid and the window is marked ended at the newest tuple: nothing
outside the stored range influences an estimate.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from jax.typing import ArrayLike


@struct.dataclass
class Transition:
    """One tuple (unbatched shapes; a window adds a leading ``[W]``).

    Attributes:
      obs: ``[O]`` s.
      action: ``[]`` int32 (discrete) or ``[A]`` float32 (continuous).
      log_prob: ``[]`` ln π(a; s, θ) when the action was taken.
      reward: ``[]`` r.
      next_obs: ``[O]`` the true s′.
      terminated: ``[]`` bool, s′ is terminal.
      truncated: ``[]`` bool, the episode was cut after this tuple.
    """

    obs: jax.Array
    action: jax.Array
    log_prob: jax.Array
    reward: jax.Array
    next_obs: jax.Array
    terminated: jax.Array
    truncated: jax.Array


@dataclasses.dataclass(frozen=True)
class TransitionLayout:
    """Static column layout of a packed tuple row.

    Attributes:
      observation_size: O.
      action_shape: ``()`` (discrete) or ``(A,)``.
      discrete: actions are integers.
    """

    observation_size: int
    action_shape: tuple[int, ...]
    discrete: bool

    @property
    def action_size(self) -> int:
        """Columns taken by the action."""
        return 1 if not self.action_shape else self.action_shape[0]

    @property
    def row_size(self) -> int:
        """D = 2 O + action columns + 4 (log-prob, reward, two flags)."""
        return 2 * self.observation_size + self.action_size + 4

    def pack(self, t: Transition) -> jax.Array:
        """``Transition`` (unbatched) → ``[D]`` float32 row (fields in order)."""
        return jnp.concatenate(
            [jnp.asarray(x, jnp.float32).reshape(-1) for x in jax.tree.leaves(t)]
        )

    def unpack(self, rows: jax.Array) -> Transition:
        """``[..., D]`` rows → ``Transition`` with leading ``[...]``."""
        o, a = self.observation_size, self.action_size
        lead = rows.shape[:-1]
        obs, action, log_prob, reward, next_obs, terminated, truncated = jnp.split(
            rows, np.cumsum([o, a, 1, 1, o, 1]), axis=-1
        )
        if self.discrete:
            action = action[..., 0].astype(jnp.int32)
        else:
            action = action.reshape(*lead, *self.action_shape)
        return Transition(
            obs=obs,
            action=action,
            log_prob=log_prob[..., 0],
            reward=reward[..., 0],
            next_obs=next_obs,
            terminated=terminated[..., 0] > 0.5,
            truncated=truncated[..., 0] > 0.5,
        )


@struct.dataclass
class ReplayBuffer:
    """Ring buffer of the N most recent tuples of one learner.

    Attributes:
      data: ``[N, D]`` float32 packed rows.
      position: int32, the row the next tuple is written to.
      size: int32, tuples stored (≤ N).
      layout: static :class:`TransitionLayout`.
    """

    data: jax.Array
    position: jax.Array
    size: jax.Array
    layout: TransitionLayout = struct.field(pytree_node=False)

    @property
    def capacity(self) -> int:
        """N."""
        return self.data.shape[-2]


def buffer_init(capacity: int, layout: TransitionLayout) -> ReplayBuffer:
    """An empty database of ``capacity`` rows.

    Example:
      >>> buf = buffer_init(4, TransitionLayout(2, (), True))
      >>> buf.data.shape, int(buf.size)
      ((4, 9), 0)
    """
    if capacity < 1:
        raise ValueError(f"buffer capacity must be >= 1, got {capacity}")
    return ReplayBuffer(
        data=jnp.zeros((capacity, layout.row_size), jnp.float32),
        position=jnp.int32(0),
        size=jnp.int32(0),
        layout=layout,
    )


def buffer_add(
    buffer: ReplayBuffer, transition: Transition, valid: ArrayLike = True
) -> ReplayBuffer:
    """Register a tuple, overwriting the oldest one when full (Algorithm 2, 11–12).

    Args:
      buffer: the database.
      transition: one unbatched tuple.
      valid: bool scalar; when False the database is left bit-identical (the
        fault-isolation path uses it instead of a ``where`` over ``[N, D]``).

    Returns:
      The updated database.

    Example:
      >>> layout = TransitionLayout(1, (), True)
      >>> t = Transition(jnp.ones(1), 0, 0.0, 1.0, jnp.ones(1), False, False)
      >>> int(buffer_add(buffer_init(3, layout), t).size)
      1
    """
    valid = jnp.asarray(valid, bool)
    capacity = buffer.capacity
    row = buffer.layout.pack(transition)
    old = jax.lax.dynamic_slice_in_dim(buffer.data, buffer.position, 1, axis=0)[0]
    row = jnp.where(valid, row, old)
    data = jax.lax.dynamic_update_slice_in_dim(
        buffer.data, row[None], buffer.position, axis=0
    )
    step = valid.astype(jnp.int32)
    return buffer.replace(
        data=data,
        position=(buffer.position + step) % capacity,
        size=jnp.minimum(buffer.size + step, capacity),
    )


def offset_from_bits(buffer: ReplayBuffer, bits: jax.Array) -> jax.Array:
    """i uniform among the stored tuples (offset from the oldest), from 32 bits.

    Math:
      i = bits mod size (0 when the database is empty; callers mask such
      replay steps). The modulo bias is below size / 2³² (< 3·10⁻⁵ for a
      database of 10⁵ tuples).

    Args:
      buffer: the database.
      bits: a uint32 scalar of random bits.

    Returns:
      int32 scalar i. One draw from a key:
      ``offset_from_bits(buffer, jax.random.bits(key, (), jnp.uint32))``.

    References:
      Wawrzyński & Tanwani (2013), Algorithm 2 line 5, Algorithm 4 line 7.
    """
    size = jnp.maximum(buffer.size, 1).astype(jnp.uint32)
    return (jnp.asarray(bits, jnp.uint32) % size).astype(jnp.int32)


@struct.dataclass
class Window:
    """W consecutive tuples starting at the sampled one (time-major ``[W, ...]``).

    Attributes:
      transition: ``Transition`` with leading ``[W]``.
      valid: ``[W]`` bool, the row holds a stored tuple (u + j < size).
      ended: ``[W]`` bool, the trajectory cannot continue after j: terminated,
        truncated, the newest stored tuple, or an invalid row.
    """

    transition: Transition
    valid: jax.Array
    ended: jax.Array


def read_window(buffer: ReplayBuffer, offset: ArrayLike, length: int) -> Window:
    """Gather ``length`` tuples from logical ``offset`` on, with validity masks.

    Args:
      buffer: the database.
      offset: int32 logical offset u of the first tuple (from
        :func:`offset_from_bits`).
      length: static W.

    Returns:
      A :class:`Window` (one gather of ``[W, D]`` rows).

    Example:
      >>> layout = TransitionLayout(1, (), True)
      >>> t = Transition(jnp.ones(1), 0, 0.0, 1.0, jnp.ones(1), False, False)
      >>> w = read_window(buffer_add(buffer_init(3, layout), t), 0, 2)
      >>> w.valid.tolist(), w.ended.tolist()
      ([True, False], [True, True])
    """
    capacity = buffer.capacity
    oldest = (buffer.position - buffer.size) % capacity
    j = jnp.arange(length, dtype=jnp.int32)
    logical = jnp.asarray(offset, jnp.int32) + j
    rows = jnp.take(buffer.data, (oldest + logical) % capacity, axis=0)
    transition = buffer.layout.unpack(rows)
    valid = logical < buffer.size
    newest = logical == buffer.size - 1
    ended = transition.terminated | transition.truncated | newest | ~valid
    return Window(transition=transition, valid=valid, ended=ended)
