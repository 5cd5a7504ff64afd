"""The controller's compiled hot path: eq. 17 and the errors it feeds on, in numba.

One kernel for every robot (any number of inputs ``n``, any base kind). Why compiled:
eq. 17 on 3 x n Jacobians is a few hundred flops, but written with numpy it is some 35
small-array calls, each dominated by Python's dispatch (docs/performance.md). Here the
same algebra runs in one compiled call (`numba <https://numba.pydata.org>`_, ``nogil``:
the GIL is released while it runs, so the viewers' threads are not held up).

The algebra of eq. 17 is :func:`mmteleop.control._eq17.solve_eq17`'s. The kernel covers
the damped controller (every ``lambda > 0``) with finite inputs; anything else (an
undamped pseudo-inverse, or a NaN) is reported in the status and left to the numpy
reference, and so is the singularity damping's SVD.
Velocity limits saturate in the null space (:mod:`mmteleop.control.saturation`).

The rest is compiled from the library's plain-Python helpers (:mod:`mmteleop._jit`), so
the numpy side and the kernel run the same operations: the quaternion and its error,
the joint-limit checks, the saturation, the singularity certificate. Each helper is
compiled for one set of argument types: the entry points pass the Jacobians on as the
C-ordered arrays :func:`_control_step_q` makes (two sets took 47 s to compile, not 28).

Arrays are float64. Layouts of the packed vectors are the ``CFG_*`` and ``OUT_*``
offsets of :mod:`mmteleop.control._layout`.
"""

from __future__ import annotations

import math

import numpy as np

from mmteleop import quaternion as _quaternion
from mmteleop._jit import jit
from mmteleop.control import limits as _limits
from mmteleop.control import saturation as _saturation
from mmteleop.control import settings as _settings
from mmteleop.control._eq17 import solve_eq17
from mmteleop.control._layout import (
    CFG_A,
    CFG_BASE_V,
    CFG_HAS_VELOCITY_LIMITS,
    CFG_HEAD,
    CFG_KO,
    CFG_KP,
    CFG_LAMBDA_N,
    CFG_LAMBDA_O,
    CFG_LAMBDA_P,
    CFG_MARGIN,
    CFG_N,
    CFG_NB,
    CFG_NQ,
    CFG_NV,
    CFG_SINGULAR_C,
    CFG_YAW_Q,
    OUT_E_P,
    OUT_E_R,
    OUT_E_V,
    OUT_ETA,
    OUT_P_EE,
    OUT_Q_EE,
    OUT_SCALE,
    OUT_STATUS,
    STATUS_FALLBACK,
    STATUS_NEAR_SINGULAR,
    STATUS_OK,
)

__all__: list[str] = []


# ------------------------------------------------- the library's helpers, compiled

_quat_from_entries = jit(_quaternion.quat_from_entries)
_orientation_error = jit(_quaternion.orientation_error_parts)
_joint_clearance = jit(_limits.joint_clearance)
_velocity_scale = jit(_limits.velocity_scale)

_certified_regular = jit(_settings.certified_regular)
MAX_LIMIT_PASSES = _settings.MAX_LIMIT_PASSES


# ------------------------------------------------------------------ building blocks


@jit
def _all_finite(x: np.ndarray) -> bool:
    for v in x.ravel():
        if not math.isfinite(v):
            return False
    return True


@jit
def _fallback(size: int) -> np.ndarray:
    """A result of ``size`` zeros with the status :data:`STATUS_FALLBACK`."""
    out = np.zeros(size)
    out[OUT_STATUS] = STATUS_FALLBACK
    return out


@jit
def _finite3(v: tuple[float, float, float]) -> bool:
    return math.isfinite(v[0]) and math.isfinite(v[1]) and math.isfinite(v[2])


@jit
def _map(J_q: np.ndarray, q: np.ndarray, cfg: np.ndarray) -> np.ndarray:
    """``J_q`` (6, nv) to the inputs (6, n): the base through ``B(phi)``, joints copied.

    The operations of :meth:`mmteleop.model.RobotModel.map_inputs` (the same bits).
    """
    n, nb = int(cfg[CFG_N]), int(cfg[CFG_NB])
    J = np.empty((6, n))
    if nb > 0:
        phi = q[int(cfg[CFG_YAW_Q])]
        c, sn, a = math.cos(phi), math.sin(phi), cfg[CFG_A]
        ix, iy, ip = int(cfg[CFG_BASE_V]), int(cfg[CFG_BASE_V + 1]), int(cfg[CFG_BASE_V + 2])
        for i in range(6):
            jx, jy, jp = J_q[i, ix], J_q[i, iy], J_q[i, ip]
            J[i, 0] = c * jx + sn * jy
            if nb == 2:
                J[i, 1] = (-a * sn) * jx + (a * c) * jy + jp
            else:
                J[i, 1] = -sn * jx + c * jy
                J[i, 2] = jp
    jv = CFG_HEAD + 2 * n
    for k in range(nb, n):
        col = int(cfg[jv + k - nb])
        for i in range(6):
            J[i, k] = J_q[i, col]
    return J


