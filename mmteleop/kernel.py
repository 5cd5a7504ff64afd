"""The controller's compiled hot path: eq. 17 and the errors it feeds on, in numba.

Why compiled: eq. 17 on 3x10 Jacobians is a few hundred flops, but written with numpy
it is ~35 small-array calls at 0.3-1.5 us of Python dispatch each (docs/performance.md):
the controller cost 30-60x the Pinocchio calls it needs. Here the same algebra runs in
one compiled call (`numba <https://numba.pydata.org>`_, ``nogil``: the GIL is released
while it runs, so the viewers' threads are not held up).

The algebra is eq. 17 without the 10x10 projector. With ``S = diag(s)`` and
``M_lambda = J_p S J_p^T + lambda^2 I`` (3x3, positive definite for ``lambda > 0``):

* ``eta_p = S J_p^T M_{lambda_p}^{-1} xdot_p``  (eq. 15, ``xdot_p = K_p e_p``, eq. 18);
* ``N_p v = v - S J_p^T M_{lambda_N}^{-1} J_p v``  (``N_p = I - J_p^+ J_p``, applied
  to vectors only);
* ``Jt_o = J_o N_p = J_o - (J_o S J_p^T M_{lambda_N}^{-1}) J_p``  (eq. 14);
* ``eta = eta_p + N_p (S Jt_o^T B^{-1} (xdot_h - J_o eta_p))``  with
  ``B = Jt_o S Jt_o^T + lambda_o^2 I`` (eqs. 16-17, ``xdot_h = K_o e_v``, eq. 19);
* and, if a tertiary gradient ``z*`` is given, ``eta += N_p N_o S z*`` with
  ``N_o w = w - S Jt_o^T (Jt_o S Jt_o^T + lambda_N^2 I)^{-1} Jt_o w``  (eq. 14).

Every 3x3 system is solved by Cholesky. This is the algebra of
:meth:`mmteleop.controller.WeightedController.solve_reference` (eq. 17 as written,
numpy), re-associated, so the two agree to rounding (tests/test_kernel.py), not bit for
bit. The kernel covers the damped controller (every ``lambda > 0``) with finite inputs;
anything else (an undamped pseudo-inverse, which may need the least-squares limit, or a
NaN) is reported in the status and left to the numpy reference.

Arrays are float64. Layouts of the packed vectors are the ``CFG_*`` and ``OUT_*``
offsets below; one packed configuration vector keeps the number of arguments (each
costs ~0.15 us of numba dispatch) small.
"""

from __future__ import annotations

import functools
import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numba as nb
import numpy as np
from numba import njit

logger = logging.getLogger(__name__)

# ------------------------------------------------------------------ packed layouts

CFG_KP = 0
"""``K_p`` of eq. 18 [1/s]."""
CFG_KO = 1
"""``K_o`` of eq. 19 [1/s]."""
CFG_LAMBDA_P = 2
"""Damping ``lambda_p`` of the position pseudo-inverse (eq. 15)."""
CFG_LAMBDA_O = 3
"""Damping ``lambda_o`` of the orientation pseudo-inverse (eq. 16)."""
CFG_LAMBDA_N = 4
"""Damping ``lambda_N`` of the null-space projectors."""
CFG_SINGULAR_C = 5
"""``sigma_0^2 (1 + 1e-6)`` of the singularity certificate, or <= 0: no check."""
CFG_MARGIN = 6
"""Joint-limit margin [rad], or < 0: no joint-limit check."""
CFG_HAS_VELOCITY_LIMITS = 7
"""1.0: scale ``eta`` to the velocity limits at ``CFG_VELOCITY_LIMITS``; 0.0: no limits."""
CFG_S = 8
"""The 10 activations ``s(eps)`` (diagonal of ``W^{-1}``)."""
CFG_LOWER = CFG_S + 10
"""The 8 lower joint limits [rad]."""
CFG_UPPER = CFG_LOWER + 8
"""The 8 upper joint limits [rad]."""
CFG_VELOCITY_LIMITS = CFG_UPPER + 8
"""The 10 input velocity limits, > 0."""
CFG_SIZE = CFG_VELOCITY_LIMITS + 10

