"""Pack a loop carry's 32-bit scalars into one vector, bit for bit.

A learner's replay loop carries the fixed-point states of actor and critic:
besides the parameter-sized vectors, a dozen scalars each (β, n, h̄, the
decayed sums, counters). Inside a ``lax.scan`` XLA gives every loop-carried
buffer one slot that the body updates in place. When several fusions read a
scalar's old value and another writes its new one, XLA inserts a copy of the
old value first, one copy kernel per scalar per step. On a GPU, where a
replay step is bound by kernel launches, those copies were 11–15 of the
step's ~50 kernels.

Carrying the scalars as one ``uint32[S]`` vector (each scalar's bits,
``lax.bitcast_convert_type``) leaves one buffer, written once by one
concatenation at the end of the body. XLA:CPU's count for the octopus
replay step drops from 11 copies to 2 (``experiments/bench_replay.py``).
Bitcasts are exact, so the loop computes bit-identical results.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np


@dataclasses.dataclass(frozen=True)
class ScalarPacking:
    """Where a pytree's 32-bit scalar leaves go in the packed vector.

    Attributes:
      treedef: the structure of the tree.
      positions: indices (in ``jax.tree.leaves`` order) of the packed leaves:
        0-d leaves with a 4-byte dtype (float32, int32, uint32).
      dtypes: their dtypes, in the same order.
    """

    treedef: Any
    positions: tuple[int, ...]
    dtypes: tuple[np.dtype, ...]

    @classmethod
    def of(cls, tree: Any) -> ScalarPacking:
        """The packing of ``tree`` (arrays or ``ShapeDtypeStruct``; unbatched)."""
        leaves, treedef = jax.tree.flatten(tree)
        positions = tuple(
            i
            for i, x in enumerate(leaves)
            if len(x.shape) == 0 and np.dtype(x.dtype).itemsize == 4
        )
        return cls(
            treedef, positions, tuple(np.dtype(leaves[i].dtype) for i in positions)
        )

    def pack(self, tree: Any) -> tuple[list[Any], jax.Array]:
        """``tree -> (other leaves, uint32[S])``; packed slots hold ``None``."""
        leaves = jax.tree.leaves(tree)
        chosen = set(self.positions)
        rest = [None if i in chosen else x for i, x in enumerate(leaves)]
        if not self.positions:
            return rest, jnp.zeros((0,), jnp.uint32)
        bits = [
            jax.lax.bitcast_convert_type(leaves[i], jnp.uint32) for i in self.positions
        ]
        return rest, jnp.stack(bits)

    def unpack(self, rest: list[Any], packed: jax.Array) -> Any:
        """The inverse of :meth:`pack`, bit for bit."""
        leaves = list(rest)
        for k, (i, dtype) in enumerate(zip(self.positions, self.dtypes, strict=True)):
            leaves[i] = jax.lax.bitcast_convert_type(packed[k], dtype)
        return jax.tree.unflatten(self.treedef, leaves)


def scan_with_packed_scalars(body, init: Any, xs: Any, **scan_kwargs) -> Any:
    """``lax.scan(body, init, xs)[0]`` with ``init``'s 32-bit scalars packed.

    ``body(carry, x) -> carry`` sees and returns the carry in its own
    structure; only the loop between iterations holds the packed form. The
    carry must be unbatched here, e.g. inside the function that is vmapped.

    Returns:
      The final carry (the scan's per-step outputs are dropped).
    """
    packing = ScalarPacking.of(init)

    def packed_body(packed_carry, x):
        carry = packing.unpack(*packed_carry)
        return packing.pack(body(carry, x)), None

    final, _ = jax.lax.scan(packed_body, packing.pack(init), xs, **scan_kwargs)
    return packing.unpack(*final)