@jit
def _covered(
    J_p: np.ndarray,
    J_o_world: np.ndarray,
    R_world_ee: np.ndarray,
    xdot_p: tuple[float, float, float],
    xdot_h: tuple[float, float, float],
    s: np.ndarray,
    lambdas: tuple[float, float, float],
) -> bool:
    """Whether eq. 17 is the kernel's: shapes, every damping > 0, every input finite.

    The one check of the kernel's entry points (:func:`_control_core`,
    :func:`_solve_world`); what fails it is the numpy reference's.
    """
    n = s.shape[0]
    return (
        J_p.shape[0] == 3 and J_p.shape[1] == n and J_o_world.shape[0] == 3
        and J_o_world.shape[1] == n and R_world_ee.shape[0] == 3 and R_world_ee.shape[1] == 3
        and lambdas[0] > 0.0 and lambdas[1] > 0.0 and lambdas[2] > 0.0
        and _all_finite(J_p) and _all_finite(J_o_world) and _all_finite(R_world_ee)
        and _finite3(xdot_p) and _finite3(xdot_h) and _all_finite(s)
    )


@jit
def _certified(J_p: np.ndarray, nb: int, c: float) -> bool:
    """:func:`certified_regular` of ``J_a J_a^T``, ``J_a = J_p[:, nb:]`` (the joints)."""
    m = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            acc = 0.0
            for k in range(nb, J_p.shape[1]):
                acc += J_p[i, k] * J_p[j, k]
            m[i, j] = acc
    return _certified_regular(m[0, 0], m[0, 1], m[0, 2], m[1, 1], m[1, 2], m[2, 2], c)


@jit
def _to_ee(J_o_world: np.ndarray, R_world_ee: np.ndarray) -> np.ndarray:
    """``R^T J_o``: the angular Jacobian in the end-effector frame, the frame of ``e_v``."""
    n = J_o_world.shape[1]
    J_o = np.empty((3, n))
    for i in range(3):
        for k in range(n):
            J_o[i, k] = (
                R_world_ee[0, i] * J_o_world[0, k]
                + R_world_ee[1, i] * J_o_world[1, k]
                + R_world_ee[2, i] * J_o_world[2, k]
            )
    return J_o


@jit
def _errors(
    R_world_ee: np.ndarray,
    p_world_ee: np.ndarray,
    p_world_target: np.ndarray,
    quat_world_target: np.ndarray,
    out: np.ndarray,
) -> None:
    """The orientation (``OUT_Q_EE``) and the errors of eqs. 18 and 20 into ``out``."""
    r, vx, vy, vz = _quat_from_entries(
        R_world_ee[0, 0], R_world_ee[0, 1], R_world_ee[0, 2],
        R_world_ee[1, 0], R_world_ee[1, 1], R_world_ee[1, 2],
        R_world_ee[2, 0], R_world_ee[2, 1], R_world_ee[2, 2],
    )
    e_r, ex, ey, ez = _orientation_error(
        r, vx, vy, vz, quat_world_target[0], quat_world_target[1], quat_world_target[2],
        quat_world_target[3],
    )
    out[OUT_E_V] = ex
    out[OUT_E_V + 1] = ey
    out[OUT_E_V + 2] = ez
    out[OUT_E_R] = e_r
    out[OUT_Q_EE] = r
    out[OUT_Q_EE + 1] = vx
    out[OUT_Q_EE + 2] = vy
    out[OUT_Q_EE + 3] = vz
    for i in range(3):
        out[OUT_E_P + i] = p_world_target[i] - p_world_ee[i]


@jit
def _near_limit(q: np.ndarray, eta: np.ndarray, cfg: np.ndarray) -> bool:
    """Whether a joint is within its margin of the limit ``eta`` heads it for."""
    n, nb = int(cfg[CFG_N]), int(cfg[CFG_NB])
    m = n - nb
    jq = CFG_HEAD + 2 * n + m
    lo, hi, mg = jq + m, jq + 2 * m, jq + 3 * m
    for j in range(m):
        iq = int(cfg[jq + j])
        if iq < 0:
            continue  # continuous: no limits
        d = _joint_clearance(q[iq], eta[nb + j], cfg[lo + j], cfg[hi + j])
        if not d >= cfg[mg + j]:
            return True
    return False


