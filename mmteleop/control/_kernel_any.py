"""The controller's compiled step for any number of inputs (any robot description).

One numba call from Pinocchio's outputs to ``eta``: the base map ``B(phi)``
(:func:`mmteleop.robot_model.base_matrix`), the errors of eqs. 18-20, eq. 17
(:func:`mmteleop.control._eq17.solve_eq17`, already written for ``n`` inputs) and the
velocity scale. The embedded robot keeps its own kernel (:mod:`mmteleop.control._kernel`,
bit for bit as before); this one is for :class:`~mmteleop.control.any_robot.RobotController`.

Layouts: the packed configuration (``ANY_CFG_*``) and the result (``ANY_OUT_*``; ``eta``
last, so that its length is free).
"""

from __future__ import annotations

import functools
import math
import threading

import numpy as np

from mmteleop import _jit as jit_
from mmteleop import quaternion as _quaternion
from mmteleop._jit import jit
from mmteleop.control import limits as _limits
from mmteleop.control._eq17 import solve_eq17

__all__ = ["ANY_CFG_SIZE", "ANY_OUT_ETA", "any_step", "pack_any_config"]

ANY_CFG_KP, ANY_CFG_KO = 0, 1
"""``K_p``, ``K_o`` of eqs. 18-19 [1/s]."""
ANY_CFG_LAMBDAS = 2
"""``lambda_p, lambda_o, lambda_N`` (3)."""
ANY_CFG_KIND = 5
"""Base kind: 0 fixed, 1 skid-steer/differential, 2 holonomic."""
ANY_CFG_A = 6
"""Offset ``a`` of eq. 5 [m]."""
ANY_CFG_YAW_Q = 7
"""Index of the base's yaw in ``q``."""
ANY_CFG_BASE_V = 8
"""Velocity indices of the base's ``x, y, yaw`` in Pinocchio's ``v`` (3)."""
ANY_CFG_HAS_VLIM = 11
"""1.0: scale ``eta`` to the velocity limits."""
ANY_CFG_N = 12
"""Number of inputs ``n``."""
ANY_CFG_SIZE = 13
"""Then: activations ``s`` (n), velocity limits (n), and per joint input (n - n_base):
velocity index, ``q`` index (-1: continuous, no limits), lower and upper limit."""
MAX_LIMIT_PASSES = 8
"""Re-solves with joints at a limit frozen, at most (each pass freezes >= 1 more)."""

ANY_OUT_STATUS, ANY_OUT_SCALE, ANY_OUT_E_R = 0, 1, 2
ANY_OUT_E_P, ANY_OUT_E_V, ANY_OUT_Q_EE, ANY_OUT_P_EE = 3, 6, 9, 13
ANY_OUT_ETA = 16
"""``eta`` (n) starts here."""
STATUS_OK, STATUS_FALLBACK = 0.0, 1.0

_quat_from_entries = jit(_quaternion.quat_from_entries)
_orientation_error = jit(_quaternion.orientation_error_parts)
_velocity_scale = jit(_limits.velocity_scale)

_BASE_CODES = {"fixed": 0.0, "skid-steer": 1.0, "differential": 1.0, "holonomic": 2.0}


def pack_any_config(
    kp: float, ko: float, lambdas: tuple[float, float, float], kind: str, a: float,
    yaw_q: int, base_v: tuple[int, ...], s: np.ndarray, vmax: np.ndarray | None,
    joint_v: np.ndarray, joint_q: np.ndarray, lower: np.ndarray, upper: np.ndarray,
) -> np.ndarray:
    """The packed configuration of :func:`_any_step` (``ANY_CFG_*``), fresh.

    ``joint_q`` is -1 for a joint without position limits (continuous).
    """
    n = s.shape[0]
    head = np.zeros(ANY_CFG_SIZE)
    head[ANY_CFG_KP], head[ANY_CFG_KO] = kp, ko
    head[ANY_CFG_LAMBDAS:ANY_CFG_LAMBDAS + 3] = lambdas
    head[ANY_CFG_KIND], head[ANY_CFG_A], head[ANY_CFG_YAW_Q] = _BASE_CODES[kind], a, yaw_q
    head[ANY_CFG_BASE_V:ANY_CFG_BASE_V + len(base_v)] = base_v
    head[ANY_CFG_HAS_VLIM] = 0.0 if vmax is None else 1.0
    head[ANY_CFG_N] = n
    limits = np.ones(n) if vmax is None else vmax
    lo = np.where(np.isfinite(lower), lower, -1e300)
    hi = np.where(np.isfinite(upper), upper, 1e300)
    return np.concatenate([head, s, limits, joint_v.astype(float), joint_q.astype(float), lo, hi])


