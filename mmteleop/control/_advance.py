"""The simulation's step compiled: the joint-limit clip and eq. 4, in numba.

Compiled from the library's helpers (:func:`mmteleop.control.limits.joint_step_within`,
:func:`~mmteleop.control.limits.clip_joint_velocity`,
:func:`mmteleop.model.platform_step`), so it gives the bits of
``JointLimits.clip_velocity`` and ``MobileManipulator.integrate``. Bundled with the
controller's kernel (:func:`mmteleop.control._kernel.kernels`) so that it is compiled
or loaded with it.
"""

from __future__ import annotations

import math

import numpy as np

from mmteleop import model as _model
from mmteleop._jit import jit
from mmteleop.control import limits as _limits

__all__ = [
    "ADVANCE_A",
    "ADVANCE_DQ",
    "ADVANCE_LIMITS_SIZE",
    "ADVANCE_LOWER",
    "ADVANCE_Q",
    "ADVANCE_Q_NEXT",
    "ADVANCE_SIZE",
    "ADVANCE_UPPER",
]


_joint_step_within = jit(_limits.joint_step_within)
_clip_joint_velocity = jit(_limits.clip_joint_velocity)
_platform_step = jit(_model.platform_step)

ADVANCE_A = 0
"""In the limits vector of :func:`_advance`: the platform offset ``a`` of eq. 5 [m]."""
ADVANCE_LOWER = 1
"""The 8 lower joint limits [rad]."""
ADVANCE_UPPER = 9
"""The 8 upper joint limits [rad]."""
ADVANCE_LIMITS_SIZE = 17
ADVANCE_Q_NEXT = 0
"""In the result of :func:`_advance`: the configuration after the step (11)."""
ADVANCE_Q = 11
"""A copy of the configuration before the step (11)."""
ADVANCE_DQ = 22
"""The arm velocities applied, after the joint-limit clip (8)."""
ADVANCE_SIZE = 30


def _advance(
    q: np.ndarray, eta: np.ndarray, v_y: float, dt: float, limits: np.ndarray
) -> np.ndarray:
    """One step of the simulation's integration, joint-limit clip included.

    If some arm joint would end the step beyond a limit (``JointLimits.step_within``),
    the arm's velocities are clipped (``JointLimits.clip_velocity``); then eq. 4 as
    :meth:`MobileManipulator.integrate` (heading at mid-step, slip ``v_y``). The same
    helpers as those, compiled: the same bits.

    Args:
        q: Configuration ``[x, y, phi, q_1 .. q_8]``, shape (11,).
        eta: Inputs ``[v_x, omega, qdot_1 .. qdot_8]``, shape (10,).
        v_y: Lateral slip [m/s].
        dt: Step [s], > 0.
        limits: ``[a, lower (8), upper (8)]`` (``ADVANCE_*``), shape (17,).

    Returns:
        ``[q_next (11), q (11), dq (8)]`` (``ADVANCE_*``), fresh; NaN everywhere for
        wrong lengths.
    """
    out = np.empty(ADVANCE_SIZE)
    if q.shape[0] != 11 or eta.shape[0] != 10 or limits.shape[0] != ADVANCE_LIMITS_SIZE:
        out[:] = math.nan
        return out
    within = True
    for i in range(8):
        if not _joint_step_within(q[3 + i], eta[2 + i], dt, limits[ADVANCE_LOWER + i],
                                  limits[ADVANCE_UPPER + i]):
            within = False
    for i in range(8):
        v = eta[2 + i]
        if not within:
            v = _clip_joint_velocity(q[3 + i], v, dt, limits[ADVANCE_LOWER + i],
                                     limits[ADVANCE_UPPER + i])
        out[ADVANCE_DQ + i] = v
    for i in range(11):
        out[ADVANCE_Q + i] = q[i]
    out[0], out[1], out[2] = _platform_step(q[0], q[1], q[2], eta[0], eta[1], v_y,
                                            limits[ADVANCE_A], dt)
    for i in range(8):
        out[3 + i] = q[3 + i] + out[ADVANCE_DQ + i] * dt
    return out