@jit
def _smoothstep(x: float) -> float:
    """:func:`mmteleop.control.limits.smoothstep` of one float (the same operations)."""
    x = 0.0 if x < 0.0 else (1.0 if x > 1.0 else x)
    return x * x * (3.0 - 2.0 * x)


@jit
def _fade(
    J_p: np.ndarray, J_o: np.ndarray, xdot_p: tuple[float, float, float],
    xdot_h: tuple[float, float, float], lambdas: tuple[float, float, float], q: np.ndarray,
    cfg: np.ndarray, s_eps: np.ndarray, eta: np.ndarray, s_used: np.ndarray,
) -> None:
    """The joint-limit fading passes of ``ReferenceController._fade_joint_limits``, compiled.

    Each pass: ``g_j = smoothstep(d_j / margin_j)`` of every joint moving towards a
    limit (1 if it does not move, or is clear of every margin), the factors only ever
    decrease, ``s = s_eps * factor`` and eq. 17 again (``eta`` and ``s_used`` in place).
    """
    n, nb = int(cfg[CFG_N]), int(cfg[CFG_NB])
    m = n - nb
    jq = CFG_HEAD + 2 * n + m
    lo, hi, mg = jq + m, jq + 2 * m, jq + 3 * m
    factor = np.ones(n)
    g = np.ones(m)
    for _ in range(MAX_LIMIT_PASSES - 1):
        clear = True
        for j in range(m):
            iq = int(cfg[jq + j])
            g[j] = 1.0
            if iq < 0:
                continue
            dq = eta[nb + j]
            d = cfg[hi + j] - q[iq] if dq > 0.0 else q[iq] - cfg[lo + j]
            if not d >= cfg[mg + j]:
                clear = False
            if dq != 0.0:
                g[j] = _smoothstep(d / cfg[mg + j])
        if clear:
            return
        lower = False
        for j in range(m):
            if g[j] < factor[nb + j]:
                lower = True
        if not lower:
            return
        for j in range(m):
            factor[nb + j] = min(factor[nb + j], g[j])
        for k in range(n):
            s_used[k] = s_eps[k] * factor[k]
        solve_eq17(J_p, J_o, xdot_p, xdot_h, s_used, lambdas[0], lambdas[1], lambdas[2],
                   s_used, False, eta)


@jit
def _saturate_to_limits(
    J_p: np.ndarray, J_o: np.ndarray, q: np.ndarray, cfg: np.ndarray, s_used: np.ndarray,
    eta: np.ndarray,
) -> float:
    """``eta`` within the velocity limits by saturation in the null space, in place; the
    task scale. Bounds: :func:`mmteleop.control.saturation.velocity_box` (with fading);
    the box, the joints' limits and the solver's scratch in two allocations."""
    n, nb = int(cfg[CFG_N]), int(cfg[CFG_NB])
    if _velocity_scale(eta, cfg[CFG_HEAD + n:CFG_HEAD + 2 * n]) == 1.0:
        return 1.0  # within the limits, so within the box (it never holds eta* back)
    m = n - nb
    jq = CFG_HEAD + 2 * n + m
    fading = cfg[CFG_MARGIN] >= 0.0 and q.shape[0] > 0
    nw, ni = _saturation.work_sizes(n)
    work, iwork = np.empty(2 * n + 3 * m + nw), np.empty(ni, dtype=np.int64)
    lo, hi = work[0:n], work[n:2 * n]
    lower, upper = work[2 * n:2 * n + m], work[2 * n + m:2 * n + 2 * m]
    qj = work[2 * n + 2 * m:2 * n + (3 * m if fading else 2 * m)]
    qj[:] = 0.0
    for j in range(m):
        iq = int(cfg[jq + j])
        if fading and iq >= 0:
            qj[j] = q[iq]
            lower[j], upper[j] = cfg[jq + m + j], cfg[jq + 2 * m + j]
        else:
            lower[j], upper[j] = -math.inf, math.inf
    _saturation.velocity_box(cfg[CFG_HEAD + n:CFG_HEAD + 2 * n], nb, qj, lower, upper,
                             cfg[jq + 3 * m:jq + 4 * m], eta, lo, hi)
    return _saturation.saturate_in(J_p, J_o, s_used, lo, hi, eta, work[2 * n + 3 * m:], iwork)


# ------------------------------------------------------------------ the controller step


