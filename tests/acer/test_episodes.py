"""The episode table's forward speed: the mean of the steps' m/s, NaN without one."""

import jax.numpy as jnp
import numpy as np
import pytest

from acerjax.acer import AcerHParams
from acerjax.acer.episodes import episode_init, record_step, table_init


def _episode(speeds, **kwargs):
    acc, table = episode_init(), table_init(4)
    hp = AcerHParams()
    for i, v in enumerate(speeds):
        done = i == len(speeds) - 1
        extra = {} if v is None else {"forward_speed": v}
        acc, table = record_step(
            acc, table, -1.0, done, False, (1e-3, 1e-3), hp, **extra, **kwargs
        )
    return table


def test_forward_speed_is_the_mean_over_the_episode_steps():
    table = _episode([1.0, 2.0, 6.0])  # (1 + 2 + 6) / 3 m/s
    assert int(table.count) == 1
    assert float(table.forward_speed[0]) == pytest.approx(3.0)
    assert float(table.ret[0]) == -3.0  # the reward is not the speed
    assert np.isnan(np.asarray(table.forward_speed[1:])).all()  # not written yet


def test_an_environment_without_a_speed_logs_nan():
    table = _episode([None, None])
    assert int(table.count) == 1 and jnp.isnan(table.forward_speed[0])
