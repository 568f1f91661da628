"""The ACER learner as one pure program: ``make_learner`` and ``make_train``.

Per environment step t (Algorithms 2 and 4):

    env_step:
      aₜ ~ π(·; sₜ, θ), πₜ = π(aₜ; sₜ, θ)                (lines 2–3 / 4–5)
      sₜ₊₁, rₜ = env(sₜ, aₜ)   (auto-reset after an episode end)
      replay_step × comp_steps, step j applied iff j < ν(t)  (lines 4–10 / 6–12)
      register ⟨sₜ, aₜ, πₜ, rₜ, sₜ₊₁, terminated, truncated⟩ (lines 11–12 / 13–14)
      episode bookkeeping, fault check

The whole state of a learner — networks, fixed-point states, database,
environment state, key, episode table, fault flag — is one
:class:`LearnerState` pytree, so ``jax.vmap`` over learners (seeds ×
settings, fixed-point and constant learners mixed) gives one program, and a
run can be cut into jitted chunks whose carry is checkpointed between calls.

Shapes are for one learner; under ``vmap`` every leaf gains a leading ``[B]``
(learner axis outermost). Inside, sequences are time-major ``[T, ...]``.

Randomness: the learner keeps one key in its carry and derives the key of
step t as ``fold_in(key, t)``, then splits it once per consumer. A frozen
(faulted) learner stops its step counter, so its whole carry, key included,
stops changing.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct
from optax.tree_utils import tree_where

from acerjax.acer.config import (
    AcerConfig,
    AcerHParams,
    canonicalize_hparams,
    validate_hparams,
)
from acerjax.acer.episodes import (
    EpisodeAccumulator,
    EpisodeTable,
    episode_init,
    record_step,
    table_init,
)
from acerjax.acer.faults import FaultState, all_finite, fault_init, update_faults
from acerjax.acer.networks import AcerNetworks, make_acer_networks
from acerjax.acer.policies import Policy, make_policy
from acerjax.acer.replay import (
    ReplayBuffer,
    Transition,
    TransitionLayout,
    buffer_add,
    buffer_init,
)
from acerjax.acer.replay_step import (
    AgentState,
    ReplayStepSpec,
    agent_init,
    make_replay_step,
    replay_bits,
)
from acerjax.envs.wrappers import LEARNER_AXIS, AutoResetWrapper

Metrics = dict[str, jax.Array]


@struct.dataclass
class LearnerState:
    """The whole carry of one learner.

    Attributes:
      agent: θ, ν and their fixed-point states.
      buffer: the replay database.
      env_state: the environment's state.
      obs: ``[O]`` observation to act from.
      env_params: the environment's parameters.
      key: the learner's key (step keys are ``fold_in(key, steps)``).
      steps: int32 tuples collected so far (t).
      episode: running sums of the current episode.
      table: finished episodes.
      fault: fault flag.
    """

    agent: AgentState
    buffer: ReplayBuffer
    env_state: Any
    obs: jax.Array
    env_params: Any
    key: jax.Array
    steps: jax.Array
    episode: EpisodeAccumulator
    table: EpisodeTable
    fault: FaultState


@dataclasses.dataclass(frozen=True)
class Learner:
    """Pure pieces of the ACER learner for chunked, checkpointed runs.

    Attributes:
      config: the static config.
      env: the auto-reset-wrapped environment.
      networks: actor and critic.
      policy: the actor's distribution.
      replay_step: one replay step (see :func:`make_replay_step`).
    """

    config: AcerConfig
    env: AutoResetWrapper
    networks: AcerNetworks
    policy: Policy
    replay_step: Callable = dataclasses.field(compare=False)

    def init(
        self, key: jax.Array, hparams: AcerHParams, env_params: Any = None
    ) -> LearnerState:
        """A fresh learner: random θ₀, ν₀, FP_INITIALIZE, empty database, reset env.

        ``key`` is a typed PRNG key, ``hparams`` one learner's scalar leaves,
        ``env_params`` default ``env.default_params``. Concrete ``hparams``
        are validated here; traced ones (under ``vmap``/``jit``) cannot be,
        so call :func:`validate_hparams` first.
        """
        if not any(isinstance(x, jax.core.Tracer) for x in jax.tree.leaves(hparams)):
            validate_hparams(self.config, hparams)
        hparams = canonicalize_hparams(hparams)
        if env_params is None:
            env_params = self.env.default_params
        # Arrays, not Python numbers: the carry must have fixed dtypes.
        env_params = jax.tree.map(jnp.asarray, env_params)
        key_learner, key_networks, key_reset = jax.random.split(key, 3)
        obs, env_state = self.env.reset(key_reset, env_params)
        layout = TransitionLayout(
            observation_size=self.env.observation_size,
            action_shape=self.policy.action_shape(),
            discrete=not self.policy.action_shape(),
        )
        return LearnerState(
            agent=agent_init(
                self.networks, key_networks, hparams, self.config.step_rule
            ),
            buffer=buffer_init(self.config.buffer_size, layout),
            env_state=env_state,
            obs=jnp.asarray(obs, jnp.float32),
            env_params=env_params,
            key=key_learner,
            steps=jnp.int32(0),
            episode=episode_init(),
            table=table_init(self.config.max_episodes),
            fault=fault_init(),
        )

    def run(
        self, state: LearnerState, hparams: AcerHParams, num_steps: int
    ) -> tuple[LearnerState, Metrics]:
        """``num_steps`` (static) environment steps: a ``lax.scan`` of ``env_step``.

        Returns ``(state, metrics)``, metrics as in :meth:`metrics`.
        """
        hparams = canonicalize_hparams(hparams)
        env_step = functools.partial(self.env_step, hparams=hparams)

        def env_step_body(state, _):
            return env_step(state), None

        state, _ = jax.lax.scan(env_step_body, state, None, length=num_steps)
        return state, self.metrics(state, hparams)

    def jit_batched_init(self) -> Callable:
        """``jit(vmap(init))``: ``f(keys [B], hparams [B], env_params=None)``.

        Prefer it to an eager ``vmap(init)``: environments whose reset builds
        device-committed arrays (MJX) otherwise hand the first ``run`` call a
        mix of committed and uncommitted leaves, and the second call, whose
        carry is all committed, compiles the program again. Build it once
        and reuse it (each call of this method makes a new jitted function).
        """
        return jax.jit(jax.vmap(self.init))

    def jit_batched_run(self, num_steps: int) -> Callable:
        """``jit(vmap(run))`` over a leading learner axis, ``num_steps`` fixed.

        Returns ``f(states [B], hparams [B]) -> (states [B], metrics [B])``;
        build it once and reuse it (each call of this method makes a new one).
        """
        # The axis name lets the auto-reset skip its reset on steps where no
        # learner of the batch ended an episode (AutoResetWrapper).
        run = jax.vmap(
            functools.partial(self.run, num_steps=num_steps), axis_name=LEARNER_AXIS
        )
        return jax.jit(run)

    def env_step(self, state: LearnerState, hparams: AcerHParams) -> LearnerState:
        """Act, step the environment, replay ν(t) times, register the tuple."""
        cfg, policy, nets = self.config, self.policy, self.networks
        key = jax.random.fold_in(state.key, state.steps)
        key_act, key_env, key_replay = jax.random.split(key, 3)

        # --- act with the current θ (Alg. 4 lines 4–5; a schedule-free step
        # rule acts with its evaluation point x instead).
        rule = cfg.step_rule
        acting = rule.acting_params(state.agent.actor_params, state.agent.actor_opt)
        mu = nets.actor_apply(acting, state.obs)
        action, log_prob = policy.sample(key_act, mu, hparams)
        obs, env_state, reward, terminated, truncated, info = self.env.step(
            key_env, state.env_state, policy.env_action(action), state.env_params
        )
        reward = jnp.asarray(reward, jnp.float32)

        # --- ν(t) replay steps on the database before this tuple (lines 6–12).
        num_replays = jnp.where(
            state.buffer.size > 0, cfg.intensity(state.steps, cfg.comp_steps), 0
        )
        agent, replay_ok = self.replay_loop(
            state.agent, state.buffer, key_replay, num_replays, hparams
        )

        # --- the tuple (lines 13–14) and the episode bookkeeping.
        transition = Transition(
            obs=state.obs,
            action=action,
            log_prob=log_prob,
            reward=reward,
            next_obs=jnp.asarray(info["next_obs"], jnp.float32),
            terminated=jnp.asarray(terminated, bool),
            truncated=jnp.asarray(truncated, bool),
        )
        done = transition.terminated | transition.truncated
        step_sizes = rule.step_sizes(agent.actor_opt, agent.critic_opt, hparams)
        episode, table = record_step(
            state.episode,
            state.table,
            reward,
            done,
            info["success"],
            step_sizes,
            hparams,
            forward_speed=info.get("forward_speed", jnp.nan),
        )

        # --- fault isolation: commit only finite steps of unflagged learners.
        # The step rule judges its own states (the fixed-point state may hold
        # +inf legitimately).
        ok = (
            all_finite(
                (agent.actor_params, agent.critic_params, transition, obs, env_state)
            )
            & rule.state_ok(agent.actor_opt)
            & rule.state_ok(agent.critic_opt)
            & replay_ok
        )
        commit = ok & ~state.fault.flag
        candidate = state.replace(
            agent=agent,
            env_state=env_state,
            obs=jnp.asarray(obs, jnp.float32),
            steps=state.steps + 1,
            episode=episode,
            table=table,
        )
        # Not selected leafwise: the database is updated in place (one row,
        # not a select over [N, D]), the key never changes (and a select
        # would count as consuming it under jax.debug_key_reuse).
        unselected = dict(buffer=None, fault=None, key=None)
        new_state = tree_where(
            commit, candidate.replace(**unselected), state.replace(**unselected)
        )
        return new_state.replace(
            buffer=buffer_add(state.buffer, transition, valid=commit),
            fault=update_faults(state.fault, ok, state.steps),
            key=state.key,
        )

    def replay_loop(
        self,
        agent: AgentState,
        buffer: ReplayBuffer,
        key: jax.Array,
        num_replays: jax.Array,
        hparams: AcerHParams,
    ) -> tuple[AgentState, jax.Array]:
        """``comp_steps`` replay steps, the j-th active iff j < ν.

        ``config.effective_replay_impl == "xla"`` (the reference): a ``lax.scan`` of
        :attr:`replay_step`. ``"pallas"``: the fused kernel
        (:func:`acerjax.kernels.replay_layout.fused_replay_one`) with the
        same random bits; under ``vmap`` all learners share one launch.

        Returns:
          ``(agent, ok)``: ``ok`` is a bool scalar, the kernel's fault test
          of the new parameters and fixed-point states (always True for the
          XLA path, whose result ``env_step`` tests itself).
        """
        comp_steps = self.config.comp_steps
        if comp_steps == 0:
            return agent, jnp.bool_(True)
        bits = replay_bits(key, comp_steps)  # [comp_steps, 2]: one draw
        if self.config.effective_replay_impl == "pallas":
            return self._fused_replay_loop(agent, buffer, bits, num_replays, hparams)

        def replay_body(agent, xs):
            j, bits = xs
            agent, _ = self.replay_step(agent, buffer, bits, j < num_replays, hparams)
            return agent, None

        steps = jnp.arange(comp_steps, dtype=jnp.int32)
        agent, _ = jax.lax.scan(replay_body, agent, (steps, bits))
        return agent, jnp.bool_(True)

    def _fused_replay_loop(self, agent, buffer, bits, num_replays, hparams):
        """The replay loop through the fused Pallas kernel (interpret off a GPU)."""
        # Imported here: Pallas' import cost stays out of the XLA path.
        from acerjax.kernels.replay_layout import fused_replay_one, make_spec

        cfg = self.config
        spec = make_spec(
            self.networks,
            self.policy,
            k_max=cfg.k_max,
            capacity=cfg.buffer_size,
            num_steps=cfg.comp_steps,
        )
        return fused_replay_one(
            spec,
            self.networks,
            agent,
            buffer,
            bits,
            jnp.asarray(num_replays, jnp.int32),
            hparams,
            interpret=jax.default_backend() != "gpu",
        )

    def metrics(self, state: LearnerState, hparams: AcerHParams) -> Metrics:
        """``/``-namespaced metrics of one learner (episode table and summaries).

        Returns:
          ``episode/{return,length,success,actor_step_size,critic_step_size}``
          ``[E]`` and ``episode/count``; ``fault/{flag,step}``;
          ``train/{env_steps,buffer_size,actor_step_size,critic_step_size,
          actor_halvings,critic_halvings}`` scalars.
        """
        hparams = canonicalize_hparams(hparams)
        rule = self.config.step_rule
        agent = state.agent
        beta_actor, beta_critic = rule.step_sizes(
            agent.actor_opt, agent.critic_opt, hparams
        )
        table = state.table
        return {
            "episode/return": table.ret,
            "episode/length": table.length,
            "episode/success": table.success,
            "episode/actor_step_size": table.actor_step_size,
            "episode/critic_step_size": table.critic_step_size,
            "episode/forward_speed": table.forward_speed,
            "episode/count": table.count,
            "fault/flag": state.fault.flag,
            "fault/step": state.fault.step,
            "train/env_steps": state.steps,
            "train/buffer_size": state.buffer.size,
            "train/actor_step_size": beta_actor,
            "train/critic_step_size": beta_critic,
            "train/actor_halvings": rule.halvings(state.agent.actor_opt),
            "train/critic_halvings": rule.halvings(state.agent.critic_opt),
        }


def make_learner(config: AcerConfig) -> Learner:
    """The pure learner pieces for ``config``: networks, policy, replay step.

    Returns:
      A :class:`Learner` with ``init(key, hparams) -> LearnerState`` and
      ``run(state, hparams, num_steps) -> (state, metrics)``, both pure and
      jit/vmap-able (``num_steps`` static); ``docs/api.md`` runs a chunked
      sweep with it.

    References:
      Wawrzyński & Tanwani (2013), Algorithms 2 and 4.
    """
    env = config.env
    policy = make_policy(env.action_space)
    networks = make_acer_networks(
        env.observation_size,
        policy.output_size,
        actor_hidden=config.actor_hidden,
        critic_hidden=config.critic_hidden,
        activation=config.activation,
    )
    spec = ReplayStepSpec(networks, policy, config.k_max, config.step_rule)
    return Learner(
        config=config,
        env=AutoResetWrapper(env),
        networks=networks,
        policy=policy,
        replay_step=make_replay_step(spec),
    )


def make_train(config: AcerConfig) -> Callable[..., tuple[LearnerState, Metrics]]:
    """PureJaxRL-style ``train(key, hparams=None) -> (state, metrics)``.

    ``train`` initialises one learner and runs ``config.num_env_steps`` steps;
    ``hparams`` defaults to ``config.hparams``. A sweep over seeds and
    settings is ``jax.jit(jax.vmap(train, axis_name="learners"))(keys [B],
    hparams [B])`` (validate the batch first with ``validate_hparams``; the
    axis name is optional: it lets the auto-reset skip resets on steps where
    no learner's episode ended).

    References:
      Wawrzyński & Tanwani (2013), Algorithms 2 and 4.
    """
    learner = make_learner(config)

    def train(key: jax.Array, hparams: AcerHParams | None = None):
        hparams = config.hparams if hparams is None else hparams
        state = learner.init(key, hparams)
        return learner.run(state, hparams, config.num_env_steps)

    return train
