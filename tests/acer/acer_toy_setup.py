"""Toy ACER learners shared by the tests (compiled once per session via conftest)."""

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from toy_envs import PointMass

from acerjax.acer import (
    AcerConfig,
    AcerHParams,
    LinearRamp,
    Transition,
    TransitionLayout,
    buffer_add,
    buffer_init,
    hparam_grid,
    k_max_for_tail,
    make_learner,
    validate_hparams,
)

CHUNK = 250  # environment steps per jitted call


@dataclasses.dataclass
class ToySetup:
    config: AcerConfig
    learner: Any
    hparams: AcerHParams  # [B] settings
    names: list
    keys: jax.Array  # [B] typed keys
    run: Any  # jit(vmap(run, num_steps=CHUNK))
    batched_init: Any  # jit(vmap(init))

    def init(self, env_params=None):
        return self.batched_init(self.keys, self.hparams, env_params)


def toy_config(discrete: bool, **overrides) -> AcerConfig:
    hparams = AcerHParams(
        gamma=0.95,
        alpha=0.95,
        rho=0.5,
        b=2.0,
        temperature=1.0,  # the paper's τ = 10 suits outputs up to ±20
        sigma=0.5,
        penalty_coef=1.0,
        penalty_bound=20.0 if discrete else 1.0,
    )
    fields = dict(
        env=PointMass(discrete=discrete),
        hparams=hparams,
        actor_hidden=16,
        critic_hidden=16,
        buffer_size=1000,
        k_max=k_max_for_tail(0.5),
        comp_steps=5,
        intensity=LinearRamp(min_capacity=100),
        max_episodes=300,
        num_env_steps=CHUNK,
    )
    fields.update(overrides)
    return AcerConfig(**fields)


def make_setup(discrete: bool) -> ToySetup:
    config = toy_config(discrete)
    learner = make_learner(config)
    # Two fixed-point learners and two constant ones (β = 0.05), two seeds each.
    hparams, names = hparam_grid(config.hparams, [0.05], num_seeds=2)
    validate_hparams(learner.config, hparams)
    keys = jax.random.split(jax.random.key(2013), len(names))
    return ToySetup(
        config,
        learner,
        hparams,
        names,
        keys,
        run=learner.jit_batched_run(CHUNK),
        batched_init=learner.jit_batched_init(),
    )


def toy_sweep_spec(env_steps: int, chunk: int = 200):
    """The small point-mass sweep the sharding and multi-process tests run.

    Point-mass episodes last <= 100 steps: every learner has finished 5
    episodes by step 600, so the stop condition ends a 4-chunk run after the
    third chunk.
    """
    from acerjax.experiment.sweep import SweepSpec

    config = toy_config(True, actor_hidden=8, critic_hidden=8, comp_steps=2)
    return SweepSpec(
        name="toy",
        config=config,
        constants=(0.05, 0.01),
        seeds=2,
        episodes=5,
        env_steps=env_steps,
        chunk_steps=chunk,
        seed=7,
        checkpoint_every_s=0.0,  # every chunk: the tests count checkpoints
    )


def random_buffer(discrete: bool, obs: int, capacity: int, count: int, seed: int):
    """A database of ``count`` random tuples with terminations and cuts.

    Returns ``(buffer, tuples)``, ``tuples`` the ones the buffer holds (the
    last ``capacity``), oldest first; ``count > capacity`` wraps it around.
    """
    rng = np.random.default_rng(seed)
    buf = buffer_init(
        capacity, TransitionLayout(obs, () if discrete else (2,), discrete)
    )
    tuples = []
    for _ in range(count):
        action = rng.integers(0, 3) if discrete else rng.normal(size=2)
        terminated = rng.random() < 0.1
        t = Transition(
            obs=jnp.asarray(rng.normal(size=obs), jnp.float32),
            action=jnp.asarray(action, jnp.int32 if discrete else jnp.float32),
            log_prob=jnp.float32(rng.normal() - 1.0),
            reward=jnp.float32(rng.normal()),
            next_obs=jnp.asarray(rng.normal(size=obs), jnp.float32),
            terminated=jnp.bool_(terminated),
            truncated=jnp.bool_(not terminated and rng.random() < 0.1),
        )
        buf = _add(buf, t)
        tuples.append(t)
    return buf, tuples[-capacity:]


_add = jax.jit(buffer_add)
