"""Brax's own PPO and SAC on the acerjax half-cheetah, recording eval curves.

The environment is the one our learner steps: :class:`BraxHalfCheetah` puts
brax's ``Env`` interface on :class:`acerjax.envs.cheetah.HalfCheetah` (brax's
``halfcheetah`` model, observation and reward, on MJX or MuJoCo's C engine),
with the same time scale and ``opt.iterations`` / ``opt.ls_iterations``;
brax's training wrappers add the episode limit (``episode_length``) and the
auto-reset. Brax's policies are tanh-squashed Gaussians, so their actions are
already in [-1, 1] and the environment's action clipping changes nothing.

Hyperparameters (:data:`PUBLISHED`):

- PPO: the ``'halfcheetah'`` entry of the ``train_fn`` dict in brax's training
  colab, ``notebooks/training.ipynb`` ("Training some pre-included Brax
  environments", https://github.com/google/brax/blob/main/notebooks/training.ipynb).
- SAC: that colab has **no** half-cheetah SAC entry (its SAC entries are
  ``'hopper'`` and ``'walker2d'``); brax's sweep README
  (``datasets/README.md``) lists the ranges swept for SAC on half-cheetah but
  not the winner. We use the colab's SAC ``'hopper'`` entry, brax's published
  SAC setting for a 1000-step locomotion task; it is a stand-in, not a tuned
  half-cheetah setting.

Networks are brax's defaults (PPO policy 4 x 32, value 5 x 256; SAC 2 x 256),
as in the colab; they are recorded explicitly with the other hyperparameters.
"""

from __future__ import annotations

import dataclasses
import functools
import inspect
import math
import time
from collections.abc import Callable, Mapping
from typing import Any

import jax
import jax.numpy as jnp

try:
    from brax import envs as brax_envs
    from brax.training.agents.ppo import networks as ppo_networks
    from brax.training.agents.ppo import train as ppo_train
    from brax.training.agents.sac import networks as sac_networks
    from brax.training.agents.sac import train as sac_train
except ImportError as err:
    raise ImportError(
        "the Brax peers (acerjax.peers) need the optional mjx extra:"
        " pip install 'acerjax[mjx]'"
    ) from err

from acerjax.peers.compat import install_device_put_replicated

METHODS = ("ppo", "sac")

# brax notebooks/training.ipynb, train_fn['halfcheetah'] (ppo.train).
_PPO_HALFCHEETAH = dict(
    num_timesteps=50_000_000,
    num_evals=20,
    reward_scaling=1,
    episode_length=1000,
    normalize_observations=True,
    action_repeat=1,
    unroll_length=20,
    num_minibatches=32,
    num_updates_per_batch=8,
    discounting=0.95,
    learning_rate=3e-4,
    entropy_cost=1e-3,
    num_envs=2048,
    batch_size=512,
    seed=3,
)

# brax notebooks/training.ipynb, train_fn['hopper'] (sac.train): the colab's
# only SAC locomotion settings are hopper and walker2d, none for halfcheetah.
_SAC_HOPPER = dict(
    num_timesteps=6_553_600,
    num_evals=20,
    reward_scaling=30,
    episode_length=1000,
    normalize_observations=True,
    action_repeat=1,
    discounting=0.997,
    learning_rate=6e-4,
    num_envs=128,
    batch_size=512,
    grad_updates_per_step=64,
    max_devices_per_host=1,
    max_replay_size=1048576,
    min_replay_size=8192,
    seed=1,
)

PUBLISHED: dict[str, dict[str, Any]] = {"ppo": _PPO_HALFCHEETAH, "sac": _SAC_HOPPER}

SOURCES = {
    "ppo": (
        "brax notebooks/training.ipynb, train_fn['halfcheetah'] (ppo.train); "
        "networks: brax make_ppo_networks defaults"
    ),
    "sac": (
        "brax notebooks/training.ipynb, train_fn['hopper'] (sac.train): the "
        "colab publishes no halfcheetah SAC setting; networks: brax "
        "make_sac_networks defaults"
    ),
}

