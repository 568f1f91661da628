"""Typed configs of the ACER learner: static structure apart from vmappable leaves.

Two objects describe a learner, rejax-style:

* :class:`AcerConfig` — a frozen dataclass of *static* fields: everything that
  fixes shapes or loop lengths (environment, network widths, buffer size,
  ``k_max``, ``comp_steps``, the replay-intensity schedule, the size of the
  episode table). Changing one of them compiles a new program.
* :class:`AcerHParams` — a ``flax.struct.dataclass`` whose every field is a
  numeric leaf (γ, α, ρ, b, step-sizes, α₀ of both fixed-point modules,
  ``use_fixed_point``, σ, …). A batch of settings is an ``AcerHParams`` whose
  leaves have a leading ``[B]`` axis, so a sweep over seeds *and* settings —
  fixed-point learners and constant-step-size learners mixed — is one
  ``jit(vmap(...))`` call.

Both are validated on the host before anything compiles; a bad value raises a
``ValueError`` naming the field. The paper's settings are in
:mod:`acerjax.acer.presets`, batches of settings in :mod:`acerjax.acer.sweep`.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from acerjax.acer.intensity import IntensitySchedule, LinearRamp
from acerjax.acer.perceptron import CONTRACTIONS
from acerjax.acer.policies import PolicyParams
from acerjax.acer.step_rules import DEFAULT_STEP_RULE, StepRule
from acerjax.envs.base import BoxActions, DiscreteActions, Environment

ACTIVATIONS = ("tanh", "logistic")
GRADIENT_FROM = ("auto", "sample", "window", "explicit")
FP_SCALINGS = ("max", "decay", "current")


def _check_int(name: str, value: Any, *, minimum: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise ValueError(f"{name} must be an int, got {value!r}")
    if value < minimum:
        raise ValueError(f"{name} must be >= {minimum}, got {value}")


def k_max_for_tail(rho: float, tail: float = 1e-4) -> int:
    """Smallest window bound ``K_max`` with ``P(K > K_max) = ρ^(K_max+1) < tail``.

    Math:
      K ~ Geom(ρ), P(K = m) = (1 − ρ) ρ^m  ⇒  P(K > m) = ρ^(m+1); the result is
      the least m ≥ 0 with ρ^(m+1) < tail.

    Args:
      rho: the parameter ρ ∈ [0, 1) of the geometric distribution.
      tail: the admissible probability that K is clipped.

    Returns:
      ``K_max`` (a Python int).

    Example:
      >>> k_max_for_tail(0.8), k_max_for_tail(0.9)
      (41, 87)

    References:
      Wawrzyński & Tanwani (2013), eq. (8) and footnote 1.
    """
    if not 0.0 <= rho < 1.0:
        raise ValueError(f"rho must lie in [0, 1), got {rho}")
    if rho == 0.0:
        return 0
    m = max(0, math.ceil(math.log(tail) / math.log(rho)) - 1)
    # Float rounding of the logarithms can be off by one either way: fix up.
    while rho ** (m + 1) >= tail:
        m += 1
    while m > 0 and rho**m < tail:
        m -= 1
    return m


@dataclasses.dataclass(frozen=True)
class FixedPointSettings:
    """Static options of the two fixed-point modules (Algorithm 3, spec §2).

    Attributes:
      scaling: the h̄ rule of lines 24/26: ``"max"`` (default), ``"decay"``,
        ``"current"``.
      k0: number of initial periods spent at the origin.
      n_min: shortest estimation period that may end (≥ 2, spec §2 notes).
      hbar_floor: line 24 option, ``"sq_norm"`` (default) or ``"scaled"``.
      increment: line 25 option, ``"rel"`` (default) or ``"exp"``.
    """

    scaling: str = "max"
    k0: int = 3
    n_min: int = 2
    hbar_floor: str = "sq_norm"
    increment: str = "rel"

    def __post_init__(self):
        if self.scaling not in FP_SCALINGS:
            raise ValueError(
                f"fixed_point.scaling must be in {FP_SCALINGS}, got {self.scaling!r}"
            )
        _check_int("fixed_point.k0", self.k0, minimum=0)
        _check_int("fixed_point.n_min", self.n_min, minimum=2)
        if self.hbar_floor not in ("sq_norm", "scaled"):
            raise ValueError(f"fixed_point.hbar_floor invalid: {self.hbar_floor!r}")
        if self.increment not in ("rel", "exp"):
            raise ValueError(f"fixed_point.increment invalid: {self.increment!r}")


@struct.dataclass
class AcerHParams:
    """Vmappable numeric hyperparameters of one learner (every field is a leaf).

    Scalars for one learner; a leading ``[B]`` axis on every leaf for a batch.
    Defaults are the paper's octopus-arm values (Section 6.1.3).

    Attributes:
      gamma: discount factor γ (eq. 1).
      alpha: α of the randomised truncated estimators (eq. 8).
      rho: ρ of K ~ Geom(ρ) (eq. 8; the paper's λ).
      b: upper limit b > 1 of the truncated importance weights (eq. 8).
      use_fixed_point: 1/True ⇒ step-sizes from the fixed-point modules
        (Algorithm 4); 0/False ⇒ constant step-sizes (Algorithm 2).
      actor_step_size: β_θ of Algorithm 2 (used when ``use_fixed_point`` is 0).
      critic_step_size: β_ν of Algorithm 2 (used when ``use_fixed_point`` is 0).
      fp_alpha0_actor: α₀ of the actor's fixed-point module.
      fp_alpha0_critic: α₀ of the critic's fixed-point module.
      fp_alpha1: α₁ of both fixed-point modules.
      fp_alpha2: α₂ of both fixed-point modules.
      fp_kappa0: κ₀ (tightening of the instability test in the first k₀ periods).
      fp_initial_step_size: β₀ of both fixed-point modules.
      temperature: τ of the softmax actor, P(i) ∝ exp(μᵢ/τ) (eq. 20).
      sigma: σ of the Gaussian actor N(μ, σ²I).
      penalty_coef: c of the penalty l(s, θ) = c Σ max{0, |μᵢ| − bound}².
      penalty_bound: the bound of that penalty.
      rule_index: which method of an
        :class:`~acerjax.acer.step_rules.OptaxMixtureRule` this learner uses
        (an integer ≥ 0, stored as float32 like every leaf; other rules
        ignore it).
    """

    gamma: Any = 0.98
    alpha: Any = 0.98
    rho: Any = 0.8
    b: Any = 2.0
    use_fixed_point: Any = True
    actor_step_size: Any = 1e-3
    critic_step_size: Any = 1e-3
    fp_alpha0_actor: Any = 0.2
    fp_alpha0_critic: Any = 0.3
    fp_alpha1: Any = 0.9
    fp_alpha2: Any = 0.5
    fp_kappa0: Any = 0.5
    fp_initial_step_size: Any = 1.0
    temperature: Any = 10.0
    sigma: Any = 5.0 / 30.0
    penalty_coef: Any = 1.0
    penalty_bound: Any = 20.0
    rule_index: Any = 0

    def policy_params(self) -> PolicyParams:
        """The subset of leaves the policies read."""
        return PolicyParams(
            temperature=self.temperature,
            sigma=self.sigma,
            penalty_coef=self.penalty_coef,
            penalty_bound=self.penalty_bound,
        )


def canonicalize_hparams(hparams: AcerHParams) -> AcerHParams:
    """Cast every leaf to float32 (``use_fixed_point`` to bool), keeping shapes.

    Python floats and float64 NumPy arrays would otherwise change dtypes (and
    so recompile) from one call to the next.
    """
    fields = {
        f.name: jnp.asarray(getattr(hparams, f.name), jnp.float32)
        for f in dataclasses.fields(hparams)
        if f.name != "use_fixed_point"
    }
    fields["use_fixed_point"] = jnp.asarray(hparams.use_fixed_point) != 0
    return AcerHParams(**fields)


@dataclasses.dataclass(frozen=True)
class AcerConfig:
    """Static configuration of the ACER learner (fields fix shapes/loops).

    Attributes:
      env: the environment (an :class:`acerjax.envs.base.Environment`).
      hparams: default numeric hyperparameters (used by ``make_train``'s
        ``train(key)`` when no batch of settings is given).
      actor_hidden: N_A, hidden units of the actor's perceptron.
      critic_hidden: N_C, hidden units of the critic's perceptron.
      activation: sigmoidal hidden unit, ``"tanh"`` (default) or ``"logistic"``.
      buffer_size: N, tuples kept in the replay database.
      k_max: window bound; the estimators read ``k_max + 1`` tuples and K is
        clipped at ``k_max`` (validated against ρ: P(K > k_max) < ``k_tail``).
      k_tail: admissible clipping probability ρ^(k_max+1).
      comp_steps: replay steps per environment step (the length of the masked
        replay scan; ν(t) ≤ comp_steps).
      intensity: the replay-intensity schedule ν(t) (default the spec's linear
        ramp with ``min_capacity = 1000``).
      max_episodes: size of the per-learner episode table.
      num_env_steps: environment steps of ``make_train``'s ``train``.
      fixed_point: static options of the fixed-point modules.
      flat_params: keep each network's parameters (and so the fixed-point
        states) as one vector ``[P]``: far fewer, larger array operations
        per replay step (the GPU runs a replay step launch-bound). Same
        arithmetic; ``Learner.networks.actor_tree`` gives the flax tree.
      gradient_from: how a replay step gets ∇ at the sampled tuple sᵢ
        (same math, different rounding): ``"sample"`` a VJP of a one-state
        forward; ``"window"`` the VJP of the window forward the estimate
        already ran, cotangent on row 0; ``"explicit"`` (flat parameters
        only) the perceptron's own backward at row 0 from the hidden units
        of the window forward (:mod:`acerjax.acer.perceptron`): no extra
        forward, no W×-sized backward. ``"auto"`` (default) picks by
        backend what was measured fastest (``docs/bench_replay.md``):
        ``"explicit"`` on the CPU with flat parameters (16–35 % faster than
        ``"sample"`` at 10 learners), ``"sample"`` elsewhere (on the H100
        ``"sample"`` beat ``"window"``, 49 against 59 kernels per step: the
        batched window backward adds layout transposes).
      contraction: with ``gradient_from="explicit"``, the perceptron layers
        as matmuls (``"dot"``) or as summed broadcast products
        (``"reduce"``: one fusion per layer, no layout transposes for the
        θ/θ* pair).
      replay_unroll: unroll factor of the ``comp_steps`` replay scan (a
        divisor of ``comp_steps`` is best). Same arithmetic; on a GPU an
        unrolled body lets XLA overlap one replay step's critic with the
        next step's actor and saves loop iterations
        (``docs/bench_replay.md``).
    """

    env: Environment
    hparams: AcerHParams = AcerHParams()
    actor_hidden: int = 50
    critic_hidden: int = 100
    activation: str = "tanh"
    buffer_size: int = 10_000
    k_max: int = 41
    k_tail: float = 1e-4
    comp_steps: int = 100
    intensity: IntensitySchedule = LinearRamp(min_capacity=1000)
    max_episodes: int = 2000
    num_env_steps: int = 100_000
    fixed_point: FixedPointSettings = FixedPointSettings()
    flat_params: bool = True
    gradient_from: str = "auto"
    step_rule: StepRule = DEFAULT_STEP_RULE
    contraction: str = "dot"
    replay_unroll: int = 1

    def __post_init__(self):
        if not isinstance(self.env, Environment):
            raise ValueError(f"env must be an acerjax Environment, got {self.env!r}")
        if not isinstance(self.env.action_space, DiscreteActions | BoxActions):
            raise ValueError(f"env.action_space unsupported: {self.env.action_space}")
        if not isinstance(self.hparams, AcerHParams):
            raise ValueError(f"hparams must be AcerHParams, got {type(self.hparams)}")
        for name in (
            "actor_hidden",
            "critic_hidden",
            "buffer_size",
            "max_episodes",
            "replay_unroll",
        ):
            _check_int(name, getattr(self, name), minimum=1)
        for name in ("k_max", "comp_steps", "num_env_steps"):
            _check_int(name, getattr(self, name), minimum=0)
        if self.activation not in ACTIVATIONS:
            raise ValueError(
                f"activation must be one of {ACTIVATIONS}, got {self.activation!r}"
            )
        if not isinstance(self.flat_params, bool):
            raise ValueError(f"flat_params must be a bool, got {self.flat_params!r}")
        if self.gradient_from not in GRADIENT_FROM:
            raise ValueError(
                f"gradient_from must be one of {GRADIENT_FROM},"
                f" got {self.gradient_from!r}"
            )
        if self.gradient_from == "explicit" and not self.flat_params:
            raise ValueError("gradient_from='explicit' needs flat_params=True")
        if self.contraction not in CONTRACTIONS:
            raise ValueError(
                f"contraction must be one of {CONTRACTIONS}, got {self.contraction!r}"
            )
        if not 0.0 < self.k_tail < 1.0:
            raise ValueError(f"k_tail must lie in (0, 1), got {self.k_tail}")
        if not isinstance(self.intensity, IntensitySchedule):
            raise ValueError(
                f"intensity must be an IntensitySchedule: {self.intensity}"
            )
        if not isinstance(self.fixed_point, FixedPointSettings):
            raise ValueError("fixed_point must be FixedPointSettings")
        if not isinstance(self.step_rule, StepRule):
            raise ValueError(
                "step_rule must be a StepRule, e.g. FixedPointRule() or"
                f" OptaxRule('adam'), got {self.step_rule!r}"
            )
        validate_hparams(self, self.hparams)

    def replace(self, **changes: Any) -> AcerConfig:
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    @property
    def window(self) -> int:
        """W = k_max + 1, the number of tuples one estimate reads."""
        return self.k_max + 1


# (field, lower, upper, lower inclusive, upper inclusive); None = unbounded.
_LEAF_RANGES = {
    "gamma": (0.0, 1.0, True, True),
    "alpha": (0.0, 1.0, True, True),
    "rho": (0.0, 1.0, True, False),
    "b": (1.0, None, False, False),
    "actor_step_size": (0.0, None, False, False),
    "critic_step_size": (0.0, None, False, False),
    "fp_alpha0_actor": (0.0, None, False, False),
    "fp_alpha0_critic": (0.0, None, False, False),
    "fp_alpha1": (0.0, 1.0, True, False),
    "fp_alpha2": (0.0, 1.0, False, True),
    "fp_kappa0": (0.0, None, False, False),
    "fp_initial_step_size": (0.0, None, False, False),
    "temperature": (0.0, None, False, False),
    "sigma": (0.0, None, False, False),
    "penalty_coef": (0.0, None, True, False),
    "penalty_bound": (0.0, None, True, False),
    "rule_index": (0.0, None, True, False),
}


def validate_hparams(config: AcerConfig, hparams: AcerHParams) -> None:
    """Check a (possibly batched) ``AcerHParams`` on the host.

    Every leaf must be finite and in range (γ, α ∈ [0, 1]; ρ ∈ [0, 1); b > 1;
    positive step-sizes, α₀, κ₀, β₀, τ, σ; ``use_fixed_point`` ∈ {0, 1}), all
    leaves of a batch must share one shape, and the window must satisfy
    ρ^(k_max+1) < ``config.k_tail`` for every learner.

    Args:
      config: the static config (for ``k_max`` and ``k_tail``).
      hparams: scalars or ``[B]`` leaves; must be concrete (not traced).

    Returns:
      None.

    Raises:
      ValueError: naming the first offending field.

    Example:
      >>> import types  # validation reads only config.k_max and config.k_tail
      >>> static = types.SimpleNamespace(k_max=41, k_tail=1e-4)
      >>> validate_hparams(static, AcerHParams(rho=0.8))
      >>> validate_hparams(static, AcerHParams(rho=0.9))
      Traceback (most recent call last):
      ...
      ValueError: k_max=41 too small for rho=0.9...

    References:
      Wawrzyński & Tanwani (2013), eq. (8), Sections 6.1.3 and 6.2.3.
    """
    shapes = set()
    for f in dataclasses.fields(hparams):
        value = getattr(hparams, f.name)
        if isinstance(value, jax.core.Tracer):
            raise ValueError(f"{f.name} is traced: validate concrete hparams")
        arr = np.asarray(value, dtype=np.float64)
        shapes.add(arr.shape)
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{f.name} must be finite, got {value}")
        if f.name == "use_fixed_point":
            if not np.all((arr == 0) | (arr == 1)):
                raise ValueError(f"use_fixed_point must be 0/1 or bool, got {value}")
            continue
        lo, hi, lo_inc, hi_inc = _LEAF_RANGES[f.name]
        bad = np.zeros(arr.shape, bool)
        if lo is not None:
            bad |= (arr < lo) if lo_inc else (arr <= lo)
        if hi is not None:
            bad |= (arr > hi) if hi_inc else (arr >= hi)
        if np.any(bad):
            lb = ("[" if lo_inc else "(") + f"{lo}"
            ub = f"{hi if hi is not None else 'inf'}" + ("]" if hi_inc else ")")
            raise ValueError(f"{f.name} must lie in {lb}, {ub}, got {value}")
    index = np.asarray(hparams.rule_index, np.float64)
    if np.any(index != np.round(index)):
        raise ValueError(f"rule_index must be an integer, got {hparams.rule_index}")
    methods = getattr(getattr(config, "step_rule", None), "names", None)
    if methods is not None and np.any(index >= len(methods)):
        raise ValueError(
            f"rule_index must be < {len(methods)} (the step rule's methods"
            f" {tuple(methods)}), got {hparams.rule_index}"
        )
    if len(shapes) > 1:
        raise ValueError(f"hparams leaves have different shapes: {sorted(shapes)}")
    rho_max = float(np.max(np.asarray(hparams.rho, np.float64)))
    if rho_max ** (config.k_max + 1) >= config.k_tail:
        need = k_max_for_tail(rho_max, config.k_tail)
        raise ValueError(
            f"k_max={config.k_max} too small for rho={rho_max}: "
            f"P(K > k_max) = rho^(k_max+1) >= k_tail={config.k_tail}; "
            f"need k_max >= {need}"
        )
