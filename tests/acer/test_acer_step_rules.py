"""Step rules: an optax rule inside the replay step, and the default rule kept.

The optax reference re-implements one replay step directly: the window from
the Python list of inserted tuples, z from the NumPy loop of
``acer_reference``, the gradients with one plain ``jax.grad`` at the sampled
tuple (helpers of ``test_acer_replay_step``), and the optax transform built
here from ``optax`` itself (not from ``OPTAX_METHODS``):

    actor  g = ∇_θ [−z(θ, ν) ln π(aᵢ; sᵢ, θ) + l(sᵢ, θ)],  θ' = θ + tx.update(g)
    critic g = ∇_ν [−z(θ', ν) V̄(sᵢ; ν)],                ν' = ν + tx.update(g)
"""

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from acer_reference import coefficient_loop
from acer_toy_setup import CHUNK, toy_config
from test_acer_learning import _random_policy_return
from test_acer_replay_step import (
    W,
    _assert_trees_close,
    _fill,
    _hp,
    _perturbed,
    _problem,
    _reference_fns,
    _reference_step,
)
from toy_envs import PointMass

from acerjax.acer import (
    AcerConfig,
    FixedPointRule,
    OptaxRule,
    agent_init,
    canonicalize_hparams,
    make_learner,
    make_replay_step,
    replay_bits,
    stack_hparams,
    validate_hparams,
)

# The reference builds each method from optax directly.
REFERENCE_TX = {
    "adam": optax.adam,
    "dog": optax.contrib.dog,
    "mechanize_sgd": lambda lr: optax.contrib.mechanize(optax.sgd(lr)),
    "schedule_free_adamw": optax.contrib.schedule_free_adamw,
}

# (method, discrete, window block): both action spaces, a few window
# blocks (each problem's reference compiles once).
CASES = [
    ("adam", True, 8),
    ("adam", False, 1),
    ("dog", True, 8),
    ("schedule_free_adamw", False, 1),
    ("mechanize_sgd", False, 4),
]


@functools.cache
def _base_problem(discrete, block):
    # One networks object per problem: the reference's jitted pieces
    # (_reference_fns, cached on it) compile once for all rules.
    return _problem(discrete, block)


def _spec(discrete, block, rule):
    policy, nets, spec = _base_problem(discrete, block)
    return policy, nets, dataclasses.replace(spec, step_rule=rule)


@functools.cache
def _jitted_step(discrete, block, rule):
    return jax.jit(make_replay_step(_spec(discrete, block, rule)[2]))


def _agent(nets, hp, key, rule):
    """Perturbed parameters (every gradient term non-zero), states built at them."""
    agent = agent_init(nets, key, hp, rule)
    actor = _perturbed(agent.actor_params, jax.random.key(11))
    critic = _perturbed(agent.critic_params, jax.random.key(12))
    actor_tx, critic_tx = rule.transforms(hp)
    return agent.replace(
        actor_params=actor,
        critic_params=critic,
        actor_opt=actor_tx.init(actor),
        critic_opt=critic_tx.init(critic),
    )


def _reference_optax_step(policy, nets, hp, name, agent, tuples, offset, K):
    """One replay step of an optax rule, re-implemented (module docstring)."""
    pp = hp
    win = tuples[offset : offset + W]
    ended = [bool(t.terminated or t.truncated) for t in win]
    ended[-1] = ended[-1] or offset + len(win) == len(tuples)  # newest tuple
    obs = jnp.stack([t.obs for t in win])
    next_obs = jnp.stack([t.next_obs for t in win])
    actions = jnp.stack([t.action for t in win])
    old_lp = np.array([float(t.log_prob) for t in win])
    rewards = [float(t.reward) for t in win]
    terminated = [bool(t.terminated) for t in win]
    fns = _reference_fns(policy, nets)

    def z(actor, critic):
        log_probs, values, next_values = fns.forward(
            actor, critic, obs, next_obs, actions, pp
        )
        ratios = np.exp(np.asarray(log_probs) - old_lp)
        return coefficient_loop(
            rewards,
            values,
            next_values,
            ratios,
            terminated,
            ended,
            K,
            float(hp.gamma),
            float(hp.alpha),
            float(hp.b),
        )

    actor_tx = REFERENCE_TX[name](hp.actor_step_size)
    critic_tx = REFERENCE_TX[name](hp.critic_step_size)
    theta, nu = agent.actor_params, agent.critic_params
    g = fns.actor_grad(theta, z(theta, nu), obs[0], actions[0], pp)
    updates, actor_opt = actor_tx.update(g, agent.actor_opt, theta)
    theta = optax.apply_updates(theta, updates)
    g = fns.critic_grad(nu, z(theta, nu), obs[0])  # z with the updated actor
    updates, critic_opt = critic_tx.update(g, agent.critic_opt, nu)
    nu = optax.apply_updates(nu, updates)
    return agent.replace(
        actor_params=theta, critic_params=nu, actor_opt=actor_opt, critic_opt=critic_opt
    )