@jit
def _map(J_q: np.ndarray, q: np.ndarray, cfg: np.ndarray, n: int) -> np.ndarray:
    """``J_q`` (6, nv) to the inputs (6, n): the base through ``B(phi)``, joints copied."""
    kind = cfg[ANY_CFG_KIND]
    nb_ = 0 if kind == 0.0 else (2 if kind == 1.0 else 3)
    J = np.empty((6, n))
    if nb_ > 0:
        phi = q[int(cfg[ANY_CFG_YAW_Q])]
        c, sn, a = math.cos(phi), math.sin(phi), cfg[ANY_CFG_A]
        ix, iy, ip = (int(cfg[ANY_CFG_BASE_V]), int(cfg[ANY_CFG_BASE_V + 1]),
                      int(cfg[ANY_CFG_BASE_V + 2]))
        for i in range(6):
            jx, jy, jp = J_q[i, ix], J_q[i, iy], J_q[i, ip]
            J[i, 0] = c * jx + sn * jy
            if nb_ == 2:
                J[i, 1] = (-a * sn) * jx + (a * c) * jy + jp
            else:
                J[i, 1] = -sn * jx + c * jy
                J[i, 2] = jp
    cols = ANY_CFG_SIZE + 2 * n
    for k in range(nb_, n):
        col = int(cfg[cols + k - nb_])
        for i in range(6):
            J[i, k] = J_q[i, col]
    return J


@jit
def _freeze_at_limits(q: np.ndarray, eta: np.ndarray, s: np.ndarray, cfg: np.ndarray,
                      n: int) -> bool:
    """Set ``s_i = 0`` for each joint at a position limit that ``eta`` drives beyond it.

    The simulation clips joints at their limits; a joint held there is taken out of
    ``W^{-1}`` (an infinite weight) so that the other joints do its share. Returns
    whether any activation changed.
    """
    kind = cfg[ANY_CFG_KIND]
    nb_ = 0 if kind == 0.0 else (2 if kind == 1.0 else 3)
    m = n - nb_
    base = ANY_CFG_SIZE + 2 * n + m
    changed = False
    for j in range(m):
        iq = int(cfg[base + j])
        k = nb_ + j
        if iq < 0 or s[k] == 0.0:
            continue
        qi = q[iq]
        if (qi <= cfg[base + m + j] and eta[k] < 0.0) or (
                qi >= cfg[base + 2 * m + j] and eta[k] > 0.0):
            s[k] = 0.0
            changed = True
    return changed


