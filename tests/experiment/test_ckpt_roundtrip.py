"""Checkpoint round trips give back the same pytree, bit for bit."""

import shutil
from typing import NamedTuple

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from acerjax.experiment import read_manifest, restore_checkpoint, save_checkpoint

CONFIG = {"lr": 0.1, "sizes": (4, 4)}


class Stats(NamedTuple):
    count: jax.Array  # int32 scalar
    flags: jax.Array  # bool
    extra: dict


@flax.struct.dataclass
class Inner:
    params: jax.Array  # bfloat16
    stats: Stats


@flax.struct.dataclass
class Outer:
    key: jax.Array  # typed threefry keys
    rbg_key: jax.Array  # typed rbg keys
    inner: Inner
    values: jax.Array  # float32 with NaN payloads, -0.0, inf
    tiny: tuple
    nothing: None
    label: str = flax.struct.field(pytree_node=False, default="static")


def _special_floats() -> jax.Array:
    # Bit patterns a value comparison would miss: -0.0 == 0.0, and NaNs with
    # different payloads compare unequal to everything, themselves included.
    bits = np.array(
        [0x7FC00001, 0xFFC12345, 0x80000000, 0x7F800000, 0x00000001, 0x3F800000],
        dtype=np.uint32,
    )
    return jnp.asarray(bits.view(np.float32))


def _tree() -> Outer:
    key_a, key_b = jax.random.split(jax.random.key(3))
    return Outer(
        key=jax.random.split(key_a, (2, 3)),
        rbg_key=jax.random.split(jax.random.key(5, impl="rbg"), 4),
        inner=Inner(
            params=jax.random.normal(key_b, (3, 5)).astype(jnp.bfloat16),
            stats=Stats(
                count=jnp.asarray(41, jnp.int32),
                flags=jnp.array([[True, False, True]]),
                extra={
                    "u8": jnp.arange(250, 256, dtype=jnp.uint8),
                    "i8": jnp.array([-128, 127], jnp.int8),
                    "f16": jnp.array([0.1, -65504.0], jnp.float16),
                    "empty": jnp.zeros((0, 3), jnp.float32),
                    "np_i32": np.arange(4, dtype=np.int32),
                },
            ),
        ),
        values=_special_floats(),
        tiny=(jnp.float32(2.5), jnp.array(-7, jnp.int32)),
        nothing=None,
    )


def _as_bits(x) -> tuple[str, tuple[int, ...], bytes]:
    if jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key):
        return str(x.dtype), x.shape, np.asarray(jax.random.key_data(x)).tobytes()
    return str(x.dtype), x.shape, np.asarray(x).tobytes()


def _assert_identical(got, want):
    assert jax.tree_util.tree_structure(got) == jax.tree_util.tree_structure(want)
    got_leaves = jax.tree_util.tree_leaves_with_path(got)
    want_leaves = jax.tree_util.tree_leaves_with_path(want)
    for (path, g), (_, w) in zip(got_leaves, want_leaves, strict=True):
        assert isinstance(g, jax.Array), path
        assert _as_bits(g) == _as_bits(w), jax.tree_util.keystr(path)


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    tree = _tree()
    path = save_checkpoint(tmp_path_factory.mktemp("rt") / "ckpt", tree, config=CONFIG)
    return path, tree


def test_round_trip_is_bit_identical(saved):
    path, tree = saved
    back = restore_checkpoint(path, tree, config=CONFIG)
    _assert_identical(back, tree)
    # Typed keys come back typed, with their own implementation, and usable.
    assert back.key.dtype == tree.key.dtype
    assert jax.random.key_impl(back.rbg_key) == jax.random.key_impl(tree.rbg_key)
    np.testing.assert_array_equal(
        jax.random.key_data(jax.random.split(back.rbg_key[0])),
        jax.random.key_data(jax.random.split(tree.rbg_key[0])),
    )
    assert back.label == "static"


def test_round_trip_into_abstract_template(saved):
    path, tree = saved
    back = restore_checkpoint(path, jax.eval_shape(lambda: tree), config=CONFIG)
    _assert_identical(back, tree)


def test_python_scalar_leaves_get_jax_default_dtypes(tmp_path):
    tree = {"steps": 3, "rate": 0.5, "done": True}
    path = save_checkpoint(tmp_path / "ckpt", tree, config=CONFIG)
    back = restore_checkpoint(path, jax.eval_shape(lambda: tree), config=CONFIG)
    assert {k: str(v.dtype) for k, v in back.items()} == {
        "steps": "int32",
        "rate": "float32",
        "done": "bool",
    }
    assert (int(back["steps"]), float(back["rate"]), bool(back["done"])) == (
        3,
        0.5,
        True,
    )


def test_checkpoint_directory_can_be_moved(saved, tmp_path):
    # Runs are copied off the GPU machine: nothing may hold absolute paths.
    path, tree = saved
    moved = tmp_path / "elsewhere"
    shutil.copytree(path, moved)
    _assert_identical(restore_checkpoint(moved, tree, config=CONFIG), tree)


def test_manifest_records_leaves_and_metadata(tmp_path):
    tree = {"k": jax.random.key(0), "x": jnp.ones((2, 3), jnp.bfloat16)}
    path = save_checkpoint(tmp_path / "c", tree, config=CONFIG, metadata={"chunk": 9})
    manifest = read_manifest(path)
    assert manifest["metadata"] == {"chunk": 9}
    assert manifest["config"] == {"lr": 0.1, "sizes": [4, 4]}
    by_path = {e["path"]: e for e in manifest["leaves"]}
    assert by_path["['k']"]["dtype"] == "key<fry>"
    assert by_path["['k']"]["key_impl"] == "threefry2x32"
    assert by_path["['k']"]["stored_shape"] == [2]
    assert by_path["['x']"]["dtype"] == "bfloat16"
    assert by_path["['x']"]["shape"] == [2, 3]