@pytest.mark.parametrize(("name", "discrete", "block"), CASES)
def test_optax_rule_matches_reference(name, discrete, block):
    rule = OptaxRule(name)
    policy, nets, _ = _spec(discrete, block, rule)
    buf, tuples = _fill(policy, discrete, seed=3)
    hp = canonicalize_hparams(_hp(False).replace(actor_step_size=0.02))
    agent = _agent(nets, hp, jax.random.key(5), rule)
    start = agent
    step = _jitted_step(discrete, block, rule)
    for i in range(4):
        new, info = step(
            agent, buf, replay_bits(jax.random.key(300 + i)), jnp.bool_(True), hp
        )
        want = _reference_optax_step(
            policy,
            nets,
            hp,
            name,
            agent,
            tuples,
            int(info.offset),
            int(info.truncation),
        )
        _assert_trees_close(new, want)
        agent = new
    for before, after in (
        (start.actor_params, agent.actor_params),
        (start.critic_params, agent.critic_params),
    ):
        moved = jax.tree.map(lambda x, y: float(jnp.max(jnp.abs(x - y))), before, after)
        # Both networks moved (DoG's first steps are tiny by design: r₀ = 1e-6).
        assert max(jax.tree.leaves(moved)) > 0


def test_optax_rule_skips_the_anchor_point():
    # An anchor-free rule evaluates each network at one point, not two: the
    # replay step's arithmetic (XLA's count for the lowered step) drops well
    # below the default rule's. The fixed-point update itself is a few dozen
    # flops per parameter; evaluating a second point and ignoring it would
    # keep the ratio above ~0.8 (measured: 0.43 for SGD).
    policy, nets, spec = _base_problem(True, 8)
    buf, _ = _fill(policy, True)
    hp = _hp(False)
    flops = {}
    for rule in (FixedPointRule(), OptaxRule("sgd")):
        spec_rule = dataclasses.replace(spec, step_rule=rule)
        agent = agent_init(nets, jax.random.key(0), hp, rule)
        lowered = jax.jit(make_replay_step(spec_rule)).lower(
            agent, buf, replay_bits(jax.random.key(1)), jnp.bool_(True), hp
        )
        flops[rule] = lowered.cost_analysis()["flops"]
    assert flops[OptaxRule("sgd")] < 0.6 * flops[FixedPointRule()], flops