def _any_step(
    J_q: np.ndarray, T_world_ee: np.ndarray, q: np.ndarray, p_world_target: np.ndarray,
    quat_world_target: np.ndarray, cfg: np.ndarray,
) -> np.ndarray:
    """One controller evaluation for ``n`` inputs (eqs. 17-20, velocity scale).

    Args:
        J_q: Frame Jacobian in ``qdot``, LOCAL_WORLD_ALIGNED, shape (6, nv).
        T_world_ee: Pose of the operating frame, shape (4, 4).
        q: Configuration, shape (nq,).
        p_world_target: Desired position [m], shape (3,).
        quat_world_target: Desired orientation, wxyz, shape (4,).
        cfg: :func:`pack_any_config`.

    Returns:
        ``ANY_OUT_*``, fresh; status 1.0 (fallback) for what the kernel does not cover.
    """
    n = int(cfg[ANY_CFG_N])
    out = np.zeros(ANY_OUT_ETA + n)
    out[ANY_OUT_SCALE] = 1.0
    lp, lo, ln = cfg[ANY_CFG_LAMBDAS], cfg[ANY_CFG_LAMBDAS + 1], cfg[ANY_CFG_LAMBDAS + 2]
    ok = J_q.shape[0] == 6 and T_world_ee.shape[0] == 4 and T_world_ee.shape[1] == 4
    ok = ok and p_world_target.shape[0] == 3 and quat_world_target.shape[0] == 4
    ok = ok and lp > 0.0 and lo > 0.0 and ln > 0.0
    for v in J_q.ravel():
        ok = ok and math.isfinite(v)
    if not ok:
        out[ANY_OUT_STATUS] = STATUS_FALLBACK
        return out
    J = _map(J_q, q, cfg, n)
    R = T_world_ee[:3, :3]
    r, vx, vy, vz = _quat_from_entries(R[0, 0], R[0, 1], R[0, 2], R[1, 0], R[1, 1], R[1, 2],
                                       R[2, 0], R[2, 1], R[2, 2])
    e_r, ex, ey, ez = _orientation_error(r, vx, vy, vz, quat_world_target[0],
                                         quat_world_target[1], quat_world_target[2],
                                         quat_world_target[3])
    out[ANY_OUT_E_R] = e_r
    out[ANY_OUT_E_V], out[ANY_OUT_E_V + 1], out[ANY_OUT_E_V + 2] = ex, ey, ez
    out[ANY_OUT_Q_EE], out[ANY_OUT_Q_EE + 1] = r, vx
    out[ANY_OUT_Q_EE + 2], out[ANY_OUT_Q_EE + 3] = vy, vz
    for i in range(3):
        out[ANY_OUT_P_EE + i] = T_world_ee[i, 3]
        out[ANY_OUT_E_P + i] = p_world_target[i] - T_world_ee[i, 3]
    kp, ko = cfg[ANY_CFG_KP], cfg[ANY_CFG_KO]
    xdot_p = (kp * out[ANY_OUT_E_P], kp * out[ANY_OUT_E_P + 1], kp * out[ANY_OUT_E_P + 2])
    xdot_h = (ko * ex, ko * ey, ko * ez)
    if not (math.isfinite(xdot_p[0] + xdot_p[1] + xdot_p[2])
            and math.isfinite(xdot_h[0] + xdot_h[1] + xdot_h[2])):
        out[ANY_OUT_STATUS] = STATUS_FALLBACK
        return out
    J_o = np.empty((3, n))  # into the end-effector frame, the frame of e_v (eq. 20)
    for i in range(3):
        for k in range(n):
            J_o[i, k] = R[0, i] * J[3, k] + R[1, i] * J[4, k] + R[2, i] * J[5, k]
    s = cfg[ANY_CFG_SIZE:ANY_CFG_SIZE + n].copy()
    eta = out[ANY_OUT_ETA:]
    solve_eq17(J[:3], J_o, xdot_p, xdot_h, s, lp, lo, ln, s, False, eta)
    for _ in range(MAX_LIMIT_PASSES):
        if not _freeze_at_limits(q, eta, s, cfg, n):
            break
        solve_eq17(J[:3], J_o, xdot_p, xdot_h, s, lp, lo, ln, s, False, eta)
    if cfg[ANY_CFG_HAS_VLIM] > 0.0:
        scale = _velocity_scale(eta, cfg[ANY_CFG_SIZE + n:ANY_CFG_SIZE + 2 * n])
        out[ANY_OUT_SCALE] = scale
        for k in range(n):
            eta[k] = 0.0 if scale == 0.0 else eta[k] * scale
    out[ANY_OUT_STATUS] = STATUS_OK
    return out


_lock = threading.Lock()


@functools.cache
def _compiled():  # noqa: ANN202
    R1, R2 = jit_.R1, jit_.R2
    return jit_.jit(_any_step, jit_.A1(R2, R2, R1, R1, R1, R1))


def any_step():  # noqa: ANN201
    """:func:`_any_step` compiled (on the first call of the process; cached on disk)."""
    with _lock:
        return _compiled()
