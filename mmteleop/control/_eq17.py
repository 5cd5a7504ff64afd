"""Eq. 17 compiled: the damped weighted two-level solve on 3x10 Jacobians, in numba.

Why compiled: eq. 17 on 3x10 Jacobians is a few hundred flops, but written with numpy
it is some 35 small-array calls, each dominated by Python's dispatch
(docs/performance.md); here it is one compiled call, without the GIL.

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
:func:`mmteleop.control.reference.solve_reference` (eq. 17 as written, numpy),
re-associated, so the two agree to rounding (tests/test_fastpath.py), not bit for bit.
The kernel covers the damped controller (every ``lambda > 0``) with finite inputs;
anything else (an undamped pseudo-inverse, which may need the least-squares limit, or a
NaN) is reported in the status and left to the numpy reference.
"""

from __future__ import annotations

import math

import numpy as np

from mmteleop._jit import jit

__all__ = ["solve_eq17"]


# ------------------------------------------------------------------ building blocks


# 3-vectors and symmetric 3x3 matrices travel as tuples of floats (in registers, no
# heap allocation).


@jit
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


@jit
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


@jit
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


@jit
def _matvec(J: np.ndarray, v: np.ndarray) -> tuple[float, float, float]:
    """``J v`` for ``J`` (3, n) and ``v`` (n,)."""
    r0 = r1 = r2 = 0.0
    for k in range(J.shape[1]):
        vk = v[k]
        r0 += J[0, k] * vk
        r1 += J[1, k] * vk
        r2 += J[2, k] * vk
    return (r0, r1, r2)


@jit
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
