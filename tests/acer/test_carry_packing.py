"""Packing a loop carry's 32-bit scalars: exact, and fewer copy kernels."""

import jax
import jax.numpy as jnp
import numpy as np

from acerjax.acer.carry_packing import ScalarPacking, scan_with_packed_scalars
from acerjax.profiling import loop_body_kernels


def _tree():
    return {
        "vector": jnp.arange(5.0),
        "beta": jnp.float32(-0.0),
        "nan": jax.lax.bitcast_convert_type(jnp.uint32(0x7FC00123), jnp.float32),
        "count": jnp.int32(-(2**31)),
        "flag": jnp.bool_(True),  # 1 byte: not packed
        "wide": jnp.zeros((), jnp.float16),  # 2 bytes: not packed
    }


def _bits(x):
    x = np.asarray(x)
    return x.tobytes(), x.dtype, x.shape


def test_pack_unpack_is_bit_exact_and_leaves_other_leaves_alone():
    tree = _tree()
    packing = ScalarPacking.of(tree)
    rest, packed = packing.pack(tree)
    assert packed.dtype == jnp.uint32 and packed.shape == (3,)
    back = packing.unpack(rest, packed)
    assert jax.tree.structure(back) == jax.tree.structure(tree)
    for a, b in zip(jax.tree.leaves(tree), jax.tree.leaves(back), strict=True):
        assert _bits(a) == _bits(b)


def test_packed_scan_equals_plain_scan_bit_for_bit():
    def body(c, x):
        return {
            "vector": c["vector"] * 0.5 + x,
            "beta": c["beta"] * 1.1 + jnp.sum(c["vector"]) * 1e-3,
            "count": c["count"] + jnp.int32(x > 0.2),
            "flag": jnp.logical_xor(c["flag"], x > 0.5),
        }

    init = {
        "vector": jnp.linspace(0.0, 1.0, 7),
        "beta": jnp.float32(0.3),
        "count": jnp.int32(0),
        "flag": jnp.bool_(False),
    }
    xs = jax.random.uniform(jax.random.key(0), (50,))
    plain, _ = jax.lax.scan(lambda c, x: (body(c, x), None), init, xs)
    packed = jax.jit(lambda i, x: scan_with_packed_scalars(body, i, x))(init, xs)
    for a, b in zip(jax.tree.leaves(plain), jax.tree.leaves(packed), strict=True):
        assert _bits(a) == _bits(b)


def test_a_tree_without_scalars_packs_to_an_empty_vector():
    tree = {"w": jnp.ones((2, 3))}
    packing = ScalarPacking.of(tree)
    rest, packed = packing.pack(tree)
    assert packed.shape == (0,)
    assert packing.unpack(rest, packed)["w"].shape == (2, 3)


def test_packing_removes_the_copies_of_many_carried_scalars():
    # Each scalar is read by two consumers and rewritten in the same step,
    # the pattern of the fixed-point states that made XLA copy each one.
    names = [f"s{i}" for i in range(8)]

    def body(c, x):
        total = sum(c[n] for n in names)
        return {n: jnp.where(total > x, c[n] * 0.9, c[n] + total) for n in names}

    init = {n: jnp.float32(i) for i, n in enumerate(names)}
    xs = jnp.linspace(0.0, 10.0, 16)

    def plain(i, x):
        return jax.lax.scan(lambda c, v: (body(c, v), None), i, x)[0]

    def packed(i, x):
        return scan_with_packed_scalars(body, i, x)

    def copies(fn):
        hlo = jax.jit(jax.vmap(fn, in_axes=(0, None))).lower(
            jax.tree.map(lambda v: jnp.stack([v, v]), init), xs
        )
        return loop_body_kernels(hlo.compile().as_text()).get("copy", 0)

    # XLA:CPU 0.10: 9 copies unpacked, 2 packed.
    assert copies(plain) >= 4
    assert copies(packed) <= 2
