"""Unit quaternions (``w, x, y, z``) and the orientation error of eqs. 20-21.

Numpy only (no Pinocchio, no numba at import). The scalar helpers
(:func:`quat_from_entries`, :func:`orientation_error_parts`) are the controller's: its
compiled kernel runs them, compiled by numba.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np


def skew(v: np.ndarray) -> np.ndarray:
    """``S_o(v)`` of eq. 21: ``skew(v) @ u == cross(v, u)``, shape (3, 3)."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def quat_from_matrix(R: np.ndarray) -> np.ndarray:
    """Unit quaternion ``(w, x, y, z)`` of a rotation matrix, with ``w >= 0``, shape (4,).

    Eigen's algorithm (what ``pin.Quaternion(R)`` computes), see :func:`quat_from_entries`:
    bit for bit the quaternion the controller's kernel computes, so that a target set
    to the current orientation gives an orientation error of exactly 0.
    """
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = np.asarray(R, dtype=float).tolist()
    return np.array(quat_from_entries(m00, m01, m02, m10, m11, m12, m20, m21, m22))


def quat_from_entries(
    m00: float, m01: float, m02: float,
    m10: float, m11: float, m12: float,
    m20: float, m21: float, m22: float,
) -> tuple[float, float, float, float]:
    """:func:`quat_from_matrix` on the nine entries of a rotation, in plain floats.

    Eigen's ``Quaternion(Matrix3)`` algorithm (``pin.Quaternion``): from the trace if it
    is positive, else from the largest diagonal entry; then normalised by
    ``sqrt(w^2 + x^2 + y^2 + z^2)`` summed left to right and with ``w >= 0``.
    Plain Python that numba compiles as it is: the controller's kernel runs this very
    function (:mod:`mmteleop.control._kernel`).

    Returns:
        ``(w, x, y, z)``, unit norm, ``w >= 0``.
    """
    t = m00 + (m11 + m22)  # Eigen's trace sums in this order
    if t > 0.0:
        t = math.sqrt(t + 1.0)
        w = 0.5 * t
        t = 0.5 / t
        x = (m21 - m12) * t
        y = (m02 - m20) * t
        z = (m10 - m01) * t
    elif m22 > (m11 if m11 > m00 else m00):  # largest diagonal entry i = 2: (i, j, k) = (2, 0, 1)
        t = math.sqrt(m22 - m00 - m11 + 1.0)
        z = 0.5 * t
        t = 0.5 / t
        w = (m10 - m01) * t
        x = (m02 + m20) * t
        y = (m12 + m21) * t
    elif m11 > m00:  # i = 1: (1, 2, 0)
        t = math.sqrt(m11 - m22 - m00 + 1.0)
        y = 0.5 * t
        t = 0.5 / t
        w = (m02 - m20) * t
        z = (m21 + m12) * t
        x = (m01 + m10) * t
    else:  # i = 0: (0, 1, 2)
        t = math.sqrt(m00 - m11 - m22 + 1.0)
        x = 0.5 * t
        t = 0.5 / t
        w = (m21 - m12) * t
        y = (m10 + m01) * t
        z = (m20 + m02) * t
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if w < 0.0:
        n = -n
    return (w / n, x / n, y / n, z / n)