# CPU smoke size: the published setting with everything that costs time shrunk.
TINY: dict[str, dict[str, Any]] = {
    "ppo": dict(
        num_timesteps=400,
        num_evals=2,
        num_envs=4,
        batch_size=4,
        num_minibatches=2,
        unroll_length=5,
        num_updates_per_batch=1,
        num_eval_envs=2,
        policy_hidden_layer_sizes=(8,),
        value_hidden_layer_sizes=(8,),
    ),
    "sac": dict(
        num_timesteps=200,
        num_evals=2,
        num_envs=4,
        batch_size=8,
        grad_updates_per_step=2,
        max_replay_size=1024,
        min_replay_size=32,
        num_eval_envs=2,
        hidden_layer_sizes=(8,),
    ),
}

_TRAIN = {"ppo": ppo_train.train, "sac": sac_train.train}
_NETWORKS = {
    "ppo": ppo_networks.make_ppo_networks,
    "sac": sac_networks.make_sac_networks,
}
_NETWORK_KEYS = {
    "ppo": ("policy_hidden_layer_sizes", "value_hidden_layer_sizes"),
    "sac": ("hidden_layer_sizes",),
}
# Set by run_peer itself, never by a caller.
_RESERVED = ("environment", "progress_fn", "network_factory", "eval_env")


def _check_method(method: str) -> None:
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")


def _network_defaults(method: str) -> dict[str, tuple[int, ...]]:
    params = inspect.signature(_NETWORKS[method]).parameters
    return {k: tuple(params[k].default) for k in _NETWORK_KEYS[method]}


