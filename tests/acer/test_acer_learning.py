"""Learning: constant and fixed-point ACER clearly improve on the toy point mass.

The baseline is the learners' initial policy — uniform over the 3 actions
(discrete) or N(0, σ²) clipped to [−1, 1] (continuous), because the actor's
output layer starts at zero — simulated independently in NumPy below:
its mean return is ≈ −5.0 and it reaches the goal in ≈ 3 % (discrete) /
< 1 % (continuous) of the episodes. A policy walking straight to the goal
scores ≈ 0. The asserted margins (mean return of the last 20 episodes
> −1.5 and ≥ 80 % successes, for every learner) fail for a learner that
does not learn.
"""

import numpy as np

NUM_CHUNKS = 10  # × conftest.CHUNK = 2500 environment steps per learner


def _random_policy_return(discrete: bool, sigma: float, n: int = 4000, seed: int = 0):
    """Mean return and success rate of the initial policy (NumPy re-implementation)."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(-0.3, 0.3, n)
    goal = np.where(rng.random(n) < 0.5, 1.0, -1.0)
    ret, alive = np.zeros(n), np.ones(n, bool)
    for _ in range(100):
        if discrete:
            a = rng.integers(0, 3, n) - 1.0
        else:
            a = np.clip(rng.normal(0.0, sigma, n), -1.0, 1.0)
        x_new = x + 0.05 * a
        reward = np.abs(x - goal) - np.abs(x_new - goal) - 0.05
        ret += np.where(alive, reward, 0.0)
        x = np.where(alive, x_new, x)
        alive &= ~(np.abs(x_new - goal) < 0.05)
    return ret.mean(), 1.0 - alive.mean()


def _check_learning(setup, state, chunks_done):
    for _ in range(NUM_CHUNKS - chunks_done):
        state, metrics = setup.run(state, setup.hparams)
    discrete = setup.config.env.discrete
    base_return, base_success = _random_policy_return(
        discrete, float(setup.hparams.sigma[0])
    )
    assert base_return < -4.5 and base_success < 0.05
    for i, name in enumerate(setup.names):
        count = int(metrics["episode/count"][i])
        assert not bool(metrics["fault/flag"][i])
        assert count >= 40, (name, count)
        last = slice(count - 20, count)
        ret = float(np.mean(metrics["episode/return"][i, last]))
        success = float(np.mean(metrics["episode/success"][i, last]))
        assert ret > -1.5 and success >= 0.8, (name, i, ret, success, base_return)
        assert ret > base_return + 3.0
        print(f"{name}[{i}]: last-20 return {ret:.2f}, success {success:.2f}")


def test_discrete_learners_improve(discrete_setup, discrete_clean_run):
    # Continue the shared clean run (2 chunks done) to NUM_CHUNKS chunks.
    _check_learning(discrete_setup, discrete_clean_run["state2"], chunks_done=2)


def test_continuous_learners_improve(continuous_setup):
    _check_learning(continuous_setup, continuous_setup.init(), chunks_done=0)
