"""The paper's octopus-arm and half-cheetah settings (docs/algorithm.md §6)."""

from __future__ import annotations

from typing import Any

from acerjax.acer.config import AcerConfig, AcerHParams, k_max_for_tail
from acerjax.acer.intensity import LinearRamp
from acerjax.envs.base import Environment
from acerjax.optim import FixedPointHyperParams


def octopus_preset(env: Environment | None = None, **overrides: Any) -> AcerConfig:
    """The octopus-arm setting of Section 6.1.3 (docs/algorithm.md §6).

    N_A = 50, N_C = 100, γ = α = 0.98, ρ = 0.8, b = 2, N = 10⁴, min_capacity =
    1000, comp_steps = 100, α₀ = 0.2 / 0.3, softmax over μ/10 with penalty
    Σ max{0, |μᵢ| − 20}². ``k_max = 41``: the least m with 0.8^(m+1) < 10⁻⁴.

    Args:
      env: the environment (default ``acerjax.envs.octopus.OctopusArm()``).
      **overrides: static fields to change.

    Returns:
      The validated :class:`AcerConfig`.
    """
    if env is None:
        from acerjax.envs.octopus import OctopusArm

        env = OctopusArm()
    hparams = AcerHParams(
        gamma=0.98,
        alpha=0.98,
        rho=0.8,
        b=2.0,
        use_fixed_point=True,
        actor_step_size=1e-3,
        critic_step_size=1e-3,
        actor_fixed_point=FixedPointHyperParams(alpha0=0.2),
        critic_fixed_point=FixedPointHyperParams(alpha0=0.3),
        temperature=10.0,
        penalty_coef=1.0,
        penalty_bound=20.0,
    )
    fields = dict(
        env=env,
        hparams=hparams,
        actor_hidden=50,
        critic_hidden=100,
        buffer_size=10_000,
        k_max=k_max_for_tail(0.8),
        comp_steps=100,
        intensity=LinearRamp(min_capacity=1000),
        max_episodes=2000,
        num_env_steps=150_000,
    )
    fields.update(overrides)
    return AcerConfig(**fields)


def half_cheetah_preset(
    env: Environment | None = None, time_scale: str = "brax", **overrides: Any
) -> AcerConfig:
    """The half-cheetah setting of Section 6.2.3, adapted to actions in [−1, 1].

    N_A = N_C = 160, γ = α = 0.99, ρ = 0.9, b = 2, N = 10⁵, min_capacity = 100,
    comp_steps = 30, α₀ = 0.2 / 0.3. The paper's Gaussian actor acts on a
    ±30 torque range with σ = 5 and penalty 10⁻³ Σ max{0, |μᵢ| − 30}². MJX's
    half-cheetah takes actions in [−1, 1], so means and actions are divided by
    30: σ = 5/30, bound = 1, and c = 10⁻³ · 30² = 0.9, which keeps the penalty
    of a given policy unchanged (|μ| − 30 = 30 (|μ'| − 1)). ``k_max = 87``: the
    least m with 0.9^(m+1) < 10⁻⁴.

    The episode budget comes from the time scale
    (:data:`acerjax.envs.cheetah.TIME_SCALES`): ``max_episodes`` its
    episodes and ``num_env_steps`` its control steps, e.g. 3500 episodes of
    250 steps (8.75·10⁵) for ``"paper"``, 350 of 1000 for ``"brax"``.

    Args:
      env: the environment (default
        ``HalfCheetah.from_time_scale(time_scale)``); a given environment
        should step at the same time scale, as the budget follows
        ``time_scale``.
      time_scale: a key of :data:`acerjax.envs.cheetah.TIME_SCALES`.
      **overrides: static fields to change.

    Raises:
      ValueError: an unknown ``time_scale``.

    Returns:
      The validated :class:`AcerConfig`.
    """
    # Imported here: the octopus preset must not need MuJoCo.
    from acerjax.envs import cheetah

    if time_scale not in cheetah.TIME_SCALES:
        raise ValueError(
            f"time_scale must be one of {list(cheetah.TIME_SCALES)}, got {time_scale!r}"
        )
    scale = cheetah.TIME_SCALES[time_scale]
    if env is None:
        env = cheetah.HalfCheetah.from_time_scale(time_scale)
    return _section_6_2(
        env,
        max_episodes=scale.episodes,
        num_env_steps=scale.env_steps,
        overrides=overrides,
    )


def paper_half_cheetah_preset(
    env: Environment | None = None, **overrides: Any
) -> AcerConfig:
    """Section 6.2.3 on the paper's own half-cheetah (dotRL's simulator).

    The learner of :func:`half_cheetah_preset` (N_A = N_C = 160, σ = 5,
    γ = α = 0.99, ρ = 0.9, b = 2, N = 10⁵, min_capacity = 100, comp_steps =
    30, α₀ = 0.2 / 0.3) with the same 1/30 scaling: dotRL's agent divides its
    ±30 actions by 30 before the environment sees them
    (``ActorCriticAgent.cs`` ``actionScaler``), exactly as here. Budget: the
    paper's 3500 episodes of 250 steps on average (8.75·10⁵ steps, 17 500 s);
    dotRL's episodes run up to 500 steps, so fewer episodes fill it.

    Args:
      env: the environment (default
        ``acerjax.envs.paper_cheetah.PaperHalfCheetah()``, which needs
        ``jax_enable_x64``).
      **overrides: static fields to change.

    Returns:
      The validated :class:`AcerConfig`.
    """
    if env is None:
        from acerjax.envs.paper_cheetah import PaperHalfCheetah

        env = PaperHalfCheetah()
    return _section_6_2(
        env, max_episodes=3500, num_env_steps=3500 * 250, overrides=overrides
    )


def _section_6_2(
    env: Environment,
    *,
    max_episodes: int,
    num_env_steps: int,
    overrides: dict[str, Any],
) -> AcerConfig:
    """The half-cheetah learner of Section 6.2.3, actions scaled by 1/30."""
    hparams = AcerHParams(
        gamma=0.99,
        alpha=0.99,
        rho=0.9,
        b=2.0,
        use_fixed_point=True,
        actor_step_size=1e-5,
        critic_step_size=1e-5,
        actor_fixed_point=FixedPointHyperParams(alpha0=0.2),
        critic_fixed_point=FixedPointHyperParams(alpha0=0.3),
        sigma=5.0 / 30.0,
        penalty_coef=1e-3 * 30.0**2,
        penalty_bound=1.0,
    )
    fields = dict(
        env=env,
        hparams=hparams,
        actor_hidden=160,
        critic_hidden=160,
        buffer_size=100_000,
        k_max=k_max_for_tail(0.9),
        comp_steps=30,
        intensity=LinearRamp(min_capacity=100),
        max_episodes=max_episodes,
        num_env_steps=num_env_steps,
    )
    fields.update(overrides)
    return AcerConfig(**fields)