@jit
def _control_core(
    J_p: np.ndarray,
    J_o_world: np.ndarray,
    R_world_ee: np.ndarray,
    p_world_ee: np.ndarray,
    p_world_target: np.ndarray,
    quat_world_target: np.ndarray,
    q: np.ndarray,
    cfg: np.ndarray,
    out: np.ndarray,
) -> None:
    """One controller evaluation: errors (eqs. 18-20), eq. 17, joint limits, saturation.

    Args:
        J_p: Position Jacobian in input space, world frame, shape (3, n).
        J_o_world: Angular Jacobian in input space, world frame, shape (3, n).
        R_world_ee: Orientation of the operating end, shape (3, 3).
        p_world_ee: Position of the operating end [m], shape (3,).
        p_world_target: Desired position ``x_rd`` [m], shape (3,).
        quat_world_target: Desired orientation, unit quaternion wxyz, shape (4,).
        q: Configuration, shape (nq,), read for the joint-limit check only.
        cfg: Packed gains, dampings, activations and limits (``CFG_*``).
        out: The packed result (``OUT_*``), zeros on entry; ``OUT_STATUS`` says whether
            ``eta`` is final.
    """
    out[OUT_SCALE] = 1.0
    n, nb = int(cfg[CFG_N]), int(cfg[CFG_NB])
    if not (
        (q.shape[0] == 0 or q.shape[0] == int(cfg[CFG_NQ]))
        and R_world_ee.shape[0] == 3 and R_world_ee.shape[1] == 3 and p_world_ee.shape[0] == 3
        and p_world_target.shape[0] == 3 and quat_world_target.shape[0] == 4
        and out.shape[0] == OUT_ETA + 2 * n and cfg.shape[0] == CFG_HEAD + 2 * n + 5 * (n - nb)
    ):
        out[OUT_STATUS] = STATUS_FALLBACK
        return
    _errors(R_world_ee, p_world_ee, p_world_target, quat_world_target, out)
    kp, ko = cfg[CFG_KP], cfg[CFG_KO]
    xdot_p = (kp * out[OUT_E_P], kp * out[OUT_E_P + 1], kp * out[OUT_E_P + 2])  # eq. 18
    xdot_h = (ko * out[OUT_E_V], ko * out[OUT_E_V + 1], ko * out[OUT_E_V + 2])  # eq. 19
    lambdas = (cfg[CFG_LAMBDA_P], cfg[CFG_LAMBDA_O], cfg[CFG_LAMBDA_N])
    s = cfg[CFG_HEAD:CFG_HEAD + n]
    if not _covered(J_p, J_o_world, R_world_ee, xdot_p, xdot_h, s, lambdas):
        out[OUT_STATUS] = STATUS_FALLBACK
        return
    if cfg[CFG_SINGULAR_C] > 0.0 and not _certified(J_p, nb, cfg[CFG_SINGULAR_C]):
        out[OUT_STATUS] = STATUS_NEAR_SINGULAR
        return
    eta = out[OUT_ETA:OUT_ETA + n]
    s_used = out[OUT_ETA + n:OUT_ETA + 2 * n]
    s_used[:] = s
    J_o = _to_ee(J_o_world, R_world_ee)
    solve_eq17(J_p, J_o, xdot_p, xdot_h, s_used, lambdas[0], lambdas[1], lambdas[2], s_used,
               False, eta)  # (s_used, equal to s: as _fade passes it)
    if cfg[CFG_MARGIN] >= 0.0 and q.shape[0] > 0 and _near_limit(q, eta, cfg):
        _fade(J_p, J_o, xdot_p, xdot_h, lambdas, q, cfg, s, eta, s_used)
    if cfg[CFG_HAS_VELOCITY_LIMITS] > 0.0:
        out[OUT_SCALE] = _saturate_to_limits(J_p, J_o, q, cfg, s_used, eta)
    out[OUT_STATUS] = STATUS_OK


def _control_step(
    J_p: np.ndarray,
    J_o_world: np.ndarray,
    R_world_ee: np.ndarray,
    p_world_ee: np.ndarray,
    p_world_target: np.ndarray,
    quat_world_target: np.ndarray,
    q: np.ndarray,
    cfg: np.ndarray,
) -> np.ndarray:
    """One controller evaluation from the input-space Jacobians (see :func:`_control_core`).

    ``q`` of length 0: no joint-limit check. Returns the packed result (``OUT_*``), fresh.
    """
    if cfg.shape[0] < CFG_HEAD:
        return _fallback(OUT_ETA)
    out = np.zeros(OUT_ETA + 2 * int(cfg[CFG_N]))
    if p_world_ee.shape[0] == 3:
        out[OUT_P_EE:OUT_P_EE + 3] = p_world_ee
    _control_core(J_p.copy(), J_o_world.copy(), R_world_ee, p_world_ee, p_world_target,
                  quat_world_target, q, cfg, out)
    return out


