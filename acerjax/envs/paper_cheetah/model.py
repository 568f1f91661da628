"""Constants of dotRL's half-cheetah walker (Wawrzyński 2009), as NumPy float64.

Source: github.com/bartoszkp/dotrl at a1b355a,
``Environments/ContinuousStateContinuousDecision/HalfCheetah.cs`` (``HalfCheetah.cs``
below) and ``Environments/Infrastructure/HalfCheetah/{Manipulators,AJoints}.cs``.
Every value is computed with the same float64 expression as the C#, so the
constants are bit-equal to the ones the original simulator uses.

The walker is a chain of 10 point masses (joints 0..9) and 9 massless links;
link ``k`` joins joint ``k`` to joint ``k + 1``. Joints 0 and 9 are the paws
(no arc), joints 4 and 5 are held at a fixed arc, joints 1, 2, 3, 6, 7, 8 are
actuated and limited.
"""

from __future__ import annotations

import math

import numpy as np

PI = math.pi

N_JOINTS = 10
N_LINKS = 9

# HalfCheetah.cs:44-53, JointLinkConstants(always_stiff, min_arc, max_arc, mass,
# link_length): mass of joint k [kg].
MASSES = np.array([1.0, 1.0, 1.0, 4.0, 1.0, 2.0, 1.0, 1.0, 1.0, 1.0])

# HalfCheetah.cs:44-52: nominal length of link k (joint k to k + 1) [m]. The
# simulator uses these in the torque and centripetal terms; the actual
# distances drift slightly and are pulled back by the Baumgarte terms.
LINK_LENGTHS = np.array(
    [
        0.2 / math.cos(PI / 12),  # HalfCheetah.cs:44
        0.15 / math.cos(PI * 4 / 12),  # HalfCheetah.cs:45
        0.25 / math.cos(PI * 2 / 12),  # HalfCheetah.cs:46
        1.0,  # HalfCheetah.cs:47 (the trunk)
        0.3,  # HalfCheetah.cs:48
        0.3,  # HalfCheetah.cs:49
        0.25 / math.cos(PI / 9),  # HalfCheetah.cs:50
        0.2 / math.cos(PI / 9),  # HalfCheetah.cs:51
        0.15 / math.cos(PI / 9),  # HalfCheetah.cs:52
    ]
)

_NAN = math.nan
# HalfCheetah.cs:44-53: arc limits [rad] of the relative joint angle
# (PrevLink.r.AngleTo(NextLink.r)); NaN for the paws, which have no arc.
MIN_ARCS = np.array(
    [
        _NAN,
        -PI * 5 / 6,  # HalfCheetah.cs:45
        PI * 1 / 4,  # HalfCheetah.cs:46
        -PI * 5 / 6,  # HalfCheetah.cs:47
        PI / 6,  # HalfCheetah.cs:48 (always stiff)
        -PI,  # HalfCheetah.cs:49 (always stiff)
        -PI / 18,  # HalfCheetah.cs:50
        0.0,  # HalfCheetah.cs:51
        -PI * 2 / 3,  # HalfCheetah.cs:52
        _NAN,
    ]
)
MAX_ARCS = np.array(
    [
        _NAN,
        -PI * 1 / 6,  # HalfCheetah.cs:45
        PI * 3 / 4,  # HalfCheetah.cs:46
        -PI * 1 / 3,  # HalfCheetah.cs:47
        PI / 6,  # HalfCheetah.cs:48
        -PI,  # HalfCheetah.cs:49
        PI / 2,  # HalfCheetah.cs:50
        PI * 8 / 9,  # HalfCheetah.cs:51
        PI / 9,  # HalfCheetah.cs:52
        _NAN,
    ]
)

# HalfCheetah.cs:48-49 (first argument true): joints held stiff all the time.
ALWAYS_STIFF = np.array([False, False, False, False, True, True] + [False] * 4)

# HalfCheetah.cs:55-60: nominal arcs of joints 1..8 (PutInPosition's pose and
# the StabilizedPD set point, indexed by joint - 1).
NOMINAL_ARCS = np.array(
    [-PI * 5 / 12, PI / 2, -PI * 4 / 6, PI / 6, -PI, PI / 6, PI * 5 / 18, 0.0]
)

# HalfCheetah.cs:62-65: the actuated joints p (those of 1..8 not always stiff);
# action[i] drives joint P[i].
ACTUATED = np.array([1, 2, 3, 6, 7, 8])

# HalfCheetah.cs:67: torque scale per actuated joint [N m].
MAX_TAUS = np.array([60.0, 90.0, 120.0, 90.0, 60.0, 30.0])

# Manipulators.cs:248: gravity [m/s^2].
GRAVITY = 9.81

# AJoints.cs:303-304 (InitJoint): NumericError (degeneracy threshold of the
# solve) and CompensationTime [s] (Baumgarte drift correction of link lengths
# and stiff arcs).
NUMERIC_ERROR = 0.00003
COMPENSATION_TIME = 0.01

# Manipulators.cs:480 (A2DWalker()): lift-off / limit-release force threshold.
ZERO_THRESHOLD = 0.01
# Manipulators.cs:478: axMaxDeltaV, the velocity error allowed per sub-step;
# with 0.05 rad per sub-step (Manipulators.cs:664) it sets step halving.
AX_MAX_DELTA_V = 1.0
MAX_LINK_ARC_PER_STEP = 0.05

# HalfCheetah.cs:112-113 (StartEpisode): paw position and first link direction.
START_X0 = (0.0, 0.1)
START_R0 = (-math.tan(PI / 12), 1.0)

# HalfCheetah.cs:31-33: internal and external discretization [s] (dotRL's
# defaults; static here since they fix the number of sub-steps).
INTERNAL_DT = 0.002
EXTERNAL_DT = 0.02


def _substep_dts() -> np.ndarray:
    """Sub-step lengths, HalfCheetah.cs:126-128 (``dt = min(int, ext - t)``).

    Replayed in float64 so the last sub-step is 0.0019999999999999983 as in C#.
    """
    dts = []
    t = 0.0
    while t < EXTERNAL_DT:
        dts.append(min(INTERNAL_DT, EXTERNAL_DT - t))
        t += INTERNAL_DT
    return np.array(dts)


# [10] the sub-step lengths of one control step.
SUBSTEP_DTS = _substep_dts()

# ArcW of the always-stiff joints 4 and 5: PutInPosition (Manipulators.cs:571)
# sets them to GetArc() of the start pose, which for joint 5 gives +pi, not the
# nominal -pi (AngleTo returns pi - asin(sin) for sin >= 0); the recorded
# arc_w column holds these two values. walker.start_state recomputes them and
# the tests check they agree.
ALWAYS_STIFF_ARC_W = np.array(
    [_NAN, _NAN, _NAN, _NAN, 0.5235987755982988, 3.141592653589793] + [_NAN] * 4
)
