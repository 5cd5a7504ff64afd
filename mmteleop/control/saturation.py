"""Velocity limits by saturation in the null space: held inputs, the others take up the rest.

When eq. 17 asks an input for more than its limit, that input is held at its limit and
the other *active* inputs take up what it cannot do; only what they cannot do either is
scaled down (the idea of Flacco, De Luca and Khatib's saturation in the null space, SNS,
2012, here with ``W(eps)``). It is written as one small strictly convex least-squares
problem with box bounds, not as SNS's discrete choice of a saturated set: the solution
of such a problem is unique and continuous in its data, so the command cannot chatter
between two saturated sets from one step to the next (SNS with damped pseudo-inverses
did, docs/beyond-the-paper.md, section 4).

With ``eta*`` the output of eq. 17, ``v* = J_p eta*`` and ``h* = J_o eta*`` the task
velocities it asks for, the unknowns are the active inputs ``eta_F`` (activation
``s_k > 0``) and a task scale ``c``::

    min  a_p |J_p eta - c v*|^2 + a_o |J_o eta - c h*|^2
         + a_w sum_k (eta_k - c eta*_k)^2 / s_k + rho (1 - c)^2
    s.t. lo_k <= eta_k <= hi_k,  0 <= c <= 1,  eta_k = 0 where s_k = 0,

with ``hi_k = -lo_k = vmax_k`` narrowed near joint limits (:func:`velocity_box`).

The weights, with ``c0 = min_k vmax_k / |eta*_k|`` the uniform scaling (the speed
left if every input were slowed by one factor): ``a_p = 1`` [per (m/s)^2],
``a_o = W_SECONDARY``, ``a_w = W_EFFORT c0^2`` and ``rho = W_SCALE c0^2 (|v*|^2 +
a_o |h*|^2)``. Pricing effort and slowing down in proportion to ``c0^2`` makes the
trade-offs scale-free: however deep the saturation, the solution gives up, in this
order, the other inputs' effort (in ``W(eps)``'s norm ``sum delta_k^2 / s_k``, as eq.
15's pseudo-inverse: an input of low activation is the last to help), the task's
speed (``c < 1``, in the same direction) and the secondary task, and bending the
primary task's direction last. Within the limits ``eta = eta*``, ``c = 1`` is the
optimum (every term is 0), so the step from unlimited to limited is continuous and
``eta*`` comes back untouched. An inactive input (``s_k = 0``) is no unknown: it
stays exactly 0 (exact deactivation). The weights were chosen on the ``limits`` and
``auto-reach`` scenarios and PR2's torso (docs/beyond-the-paper.md, section 4).

The problem is solved by a primal active-set method on the ``(d, d)`` normal equations
(``d`` = active inputs + 1), started from the uniform scaling ``c = min_k vmax_k /
|eta*_k|`` (feasible): every iterate is feasible and never worse, so even the cap on
iterations returns a command within the limits. Compiled with numba
(:mod:`mmteleop._jit`): the kernel and the numpy reference call the same function
(:func:`saturate_in`; the kernel passes its scratch, :func:`saturate` allocates it), so
tests/test_saturation.py checks it against an independent solver, SciPy's bounded
least squares ``lsq_linear``, and against its KKT conditions. Nothing is allocated
inside the solve: every array is a slice of the caller's two scratch arrays.
"""

from __future__ import annotations

import math

import numpy as np

from mmteleop._jit import jit

__all__ = [
    "W_EFFORT",
    "W_SCALE",
    "W_SECONDARY",
    "saturate",
    "saturate_in",
    "velocity_box",
    "work_sizes",
]

W_SCALE = 3e-2
"""Weight of slowing the task down, relative to ``c0^2`` times the task's speed squared."""
W_SECONDARY = 1e-1
"""Weight of the secondary (orientation) task's error [(m/s)^2 per (rad/s)^2]."""
W_EFFORT = 1e-3
"""Weight of the other inputs' extra effort, times ``c0^2``, per ``1 / s_k`` (``W(eps)``)
[(m/s)^2 per input unit^2]."""

