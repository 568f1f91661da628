"""Per-learner episode metrics: running sums and a fixed-size episode table.

Each learner fills a table of ``max_episodes`` rows by episode index (static
size, so it lives in the scan carry and under ``vmap``): return, length,
success, the mean forward speed (for environments that report one, NaN
otherwise) and the geometric means (eq. 21) of the actor's and the critic's
step-sizes over the episode's steps, β read after each step's replays.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
from flax import struct
from jax.typing import ArrayLike
from optax.tree_utils import tree_where


@struct.dataclass
class EpisodeAccumulator:
    """Running sums of the current episode.

    Attributes:
      ret: ``[]`` sum of rewards so far.
      length: ``[]`` int32 steps so far.
      log_actor_step_size: ``[]`` Σ ln β_θ over the episode's steps.
      log_critic_step_size: ``[]`` Σ ln β_ν over the episode's steps.
      forward_speed: ``[]`` Σ of ``info["forward_speed"]`` (m/s) so far.
    """

    ret: jax.Array
    length: jax.Array
    log_actor_step_size: jax.Array
    log_critic_step_size: jax.Array
    forward_speed: jax.Array


@struct.dataclass
class EpisodeTable:
    """Finished episodes, filled by episode index (``E = max_episodes``).

    Episodes past ``E`` are counted but not stored.

    Attributes:
      ret: ``[E]`` return (undiscounted sum of rewards).
      length: ``[E]`` int32 steps.
      success: ``[E]`` bool, ``info["success"]`` at the last step.
      actor_step_size: ``[E]`` geometric mean of β_θ over the episode's steps
        (eq. 21); the constant itself for constant learners.
      critic_step_size: ``[E]`` the same for β_ν.
      forward_speed: ``[E]`` mean over the episode's steps of
        ``info["forward_speed"]`` (m/s, the half-cheetahs; NaN for an
        environment without one). Unlike the reward per step it holds no
        penalties.
      count: ``[]`` int32 episodes finished.
    """

    ret: jax.Array
    length: jax.Array
    success: jax.Array
    actor_step_size: jax.Array
    critic_step_size: jax.Array
    forward_speed: jax.Array
    count: jax.Array


def episode_init() -> EpisodeAccumulator:
    zero = jnp.float32(0.0)
    return EpisodeAccumulator(zero, jnp.int32(0), zero, zero, zero)


def table_init(size: int) -> EpisodeTable:
    nan = jnp.full((size,), jnp.nan, jnp.float32)
    return EpisodeTable(
        ret=nan,
        length=jnp.zeros((size,), jnp.int32),
        success=jnp.zeros((size,), bool),
        actor_step_size=nan,
        critic_step_size=nan,
        forward_speed=nan,
        count=jnp.int32(0),
    )


def record_step(
    acc: EpisodeAccumulator,
    table: EpisodeTable,
    reward: ArrayLike,
    done: ArrayLike,
    success: ArrayLike,
    step_sizes: tuple[ArrayLike, ArrayLike],
    hparams: Any,
    forward_speed: ArrayLike = jnp.nan,
) -> tuple[EpisodeAccumulator, EpisodeTable]:
    """Add one step to the running episode; on ``done`` write its table row.

    Math:
      β̄ = exp((1/L) Σ_{t ∈ episode} ln β_t) (eq. 21), the constant itself for
      constant learners (no exp∘log rounding).

    Args:
      acc: the running sums.
      table: the episode table.
      reward: this step's reward.
      done: the episode ended with this step (terminated or truncated).
      success: ``info["success"]`` of this step.
      step_sizes: ``(β_θ, β_ν)`` after this step's replays.
      hparams: the learner's ``AcerHParams`` (``use_fixed_point`` and the
        constants ``actor_step_size``, ``critic_step_size``).
      forward_speed: this step's ``info["forward_speed"]`` (m/s); NaN (the
        default) for environments without one.

    Returns:
      ``(acc, table)``: acc restarted after an episode end; the table row
      ``count`` written and ``count`` incremented (rows past the table are
      dropped, the count still grows).

    References:
      Wawrzyński & Tanwani (2013), eq. (21).
    """
    done = jnp.asarray(done, bool)
    beta_actor, beta_critic = step_sizes
    acc = EpisodeAccumulator(
        ret=acc.ret + reward,
        length=acc.length + 1,
        log_actor_step_size=acc.log_actor_step_size + jnp.log(beta_actor),
        log_critic_step_size=acc.log_critic_step_size + jnp.log(beta_critic),
        forward_speed=acc.forward_speed + jnp.asarray(forward_speed, jnp.float32),
    )
    n = acc.length.astype(jnp.float32)
    use_fp = hparams.use_fixed_point
    actor_mean = jnp.where(
        use_fp, jnp.exp(acc.log_actor_step_size / n), hparams.actor_step_size
    )
    critic_mean = jnp.where(
        use_fp, jnp.exp(acc.log_critic_step_size / n), hparams.critic_step_size
    )
    # An out-of-range index makes the write a no-op: rows change only when done.
    index = jnp.where(done, table.count, table.ret.shape[-1])

    def put(column: jax.Array, value: jax.Array) -> jax.Array:
        return column.at[index].set(value, mode="drop")

    table = EpisodeTable(
        ret=put(table.ret, acc.ret),
        length=put(table.length, acc.length),
        success=put(table.success, jnp.asarray(success, bool)),
        actor_step_size=put(table.actor_step_size, actor_mean),
        critic_step_size=put(table.critic_step_size, critic_mean),
        forward_speed=put(table.forward_speed, acc.forward_speed / n),
        count=table.count + done.astype(jnp.int32),
    )
    return tree_where(done, episode_init(), acc), table