def test_optax_inactive_step_is_bit_identical():
    rule = OptaxRule("adam")
    policy, nets, _ = _spec(True, 8, rule)
    buf, _ = _fill(policy, True)
    hp = _hp(False)
    agent = _agent(nets, hp, jax.random.key(2), rule)
    step = _jitted_step(True, 8, rule)
    new, _ = step(agent, buf, replay_bits(jax.random.key(3)), jnp.bool_(False), hp)
    for a, b in zip(jax.tree.leaves(agent), jax.tree.leaves(new), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_default_rule_is_the_papers_under_vmap():
    # The explicit default rule, vmapped over a fixed-point and a constant
    # learner, gives each learner the reference of test_acer_replay_step.
    assert AcerConfig(env=PointMass()).step_rule == FixedPointRule()
    block = 8
    policy, nets, spec = _spec(True, block, FixedPointRule())
    buf, tuples = _fill(policy, True, seed=4)
    hps = [_hp(True), _hp(False)]
    agents = [_agent(nets, hp, jax.random.key(7), FixedPointRule()) for hp in hps]
    stack = lambda *xs: jnp.stack(xs)
    step = jax.jit(jax.vmap(make_replay_step(spec), in_axes=(0, None, 0, None, 0)))
    agent, hp = jax.tree.map(stack, *agents), jax.tree.map(stack, *hps)
    for i in range(3):
        bits = jax.vmap(replay_bits)(jax.random.split(jax.random.key(400 + i), 2))
        new, info = step(agent, buf, bits, jnp.bool_(True), hp)
        for k in range(2):
            one = lambda t, k=k: jax.tree.map(lambda x: x[k], t)
            want = _reference_step(
                policy,
                nets,
                one(hp),
                one(agent),
                tuples,
                int(info.offset[k]),
                int(info.truncation[k]),
            )
            _assert_trees_close(one(new), want)
        agent = new


def test_schedule_free_acts_with_its_evaluation_point():
    # x = (y − (1 − b₁) z) / b₁ (optax's schedule-free, b₁ = 0.9): after some
    # updates y ≠ x, and the rule hands x to the actor.
    rule = OptaxRule("schedule_free_sgd")
    tx = optax.contrib.schedule_free_sgd(0.1)
    y = jnp.array([1.0, -2.0, 0.5])
    state = tx.init(y)
    for g in (jnp.array([1.0, 0.0, -1.0]), jnp.array([0.5, 2.0, 0.0])):
        updates, state = tx.update(g, state, y)
        y = optax.apply_updates(y, updates)
    x = (y - 0.1 * state.z) / 0.9
    np.testing.assert_allclose(rule.acting_params(y, state), x, rtol=1e-6)
    assert float(jnp.max(jnp.abs(x - y))) > 1e-3
    np.testing.assert_array_equal(OptaxRule("adam").acting_params(y, state), y)


def test_bad_step_rule_is_refused_before_compiling():
    with pytest.raises(ValueError, match=r"step_rule: unknown optax method 'adamw'"):
        OptaxRule("adamw")
    with pytest.raises(ValueError, match=r"step_rule must be a StepRule"):
        toy_config(True, step_rule="adam")


# --- a learner with OptaxRule("adam") over a learning-rate grid --------------

ADAM_LEARNING_RATES = (1e-2, 3e-3)
NUM_CHUNKS = 10  # × CHUNK = 2500 environment steps, as test_acer_learning


@pytest.fixture(scope="module")
def adam_setup():
    config = toy_config(True, step_rule=OptaxRule("adam"))
    learner = make_learner(config)
    settings = [
        config.hparams.replace(
            use_fixed_point=False, actor_step_size=lr, critic_step_size=lr
        )
        for lr in ADAM_LEARNING_RATES
        for _ in range(2)  # two seeds each
    ]
    hparams = stack_hparams(settings)
    validate_hparams(learner.config, hparams)
    keys = jax.random.split(jax.random.key(7), len(settings))
    run = learner.jit_batched_run(CHUNK)
    init = learner.jit_batched_init()
    state1, _ = run(init(keys, hparams), hparams)
    return dict(hparams=hparams, run=run, init=init, keys=keys, state1=state1)


def test_adam_learners_improve(adam_setup):
    s = adam_setup
    state = s["state1"]
    for _ in range(NUM_CHUNKS - 1):
        state, metrics = s["run"](state, s["hparams"])
    np.testing.assert_allclose(
        metrics["train/actor_step_size"], np.repeat(ADAM_LEARNING_RATES, 2)
    )
    assert not np.any(metrics["train/actor_halvings"])
    # The baseline (the initial, uniform policy): see test_acer_learning.
    base_return, _ = _random_policy_return(True, 0.5)
    for i in range(len(ADAM_LEARNING_RATES) * 2):
        count = int(metrics["episode/count"][i])
        assert not bool(metrics["fault/flag"][i])
        assert count >= 40, (i, count)
        last = slice(count - 20, count)
        ret = float(np.mean(metrics["episode/return"][i, last]))
        success = float(np.mean(metrics["episode/success"][i, last]))
        assert ret > -1.5 and success >= 0.8, (i, ret, success, base_return)
        assert ret > base_return + 3.0


def test_adam_learner_fault_is_isolated(adam_setup):
    # A NaN in one learner's Adam state freezes that learner only.
    s = adam_setup
    state1, bad = s["state1"], 1
    adam_state = state1.agent.critic_opt[0]  # chain(scale_by_adam, scale_by_lr)
    poisoned_mu = adam_state.mu.at[bad, 0].set(jnp.nan)
    critic_opt = (adam_state._replace(mu=poisoned_mu),) + state1.agent.critic_opt[1:]
    poisoned = state1.replace(agent=state1.agent.replace(critic_opt=critic_opt))
    state2, metrics = s["run"](poisoned, s["hparams"])
    assert bool(metrics["fault/flag"][bad])
    assert int(metrics["fault/step"][bad]) == int(state1.steps[bad])
    for i in range(len(ADAM_LEARNING_RATES) * 2):
        if i != bad:
            assert not bool(metrics["fault/flag"][i])
            assert int(metrics["train/env_steps"][i]) == 2 * CHUNK
    frozen = lambda t: jax.tree.map(lambda x: x[bad], t.replace(fault=None))
    for a, b in zip(
        jax.tree.leaves(frozen(state2)), jax.tree.leaves(frozen(poisoned)), strict=True
    ):
        if jnp.issubdtype(a.dtype, jax.dtypes.prng_key):
            a, b = jax.random.key_data(a), jax.random.key_data(b)
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


# --- several optax methods in one program ------------------------------------


def test_optax_mixture_applies_only_the_chosen_method():
    from acerjax.acer.step_rules import optax_mixture

    params = jnp.array([1.0, -2.0, 0.5])
    grads = [jnp.array([0.3, 0.1, -0.2]), jnp.array([-0.1, 0.4, 0.0])]
    # The third method returns NaN updates: never chosen, it must not leak.
    txs = (optax.sgd(0.1), optax.adam(0.1), optax.scale(float("nan")))
    for k in (0, 1):
        tx = optax_mixture(txs, jnp.float32(k))
        state, want_state = tx.init(params), txs[k].init(params)
        for g in grads:
            updates, state = tx.update(g, state, params)
            want, want_state = txs[k].update(g, want_state, params)
            np.testing.assert_array_equal(updates, want)
        for a, b in zip(
            jax.tree.leaves(state.states[k]), jax.tree.leaves(want_state), strict=True
        ):
            np.testing.assert_array_equal(a, b)
        other = 1 - k  # the unchosen method's state stays at its init
        for a, b in zip(
            jax.tree.leaves(state.states[other]),
            jax.tree.leaves(txs[other].init(params)),
            strict=True,
        ):
            np.testing.assert_array_equal(a, b)
        assert np.all(np.isfinite(updates))


MIXTURE = ("adam", "dog", "schedule_free_adamw")
MIXTURE_LR = {"adam": 3e-3, "dog": 1.0, "schedule_free_adamw": 0.0025}


def test_mixture_learners_equal_the_single_method_learners():
    # One program with a learner per method gives each learner what that
    # method's own OptaxRule program gives it (same key, same leaves).
    from acerjax.acer import OptaxMixtureRule

    keys = jax.random.split(jax.random.key(11), len(MIXTURE))

    def run(rule, hparams, keys):
        learner = make_learner(toy_config(False, step_rule=rule))
        validate_hparams(learner.config, hparams)
        state = learner.jit_batched_init()(keys, hparams)
        state, metrics = learner.jit_batched_run(CHUNK)(state, hparams)
        return state, metrics

    base = toy_config(False).hparams
    mixed_hp = stack_hparams(
        [
            base.replace(
                use_fixed_point=False,
                actor_step_size=MIXTURE_LR[n],
                critic_step_size=MIXTURE_LR[n],
                rule_index=k,
            )
            for k, n in enumerate(MIXTURE)
        ]
    )
    mixed_state, mixed = run(OptaxMixtureRule(MIXTURE), mixed_hp, keys)
    for k, name in enumerate(MIXTURE):
        one_hp = stack_hparams(
            [
                base.replace(
                    use_fixed_point=False,
                    actor_step_size=MIXTURE_LR[name],
                    critic_step_size=MIXTURE_LR[name],
                )
            ]
        )
        state, metrics = run(OptaxRule(name), one_hp, keys[k : k + 1])
        assert int(metrics["episode/count"][0]) == int(mixed["episode/count"][k])
        np.testing.assert_allclose(
            metrics["episode/return"][0], mixed["episode/return"][k], atol=1e-4
        )
        np.testing.assert_allclose(
            state.agent.actor_params[0], mixed_state.agent.actor_params[k], atol=1e-5
        )
        assert not bool(mixed["fault/flag"][k])


def test_mixture_rule_index_is_validated_before_compiling():
    from acerjax.acer import OptaxMixtureRule

    config = toy_config(True, step_rule=OptaxMixtureRule(("adam", "dog")))
    learner = make_learner(config)
    with pytest.raises(ValueError, match=r"rule_index must be < 2"):
        validate_hparams(learner.config, config.hparams.replace(rule_index=2))
    with pytest.raises(ValueError, match=r"rule_index must be an integer"):
        validate_hparams(learner.config, config.hparams.replace(rule_index=0.5))
    with pytest.raises(ValueError, match=r"names repeat"):
        OptaxMixtureRule(("adam", "adam"))
    with pytest.raises(ValueError, match=r"unknown optax method"):
        OptaxMixtureRule(("adam", "adamw"))
