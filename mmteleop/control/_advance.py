"""The simulation's step compiled: the joint-limit clip and eq. 4, in numba, for any robot.

Compiled from the library's helpers (:func:`mmteleop.control.limits.joint_step_within`,
:func:`~mmteleop.control.limits.clip_joint_velocity`,
:func:`mmteleop.model.platform_step`), so it gives the bits of
``JointLimits.clip_velocity`` and of a plain ``q + dq dt``. Bundled with the
controller's kernel (:func:`mmteleop.control._compile.kernels`) so that it is compiled
or loaded with it.

Layouts: the robot's vector (``ADV_*``, :func:`pack_advance`) and the result
(``[q_next (nq), base (3), joints (m), dq (m)]``: the configuration after the step, the
base pose and the joints' positions before it, and the joint velocities applied).
"""

from __future__ import annotations

import math

import numpy as np

from mmteleop import model as _model
from mmteleop._jit import jit
from mmteleop.control import limits as _limits

__all__ = ["ADV_HEAD", "pack_advance"]


_joint_step_within = jit(_limits.joint_step_within)
_clip_joint_velocity = jit(_limits.clip_joint_velocity)
_platform_step = jit(_model.platform_step)

ADV_KIND, ADV_A, ADV_NQ, ADV_M, ADV_NB = 0, 1, 2, 3, 4
"""Base code (0 fixed, 1 ``v_x, omega``, 2 holonomic), ``a`` of eq. 5 [m], ``nq``, the
number of section joints ``m``, the number of base inputs."""
ADV_BASE_Q = 5
"""The ``q`` indices of the base's ``x, y, yaw`` (3)."""
ADV_HEAD = 8
"""Then per joint (m each): ``q`` index, its number of coordinates (1, or 2 for a
continuous joint: ``cos, sin``), lower and upper limit."""


def pack_advance(
    kind: int, a: float, nq: int, n_base: int, base_q: tuple[int, ...], joint_q: np.ndarray,
    joint_nq: tuple[int, ...], lower: np.ndarray, upper: np.ndarray,
) -> np.ndarray:
    """The robot's vector of :func:`_advance` (read-only)."""
    m = len(joint_nq)
    out = np.zeros(ADV_HEAD + 4 * m)
    out[ADV_KIND], out[ADV_A], out[ADV_NQ], out[ADV_M], out[ADV_NB] = kind, a, nq, m, n_base
    out[ADV_BASE_Q:ADV_BASE_Q + len(base_q)] = base_q
    h = ADV_HEAD
    out[h:h + m] = joint_q
    out[h + m:h + 2 * m] = joint_nq
    out[h + 2 * m:h + 3 * m] = np.where(np.isfinite(lower), lower, -1e300)
    out[h + 3 * m:h + 4 * m] = np.where(np.isfinite(upper), upper, 1e300)
    out.flags.writeable = False
    return out


def _advance(
    q: np.ndarray, eta: np.ndarray, v_y: float, dt: float, robot: np.ndarray
) -> np.ndarray:
    """One step of the simulation's integration, joint-limit clip included.

    If some joint would end the step beyond a limit (``JointLimits.step_within``),
    the joints' velocities are clipped (``JointLimits.clip_velocity``); the joints then
    move by ``dq dt`` (a continuous joint's ``cos, sin`` rotated, as Pinocchio's
    ``integrate``), and the base by eq. 4 (heading at mid-step; slip ``v_y`` added to a
    holonomic base's lateral input).

    Args:
        q: Configuration, shape (nq,).
        eta: Inputs, shape (n_base + m,).
        v_y: Lateral slip [m/s] (eq. 4).
        dt: Step [s], > 0.
        robot: :func:`pack_advance`.

    Returns:
        ``[q_next (nq), base (3), joints (m), dq (m)]``, fresh; NaN everywhere for wrong
        lengths.
    """
    nq, m, nb = int(robot[ADV_NQ]), int(robot[ADV_M]), int(robot[ADV_NB])
    out = np.empty(nq + 3 + 2 * m)
    if q.shape[0] != nq or eta.shape[0] != nb + m or robot.shape[0] != ADV_HEAD + 4 * m:
        out[:] = math.nan
        return out
    h = ADV_HEAD
    base0, joints0, dq0 = nq, nq + 3, nq + 3 + m
    within = True
    for j in range(m):
        if robot[h + m + j] == 1.0 and not _joint_step_within(
                q[int(robot[h + j])], eta[nb + j], dt, robot[h + 2 * m + j], robot[h + 3 * m + j]):
            within = False
    for i in range(nq):
        out[i] = q[i]
    for j in range(m):
        iq = int(robot[h + j])
        v = eta[nb + j]
        if robot[h + m + j] == 1.0:
            if not within:
                v = _clip_joint_velocity(q[iq], v, dt, robot[h + 2 * m + j], robot[h + 3 * m + j])
            out[joints0 + j] = q[iq]
            out[iq] = q[iq] + v * dt
        else:  # continuous: rotate (cos, sin) by v dt, renormalised as Pinocchio does
            ca, sa = q[iq], q[iq + 1]
            out[joints0 + j] = math.atan2(sa, ca)
            co, so = math.cos(v * dt), math.sin(v * dt)
            c1, s1 = co * ca - so * sa, so * ca + co * sa
            k = (3.0 - (c1 * c1 + s1 * s1)) / 2.0
            out[iq], out[iq + 1] = c1 * k, s1 * k
        out[dq0 + j] = v
    kind = robot[ADV_KIND]
    if kind == 0.0:
        out[base0], out[base0 + 1], out[base0 + 2] = 0.0, 0.0, 0.0
        return out
    ix, iy, ip = int(robot[ADV_BASE_Q]), int(robot[ADV_BASE_Q + 1]), int(robot[ADV_BASE_Q + 2])
    out[base0], out[base0 + 1], out[base0 + 2] = q[ix], q[iy], q[ip]
    if kind == 1.0:
        x, y, phi = _platform_step(q[ix], q[iy], q[ip], eta[0], eta[1], v_y, robot[ADV_A], dt)
    else:
        x, y, phi = _platform_step(q[ix], q[iy], q[ip], eta[0], eta[2], eta[1] + v_y, 0.0, dt)
    out[ix], out[iy], out[ip] = x, y, phi
    return out
