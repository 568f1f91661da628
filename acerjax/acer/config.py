"""Typed configs of the ACER learner: static structure apart from vmappable leaves.

Two objects describe a learner, rejax-style: :class:`AcerConfig`, a frozen
dataclass of *static* fields (whatever fixes shapes or loop lengths; changing
one compiles a new program), and :class:`AcerHParams`, numeric leaves. A batch
of settings is an ``AcerHParams`` whose leaves have a leading ``[B]`` axis, so
a sweep over seeds *and* settings — fixed-point learners and constant-step-size
learners mixed — is one ``jit(vmap(...))`` call.

Both are validated on the host before anything compiles; a bad value raises a
``ValueError`` naming the field. The paper's settings are in
:mod:`acerjax.acer.presets`, batches of settings in :mod:`acerjax.acer.sweep`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from acerjax.acer.intensity import LinearRamp
from acerjax.acer.networks import ACTIVATIONS
from acerjax.acer.step_rules import DEFAULT_STEP_RULE, FixedPointRule, StepRule
from acerjax.envs.base import BoxActions, DiscreteActions, Environment
from acerjax.optim import FixedPointHyperParams, check_hyperparams

REPLAY_IMPLS = ("auto", "xla", "pallas")
FUSED_MAX_HIDDEN = 128
"""The widest hidden layer the fused replay is offered for.

Measured on an H200 (50 learners, per environment step, ``docs/kernels.md``):
the octopus's 50/100-unit perceptrons replay in 2.56 ms fused against 7.7 ms
with XLA; the half-cheetah's 160-unit ones (padded to 256) in 22.4 ms fused
against 3.26 ms with XLA, so wider networks replay with XLA.
"""


def check_int(name: str, value: Any, minimum: int = 1) -> None:
    """A ``ValueError`` naming ``name`` unless ``value`` is an int >= ``minimum``."""
    is_int = isinstance(value, int | np.integer) and not isinstance(value, bool)
    if not is_int or value < minimum:
        raise ValueError(f"{name} must be an int >= {minimum}, got {value!r}")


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
    m = 0
    while rho ** (m + 1) >= tail:
        m += 1
    return m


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
      actor_fixed_point: the actor's fixed-point module (α₀ = 0.2, α₁, α₂,
        κ₀, β₀, k₀, n_min, … and the static h̄ options; validated by
        :func:`acerjax.optim.check_hyperparams`).
      critic_fixed_point: the critic's fixed-point module (α₀ = 0.3).
      temperature: τ of the softmax actor, P(i) ∝ exp(μᵢ/τ) (eq. 20); this
        and the next three leaves are the policies' parameters
        (:mod:`acerjax.acer.policies` reads them from the hparams).
      sigma: σ of the Gaussian actor N(μ, σ²I).
      penalty_coef: c of the penalty l(s, θ) = c Σ max{0, |μᵢ| − bound}².
      penalty_bound: the bound of that penalty.
      rule_index: the method of an
        :class:`~acerjax.acer.step_rules.OptaxMixtureRule` this learner uses
        (read and validated by that rule only; other rules ignore it).
    """

    gamma: Any = 0.98
    alpha: Any = 0.98
    rho: Any = 0.8
    b: Any = 2.0
    use_fixed_point: Any = True
    actor_step_size: Any = 1e-3
    critic_step_size: Any = 1e-3
    actor_fixed_point: FixedPointHyperParams = FixedPointHyperParams(alpha0=0.2)
    critic_fixed_point: FixedPointHyperParams = FixedPointHyperParams(alpha0=0.3)
    temperature: Any = 10.0
    sigma: Any = 5.0 / 30.0
    penalty_coef: Any = 1.0
    penalty_bound: Any = 20.0
    rule_index: Any = 0

    def coded(self) -> AcerHParams:
        """A copy whose fixed-point options are codes: every leaf a number.

        (:meth:`acerjax.optim.FixedPointHyperParams.coded`; e.g. before
        ``jax.tree.map`` over the leaves.)
        """
        return self.replace(
            actor_fixed_point=self.actor_fixed_point.coded(),
            critic_fixed_point=self.critic_fixed_point.coded(),
        )


