"""Config descriptions and fingerprints: canonical, strict, and diffable."""

import dataclasses
import hashlib
from typing import NamedTuple

import flax.struct
import jax.numpy as jnp
import numpy as np
import pytest

from acerjax.experiment import config_differences, config_fingerprint, describe_config


@dataclasses.dataclass(frozen=True)
class Actor:
    lr: float = 0.1
    sizes: tuple[int, ...] = (8, 8)


@dataclasses.dataclass(frozen=True)
class Critic:
    lr: float = 0.1
    sizes: tuple[int, ...] = (8, 8)


@flax.struct.dataclass
class Sweep:
    gammas: jnp.ndarray
    n: int = flax.struct.field(pytree_node=False, default=2)


class Pair(NamedTuple):
    a: int
    b: str


def test_fingerprint_is_sha256_of_sorted_compact_json():
    # Independent reference: the canonical text written out by hand.
    expected = hashlib.sha256(b'{"a":1,"b":[2.5,"x",null,true]}').hexdigest()
    assert config_fingerprint({"b": (2.5, "x", None, True), "a": 1}) == expected


def test_dataclass_type_is_part_of_the_description():
    assert describe_config(Actor())["__type__"].endswith("Actor")
    assert config_fingerprint(Actor()) != config_fingerprint(Critic())
    assert config_fingerprint(Actor()) == config_fingerprint(Actor())
    assert config_fingerprint(Actor()) != config_fingerprint(Actor(lr=0.2))


def test_arrays_namedtuples_and_nonfinite_floats():
    sweep = Sweep(gammas=jnp.array([0.9, 0.99], jnp.float32))
    d = describe_config({"sweep": sweep, "pair": Pair(1, "x"), "inf": float("inf")})
    assert d["sweep"]["gammas"] == {
        "__array__": "float32",
        "shape": [2],
        "values": [float(np.float32(0.9)), float(np.float32(0.99))],
    }
    assert d["sweep"]["n"] == 2
    assert d["pair"]["a"] == 1 and d["pair"]["b"] == "x"
    assert d["inf"] == "inf"
    assert config_fingerprint(sweep) != config_fingerprint(
        Sweep(gammas=jnp.array([0.9, 0.98], jnp.float32))
    )


def test_objects_without_a_canonical_description_are_refused():
    with pytest.raises(TypeError, match=r"config\.env is a object"):
        describe_config({"env": object()})


def test_differences_name_fields_and_are_limited():
    old = describe_config({"actor": Actor(), "seed": 0})
    new = describe_config({"actor": Actor(lr=0.3), "seed": 1})
    assert config_differences(old, new) == ["actor.lr: 0.1 -> 0.3", "seed: 0 -> 1"]
    assert config_differences(old, old) == []
    many = config_differences({str(i): i for i in range(9)}, {})
    assert len(many) == 6 and many[-1] == "... and 4 more"