def matrix_from_quat(quat: np.ndarray) -> np.ndarray:
    """Rotation matrix of a quaternion ``(w, x, y, z)`` (normalised first), shape (3, 3)."""
    w, x, y, z = np.asarray(quat, dtype=float) / np.linalg.norm(quat)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def quat_from_rpy(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Unit quaternion ``(w, x, y, z)`` of roll, pitch, yaw [rad], shape (4,), ``w >= 0``.

    The convention (the page's *Roll, pitch, yaw* boxes): ZYX intrinsic, in the world
    frame, ``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)`` — turn by ``yaw`` about the world's z,
    then by ``pitch`` about the new y, then by ``roll`` about the newest x (the same as
    roll, pitch, yaw about the world's fixed x, y, z in that order).
    """
    cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
    cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
    cy, sy = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
    q = np.array([
        cy * cp * cr + sy * sp * sr,
        cy * cp * sr - sy * sp * cr,
        cy * sp * cr + sy * cp * sr,
        sy * cp * cr - cy * sp * sr,
    ])
    return -q if q[0] < 0.0 else q


GIMBAL_LOCK = 1e-9
"""Below this ``cos(pitch)``, :func:`rpy_from_quat` puts the whole turn about z in yaw
(roll 0): at pitch ±90° roll and yaw turn about the same axis."""


def rpy_from_quat(quat: np.ndarray) -> tuple[float, float, float]:
    """Roll, pitch, yaw [rad] of a quaternion ``(w, x, y, z)`` (normalised first), the
    inverse of :func:`quat_from_rpy`: roll and yaw in [-pi, pi], pitch in [-pi/2, pi/2];
    at pitch ±90° (:data:`GIMBAL_LOCK`) roll is 0."""
    R = matrix_from_quat(quat)
    cos_pitch = math.hypot(R[0, 0], R[1, 0])
    pitch = math.atan2(-R[2, 0], cos_pitch)
    if cos_pitch < GIMBAL_LOCK:
        return 0.0, pitch, math.atan2(-R[0, 1], R[1, 1])
    return math.atan2(R[2, 1], R[2, 2]), pitch, math.atan2(R[1, 0], R[0, 0])


def quat_multiply(quat_1: np.ndarray, quat_2: np.ndarray) -> np.ndarray:
    """Hamilton product ``quat_1 * quat_2`` of quaternions ``(w, x, y, z)``, shape (4,)."""
    w1, v1 = quat_1[0], np.asarray(quat_1[1:])
    w2, v2 = quat_2[0], np.asarray(quat_2[1:])
    return np.concatenate([[w1 * w2 - v1 @ v2], w1 * v2 + w2 * v1 + np.cross(v1, v2)])


def quat_multiply_floats(
    quat_1: Sequence[float], quat_2: Sequence[float]
) -> tuple[float, float, float, float]:
    """:func:`quat_multiply` in plain floats, for per-call hot paths (no numpy calls)."""
    w1, x1, y1, z1 = quat_1
    w2, x2, y2, z2 = quat_2
    return (w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2)


def orientation_error(
    quat_current: np.ndarray, quat_desired: np.ndarray
) -> tuple[float, np.ndarray]:
    """Quaternion orientation error of eq. 20, taking the shorter rotation.

    With ``q = (r, v)`` the current and ``q_d = (r_d, v_d)`` the desired orientation,

    ``e_r = r r_d + v^T v_d``,  ``e_v = r v_d - r_d v - S_o(v) v_d``.

    This is the quaternion ``q^{-1} * q_d``: the rotation from the current to the
    desired orientation *expressed in the operating end's own frame*, so ``e_v`` must
    be paired with the angular Jacobian in that frame (see docs/paper-departures.md).
    ``q`` and ``-q`` describe the same orientation; when ``e_r < 0`` the error is
    negated so that it describes the shorter of the two rotations (``e_r >= 0``).
    :func:`orientation_error_parts` on the components: the controller's own.

    Args:
        quat_current: Current orientation ``(w, x, y, z)``, unit norm, shape (4,).
        quat_desired: Desired orientation ``(w, x, y, z)``, unit norm, shape (4,).

    Returns:
        ``(e_r, e_v)``: the scalar part in [0, 1] and the vector part, shape (3,),
        with ``e_r**2 + |e_v|**2 == 1``.
    """
    r, vx, vy, vz = np.asarray(quat_current, dtype=float).tolist()
    rd, dx, dy, dz = np.asarray(quat_desired, dtype=float).tolist()
    e_r, ex, ey, ez = orientation_error_parts(r, vx, vy, vz, rd, dx, dy, dz)
    return e_r, np.array((ex, ey, ez))


def orientation_error_parts(
    r: float, vx: float, vy: float, vz: float, rd: float, dx: float, dy: float, dz: float
) -> tuple[float, float, float, float]:
    """:func:`orientation_error` (eq. 20) on the components, in plain floats.

    ``e_r = r r_d + (v_x d_x + v_y d_y + v_z d_z)``, ``e_v = (r v_d - r_d v) - v x v_d``
    (the cross product written out as ``np.cross`` computes it), negated if ``e_r < 0``.
    Plain Python that numba compiles as it is: the controller's kernel runs this very
    function (:mod:`mmteleop.control._kernel`).

    Args:
        r, vx, vy, vz: Current orientation ``(w, x, y, z)``, unit norm.
        rd, dx, dy, dz: Desired orientation ``(w, x, y, z)``, unit norm.

    Returns:
        ``(e_r, e_v_x, e_v_y, e_v_z)``.
    """
    e_r = r * rd + (vx * dx + vy * dy + vz * dz)
    ex = (r * dx - rd * vx) - (vy * dz - vz * dy)
    ey = (r * dy - rd * vy) - (vz * dx - vx * dz)
    ez = (r * dz - rd * vz) - (vx * dy - vy * dx)
    if e_r < 0.0:
        return -e_r, -ex, -ey, -ez
    return e_r, ex, ey, ez