def canonicalize_hparams(hparams: AcerHParams) -> AcerHParams:
    """Cast every leaf to float32 (``use_fixed_point`` to bool), keeping shapes.

    Python floats and float64 NumPy arrays would otherwise change dtypes (and
    so recompile) from one call to the next. The fixed-point options become
    their codes (:meth:`AcerHParams.coded`), so learners with different
    options can be stacked into one batch.
    """
    as_float = jax.tree.map(lambda x: jnp.asarray(x, jnp.float32), hparams.coded())
    return as_float.replace(use_fixed_point=jnp.asarray(hparams.use_fixed_point) != 0)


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
      intensity: the replay-intensity schedule ν(t) (default the linear
        ramp of ``docs/algorithm.md`` §2 with ``min_capacity = 1000``; any
        hashable callable ``(t, comp_steps) -> int32``).
      max_episodes: size of the per-learner episode table.
      num_env_steps: environment steps of ``make_train``'s ``train``.
      step_rule: how θ and ν move given the gradient estimates (default the
        paper's fixed-point/constant rule, :mod:`acerjax.acer.step_rules`).
      replay_impl: how the replay loop runs: ``"xla"`` (the readable
        reference: a ``lax.scan`` of the replay step), ``"pallas"`` (the
        fused kernel :mod:`acerjax.kernels.replay`, one launch per
        environment step for all learners; Pallas interpret mode off a GPU)
        or ``"auto"`` (default): the faster one measured for the backend
        and these networks (:attr:`effective_replay_impl`). ``"pallas"``
        supports the fixed-point/constant rule
        (:class:`~acerjax.acer.step_rules.FixedPointRule`) only, with
        hidden layers of at most :data:`FUSED_MAX_HIDDEN` units.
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
    intensity: Callable[..., jax.Array] = LinearRamp(min_capacity=1000)
    max_episodes: int = 2000
    num_env_steps: int = 100_000
    step_rule: StepRule = DEFAULT_STEP_RULE
    replay_impl: str = "auto"

    def __post_init__(self):
        if not isinstance(self.env, Environment):
            raise ValueError(f"env must be an acerjax Environment, got {self.env!r}")
        if not isinstance(self.env.action_space, DiscreteActions | BoxActions):
            raise ValueError(f"env.action_space unsupported: {self.env.action_space}")
        if not isinstance(self.hparams, AcerHParams):
            raise ValueError(f"hparams must be AcerHParams, got {type(self.hparams)}")
        for name in ("actor_hidden", "critic_hidden", "buffer_size", "max_episodes"):
            check_int(name, getattr(self, name))
        for name in ("k_max", "comp_steps", "num_env_steps"):
            check_int(name, getattr(self, name), 0)
        if self.activation not in ACTIVATIONS:
            raise ValueError(
                f"activation must be one of {tuple(ACTIVATIONS)},"
                f" got {self.activation!r}"
            )
        if not 0.0 < self.k_tail < 1.0:
            raise ValueError(f"k_tail must lie in (0, 1), got {self.k_tail}")
        if not callable(self.intensity):
            raise ValueError(
                "intensity must be a callable (t, comp_steps) -> int32, e.g."
                f" LinearRamp(min_capacity=1000), got {self.intensity!r}"
            )
        if not isinstance(self.step_rule, StepRule):
            raise ValueError(
                "step_rule must be a StepRule, e.g. FixedPointRule() or"
                f" OptaxRule('adam'), got {self.step_rule!r}"
            )
        self._check_replay_impl()
        validate_hparams(self, self.hparams)

    def _check_replay_impl(self) -> None:
        if self.replay_impl not in REPLAY_IMPLS:
            raise ValueError(
                f"replay_impl must be one of {REPLAY_IMPLS}, got {self.replay_impl!r}"
            )
        if self.replay_impl == "pallas" and (why := self._fused_replay_refusal()):
            raise ValueError(why)

    def _fused_replay_refusal(self) -> str | None:
        """Why ``replay_impl="pallas"`` is refused for this config (None: it is not)."""
        widest = max(self.actor_hidden, self.critic_hidden)
        if widest > FUSED_MAX_HIDDEN:
            return (
                f"replay_impl='pallas' is offered for hidden layers of at most"
                f" {FUSED_MAX_HIDDEN} units (it loses to XLA beyond: 22.4 ms vs"
                f" 3.26 ms per environment step for 160 units on an H200), got"
                f" actor_hidden={self.actor_hidden},"
                f" critic_hidden={self.critic_hidden}; use replay_impl='xla'"
            )
        if not isinstance(self.step_rule, FixedPointRule):
            return (
                "replay_impl='pallas' supports only the fixed-point/constant step"
                f" rule FixedPointRule(), got step_rule={self.step_rule!r};"
                " use replay_impl='xla'"
            )
        return None

    @property
    def effective_replay_impl(self) -> str:
        """``replay_impl``, with ``"auto"`` resolved by :func:`default_replay_impl`."""
        if self.replay_impl == "auto":
            return default_replay_impl(self)
        return self.replay_impl

    def fused_replay_applies(self) -> bool:
        """Whether ``replay_impl="pallas"`` would be accepted for this config."""
        return self._fused_replay_refusal() is None

    def replace(self, **changes: Any) -> AcerConfig:
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)


def default_replay_impl(config: AcerConfig, backend: str | None = None) -> str:
    """``"pallas"`` on a GPU where the fused replay applies and won, else ``"xla"``.

    The choice follows the measurements of ``docs/kernels.md``: on a GPU the
    fused kernel is faster for networks up to :data:`FUSED_MAX_HIDDEN`
    hidden units; off a GPU it runs in Pallas interpret mode (slow), so the
    CPU replays with XLA.
    """
    backend = backend or jax.default_backend()
    if backend == "gpu" and config.fused_replay_applies():
        return "pallas"
    return "xla"