_FLOOR_V = 1e-6
"""Added to ``|v*|^2`` [(m/s)^2]: a primary task asking for nothing (1 mm/s)."""
_FLOOR_C = 1e-3
"""Floor of ``c0`` in the weights (positive definite even for a zero bound)."""


@jit
def _worst_ratio(eta: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> float:
    """``max_k`` of ``eta_k`` over the bound it heads for (``inf``: a zero bound exceeded;
    -1: a non-finite ``eta``)."""
    worst = 0.0
    for k in range(eta.shape[0]):
        e = eta[k]
        if not math.isfinite(e):
            return -1.0
        if e > 0.0:
            r = e / hi[k] if hi[k] > 0.0 else math.inf
        elif e < 0.0:
            r = e / lo[k] if lo[k] < 0.0 else math.inf
        else:
            r = 0.0
        worst = r if r > worst else worst
    return worst


@jit
def _normal_matrix(
    J_p: np.ndarray, J_o: np.ndarray, s: np.ndarray, idx: np.ndarray, eta: np.ndarray,
    c0: float, H: np.ndarray, work: np.ndarray,
) -> float:
    """``H = M^T M`` of the problem in the module docstring, in place; returns ``rho``.

    The unknowns are ``eta`` at ``idx`` (the active inputs), then ``c``: ``H`` is
    ``(d, d)`` with ``d = len(idx) + 1``. Rows of ``M``: ``sqrt(a_p) [J_p, -v*]``,
    ``sqrt(a_o) [J_o, -h*]``, ``sqrt(a_w / s_k) [e_k, -eta*_k]`` and ``sqrt(rho) e_c``
    (``b = sqrt(rho) e_c``). ``work``: scratch of at least ``6 d + 6`` floats.
    """
    n, d = eta.shape[0], H.shape[0]
    vp = work[0:3]
    vh = work[3:6]
    vp[:] = 0.0
    vh[:] = 0.0
    for i in range(3):
        for k in range(n):
            vp[i] += J_p[i, k] * eta[k]
            vh[i] += J_o[i, k] * eta[k]
    cw = c0 if c0 > _FLOOR_C else _FLOOR_C
    a_o = W_SECONDARY
    rho = W_SCALE * cw * cw * (vp[0] * vp[0] + vp[1] * vp[1] + vp[2] * vp[2]
                               + a_o * (vh[0] * vh[0] + vh[1] * vh[1] + vh[2] * vh[2]))
    rho += _FLOOR_V
    a_w = W_EFFORT * cw * cw
    P = work[6:6 + 6 * d].reshape((6, d))
    for i in range(3):
        for j in range(d - 1):
            P[i, j] = J_p[i, idx[j]]
            P[3 + i, j] = J_o[i, idx[j]]
        P[i, d - 1] = -vp[i]
        P[3 + i, d - 1] = -vh[i]
    for a in range(d):
        for b in range(a + 1):
            t = 0.0
            for i in range(3):
                t += P[i, a] * P[i, b] + a_o * P[3 + i, a] * P[3 + i, b]
            H[a, b] = t
    for j in range(d - 1):
        w = a_w / s[idx[j]]
        e = eta[idx[j]]
        H[j, j] += w
        H[d - 1, j] -= w * e
        H[d - 1, d - 1] += w * e * e
    H[d - 1, d - 1] += rho
    for a in range(d):
        for b in range(a + 1, d):
            H[a, b] = H[b, a]
    return rho


@jit
def _cholesky_solve(A: np.ndarray, rhs: np.ndarray, m: int, z: np.ndarray) -> bool:
    """``A[:m, :m] z = rhs[:m]`` by Cholesky (``A`` is overwritten by its factor).

    Returns:
        False if ``A`` is not numerically positive definite (``z`` is then not set).
    """
    for j in range(m):
        t = A[j, j]
        for k in range(j):
            t -= A[j, k] * A[j, k]
        if not t > 0.0:
            return False
        ljj = math.sqrt(t)
        A[j, j] = ljj
        for i in range(j + 1, m):
            t = A[i, j]
            for k in range(j):
                t -= A[i, k] * A[j, k]
            A[i, j] = t / ljj
    for i in range(m):
        t = rhs[i]
        for k in range(i):
            t -= A[i, k] * z[k]
        z[i] = t / A[i, i]
    for i in range(m - 1, -1, -1):
        t = z[i]
        for k in range(i + 1, m):
            t -= A[k, i] * z[k]
        z[i] = t / A[i, i]
    return True


@jit
def _free_optimum(
    H: np.ndarray, rho: float, x: np.ndarray, bound: np.ndarray, free: np.ndarray,
    A: np.ndarray, rhs: np.ndarray, z: np.ndarray,
) -> int:
    """The optimum ``z`` over the free unknowns, the held ones fixed at ``x``.

    Returns:
        The number of free unknowns (their indices in ``free``), or -1 if the
        reduced ``H`` is not numerically positive definite.
    """
    d = H.shape[0]
    nf = 0
    for a in range(d):
        if bound[a] == 0:
            free[nf] = a
            nf += 1
    for p in range(nf):
        a = free[p]
        t = rho if a == d - 1 else 0.0
        for b in range(d):
            if bound[b] != 0:
                t -= H[a, b] * x[b]
        rhs[p] = t
        for r in range(nf):
            A[p, r] = H[a, free[r]]
    if not _cholesky_solve(A, rhs, nf, z):
        return -1
    return nf


@jit
def _step_towards(
    x: np.ndarray, z: np.ndarray, free: np.ndarray, nf: int, xlo: np.ndarray,
    xhi: np.ndarray, bound: np.ndarray,
) -> bool:
    """``x`` moved towards ``z`` up to the first bound in the way, which then holds.

    Returns:
        True if a bound was met (else ``x`` is the free optimum ``z``).
    """
    alpha = 1.0
    block = -1
    side = 0
    for p in range(nf):
        a = free[p]
        step = z[p] - x[a]
        if step > 0.0 and z[p] > xhi[a]:
            r = (xhi[a] - x[a]) / step
            if r < alpha:
                alpha, block, side = r, a, 1
        elif step < 0.0 and z[p] < xlo[a]:
            r = (xlo[a] - x[a]) / step
            if r < alpha:
                alpha, block, side = r, a, -1
    for p in range(nf):
        a = free[p]
        x[a] = x[a] + alpha * (z[p] - x[a])
    if block < 0:
        return False
    x[block] = xhi[block] if side > 0 else xlo[block]
    bound[block] = side
    return True


@jit
def _to_release(H: np.ndarray, rho: float, x: np.ndarray, bound: np.ndarray) -> int:
    """The held unknown whose bound pushes the wrong way most (KKT), or -1: optimal."""
    d = H.shape[0]
    worst_g = 1e-13 * (1.0 + abs(H[d - 1, d - 1]))
    release = -1
    for a in range(d):
        if bound[a] == 0:
            continue
        g = -(rho if a == d - 1 else 0.0)  # half the gradient of x^T H x - 2 rho x_c
        for b in range(d):
            g += H[a, b] * x[b]
        g = -g if bound[a] > 0 else g  # > 0: the bound holds x back rightly
        if -g > worst_g:
            worst_g, release = -g, a
    return release


@jit
def _hold_the_worst(
    eta: np.ndarray, idx: np.ndarray, c0: float, xlo: np.ndarray, xhi: np.ndarray,
    x: np.ndarray, bound: np.ndarray,
) -> None:
    """The start's held set: the active input the uniform scaling puts on its bound.

    The uniform scaling ``c0 eta*`` brings the input of the largest ratio (the first
    of a tie) exactly to its bound (to rounding: it is set to the bound). Holding it
    from the start saves the active set the solve that would only find that bound: on
    a robot with one slow joint (TIAGo's and PR2's torso) the first solve is then
    the last. The optimum is the same (unique); only the path to it, and so the last
    bits, can differ.
    """
    best, arg = 0.0, -1
    for j in range(idx.shape[0]):
        e = eta[idx[j]]
        r = 0.0
        if e > 0.0:
            r = e / xhi[j] if xhi[j] > 0.0 else math.inf
        elif e < 0.0:
            r = e / xlo[j] if xlo[j] < 0.0 else math.inf
        if r > best:
            best, arg = r, j
    if arg < 0 or c0 * best < 1.0 - 1e-9:  # the worst is no unknown (an inactive input)
        return
    if eta[idx[arg]] > 0.0:
        x[arg], bound[arg] = xhi[arg], 1
    else:
        x[arg], bound[arg] = xlo[arg], -1


@jit
def _box_least_squares(
    H: np.ndarray, rho: float, xlo: np.ndarray, xhi: np.ndarray, x: np.ndarray,
    bound: np.ndarray, work: np.ndarray, free: np.ndarray,
) -> None:
    """``min x^T H x - 2 rho x_c`` on the box, by a primal active set, from a feasible ``x``.

    ``bound`` (``d`` integers: 0 free, -1 held at ``xlo``, +1 at ``xhi``) is the
    starting held set, of unknowns ``x`` puts on those bounds; updated in place. Every
    iterate is feasible and no worse than the one before; at most ``4 d + 8``
    iterations (finite for a strictly convex problem; the cap is a guard). ``work``,
    ``free``: scratch of at least ``d^2 + 2 d`` floats and ``d`` integers.
    """
    d = H.shape[0]
    A = work[0:d * d].reshape((d, d))
    rhs = work[d * d:d * d + d]
    z = work[d * d + d:d * d + 2 * d]
    for _ in range(4 * d + 8):
        nf = _free_optimum(H, rho, x, bound, free, A, rhs, z)
        if nf < 0:  # not numerically positive definite: keep the feasible iterate
            return
        if _step_towards(x, z, free, nf, xlo, xhi, bound):
            continue
        release = _to_release(H, rho, x, bound)
        if release < 0:
            return
        bound[release] = 0


@jit
def work_sizes(n: int) -> tuple[int, int]:
    """The scratch :func:`saturate_in` needs for ``n`` inputs: ``(floats, integers)``."""
    d = n + 1
    return 2 * d * d + 11 * d + 6, n + 2 * d


@jit
def saturate(
    J_p: np.ndarray, J_o: np.ndarray, s: np.ndarray, lo: np.ndarray, hi: np.ndarray,
    eta: np.ndarray,
) -> float:
    """``eta`` brought within ``lo_k <= eta_k <= hi_k`` by saturation in the null space.

    In place. Compiled (numba, ``nogil``); the numpy reference and the kernel call the
    same solver, :func:`saturate_in`, which this calls with fresh scratch.

    Args:
        J_p: Position Jacobian in input space, shape (3, n) [m/s per input].
        J_o: Angular Jacobian in input space (any frame), shape (3, n) [rad/s per input].
        s: The activations eq. 17 used (``W^{-1}``'s diagonal, after any joint-limit
            fading), shape (n,), in [0, 1].
        lo: Lower velocity bounds, shape (n,), <= 0 (``-inf``: none); see
            :func:`velocity_box`.
        hi: Upper velocity bounds, shape (n,), >= 0 (``inf``: none).
        eta: In: eq. 17's ``eta*``, shape (n,). Out: the command within the limits.

    Returns:
        The task scale ``c`` in [0, 1]: 1 if ``eta*`` was within the limits (and is
        then left untouched) or the other inputs took up everything; 0 if ``eta*`` was
        not finite (``eta`` is then set to 0: stop rather than send garbage).
    """
    nw, ni = work_sizes(eta.shape[0])
    return saturate_in(J_p, J_o, s, lo, hi, eta, np.empty(nw), np.empty(ni, dtype=np.int64))


@jit
def saturate_in(
    J_p: np.ndarray, J_o: np.ndarray, s: np.ndarray, lo: np.ndarray, hi: np.ndarray,
    eta: np.ndarray, work: np.ndarray, iwork: np.ndarray,
) -> float:
    """:func:`saturate` in the caller's scratch: no allocation (the kernel's hot path).

    Args:
        J_p, J_o, s, lo, hi, eta: As for :func:`saturate`.
        work: Float scratch, at least :func:`work_sizes`'s first size; overwritten.
        iwork: int64 scratch, at least its second size; overwritten.

    Returns:
        The task scale ``c``, as :func:`saturate`.
    """
    n = eta.shape[0]
    worst = _worst_ratio(eta, lo, hi)
    if worst < 0.0:
        eta[:] = 0.0
        return 0.0
    if worst <= 1.0:
        return 1.0
    idx = iwork[0:n]  # the unknowns: the active inputs, then c
    d = 0
    for k in range(n):
        if s[k] > 0.0:
            idx[d] = k
            d += 1
    d += 1
    c0 = 1.0 / worst  # the uniform scaling: the feasible start
    H = work[0:d * d].reshape((d, d))
    xlo, xhi, x = work[d * d:d * d + d], work[d * d + d:d * d + 2 * d], work[
        d * d + 2 * d:d * d + 3 * d]
    scratch = work[d * d + 3 * d:]  # 6 d + 6 for the normal matrix, d^2 + 2 d after
    rho = _normal_matrix(J_p, J_o, s, idx[:d - 1], eta, c0, H, scratch)
    for j in range(d - 1):
        k = idx[j]
        xlo[j], xhi[j] = lo[k], hi[k]
        x[j] = min(max(eta[k] * c0, lo[k]), hi[k])
    xlo[d - 1], xhi[d - 1], x[d - 1] = 0.0, 1.0, c0
    bound = iwork[n:n + d]
    bound[:] = 0
    _hold_the_worst(eta, idx[:d - 1], c0, xlo, xhi, x, bound)
    _box_least_squares(H, rho, xlo, xhi, x, bound, scratch, iwork[n + d:n + 2 * d])
    eta[:] = 0.0
    for j in range(d - 1):
        k = idx[j]
        eta[k] = min(max(x[j], lo[k]), hi[k])
    return min(max(x[d - 1], 0.0), 1.0)


@jit
def velocity_box(
    vmax: np.ndarray, n_base: int, q_joints: np.ndarray, lower: np.ndarray,
    upper: np.ndarray, margin: np.ndarray, eta: np.ndarray, lo: np.ndarray, hi: np.ndarray,
) -> None:
    """The bounds :func:`saturate` holds ``eta`` in: velocity limits narrowed near joint limits.

    ``hi_k = vmax_k`` and ``lo_k = -vmax_k``, except that a joint's bound towards a
    position limit it is within ``margin`` of is narrowed to ``g vmax_k`` with
    ``g = smoothstep(d / margin)`` (``d``: its distance to that limit), the factor of
    joint-limit fading, which falls continuously to 0 at the limit; but never below
    what eq. 17 already asks of it (``eta*_k``, which fading has shaped). So the inputs
    that take up a held input's share are not driven into their own limits at full
    speed where fading slowed them, and the bounds alone never hold an ``eta*`` back
    that is within the velocity limits.

    Args:
        vmax: Velocity limits, shape (n,), > 0.
        n_base: Number of base inputs (no position limits), first in ``eta``.
        q_joints: Joint positions, shape (m,) with ``m = n - n_base``; empty: no
            position limits.
        lower, upper: Joint limits, shape (m,) (``+-inf``: none).
        margin: Width of each joint's fading zone, shape (m,), > 0.
        eta: Eq. 17's ``eta*``, shape (n,).
        lo, hi: Out: the bounds, shape (n,).
    """
    n = vmax.shape[0]
    for k in range(n):
        lo[k] = -vmax[k]
        hi[k] = vmax[k]
    if q_joints.shape[0] == 0:
        return
    for j in range(n - n_base):
        k = n_base + j
        for side in range(2):
            d = upper[j] - q_joints[j] if side == 1 else q_joints[j] - lower[j]
            if not d < margin[j]:  # clear of the zone (an unbounded joint: always)
                continue
            x = d / margin[j]
            x = 0.0 if not x > 0.0 else x
            g = x * x * (3.0 - 2.0 * x)
            if side == 1:
                b = vmax[k] * g
                b = eta[k] if eta[k] > b else b
                hi[k] = vmax[k] if b > vmax[k] else b
            else:
                b = -vmax[k] * g
                b = eta[k] if eta[k] < b else b
                lo[k] = -vmax[k] if b < -vmax[k] else b