OUT_ETA = 0
"""``eta`` (10): the commanded inputs (scaled to the velocity limits)."""
OUT_E_P = 10
"""``e_p`` (3): position error, world frame [m] (eq. 18)."""
OUT_E_V = 13
"""``e_v`` (3): vector part of the quaternion error, end-effector frame (eq. 20)."""
OUT_E_R = 16
"""``e_r``: scalar part of the quaternion error, in [0, 1] (eq. 20)."""
OUT_Q_EE = 17
"""The operating end's orientation, unit quaternion wxyz (4), ``w >= 0``."""
OUT_SCALE = 21
"""The velocity-limit scale in (0, 1] (0: non-finite ``eta``, stopped)."""
OUT_STATUS = 22
"""One of the ``STATUS_*`` codes."""
OUT_SIZE = 23

STATUS_OK = 0
"""``eta`` is final."""
STATUS_FALLBACK = 1
"""Not for the kernel (a damping of 0, a non-finite input): use the numpy reference."""
STATUS_NEAR_SINGULAR = 2
"""The singularity certificate failed: ``lambda_N`` needs the SVD (errors are filled in)."""
STATUS_NEAR_LIMIT = 3
"""A joint is within the margin of the limit it heads for: ``eta`` (not yet scaled)
needs the joint-limit fading passes."""


# ------------------------------------------------------------------ building blocks


