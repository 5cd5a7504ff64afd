"""Unit quaternions (``w, x, y, z``) and the orientation error of eqs. 20-21."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np


def skew(v: np.ndarray) -> np.ndarray:
    """``S_o(v)`` of eq. 21: ``skew(v) @ u == cross(v, u)``, shape (3, 3)."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def quat_from_matrix(R: np.ndarray) -> np.ndarray:
    """Unit quaternion ``(w, x, y, z)`` of a rotation matrix, with ``w >= 0``, shape (4,).

    Eigen's algorithm (what ``pin.Quaternion(R)`` computes), see :func:`quat_from_rows`:
    bit for bit the quaternion the controller's kernel computes, so that a target set
    to the current orientation gives an orientation error of exactly 0.
    """
    return quat_from_rows(np.asarray(R, dtype=float).tolist())


def quat_from_rows(m: Sequence[Sequence[float]]) -> np.ndarray:
    """:func:`quat_from_matrix` for the rows ``R.tolist()`` of a rotation, in plain floats.

    Eigen's ``Quaternion(Matrix3)`` algorithm (``pin.Quaternion``): from the trace if it
    is positive, else from the largest diagonal entry; then normalised by
    ``sqrt(w^2 + x^2 + y^2 + z^2)`` summed left to right and with ``w >= 0``. The same
    operations in the same order as :func:`mmteleop.control._kernel.quat_from_rotation`, so
    the same bits.

    Returns:
        ``(w, x, y, z)``, unit norm, ``w >= 0``, shape (4,).
    """
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = m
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
    return np.array((w / n, x / n, y / n, z / n))


def matrix_from_quat(q_wxyz: np.ndarray) -> np.ndarray:
    """Rotation matrix of a quaternion ``(w, x, y, z)`` (normalised first), shape (3, 3)."""
    w, x, y, z = np.asarray(q_wxyz, dtype=float) / np.linalg.norm(q_wxyz)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def quat_multiply(q1: np.ndarray, q2: np.ndarray) -> np.ndarray:
    """Hamilton product ``q1 * q2`` of quaternions ``(w, x, y, z)``, shape (4,)."""
    w1, v1 = q1[0], np.asarray(q1[1:])
    w2, v2 = q2[0], np.asarray(q2[1:])
    return np.concatenate([[w1 * w2 - v1 @ v2], w1 * v2 + w2 * v1 + np.cross(v1, v2)])


def quat_multiply_floats(
    q1: Sequence[float], q2: Sequence[float]
) -> tuple[float, float, float, float]:
    """:func:`quat_multiply` in plain floats, for per-call hot paths (no numpy calls)."""
    w1, x1, y1, z1 = q1
    w2, x2, y2, z2 = q2
    return (w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2)


def orientation_error(q_current: np.ndarray, q_desired: np.ndarray) -> tuple[float, np.ndarray]:
    """Quaternion orientation error of eq. 20, taking the shorter rotation.

    With ``q = (r, v)`` the current and ``q_d = (r_d, v_d)`` the desired orientation,

    ``e_r = r r_d + v^T v_d``,  ``e_v = r v_d - r_d v - S_o(v) v_d``.

    This is the quaternion ``q^{-1} * q_d``: the rotation from the current to the
    desired orientation *expressed in the operating end's own frame*, so ``e_v`` must
    be paired with the angular Jacobian in that frame (see docs/paper-departures.md).
    ``q`` and ``-q`` describe the same orientation; when ``e_r < 0`` the error is
    negated so that it describes the shorter of the two rotations (``e_r >= 0``).

    Args:
        q_current: Current orientation ``(w, x, y, z)``, unit norm, shape (4,).
        q_desired: Desired orientation ``(w, x, y, z)``, unit norm, shape (4,).

    Returns:
        ``(e_r, e_v)``: the scalar part in [0, 1] and the vector part, shape (3,),
        with ``e_r**2 + |e_v|**2 == 1``.
    """
    r, v = float(q_current[0]), np.asarray(q_current[1:], dtype=float)
    r_d, v_d = float(q_desired[0]), np.asarray(q_desired[1:], dtype=float)
    e_r = r * r_d + float(v @ v_d)
    e_v = r * v_d - r_d * v - np.cross(v, v_d)
    if e_r < 0.0:
        return -e_r, -e_v
    return e_r, e_v


def orientation_error_floats(
    q_current: np.ndarray, q_desired: np.ndarray
) -> tuple[float, float, float, float]:
    """:func:`orientation_error` (eq. 20) as plain floats ``(e_r, e_v_x, e_v_y, e_v_z)``.

    Bit for bit :func:`orientation_error`: the same operations in the same order
    (``e_r = r r_d + v . v_d`` with numpy's dot, ``e_v = (r v_d - r_d v) - v x v_d``
    with the cross product written out as ``np.cross`` computes it), without the
    numpy calls on 3-vectors.

    Args:
        q_current: Current orientation ``(w, x, y, z)``, unit norm, float array (4,).
        q_desired: Desired orientation ``(w, x, y, z)``, unit norm, float array (4,).
    """
    r, vx, vy, vz = q_current.tolist()
    rd, dx, dy, dz = q_desired.tolist()
    e_r = r * rd + float(q_current[1:] @ q_desired[1:])
    ex = (r * dx - rd * vx) - (vy * dz - vz * dy)
    ey = (r * dy - rd * vy) - (vz * dx - vx * dz)
    ez = (r * dz - rd * vz) - (vx * dy - vy * dx)
    if e_r < 0.0:
        return -e_r, -ex, -ey, -ez
    return e_r, ex, ey, ez
