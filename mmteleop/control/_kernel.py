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
:meth:`mmteleop.control.controller.WeightedController.solve_reference` (eq. 17 as written,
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
CFG_A = CFG_VELOCITY_LIMITS + 10
"""The platform offset ``a`` of eq. 5 [m] (for :func:`_control_step_q`)."""
CFG_SIZE = CFG_A + 1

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
OUT_P_EE = 23
"""The operating end's position, world frame [m] (3)."""
OUT_SIZE = 26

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


# 3-vectors and symmetric 3x3 matrices travel as tuples of floats (registers, no heap
# allocation: an allocation costs about as much as the arithmetic of a 3x10 product).


@njit(cache=True, nogil=True)
def _gram(A: np.ndarray, B: np.ndarray, damping: float) -> tuple[float, ...]:
    """``A B^T + damping^2 I`` for ``A = B diag(s)`` (3, n), symmetric.

    Returns:
        ``(m00, m01, m02, m11, m12, m22)``.
    """
    m00 = m01 = m02 = m11 = m12 = m22 = 0.0
    for k in range(A.shape[1]):
        a0, a1, a2 = A[0, k], A[1, k], A[2, k]
        b0, b1, b2 = B[0, k], B[1, k], B[2, k]
        m00 += a0 * b0
        m01 += a0 * b1
        m02 += a0 * b2
        m11 += a1 * b1
        m12 += a1 * b2
        m22 += a2 * b2
    d2 = damping * damping
    return (m00 + d2, m01, m02, m11 + d2, m12, m22 + d2)


@njit(cache=True, nogil=True)
def _cholesky(m: tuple[float, ...]) -> tuple[float, ...]:
    """Cholesky factor ``L`` of a positive definite ``m`` from :func:`_gram`.

    Returns:
        ``(l00, l10, l20, l11, l21, l22)``.
    """
    m00, m01, m02, m11, m12, m22 = m
    l00 = math.sqrt(m00)
    l10 = m01 / l00
    l20 = m02 / l00
    l11 = math.sqrt(m11 - l10 * l10)
    l21 = (m12 - l20 * l10) / l11
    l22 = math.sqrt(m22 - l20 * l20 - l21 * l21)
    return (l00, l10, l20, l11, l21, l22)


@njit(cache=True, nogil=True)
def _solve(L: tuple[float, ...], b0: float, b1: float, b2: float) -> tuple[float, float, float]:
    """``(L L^T)^{-1} b`` by forward and back substitution."""
    l00, l10, l20, l11, l21, l22 = L
    y0 = b0 / l00
    y1 = (b1 - l10 * y0) / l11
    y2 = (b2 - l20 * y0 - l21 * y1) / l22
    x2 = y2 / l22
    x1 = (y1 - l21 * x2) / l11
    x0 = (y0 - l10 * x1 - l20 * x2) / l00
    return (x0, x1, x2)


@njit(cache=True, nogil=True)
def _matvec(J: np.ndarray, v: np.ndarray) -> tuple[float, float, float]:
    """``J v`` for ``J`` (3, n) and ``v`` (n,)."""
    r0 = r1 = r2 = 0.0
    for k in range(J.shape[1]):
        vk = v[k]
        r0 += J[0, k] * vk
        r1 += J[1, k] * vk
        r2 += J[2, k] * vk
    return (r0, r1, r2)


@njit(cache=True, nogil=True)
def solve_eq17(
    J_p: np.ndarray,
    J_o: np.ndarray,
    xdot_p: tuple[float, float, float],
    xdot_h: tuple[float, float, float],
    s: np.ndarray,
    damping_p: float,
    damping_o: float,
    damping_null: float,
    z_star: np.ndarray,
    use_z: bool,
    eta: np.ndarray,
) -> None:
    """Eq. 17 (plus eq. 14's ``z*`` term if ``use_z``) for damped pseudo-inverses.

    Args:
        J_p: Position Jacobian in input space, world frame, shape (3, n).
        J_o: Angular Jacobian in input space, *end-effector* frame, shape (3, n).
        xdot_p: ``K_p e_p`` (eq. 18).
        xdot_h: ``K_o e_v`` (eq. 19).
        s: Activations, the diagonal of ``W^{-1}``, shape (n,).
        damping_p, damping_o, damping_null: ``lambda_p, lambda_o, lambda_N``, all > 0.
        z_star: The tertiary gradient ``z*``, shape (n,); read only if ``use_z``.
        use_z: Add the tertiary term.
        eta: Output: the inputs ``eta``, shape (n,).
    """
    n = J_p.shape[1]
    work = np.empty((11, n))  # the one allocation: J_p S, Jt_o, Jt_o S, u, w
    JS, Jt, JtS, u, w = work[0:3], work[3:6], work[6:9], work[9], work[10]
    for i in range(3):
        for k in range(n):
            JS[i, k] = J_p[i, k] * s[k]
    # eq. 15: eta_p = S J_p^T M_p^{-1} xdot_p
    y0, y1, y2 = _solve(_cholesky(_gram(JS, J_p, damping_p)), xdot_p[0], xdot_p[1], xdot_p[2])
    for k in range(n):
        eta[k] = JS[0, k] * y0 + JS[1, k] * y1 + JS[2, k] * y2  # eta_p, for now
    L_N = _cholesky(_gram(JS, J_p, damping_null))
    # eq. 14: Jt_o = J_o - G J_p with G = (J_o S J_p^T) M_N^{-1}, row by row
    for i in range(3):
        c0, c1, c2 = _matvec(JS, J_o[i])  # row i of J_o S J_p^T
        g0, g1, g2 = _solve(L_N, c0, c1, c2)
        for k in range(n):
            Jt[i, k] = J_o[i, k] - (g0 * J_p[0, k] + g1 * J_p[1, k] + g2 * J_p[2, k])
    for i in range(3):
        for k in range(n):
            JtS[i, k] = Jt[i, k] * s[k]
    # eq. 16: u = S Jt_o^T B^{-1} (xdot_h - J_o eta_p)
    o0, o1, o2 = _matvec(J_o, eta)
    L_o = _cholesky(_gram(JtS, Jt, damping_o))
    y0, y1, y2 = _solve(L_o, xdot_h[0] - o0, xdot_h[1] - o1, xdot_h[2] - o2)
    for k in range(n):
        u[k] = JtS[0, k] * y0 + JtS[1, k] * y1 + JtS[2, k] * y2
    if use_z:  # N_o S z*, projected through N_p together with the secondary term
        for k in range(n):
            w[k] = s[k] * z_star[k]
        t0, t1, t2 = _matvec(Jt, w)
        y0, y1, y2 = _solve(_cholesky(_gram(JtS, Jt, damping_null)), t0, t1, t2)
        for k in range(n):
            u[k] += w[k] - (JtS[0, k] * y0 + JtS[1, k] * y1 + JtS[2, k] * y2)
    # eq. 17: eta = eta_p + N_p u, N_p u = u - S J_p^T M_N^{-1} J_p u
    t0, t1, t2 = _matvec(J_p, u)
    y0, y1, y2 = _solve(L_N, t0, t1, t2)
    for k in range(n):
        eta[k] += u[k] - (JS[0, k] * y0 + JS[1, k] * y1 + JS[2, k] * y2)


@njit(cache=True, nogil=True)
def _quaternion(R: np.ndarray) -> tuple[float, float, float, float]:
    """Unit quaternion ``(w, x, y, z)`` of a rotation matrix (3, 3) with ``w >= 0``.

    Eigen's algorithm (what ``pin.Quaternion(R)`` does): from the trace if it is
    positive, else from the largest diagonal entry; then normalised. The same
    operations as :func:`mmteleop.quaternion.quat_from_rows`, so the same bits.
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
    return (w / norm, x / norm, y / norm, z / norm)


@njit(cache=True, nogil=True)
def quat_from_rotation(R: np.ndarray) -> np.ndarray:
    """:func:`_quaternion` as an array ``(w, x, y, z)``, shape (4,)."""
    w, x, y, z = _quaternion(R)
    return np.array((w, x, y, z))


@njit(cache=True, nogil=True)
def _map_inputs_jit(J_q: np.ndarray, phi: float, a: float) -> np.ndarray:
    """The (6, 11) Jacobian in ``qdot`` mapped to the 10 inputs ``eta`` through ``S`` (eq. 5).

    Column ``v_x`` is ``cos(phi) J_x + sin(phi) J_y``, column ``omega`` is
    ``-a sin(phi) J_x + a cos(phi) J_y + J_phi``; the arm's columns are copied.

    Returns:
        A fresh (6, 10) array.
    """
    c, sn = math.cos(phi), math.sin(phi)
    out = np.empty((6, 10))
    for i in range(6):
        jx, jy, jphi = J_q[i, 0], J_q[i, 1], J_q[i, 2]
        out[i, 0] = c * jx + sn * jy
        out[i, 1] = (-a * sn) * jx + (a * c) * jy + jphi
        for k in range(8):
            out[i, 2 + k] = J_q[i, 3 + k]
    return out


def _map_inputs(J_q: np.ndarray, phi: float, a: float) -> np.ndarray:
    """:func:`_map_inputs_jit` for a (6, 11) ``J_q`` (checked: ``ValueError`` otherwise)."""
    if J_q.shape[0] != 6 or J_q.shape[1] != 11:
        raise ValueError("map_inputs needs a (6, 11) Jacobian")
    return _map_inputs_jit(J_q, phi, a)


# ------------------------------------------------------------------ the controller step


@njit(cache=True, nogil=True)
def _all_finite(x: np.ndarray) -> bool:
    for v in x.ravel():
        if not math.isfinite(v):
            return False
    return True


@njit(cache=True, nogil=True)
def _finite3(v: tuple[float, float, float]) -> bool:
    return math.isfinite(v[0]) and math.isfinite(v[1]) and math.isfinite(v[2])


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


@njit(cache=True, nogil=True)
def _control_core(
    J_p: np.ndarray,
    J_o_world: np.ndarray,
    R_world_ee: np.ndarray,
    p_world_ee: np.ndarray,
    p_world_target: np.ndarray,
    q_world_target: np.ndarray,
    q: np.ndarray,
    cfg: np.ndarray,
    out: np.ndarray,
) -> None:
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

        out: The packed result (``OUT_*``), zeros on entry; ``OUT_STATUS`` says whether
            ``eta`` is final.
    """
    out[OUT_SCALE] = 1.0
    if not (
        J_p.shape[0] == 3 and J_p.shape[1] == 10 and J_o_world.shape[0] == 3
        and J_o_world.shape[1] == 10 and R_world_ee.shape[0] == 3 and R_world_ee.shape[1] == 3
        and p_world_ee.shape[0] == 3 and p_world_target.shape[0] == 3
        and q_world_target.shape[0] == 4 and q.shape[0] == 11 and cfg.shape[0] == CFG_SIZE
    ):
        out[OUT_STATUS] = STATUS_FALLBACK
        return
    # the orientation and its error (eq. 20), the shorter rotation (e_r >= 0)
    r, vx, vy, vz = _quaternion(R_world_ee)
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
    out[OUT_Q_EE] = r
    out[OUT_Q_EE + 1] = vx
    out[OUT_Q_EE + 2] = vy
    out[OUT_Q_EE + 3] = vz
    e0 = p_world_target[0] - p_world_ee[0]
    e1 = p_world_target[1] - p_world_ee[1]
    e2 = p_world_target[2] - p_world_ee[2]
    out[OUT_E_P] = e0
    out[OUT_E_P + 1] = e1
    out[OUT_E_P + 2] = e2
    kp, ko = cfg[CFG_KP], cfg[CFG_KO]
    xdot_p = (kp * e0, kp * e1, kp * e2)  # eq. 18
    xdot_h = (ko * ex, ko * ey, ko * ez)  # eq. 19
    lam_p, lam_o, lam_n = cfg[CFG_LAMBDA_P], cfg[CFG_LAMBDA_O], cfg[CFG_LAMBDA_N]
    s = cfg[CFG_S:CFG_S + 10]
    if not (
        lam_p > 0.0 and lam_o > 0.0 and lam_n > 0.0
        and _all_finite(J_p) and _all_finite(J_o_world) and _all_finite(R_world_ee)
        and _finite3(xdot_p) and _finite3(xdot_h) and _all_finite(s)
    ):
        out[OUT_STATUS] = STATUS_FALLBACK
        return
    if cfg[CFG_SINGULAR_C] > 0.0 and not _certified_regular(J_p, cfg[CFG_SINGULAR_C]):
        out[OUT_STATUS] = STATUS_NEAR_SINGULAR
        return
    # e_v is in the end-effector frame: rotate the angular Jacobian there (R^T J_o)
    J_o = np.empty((3, 10))
    for i in range(3):
        for k in range(10):
            J_o[i, k] = (
                R_world_ee[0, i] * J_o_world[0, k]
                + R_world_ee[1, i] * J_o_world[1, k]
                + R_world_ee[2, i] * J_o_world[2, k]
            )
    eta = out[OUT_ETA:OUT_ETA + 10]
    solve_eq17(J_p, J_o, xdot_p, xdot_h, s, lam_p, lam_o, lam_n, s, False, eta)
    margin = cfg[CFG_MARGIN]
    if margin >= 0.0:
        for i in range(8):
            qi, dqi = q[3 + i], eta[2 + i]
            d = cfg[CFG_UPPER + i] - qi if dqi > 0.0 else qi - cfg[CFG_LOWER + i]
            if not d >= margin:
                out[OUT_STATUS] = STATUS_NEAR_LIMIT
                return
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
    """One controller evaluation from the input-space Jacobians (see :func:`_control_core`).

    Returns:
        The packed result (``OUT_*``), fresh.
    """
    out = np.zeros(OUT_SIZE)
    if p_world_ee.shape[0] == 3:
        out[OUT_P_EE:OUT_P_EE + 3] = p_world_ee
    _control_core(J_p, J_o_world, R_world_ee, p_world_ee, p_world_target, q_world_target, q,
                  cfg, out)
    return out


def _control_step_q(
    J_q: np.ndarray,
    T_world_ee: np.ndarray,
    q: np.ndarray,
    p_world_target: np.ndarray,
    q_world_target: np.ndarray,
    cfg: np.ndarray,
) -> np.ndarray:
    """One controller evaluation straight from Pinocchio's outputs.

    The S mapping of eq. 5 (``cfg[CFG_A]`` is ``a``), then :func:`_control_core`.

    Args:
        J_q: Frame Jacobian in ``qdot``, ``LOCAL_WORLD_ALIGNED``, shape (6, 11).
        T_world_ee: Pose of the operating end, homogeneous, shape (4, 4).
        q: Configuration ``[x, y, phi, q_1 .. q_8]``, shape (11,).
        p_world_target: Desired position [m], shape (3,).
        q_world_target: Desired orientation, unit quaternion wxyz, shape (4,).
        cfg: Packed configuration (``CFG_*``).

    Returns:
        The packed result (``OUT_*``, the position at ``OUT_P_EE``), fresh.
    """
    out = np.zeros(OUT_SIZE)
    if not (
        J_q.shape[0] == 6 and J_q.shape[1] == 11 and T_world_ee.shape[0] == 4
        and T_world_ee.shape[1] == 4 and q.shape[0] == 11 and cfg.shape[0] == CFG_SIZE
    ):
        out[OUT_STATUS] = STATUS_FALLBACK
        return out
    J = _map_inputs_jit(J_q, q[2], cfg[CFG_A])
    p_world_ee = T_world_ee[:3, 3]
    out[OUT_P_EE:OUT_P_EE + 3] = p_world_ee
    _control_core(J[:3], J[3:], T_world_ee[:3, :3], p_world_ee, p_world_target, q_world_target,
                  q, cfg, out)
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
    kp, ko = prm[0], prm[1]
    xdot_p = (kp * e_p[0], kp * e_p[1], kp * e_p[2])  # eq. 18
    xdot_h = (ko * e_v[0], ko * e_v[1], ko * e_v[2])  # eq. 19
    if not (
        prm[2] > 0.0 and prm[3] > 0.0 and prm[4] > 0.0
        and _all_finite(J_p) and _all_finite(J_o_world) and _all_finite(R_world_ee)
        and _all_finite(e_p) and _all_finite(e_v) and _all_finite(s)
        and math.isfinite(kp) and math.isfinite(ko)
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
    solve_eq17(J_p, J_o, xdot_p, xdot_h, s, prm[2], prm[3], prm[4], z_star, use_z, out[:10])
    out[10] = 1.0
    return out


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


@njit(cache=True, nogil=True)
def _nan_max(a: float, b: float) -> float:
    """``np.maximum(a, b)`` (NaN if either is NaN; ``a`` on a tie, as numpy)."""
    return a if (a >= b or math.isnan(a)) else b


@njit(cache=True, nogil=True)
def _nan_min(a: float, b: float) -> float:
    """``np.minimum(a, b)`` (NaN if either is NaN; ``a`` on a tie, as numpy)."""
    return a if (a <= b or math.isnan(a)) else b


@njit(cache=True, nogil=True)
def _clip(x: float, lo: float, hi: float) -> float:
    """``np.clip(x, lo, hi)``: ``min(max(x, lo), hi)`` with NaN kept, ties to the bound."""
    if not math.isnan(x):
        x = x if x > lo else lo
    if not math.isnan(x):
        x = x if x < hi else hi
    return x


def _advance(
    q: np.ndarray, eta: np.ndarray, v_y: float, dt: float, limits: np.ndarray
) -> np.ndarray:
    """One step of the simulation's integration, joint-limit clip included.

    Bit for bit what :class:`mmteleop.sim.simulation.Simulation` did in numpy: if some arm
    joint would end the step beyond a limit (``JointLimits.step_within``), the arm's
    velocities are clipped to ``[min(0, (lower - q) / dt), max(0, (upper - q) / dt)]``
    (``JointLimits.clip_velocity``); then :meth:`MobileManipulator.integrate`
    (eq. 4 with the heading at mid-step, slip ``v_y``).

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
        q_next = q[3 + i] + eta[2 + i] * dt
        if q_next > limits[ADVANCE_UPPER + i] or q_next < limits[ADVANCE_LOWER + i]:
            within = False
    for i in range(8):
        v = eta[2 + i]
        if not within:  # np.clip(dq, min(0, (lo - q) / dt), max(0, (hi - q) / dt))
            hi = _nan_max(0.0, (limits[ADVANCE_UPPER + i] - q[3 + i]) / dt)
            lo = _nan_min(0.0, (limits[ADVANCE_LOWER + i] - q[3 + i]) / dt)
            v = _clip(v, lo, hi)
        out[ADVANCE_DQ + i] = v
    for i in range(11):
        out[ADVANCE_Q + i] = q[i]
    v_x, omega, a = eta[0], eta[1], limits[ADVANCE_A]
    x, y, phi = q[0], q[1], q[2]
    phi_mid = phi + 0.5 * omega * dt
    c, s = math.cos(phi_mid), math.sin(phi_mid)
    out[0] = x + (c * v_x - a * s * omega - s * v_y) * dt
    out[1] = y + (s * v_x + a * c * omega + c * v_y) * dt
    out[2] = phi + omega * dt
    for i in range(8):
        out[3 + i] = q[3 + i] + out[ADVANCE_DQ + i] * dt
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
        control_step_q: :func:`_control_step_q`.
        solve: :func:`_solve_world`.
        map_inputs: :func:`_map_inputs`.
        advance: :func:`_advance`.
        seconds: Time it took to compile them or load them from numba's cache [s].
    """

    control_step: Callable[..., np.ndarray]
    control_step_q: Callable[..., np.ndarray]
    solve: Callable[..., np.ndarray]
    map_inputs: Callable[..., np.ndarray]
    advance: Callable[..., np.ndarray]
    seconds: float


_compile_lock = threading.Lock()


@functools.cache
def _compile() -> Kernels:
    t0 = time.perf_counter()
    logger.debug("loading the compiled controller kernel")
    # a cache hit takes well under a second; say what is going on if it is a compile
    notice = threading.Timer(1.0, logger.info, args=(
        "compiling the controller kernel (first run after an install or a change, ~10 s)",
    ))
    notice.daemon = True
    notice.start()
    sig_step = _A1(_R2, _R2, _R2, _R1, _R1, _R1, _R1, _R1)
    compiled = Kernels(
        control_step=njit(sig_step, cache=True, nogil=True)(_control_step),
        control_step_q=njit(_A1(_R2, _R2, _R1, _R1, _R1, _R1), cache=True, nogil=True)(
            _control_step_q
        ),
        solve=njit(sig_step, cache=True, nogil=True)(_solve_world),
        map_inputs=njit(_A2(_R2, _F8, _F8), cache=True, nogil=True)(_map_inputs),
        advance=njit(_A1(_R1, _R1, _F8, _F8, _R1), cache=True, nogil=True)(_advance),
        seconds=time.perf_counter() - t0,
    )
    notice.cancel()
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
