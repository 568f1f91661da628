"""The replay database: id-encoded tuples across wraparound (rejax style).

Tuple number n carries n in every field (obs = [n, −n], reward n, …), so
reading a row tells exactly which tuple it is; the expected ids follow from
"the N most recent tuples, oldest first".
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from acerjax.acer import (
    Transition,
    TransitionLayout,
    buffer_add,
    buffer_init,
    offset_from_bits,
    read_window,
)

N, W = 5, 4
LAYOUT = TransitionLayout(observation_size=2, action_shape=(), discrete=True)
LAYOUT_BOX = TransitionLayout(observation_size=2, action_shape=(3,), discrete=False)


def _tuple(n, end_every=0, layout=LAYOUT):
    n = jnp.asarray(n, jnp.float32)
    ended = (end_every > 0) and (int(n) % end_every == end_every - 1)
    action = n.astype(jnp.int32) if layout.discrete else jnp.full((3,), n)
    return Transition(
        obs=jnp.stack([n, -n]),
        action=action,
        log_prob=-n,
        reward=n,
        next_obs=jnp.stack([n + 1, -(n + 1)]),
        terminated=jnp.bool_(ended),
        truncated=jnp.bool_(False),
    )


add = jax.jit(buffer_add)
window = jax.jit(read_window, static_argnums=2)


def _filled(count, end_every=0):
    buf = buffer_init(N, LAYOUT)
    for n in range(count):
        buf = add(buf, _tuple(n, end_every))
    return buf


def test_pack_unpack_roundtrip():
    for layout in (LAYOUT, LAYOUT_BOX):
        t = _tuple(7, layout=layout)
        back = layout.unpack(layout.pack(t))
        for a, b in zip(jax.tree.leaves(t), jax.tree.leaves(back), strict=True):
            np.testing.assert_array_equal(a, b)
            assert a.dtype == b.dtype


@pytest.mark.parametrize("count", [1, 3, 5, 7, 12, 13])
def test_wraparound_keeps_the_newest_tuples(count):
    buf = _filled(count)
    size = min(count, N)
    assert int(buf.size) == size
    assert int(buf.position) == count % N
    stored = list(range(count - size, count))  # oldest first
    for u in range(size):
        w = window(buf, u, W)
        ids = np.asarray(w.transition.reward)
        valid = np.asarray(w.valid)
        expect_valid = [u + j < size for j in range(W)]
        assert valid.tolist() == expect_valid
        np.testing.assert_array_equal(ids[valid], stored[u : u + W])
        # Every field of a valid row belongs to the same tuple.
        np.testing.assert_array_equal(
            np.asarray(w.transition.obs)[valid, 1], -ids[valid]
        )
        np.testing.assert_array_equal(
            np.asarray(w.transition.action)[valid], ids[valid]
        )
        np.testing.assert_array_equal(
            np.asarray(w.transition.next_obs)[valid, 0], ids[valid] + 1
        )
        # The window is ended at the newest tuple and beyond.
        ended = np.asarray(w.ended)
        newest = size - 1 - u
        if newest < W:
            assert ended[newest] and np.all(ended[newest:])
            assert not np.any(ended[:newest])


def test_episode_ends_are_flagged():
    buf = _filled(9, end_every=3)  # tuples 2, 5, 8 terminate
    w = window(buf, 0, W)  # stored 4..8
    np.testing.assert_array_equal(np.asarray(w.transition.reward), [4, 5, 6, 7])
    assert np.asarray(w.transition.terminated).tolist() == [False, True, False, False]
    assert np.asarray(w.ended).tolist() == [False, True, False, False]


@functools.cache
def _sampler(length):
    def draw(buf, key):
        u = offset_from_bits(buf, jax.random.bits(key, (), jnp.uint32))
        return u, read_window(buf, u, length)

    return jax.jit(jax.vmap(draw, in_axes=(None, 0)))


@pytest.mark.parametrize("count", [1, 2, 5, 11])
def test_sampling_reads_only_stored_tuples(count):
    buf = _filled(count)
    size = min(count, N)
    stored = set(range(count - size, count))
    u, w = _sampler(W)(buf, jax.random.split(jax.random.key(count), 4000))
    u = np.asarray(u)
    assert u.min() >= 0 and u.max() < size
    # Uniform over the stored tuples (4000 draws: each count within 6 sigma).
    freq = np.bincount(u, minlength=size) / 4000
    assert np.all(np.abs(freq - 1 / size) < 6 * np.sqrt((1 / size) / 4000) + 1e-9)
    ids = np.asarray(w.transition.reward)
    valid = np.asarray(w.valid)
    assert np.all(valid[:, 0])  # the sampled tuple itself is always stored
    assert set(ids[valid].astype(int).tolist()) <= stored
    # Rows the estimator may use (before and at the first ended row) are valid.
    ended = np.asarray(w.ended)
    usable = np.cumsum(ended, axis=1) - ended == 0
    assert np.all(valid[usable])


def test_invalid_add_leaves_the_buffer_bit_identical():
    buf = _filled(6)
    same = add(buf, _tuple(100), False)
    for a, b in zip(jax.tree.leaves(buf), jax.tree.leaves(same), strict=True):
        np.testing.assert_array_equal(a, b)


def test_per_learner_independence_under_vmap():
    # Three learners fed different streams (and one skipping some adds) in one
    # vmapped program equal the same three fed one at a time.
    streams = np.array(
        [[1, 2, 3, 4, 5, 6, 7], [10, 20, 30, 40, 50, 60, 70], [5, 4, 3, 2, 1, 0, 9]]
    )
    valid = np.array(
        [[1, 1, 1, 1, 1, 1, 1], [1, 0, 1, 0, 1, 1, 1], [1, 1, 1, 1, 1, 1, 0]], bool
    )
    batched = jax.vmap(lambda _: buffer_init(N, LAYOUT))(jnp.arange(3))
    vadd = jax.jit(jax.vmap(buffer_add))
    for step in range(streams.shape[1]):
        t = jax.vmap(_tuple)(jnp.asarray(streams[:, step]))
        batched = vadd(batched, t, jnp.asarray(valid[:, step]))
    for i in range(3):
        single = buffer_init(N, LAYOUT)
        for step in range(streams.shape[1]):
            single = add(single, _tuple(int(streams[i, step])), bool(valid[i, step]))
        got = jax.tree.map(lambda x, i=i: x[i], batched)
        for a, b in zip(jax.tree.leaves(single), jax.tree.leaves(got), strict=True):
            np.testing.assert_array_equal(a, b)