def _control_step_q(
    J_q: np.ndarray,
    T_world_ee: np.ndarray,
    q: np.ndarray,
    p_world_target: np.ndarray,
    quat_world_target: np.ndarray,
    cfg: np.ndarray,
) -> np.ndarray:
    """One controller evaluation straight from Pinocchio's outputs.

    The base map ``B(phi)`` of eq. 5 (:func:`_map`), then :func:`_control_core`.

    Args:
        J_q: Frame Jacobian in ``qdot``, ``LOCAL_WORLD_ALIGNED``, shape (6, nv).
        T_world_ee: Pose of the operating end, homogeneous, shape (4, 4).
        q: Configuration, shape (nq,).
        p_world_target: Desired position [m], shape (3,).
        quat_world_target: Desired orientation, unit quaternion wxyz, shape (4,).
        cfg: Packed configuration (``CFG_*``).

    Returns:
        The packed result (``OUT_*``, the position at ``OUT_P_EE``), fresh.
    """
    if cfg.shape[0] < CFG_HEAD:
        return _fallback(OUT_ETA)
    n = int(cfg[CFG_N])
    out = np.zeros(OUT_ETA + 2 * n)
    if cfg.shape[0] != CFG_HEAD + 2 * n + 5 * (n - int(cfg[CFG_NB])):
        return _fallback(OUT_ETA + 2 * n)
    if not (
        J_q.shape[0] == 6 and J_q.shape[1] == int(cfg[CFG_NV]) and T_world_ee.shape[0] == 4
        and T_world_ee.shape[1] == 4 and q.shape[0] == int(cfg[CFG_NQ])
        and _all_finite(J_q)
    ):
        out[OUT_STATUS] = STATUS_FALLBACK
        return out
    J = _map(J_q, q, cfg)
    p_world_ee = T_world_ee[:3, 3]
    out[OUT_P_EE:OUT_P_EE + 3] = p_world_ee
    _control_core(J[:3], J[3:], T_world_ee[:3, :3], p_world_ee, p_world_target, quat_world_target,
                  q, cfg, out)
    return out


def _solve_world(
    J_p: np.ndarray,
    J_o_world: np.ndarray,
    R_world_ee: np.ndarray,
    xdot_p: np.ndarray,
    xdot_h: np.ndarray,
    s: np.ndarray,
    z_star: np.ndarray,
    prm: np.ndarray,
) -> np.ndarray:
    """Eq. 17 (+ eq. 14's ``z*`` term) for given tasks and activations.

    Args:
        J_p: Position Jacobian in input space, world frame, shape (3, n).
        J_o_world: Angular Jacobian in input space, world frame, shape (3, n).
        R_world_ee: Orientation of the operating end, shape (3, 3).
        xdot_p: ``K_p e_p`` (eq. 18), shape (3,).
        xdot_h: ``K_o e_v`` (eq. 19), end-effector frame, shape (3,).
        s: Activations, shape (n,).
        z_star: Tertiary gradient, shape (n,); used if ``prm[3] > 0``.
        prm: ``[lambda_p, lambda_o, lambda_N, use z*]``.

    Returns:
        ``[eta (n), ok]``: ``ok`` is 1.0, or 0.0 (``eta`` is not computed) for inputs the
        kernel does not cover (a damping of 0, a non-finite value, a wrong shape), which
        are the numpy reference's.
    """
    n = s.shape[0]
    out = np.zeros(n + 1)
    if not (xdot_p.shape[0] == 3 and xdot_h.shape[0] == 3 and z_star.shape[0] == n
            and prm.shape[0] == 4):
        return out
    use_z = prm[3] > 0.0
    J_p, J_o_world = J_p.copy(), J_o_world.copy()  # (one compile of each helper: doc)
    xp = (xdot_p[0], xdot_p[1], xdot_p[2])
    xh = (xdot_h[0], xdot_h[1], xdot_h[2])
    lambdas = (prm[0], prm[1], prm[2])
    if not (
        _covered(J_p, J_o_world, R_world_ee, xp, xh, s, lambdas)
        and (not use_z or _all_finite(z_star))
    ):
        return out
    eta = out[:n]
    J_o = _to_ee(J_o_world, R_world_ee)
    solve_eq17(J_p, J_o, xp, xh, s.copy(), lambdas[0], lambdas[1], lambdas[2], z_star.copy(),
               use_z, eta)
    out[n] = 1.0
    return out