# The admissible interval of each leaf (the fixed-point modules' leaves are
# checked by their own class, the mixture rule's ``rule_index`` by that rule;
# ``use_fixed_point`` is 0/1).
_LEAF_RANGES = {
    "gamma": "[0, 1]",
    "alpha": "[0, 1]",
    "rho": "[0, 1)",
    "b": "(1, inf)",
    "actor_step_size": "(0, inf)",
    "critic_step_size": "(0, inf)",
    "temperature": "(0, inf)",
    "sigma": "(0, inf)",
    "penalty_coef": "[0, inf)",
    "penalty_bound": "[0, inf)",
    "use_fixed_point": "{0, 1}",
}


def _check_range(name: str, arr: np.ndarray, value: Any) -> None:
    interval = _LEAF_RANGES[name]
    lo, hi = (float(x) for x in interval[1:-1].split(","))
    if interval[0] == "{":
        ok = (arr == lo) | (arr == hi)
    else:
        ok = (arr >= lo) if interval[0] == "[" else (arr > lo)
        ok &= (arr <= hi) if interval[-1] == "]" else (arr < hi)
    if not np.all(ok):
        raise ValueError(f"{name} must lie in {interval}, got {value}")


def _check_fixed_point(name: str, hp: FixedPointHyperParams) -> None:
    """Each learner's module through :func:`acerjax.optim.check_hyperparams`."""
    leaves = {  # an option's name stays as it is
        f.name: np.asarray(getattr(hp, f.name), np.float64).reshape(-1)
        for f in dataclasses.fields(hp)
        if not isinstance(getattr(hp, f.name), str)
    }
    for i in range(max(len(v) for v in leaves.values())):
        one = hp.replace(**{k: float(v[i % len(v)]) for k, v in leaves.items()})
        try:
            check_hyperparams(one)
        except ValueError as err:
            raise ValueError(f"{name}.{err}") from None


def validate_hparams(config: AcerConfig, hparams: AcerHParams) -> None:
    """Check a (possibly batched) ``AcerHParams`` on the host.

    Every leaf must be finite and in range (γ, α ∈ [0, 1]; ρ ∈ [0, 1); b > 1;
    positive step-sizes, τ, σ; ``use_fixed_point`` ∈ {0, 1}); each
    learner's fixed-point modules must pass
    :func:`acerjax.optim.check_hyperparams`, and the step rule's own leaves
    its :meth:`~acerjax.acer.step_rules.StepRule.validate`; all leaves of a
    batch must share one shape, and the window must satisfy
    ρ^(k_max+1) < ``config.k_tail`` for every learner.

    ``config`` supplies ``k_max``, ``k_tail`` and ``step_rule``; ``hparams``
    has scalar or ``[B]`` leaves and must be concrete (not traced). Raises a
    ``ValueError`` naming the first offending field.

    Example:
      >>> import types  # validation reads only k_max, k_tail and step_rule
      >>> static = types.SimpleNamespace(k_max=41, k_tail=1e-4, step_rule=None)
      >>> validate_hparams(static, AcerHParams(rho=0.8))
      >>> validate_hparams(static, AcerHParams(rho=0.9))
      Traceback (most recent call last):
      ...
      ValueError: k_max=41 too small for rho=0.9...

    References:
      Wawrzyński & Tanwani (2013), eq. (8), Sections 6.1.3 and 6.2.3.
    """
    shapes = set()
    for path, value in jax.tree_util.tree_flatten_with_path(hparams)[0]:
        name = ".".join(getattr(k, "name", str(k)) for k in path)
        if isinstance(value, jax.core.Tracer):
            raise ValueError(f"{name} is traced: validate concrete hparams")
        if isinstance(value, str):  # a fixed-point option's name: checked below
            continue
        arr = np.asarray(value, dtype=np.float64)
        shapes.add(arr.shape)
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{name} must be finite, got {value}")
        if name in _LEAF_RANGES:
            _check_range(name, arr, value)
    if len(shapes) > 1:
        raise ValueError(f"hparams leaves have different shapes: {sorted(shapes)}")
    for name in ("actor_fixed_point", "critic_fixed_point"):
        _check_fixed_point(name, getattr(hparams, name))
    if config.step_rule is not None:
        config.step_rule.validate(hparams)
    rho_max = float(np.max(np.asarray(hparams.rho, np.float64)))
    if rho_max ** (config.k_max + 1) >= config.k_tail:
        need = k_max_for_tail(rho_max, config.k_tail)
        raise ValueError(
            f"k_max={config.k_max} too small for rho={rho_max}: "
            f"P(K > k_max) = rho^(k_max+1) >= k_tail={config.k_tail}; "
            f"need k_max >= {need}"
        )