@njit(cache=True, nogil=True)
def _solve_spd3(M: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``M^{-1} b`` for a symmetric positive definite (3, 3) ``M`` by Cholesky, shape (3,)."""
    l00 = math.sqrt(M[0, 0])
    l10 = M[1, 0] / l00
    l20 = M[2, 0] / l00
    l11 = math.sqrt(M[1, 1] - l10 * l10)
    l21 = (M[2, 1] - l20 * l10) / l11
    l22 = math.sqrt(M[2, 2] - l20 * l20 - l21 * l21)
    y0 = b[0] / l00
    y1 = (b[1] - l10 * y0) / l11
    y2 = (b[2] - l20 * y0 - l21 * y1) / l22
    x = np.empty(3)
    x[2] = y2 / l22
    x[1] = (y1 - l21 * x[2]) / l11
    x[0] = (y0 - l10 * x[1] - l20 * x[2]) / l00
    return x


@njit(cache=True, nogil=True)
def _gram(JS: np.ndarray, J: np.ndarray, damping: float) -> np.ndarray:
    """``JS J^T + damping^2 I``, shape (3, 3), for ``JS = J diag(s)`` (3, n)."""
    n = J.shape[1]
    M = np.empty((3, 3))
    for i in range(3):
        for j in range(i, 3):
            acc = 0.0
            for k in range(n):
                acc += JS[i, k] * J[j, k]
            M[i, j] = acc
            M[j, i] = acc
    d2 = damping * damping
    for i in range(3):
        M[i, i] += d2
    return M


@njit(cache=True, nogil=True)
def _matvec(J: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``J v`` for ``J`` (3, n), shape (3,)."""
    out = np.zeros(3)
    for i in range(3):
        acc = 0.0
        for k in range(J.shape[1]):
            acc += J[i, k] * v[k]
        out[i] = acc
    return out


@njit(cache=True, nogil=True)
def _rmatvec(J: np.ndarray, y: np.ndarray) -> np.ndarray:
    """``J^T y`` for ``J`` (3, n), shape (n,)."""
    n = J.shape[1]
    out = np.empty(n)
    for k in range(n):
        out[k] = J[0, k] * y[0] + J[1, k] * y[1] + J[2, k] * y[2]
    return out


@njit(cache=True, nogil=True)
def solve_eq17(
    J_p: np.ndarray,
    J_o: np.ndarray,
    xdot_p: np.ndarray,
    xdot_h: np.ndarray,
    s: np.ndarray,
    damping_p: float,
    damping_o: float,
    damping_null: float,
    z_star: np.ndarray,
    use_z: bool,
) -> np.ndarray:
    """Eq. 17 (plus eq. 14's ``z*`` term if ``use_z``) for damped pseudo-inverses.

    Args:
        J_p: Position Jacobian in input space, world frame, shape (3, 10).
        J_o: Angular Jacobian in input space, *end-effector* frame, shape (3, 10).
        xdot_p: ``K_p e_p`` (eq. 18), shape (3,).
        xdot_h: ``K_o e_v`` (eq. 19), shape (3,).
        s: Activations, the diagonal of ``W^{-1}``, shape (10,).
        damping_p, damping_o, damping_null: ``lambda_p, lambda_o, lambda_N``, all > 0.
        z_star: The tertiary gradient ``z*``, shape (10,); read only if ``use_z``.
        use_z: Add the tertiary term.

    Returns:
        ``eta``, shape (10,).
    """
    n = J_p.shape[1]
    JS = np.empty((3, n))
    for i in range(3):
        for k in range(n):
            JS[i, k] = J_p[i, k] * s[k]
    eta_p = _rmatvec(JS, _solve_spd3(_gram(JS, J_p, damping_p), xdot_p))  # eq. 15
    M_N = _gram(JS, J_p, damping_null)
    # G = (J_o S J_p^T) M_N^{-1}, row by row (M_N symmetric): Jt_o = J_o - G J_p (eq. 14)
    Jt = np.empty((3, n))
    for i in range(3):
        c = _matvec(JS, J_o[i])  # row i of J_o S J_p^T
        g = _solve_spd3(M_N, c)
        for k in range(n):
            Jt[i, k] = J_o[i, k] - (g[0] * J_p[0, k] + g[1] * J_p[1, k] + g[2] * J_p[2, k])
    JtS = np.empty((3, n))
    for i in range(3):
        for k in range(n):
            JtS[i, k] = Jt[i, k] * s[k]
    r = xdot_h - _matvec(J_o, eta_p)
    u = _rmatvec(JtS, _solve_spd3(_gram(JtS, Jt, damping_o), r))  # eq. 16
    if use_z:
        w = np.empty(n)
        for k in range(n):
            w[k] = s[k] * z_star[k]
        w -= _rmatvec(JtS, _solve_spd3(_gram(JtS, Jt, damping_null), _matvec(Jt, w)))
        u += w  # N_o S z*: projected through N_p together with the secondary term
    # eta = eta_p + N_p u (eq. 17)
    return eta_p + u - _rmatvec(JS, _solve_spd3(M_N, _matvec(J_p, u)))


@njit(cache=True, nogil=True)
def quat_from_rotation(R: np.ndarray) -> np.ndarray:
    """Unit quaternion wxyz of a rotation matrix (3, 3) with ``w >= 0``, shape (4,).

    Eigen's algorithm (what ``pin.Quaternion(R)`` does): from the trace if it is
    positive, else from the largest diagonal entry; then normalised.
    """
    m00, m01, m02 = R[0, 0], R[0, 1], R[0, 2]
    m10, m11, m12 = R[1, 0], R[1, 1], R[1, 2]
    m20, m21, m22 = R[2, 0], R[2, 1], R[2, 2]
    t = m00 + (m11 + m22)
    if t > 0.0:
        t = math.sqrt(t + 1.0)
        w = 0.5 * t
        t = 0.5 / t
        x = (m21 - m12) * t
        y = (m02 - m20) * t
        z = (m10 - m01) * t
    elif m22 > (m11 if m11 > m00 else m00):
        t = math.sqrt(m22 - m00 - m11 + 1.0)
        z = 0.5 * t
        t = 0.5 / t
        w = (m10 - m01) * t
        x = (m02 + m20) * t
        y = (m12 + m21) * t
    elif m11 > m00:
        t = math.sqrt(m11 - m22 - m00 + 1.0)
        y = 0.5 * t
        t = 0.5 / t
        w = (m02 - m20) * t
        z = (m21 + m12) * t
        x = (m01 + m10) * t
    else:
        t = math.sqrt(m00 - m11 - m22 + 1.0)
        x = 0.5 * t
        t = 0.5 / t
        w = (m21 - m12) * t
        y = (m10 + m01) * t
        z = (m20 + m02) * t
    norm = math.sqrt(w * w + x * x + y * y + z * z)
    if w < 0.0:
        norm = -norm
    out = np.empty(4)
    out[0] = w / norm
    out[1] = x / norm
    out[2] = y / norm
    out[3] = z / norm
    return out


def _map_inputs(J_q: np.ndarray, phi: float, a: float) -> np.ndarray:
    """The (6, 11) Jacobian in ``qdot`` mapped to the 10 inputs ``eta`` through ``S`` (eq. 5).

    Column ``v_x`` is ``cos(phi) J_x + sin(phi) J_y``, column ``omega`` is
    ``-a sin(phi) J_x + a cos(phi) J_y + J_phi``; the arm's columns are copied.

    Returns:
        A fresh (6, 10) array.
    """
    if J_q.shape[0] != 6 or J_q.shape[1] != 11:
        raise ValueError("map_inputs needs a (6, 11) Jacobian")
    c, sn = math.cos(phi), math.sin(phi)
    out = np.empty((6, 10))
    for i in range(6):
        jx, jy, jphi = J_q[i, 0], J_q[i, 1], J_q[i, 2]
        out[i, 0] = c * jx + sn * jy
        out[i, 1] = (-a * sn) * jx + (a * c) * jy + jphi
        for k in range(8):
            out[i, 2 + k] = J_q[i, 3 + k]
    return out


# ------------------------------------------------------------------ the controller step


@njit(cache=True, nogil=True)
def _all_finite(x: np.ndarray) -> bool:
    for v in x.ravel():
        if not math.isfinite(v):
            return False
    return True


@njit(cache=True, nogil=True)
def _certified_regular(J_p: np.ndarray, c: float) -> bool:
    """Whether ``J_a J_a^T - c I`` is positive definite (Sylvester), ``J_a = J_p[:, 2:]``."""
    m = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            acc = 0.0
            for k in range(2, 10):
                acc += J_p[i, k] * J_p[j, k]
            m[i, j] = acc
    m00, m01, m02 = m[0, 0] - c, m[0, 1], m[0, 2]
    m11, m12, m22 = m[1, 1] - c, m[1, 2], m[2, 2] - c
    minor2 = m00 * m11 - m01 * m01
    det = m00 * (m11 * m22 - m12 * m12) - m01 * (m01 * m22 - m12 * m02) + m02 * (
        m01 * m12 - m11 * m02
    )
    return m00 > 0.0 and minor2 > 0.0 and det > 0.0


def _control_step(
    J_p: np.ndarray,
    J_o_world: np.ndarray,
    R_world_ee: np.ndarray,
    p_world_ee: np.ndarray,
    p_world_target: np.ndarray,
    q_world_target: np.ndarray,
    q: np.ndarray,
    cfg: np.ndarray,
) -> np.ndarray:
    """One controller evaluation: errors (eqs. 18-20), eq. 17, limit checks, scaling.

    Args:
        J_p: Position Jacobian in input space, world frame, shape (3, 10).
        J_o_world: Angular Jacobian in input space, world frame, shape (3, 10).
        R_world_ee: Orientation of the operating end, shape (3, 3).
        p_world_ee: Position of the operating end [m], shape (3,).
        p_world_target: Desired position ``x_rd`` [m], shape (3,).
        q_world_target: Desired orientation, unit quaternion wxyz, shape (4,).
        q: Configuration ``[x, y, phi, q_1 .. q_8]`` (11,), read for the joint-limit
            check only.
        cfg: Packed gains, dampings, activations and limits (``CFG_*``).

    Returns:
        The packed result (``OUT_*``), fresh; ``OUT_STATUS`` says whether ``eta`` is final.
    """
    out = np.zeros(OUT_SIZE)
    out[OUT_SCALE] = 1.0
    if not (
        J_p.shape[0] == 3 and J_p.shape[1] == 10 and J_o_world.shape[0] == 3
        and J_o_world.shape[1] == 10 and R_world_ee.shape[0] == 3 and R_world_ee.shape[1] == 3
        and p_world_ee.shape[0] == 3 and p_world_target.shape[0] == 3
        and q_world_target.shape[0] == 4 and q.shape[0] == 11 and cfg.shape[0] == CFG_SIZE
    ):
        out[OUT_STATUS] = STATUS_FALLBACK
        return out
    # the orientation and its error (eq. 20), the shorter rotation (e_r >= 0)
    qe = quat_from_rotation(R_world_ee)
    r, vx, vy, vz = qe[0], qe[1], qe[2], qe[3]
    rd, dx, dy, dz = q_world_target[0], q_world_target[1], q_world_target[2], q_world_target[3]
    e_r = r * rd + (vx * dx + vy * dy + vz * dz)
    ex = (r * dx - rd * vx) - (vy * dz - vz * dy)
    ey = (r * dy - rd * vy) - (vz * dx - vx * dz)
    ez = (r * dz - rd * vz) - (vx * dy - vy * dx)
    if e_r < 0.0:
        e_r, ex, ey, ez = -e_r, -ex, -ey, -ez
    out[OUT_E_V] = ex
    out[OUT_E_V + 1] = ey
    out[OUT_E_V + 2] = ez
    out[OUT_E_R] = e_r
    for i in range(4):
        out[OUT_Q_EE + i] = qe[i]
    xdot_p = np.empty(3)
    for i in range(3):
        e = p_world_target[i] - p_world_ee[i]
        out[OUT_E_P + i] = e
        xdot_p[i] = cfg[CFG_KP] * e  # eq. 18
    xdot_h = np.empty(3)
    xdot_h[0] = cfg[CFG_KO] * ex  # eq. 19
    xdot_h[1] = cfg[CFG_KO] * ey
    xdot_h[2] = cfg[CFG_KO] * ez
    lam_p, lam_o, lam_n = cfg[CFG_LAMBDA_P], cfg[CFG_LAMBDA_O], cfg[CFG_LAMBDA_N]
    s = cfg[CFG_S:CFG_S + 10]
    if not (
        lam_p > 0.0 and lam_o > 0.0 and lam_n > 0.0
        and _all_finite(J_p) and _all_finite(J_o_world) and _all_finite(R_world_ee)
        and _all_finite(xdot_p) and _all_finite(xdot_h) and _all_finite(s)
    ):
        out[OUT_STATUS] = STATUS_FALLBACK
        return out
    if cfg[CFG_SINGULAR_C] > 0.0 and not _certified_regular(J_p, cfg[CFG_SINGULAR_C]):
        out[OUT_STATUS] = STATUS_NEAR_SINGULAR
        return out
    # e_v is in the end-effector frame: rotate the angular Jacobian there (R^T J_o)
    J_o = np.empty((3, 10))
    for i in range(3):
        for k in range(10):
            J_o[i, k] = (
                R_world_ee[0, i] * J_o_world[0, k]
                + R_world_ee[1, i] * J_o_world[1, k]
                + R_world_ee[2, i] * J_o_world[2, k]
            )
    eta = solve_eq17(J_p, J_o, xdot_p, xdot_h, s, lam_p, lam_o, lam_n, s, False)
    for k in range(10):
        out[OUT_ETA + k] = eta[k]
    margin = cfg[CFG_MARGIN]
    if margin >= 0.0:
        for i in range(8):
            qi, dqi = q[3 + i], eta[2 + i]
            d = cfg[CFG_UPPER + i] - qi if dqi > 0.0 else qi - cfg[CFG_LOWER + i]
            if not d >= margin:
                out[OUT_STATUS] = STATUS_NEAR_LIMIT
                return out
    if cfg[CFG_HAS_VELOCITY_LIMITS] > 0.0:
        worst = 0.0
        finite = True
        for k in range(10):
            if not math.isfinite(eta[k]):
                finite = False
            else:
                worst = max(worst, abs(eta[k]) / cfg[CFG_VELOCITY_LIMITS + k])
        if not finite:
            out[OUT_SCALE] = 0.0
            for k in range(10):
                out[OUT_ETA + k] = 0.0
        elif worst > 1.0:
            scale = 1.0 / worst
            out[OUT_SCALE] = scale
            for k in range(10):
                out[OUT_ETA + k] = eta[k] * scale
    out[OUT_STATUS] = STATUS_OK
    return out


def _solve_world(
    J_p: np.ndarray,
    J_o_world: np.ndarray,
    R_world_ee: np.ndarray,
    e_p: np.ndarray,
    e_v: np.ndarray,
    s: np.ndarray,
    z_star: np.ndarray,
    prm: np.ndarray,
) -> np.ndarray:
    """Eq. 17 (+ eq. 14's ``z*`` term) for given errors and activations.

    Args:
        J_p: Position Jacobian in input space, world frame, shape (3, 10).
        J_o_world: Angular Jacobian in input space, world frame, shape (3, 10).
        R_world_ee: Orientation of the operating end, shape (3, 3).
        e_p: Position error, world frame [m], shape (3,).
        e_v: Orientation error (eq. 20), end-effector frame, shape (3,).
        s: Activations, shape (10,).
        z_star: Tertiary gradient, shape (10,); used if ``prm[5] > 0``.
        prm: ``[K_p, K_o, lambda_p, lambda_o, lambda_N, use z*]``, shape (6,).

    Returns:
        ``[eta (10), ok]``, shape (11,): ``ok`` is 1.0, or 0.0 (``eta`` is not computed)
        for inputs the kernel does not cover (a damping of 0, a non-finite value, a
        wrong shape), which are the numpy reference's.
    """
    out = np.zeros(11)
    if not (
        J_p.shape[0] == 3 and J_p.shape[1] == 10 and J_o_world.shape[0] == 3
        and J_o_world.shape[1] == 10 and R_world_ee.shape[0] == 3 and R_world_ee.shape[1] == 3
        and e_p.shape[0] == 3 and e_v.shape[0] == 3 and s.shape[0] == 10
        and z_star.shape[0] == 10 and prm.shape[0] == 6
    ):
        return out
    use_z = prm[5] > 0.0
    xdot_p = prm[0] * e_p  # eq. 18
    xdot_h = prm[1] * e_v  # eq. 19
    if not (
        prm[2] > 0.0 and prm[3] > 0.0 and prm[4] > 0.0
        and _all_finite(J_p) and _all_finite(J_o_world) and _all_finite(R_world_ee)
        and _all_finite(xdot_p) and _all_finite(xdot_h) and _all_finite(s)
        and (not use_z or _all_finite(z_star))
    ):
        return out
    J_o = np.empty((3, 10))
    for i in range(3):
        for k in range(10):
            J_o[i, k] = (
                R_world_ee[0, i] * J_o_world[0, k]
                + R_world_ee[1, i] * J_o_world[1, k]
                + R_world_ee[2, i] * J_o_world[2, k]
            )
    eta = solve_eq17(J_p, J_o, xdot_p, xdot_h, s, prm[2], prm[3], prm[4], z_star, use_z)
    out[:10] = eta
    out[10] = 1.0
    return out


# ------------------------------------------------------------------ compilation

_F8 = nb.float64
_A1 = nb.float64[:]
_A2 = nb.float64[:, :]
_R1 = nb.types.Array(nb.float64, 1, "A", readonly=True)
"""An input vector: any layout, writable or not (a writable array converts)."""
_R2 = nb.types.Array(nb.float64, 2, "A", readonly=True)


@dataclass(frozen=True)
class Kernels:
    """The compiled entry points (numba dispatchers with one float64 signature each).

    Any float64 array layout is accepted (views, read-only arrays); another dtype raises
    ``TypeError``; wrong lengths are reported in the status (never read out of bounds).

    Attributes:
        control_step: :func:`_control_step`.
        solve: :func:`_solve_world`.
        map_inputs: :func:`_map_inputs`.
        seconds: Time it took to compile them or load them from numba's cache [s].
    """

    control_step: Callable[..., np.ndarray]
    solve: Callable[..., np.ndarray]
    map_inputs: Callable[..., np.ndarray]
    seconds: float


_compile_lock = threading.Lock()


@functools.cache
def _compile() -> Kernels:
    t0 = time.perf_counter()
    logger.debug("loading the compiled controller kernel")
    sig_step = _A1(_R2, _R2, _R2, _R1, _R1, _R1, _R1, _R1)
    compiled = Kernels(
        control_step=njit(sig_step, cache=True, nogil=True)(_control_step),
        solve=njit(sig_step, cache=True, nogil=True)(_solve_world),
        map_inputs=njit(_A2(_R2, _F8, _F8), cache=True, nogil=True)(_map_inputs),
        seconds=time.perf_counter() - t0,
    )
    if compiled.seconds > 1.0:
        logger.info(
            "compiled the controller kernel in %.1f s (cached for later runs)", compiled.seconds
        )
    return compiled


def kernels() -> Kernels:
    """The compiled kernels, compiled on the first call of the process (thread-safe).

    The machine code is cached on disk (numba's ``cache=True``, next to this file or in
    numba's user cache directory), so only the first run after an install or a change
    of this file compiles (~5-10 s); later processes load it in a fraction of a second.
    """
    with _compile_lock:
        return _compile()
