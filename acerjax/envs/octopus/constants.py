"""Geometry, masses and index tables of the default octopus arm.

Everything here is static structure of the dotRL / ICML'06 default arm
(docs/octopus_arm.md §2):
11 node pairs at ``(i, +0.5)`` (upper, dorsal) and ``(i, -0.5)`` (lower,
ventral), pair 0 the fixed base; 10 unit-square compartments; 30 muscles.

Node order (the ``[22, 2]`` arrays of the public API): ``U0 … U10, L0 … L10``,
so upper node ``U_i`` is row ``i`` and lower node ``L_i`` is row ``11 + i``.
Inside the physics the same nodes are viewed as ``[2, 11]`` arrays per
coordinate (row 0 upper, row 1 lower), which turns every force into a static
slice of the arm instead of a gather/scatter.

All arrays are NumPy float64; the physics casts them to the dtype of its inputs,
so nothing here forces float32 or float64.
"""

from __future__ import annotations

import numpy as np

N_PAIRS = 11
N_NODES = 2 * N_PAIRS
N_COMPARTMENTS = N_PAIRS - 1
N_MUSCLES = 3 * N_COMPARTMENTS
ACTION_DIM = N_MUSCLES
N_DISCRETE_ACTIONS = 6
OBSERVATION_SIZE = 12

# Base pair mass 1e100 (docs/octopus_arm.md §2.1): the base is fixed for all
# practical purposes (θ̈ ≤ 3e-100), so the physics never divides by it; it is
# kept here for documentation only.
PAIR_MASSES = np.array(
    [
        1e100,
        0.9900990099,
        0.9803921569,
        0.9708737864,
        0.9615384615,
        0.9523809524,
        0.8433962264,
        0.8345794393,
        0.8259259259,
        0.8174311927,
        0.7090909091,
    ],
    dtype=np.float64,
)

# Masses of the free nodes as a [2, 11] array (row 0 upper, row 1 lower) with the
# base column set to 1 (never used: base accelerations are masked to 0) so the
# array stays finite in float32.
FREE_MASK = np.ones((2, N_PAIRS), dtype=bool)
FREE_MASK[:, 0] = False
NODE_MASSES_2D = np.tile(np.where(FREE_MASK[0], PAIR_MASSES, 1.0), (2, 1))


def upper(i: int) -> int:
    """Row of upper node ``U_i`` in the ``[22, 2]`` node order."""
    return i


def lower(i: int) -> int:
    """Row of lower node ``L_i`` in the ``[22, 2]`` node order."""
    return N_PAIRS + i


# Default pose: [22, 2] in node order, velocities 0 (docs/octopus_arm.md §2.1).
INITIAL_POSITIONS = np.concatenate(
    [
        np.stack([np.arange(N_PAIRS, dtype=np.float64), np.full(N_PAIRS, 0.5)], -1),
        np.stack([np.arange(N_PAIRS, dtype=np.float64), np.full(N_PAIRS, -0.5)], -1),
    ]
)

# Compartment k has vertices [d, dt, tv, v] = [U_k, U_{k+1}, L_{k+1}, L_k]
# (clockwise in the default pose; docs/octopus_arm.md §2.2).
# Index tables are int32 so they index the same way with and without x64.
COMPARTMENTS = np.array(
    [[upper(k), upper(k + 1), lower(k + 1), lower(k)] for k in range(N_COMPARTMENTS)],
    dtype=np.int32,
)

# Muscles in activation order [dorsal, transverse, ventral] per compartment,
# base → tip, as (first node, second node) rows (docs/octopus_arm.md §2.3, §5.1).
MUSCLES = np.array(
    [
        pair
        for k in range(N_COMPARTMENTS)
        for pair in (
            (upper(k), upper(k + 1)),  # dorsal
            (upper(k + 1), lower(k + 1)),  # transverse (distal edge)
            (lower(k + 1), lower(k)),  # ventral
        )
    ],
    dtype=np.int32,
)
MUSCLE_KINDS = ("dorsal", "transverse", "ventral")


def _edge_lengths(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.linalg.norm(INITIAL_POSITIONS[b] - INITIAL_POSITIONS[a], axis=-1)


_K = np.arange(N_COMPARTMENTS)
# Rest lengths from the initial geometry, [2, 10] for (dorsal, ventral) and [10]
# for transverse (all 1 in the default arm).
REST_LONGITUDINAL = np.stack(
    [_edge_lengths(upper(_K), upper(_K + 1)), _edge_lengths(lower(_K), lower(_K + 1))]
)
REST_TRANSVERSE = _edge_lengths(upper(_K + 1), lower(_K + 1))
# "Width" of both longitudinal muscles of compartment k = initial |U_{k+1} − L_{k+1}|.
WIDTH_LONGITUDINAL = np.tile(REST_TRANSVERSE, (2, 1))
# Coefficient scales (docs/octopus_arm.md §3.1): κ = μ · scale, longitudinal ½ w² / L0,
# transverse L0.
SCALE_LONGITUDINAL = 0.5 * WIDTH_LONGITUDINAL**2 / REST_LONGITUDINAL
SCALE_TRANSVERSE = REST_TRANSVERSE


def signed_areas_np(positions: np.ndarray) -> np.ndarray:
    """Signed compartment areas ½ (x_tv − x_d) × (x_dt − x_v) (NumPy).

    docs/octopus_arm.md §3.2.
    """
    d, dt, tv, v = (positions[..., COMPARTMENTS[:, j], :] for j in range(4))
    a, b = tv - d, dt - v
    return 0.5 * (a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0])


# Initial areas A0 (all 1; positive for the clockwise vertex order).
INITIAL_AREAS = signed_areas_np(INITIAL_POSITIONS)

# Observation frames as node-mass weights [2, 11] (base excluded: mass 0).
_FREE_MASSES = np.where(FREE_MASK, NODE_MASSES_2D, 0.0)


def frame_weights(first_pair: int) -> np.ndarray:
    """Mass weights [2, 11] of the nodes of pairs ``first_pair … 10``."""
    w = _FREE_MASSES.copy()
    w[:, :first_pair] = 0.0
    return w


def action_table_p2() -> np.ndarray:
    """The 6 discrete actions of docs/octopus_arm.md §7 as activations ``[6, 30]``.

    Rows: 1 all dorsal (curl up), 2 all ventral (curl down), 3 all transverse
    (elongate), 4 proximal dorsal + distal ventral, 5 proximal ventral + distal
    dorsal (S-shapes), 6 all zero (relax). Proximal = compartments 0–4.
    """
    table = np.zeros((N_DISCRETE_ACTIONS, N_COMPARTMENTS, 3))
    dorsal, transverse, ventral = 0, 1, 2
    prox, dist = slice(0, N_COMPARTMENTS // 2), slice(N_COMPARTMENTS // 2, None)
    table[0, :, dorsal] = 1.0
    table[1, :, ventral] = 1.0
    table[2, :, transverse] = 1.0
    table[3, prox, dorsal] = 1.0
    table[3, dist, ventral] = 1.0
    table[4, prox, ventral] = 1.0
    table[4, dist, dorsal] = 1.0
    return table.reshape(N_DISCRETE_ACTIONS, ACTION_DIM)