def peer_hyperparameters(
    method: str,
    *,
    size: str = "published",
    overrides: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """The keyword arguments for brax's ``train`` plus the network sizes.

    Args:
      method: ``"ppo"`` or ``"sac"``.
      size: ``"published"`` (:data:`PUBLISHED`) or ``"tiny"`` (the published
        setting with :data:`TINY`'s sizes, for a CPU smoke run).
      overrides: keys of brax's ``train`` (e.g. ``num_timesteps``) or network
        sizes (``policy_hidden_layer_sizes``, ``value_hidden_layer_sizes`` for
        PPO; ``hidden_layer_sizes`` for SAC), applied last.

    Returns:
      A new dict; network sizes are tuples, filled with brax's defaults.

    Example:
      >>> hp = peer_hyperparameters("ppo", overrides={"num_timesteps": 10**6})
      >>> hp["num_envs"], hp["num_timesteps"], hp["value_hidden_layer_sizes"]
      (2048, 1000000, (256, 256, 256, 256, 256))
      >>> peer_hyperparameters("sac", size="tiny")["hidden_layer_sizes"]
      (8,)
    """
    _check_method(method)
    if size not in ("published", "tiny"):
        raise ValueError(f"size must be 'published' or 'tiny', got {size!r}")
    hp = {**_network_defaults(method), **PUBLISHED[method]}
    if size == "tiny":
        hp.update(TINY[method])
    hp.update(overrides or {})
    allowed = set(inspect.signature(_TRAIN[method]).parameters) | set(
        _NETWORK_KEYS[method]
    )
    unknown = sorted(set(hp) - allowed)
    reserved = sorted(set(hp) & set(_RESERVED))
    if unknown or reserved:
        raise ValueError(
            f"not {method} train arguments: {unknown}; set by run_peer: {reserved}"
        )
    for k in _NETWORK_KEYS[method]:
        hp[k] = tuple(int(n) for n in hp[k])
    return hp


class BraxHalfCheetah(brax_envs.Env):
    """:class:`acerjax.envs.cheetah.HalfCheetah` behind brax's ``Env`` interface.

    ``State.pipeline_state`` is the half-cheetah's state; ``done`` is its
    ``terminated`` (never); the time limit is brax's ``EpisodeWrapper``'s
    (``episode_length``). ``metrics`` are brax's halfcheetah's.

    Args:
      env: the half-cheetah to wrap.
    """

    def __init__(self, env):
        self._env = env
        self._params = env.default_params

    @property
    def cheetah(self):
        """The wrapped :class:`acerjax.envs.cheetah.HalfCheetah`."""
        return self._env

    def reset(self, rng: jax.Array) -> brax_envs.State:
        obs, state = self._env.reset(rng, self._params)
        zero = jnp.zeros(())
        metrics = dict.fromkeys(
            ("x_position", "x_velocity", "reward_ctrl", "reward_run"), zero
        )
        return brax_envs.State(state, obs, zero, zero, metrics)

    def step(self, state: brax_envs.State, action: jax.Array) -> brax_envs.State:
        obs, new, reward, terminated, _, info = self._env.step(
            jax.random.key(0), state.pipeline_state, action, self._params
        )
        metrics = {
            **state.metrics,
            "x_position": info["x_position"],
            "x_velocity": info["forward_reward"],
            "reward_run": info["forward_reward"],
            "reward_ctrl": -info["ctrl_cost"],
        }
        return state.replace(
            pipeline_state=new,
            obs=obs,
            reward=reward,
            done=terminated.astype(reward.dtype),
            metrics=metrics,
        )

    @property
    def observation_size(self) -> int:
        return self._env.observation_size

    @property
    def action_size(self) -> int:
        return self._env.action_space.dim

    @property
    def backend(self) -> str:
        return self._env.backend

    @property
    def dt(self) -> float:
        return self._env.dt


def brax_cheetah(
    solver_iterations: int = 4,
    ls_iterations: int = 8,
    time_scale: str = "brax",
    backend: str = "auto",
) -> BraxHalfCheetah:
    """Our learner's half-cheetah as a brax env (same solver and time scale).

    Args:
      solver_iterations: ``opt.iterations`` (the sweep's default 4).
      ls_iterations: ``opt.ls_iterations`` (the sweep's default 8).
      time_scale: a :data:`acerjax.envs.cheetah.TIME_SCALES` name.
      backend: the physics backend (``"auto"``: C engine on the CPU).

    Returns:
      ``HalfCheetah.from_time_scale(...)`` in :class:`BraxHalfCheetah`.
    """
    from acerjax.envs.cheetah import HalfCheetah  # loads MuJoCo: on demand

    return BraxHalfCheetah(
        HalfCheetah.from_time_scale(
            time_scale,
            solver_iterations=solver_iterations,
            ls_iterations=ls_iterations,
            backend=backend,
        )
    )


@dataclasses.dataclass(frozen=True)
class EvalPoint:
    """One brax evaluation (``progress_fn`` call).

    Attributes:
      env_steps: training environment steps so far (SAC's include the replay
        prefill).
      wall_clock_s: seconds since ``train`` was called: compilation, prefill,
        training and evaluations included.
      eval_return: mean undiscounted return of brax's eval episodes
        (``eval/episode_reward``; ``num_eval_envs`` episodes of
        ``episode_length`` steps, stochastic policy unless
        ``deterministic_eval``).
      eval_return_std: their standard deviation (``eval/episode_reward_std``).
      train_walltime_s: brax's ``training/walltime``: time inside the training
        epochs (the first includes its compilation; NaN before training).
      eval_walltime_s: brax's ``eval/walltime``: time inside evaluations.
      training_sps: brax's ``training/sps`` of the last epoch (NaN before).
    """

    env_steps: int
    wall_clock_s: float
    eval_return: float
    eval_return_std: float
    train_walltime_s: float
    eval_walltime_s: float
    training_sps: float


class BudgetReached(Exception):
    """Raised from ``progress_fn`` to stop brax's ``train`` after the budget."""


def _metric(metrics: Mapping[str, Any], key: str) -> float:
    value = metrics.get(key)
    return math.nan if value is None else float(value)


class EvalRecorder:
    """Brax ``progress_fn`` that records :class:`EvalPoint` and enforces a budget.

    Args:
      time_budget_s: after an evaluation that ends later than this many seconds
        after :meth:`start`, raise :class:`BudgetReached` (brax's loop has no
        other exit); None for no budget.
      on_point: called with the list of points after each new one (e.g. to
        write a CSV as the run goes).
      clock: seconds, monotonic.

    Example:
      >>> ticks = iter([0.0, 5.0, 12.0])
      >>> rec = EvalRecorder(time_budget_s=10.0, clock=lambda: next(ticks))
      >>> rec.start()
      >>> rec(0, {"eval/episode_reward": -1.0})
      >>> try:
      ...     rec(1000, {"eval/episode_reward": 3.0, "training/sps": 50.0})
      ... except BudgetReached:
      ...     print("stopped after", [p.env_steps for p in rec.points])
      stopped after [0, 1000]
    """

    def __init__(
        self,
        *,
        time_budget_s: float | None = None,
        on_point: Callable[[list[EvalPoint]], None] | None = None,
        clock: Callable[[], float] = time.perf_counter,
    ):
        self.time_budget_s = time_budget_s
        self.on_point = on_point
        self._clock = clock
        self._t0: float | None = None
        self.points: list[EvalPoint] = []

    def start(self) -> None:
        """Starts the wall clock (call right before brax's ``train``)."""
        self._t0 = self._clock()

    def elapsed(self) -> float:
        """Seconds since :meth:`start`."""
        if self._t0 is None:
            raise RuntimeError("EvalRecorder.start() was not called")
        return self._clock() - self._t0

    def __call__(self, step: int, metrics: Mapping[str, Any]) -> None:
        wall = self.elapsed()
        self.points.append(
            EvalPoint(
                env_steps=int(step),
                wall_clock_s=wall,
                eval_return=_metric(metrics, "eval/episode_reward"),
                eval_return_std=_metric(metrics, "eval/episode_reward_std"),
                train_walltime_s=_metric(metrics, "training/walltime"),
                eval_walltime_s=_metric(metrics, "eval/walltime"),
                training_sps=_metric(metrics, "training/sps"),
            )
        )
        if self.on_point is not None:
            self.on_point(self.points)
        if self.time_budget_s is not None and wall > self.time_budget_s:
            raise BudgetReached(f"{wall:.1f} s > budget {self.time_budget_s} s")


@dataclasses.dataclass(frozen=True)
class PeerRun:
    """A finished (or budget-stopped) brax run.

    Attributes:
      method: ``"ppo"`` or ``"sac"``.
      seed: brax's ``seed``.
      points: the evaluations, in order.
      hyperparameters: what was passed to brax (network sizes included).
      env: the environment's settings (name, backend, solver, dt).
      stopped_early: True if the time budget cut the run.
      total_wall_clock_s: seconds from calling ``train`` to its end.
    """

    method: str
    seed: int
    points: tuple[EvalPoint, ...]
    hyperparameters: dict[str, Any]
    env: dict[str, Any]
    stopped_early: bool
    total_wall_clock_s: float


def env_settings(env: BraxHalfCheetah) -> dict[str, Any]:
    """The environment's identity and settings, for the results JSON."""
    cheetah = env.cheetah
    return {
        "name": "halfcheetah",
        "backend": cheetah.backend,
        "solver_iterations": cheetah.solver_iterations,
        "ls_iterations": cheetah.ls_iterations,
        "frame_skip": cheetah.frame_skip,
        "dt": cheetah.dt,
        "observation_size": env.observation_size,
        "action_size": env.action_size,
    }


def run_peer(
    method: str,
    env,
    hyperparameters: Mapping[str, Any],
    *,
    time_budget_s: float | None = None,
    on_point: Callable[[list[EvalPoint]], None] | None = None,
) -> PeerRun:
    """Trains brax's PPO or SAC on ``env`` and returns its evaluation curve.

    Installs the ``jax.device_put_replicated`` shim first if the running jax
    lacks it (:mod:`acerjax.peers.compat`).

    Args:
      method: ``"ppo"`` or ``"sac"``.
      env: a brax env, normally :func:`brax_cheetah`'s.
      hyperparameters: :func:`peer_hyperparameters`'s output.
      time_budget_s: stop after the first evaluation past this many seconds
        (the partial curve is returned, ``stopped_early=True``).
      on_point: see :class:`EvalRecorder`.

    Returns:
      A :class:`PeerRun`.
    """
    _check_method(method)
    install_device_put_replicated()
    hp = dict(hyperparameters)
    sizes = {k: hp.pop(k) for k in _NETWORK_KEYS[method] if k in hp}
    network_factory = functools.partial(_NETWORKS[method], **sizes)
    recorder = EvalRecorder(time_budget_s=time_budget_s, on_point=on_point)
    recorder.start()
    stopped = False
    try:
        _TRAIN[method](
            environment=env,
            progress_fn=recorder,
            network_factory=network_factory,
            **hp,
        )
    except BudgetReached:
        stopped = True
    return PeerRun(
        method=method,
        seed=int(hp.get("seed", 0)),
        points=tuple(recorder.points),
        hyperparameters={**hp, **sizes},
        env=env_settings(env),
        stopped_early=stopped,
        total_wall_clock_s=recorder.elapsed(),
    )
