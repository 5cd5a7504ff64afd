"""The controller's compiled hot path: eq. 17 and the errors it feeds on, in numba.

Why compiled: eq. 17 on 3x10 Jacobians is a few hundred flops, but written with numpy
it is some 35 small-array calls, each dominated by Python's dispatch
(docs/performance.md). Here the same algebra runs in one compiled call
(`numba <https://numba.pydata.org>`_, ``nogil``: the GIL is released while it runs, so
the viewers' threads are not held up).

The algebra of eq. 17 is :func:`mmteleop.control._eq17.solve_eq17`'s. The kernel covers
the damped controller (every ``lambda > 0``) with finite inputs; anything else (an
undamped pseudo-inverse, which may need the least-squares limit, or a NaN) is reported
in the status and left to the numpy reference.

Everything else is not written here but compiled from the library's plain-Python
helpers (:mod:`mmteleop._jit`), so that the numpy side and the kernel run the same
operations: the quaternion and its error (:mod:`mmteleop.quaternion`), the joint-limit
checks, clip and velocity scale (:mod:`mmteleop.control.limits`), the singularity
certificate (:mod:`mmteleop.control.settings`) and the S mapping (:mod:`mmteleop.model`).
The simulation's step (:mod:`mmteleop.control._advance`) is compiled with them.

Arrays are float64. Layouts of the packed vectors are the ``CFG_*`` and ``OUT_*``
offsets of :mod:`mmteleop.control._layout`; one packed configuration vector keeps the
number of arguments small.
"""

from __future__ import annotations

import functools
import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from mmteleop import _jit as jit_
from mmteleop import model as _model
from mmteleop import quaternion as _quaternion
from mmteleop._jit import jit
from mmteleop.control import limits as _limits
from mmteleop.control import settings as _settings
from mmteleop.control._advance import _advance
from mmteleop.control._eq17 import solve_eq17
from mmteleop.control._layout import (
    CFG_A,
    CFG_HAS_VELOCITY_LIMITS,
    CFG_KO,
    CFG_KP,
    CFG_LAMBDA_N,
    CFG_LAMBDA_O,
    CFG_LAMBDA_P,
    CFG_LOWER,
    CFG_MARGIN,
    CFG_S,
    CFG_SINGULAR_C,
    CFG_SIZE,
    CFG_UPPER,
    CFG_VELOCITY_LIMITS,
    OUT_E_P,
    OUT_E_R,
    OUT_E_V,
    OUT_ETA,
    OUT_P_EE,
    OUT_Q_EE,
    OUT_SCALE,
    OUT_SIZE,
    OUT_STATUS,
    STATUS_FALLBACK,
    STATUS_NEAR_LIMIT,
    STATUS_NEAR_SINGULAR,
    STATUS_OK,
)

if TYPE_CHECKING:
    pass

logger = logging.getLogger(__name__)

__all__ = ["Kernels", "kernels"]


# ------------------------------------------------- the library's helpers, compiled

_quat_from_entries = jit(_quaternion.quat_from_entries)
_orientation_error = jit(_quaternion.orientation_error_parts)
_joint_clearance = jit(_limits.joint_clearance)
_velocity_scale = jit(_limits.velocity_scale)
_certified_regular = jit(_settings.certified_regular)
_map_inputs = jit(_model.map_inputs)


# ------------------------------------------------------------------ the controller step


@jit
def _all_finite(x: np.ndarray) -> bool:
    for v in x.ravel():
        if not math.isfinite(v):
            return False
    return True


@jit
def _finite3(v: tuple[float, float, float]) -> bool:
    return math.isfinite(v[0]) and math.isfinite(v[1]) and math.isfinite(v[2])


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
    return (
        J_p.shape[0] == 3 and J_p.shape[1] == 10 and J_o_world.shape[0] == 3
        and J_o_world.shape[1] == 10 and R_world_ee.shape[0] == 3 and R_world_ee.shape[1] == 3
        and s.shape[0] == 10
        and lambdas[0] > 0.0 and lambdas[1] > 0.0 and lambdas[2] > 0.0
        and _all_finite(J_p) and _all_finite(J_o_world) and _all_finite(R_world_ee)
        and _finite3(xdot_p) and _finite3(xdot_h) and _all_finite(s)
    )


@jit
def _certified(J_p: np.ndarray, c: float) -> bool:
    """:func:`certified_regular` of ``J_a J_a^T``, ``J_a = J_p[:, 2:]``."""
    m = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            acc = 0.0
            for k in range(2, 10):
                acc += J_p[i, k] * J_p[j, k]
            m[i, j] = acc
    return _certified_regular(m[0, 0], m[0, 1], m[0, 2], m[1, 1], m[1, 2], m[2, 2], c)


@jit
def _rotate_and_solve(
    J_p: np.ndarray,
    J_o_world: np.ndarray,
    R_world_ee: np.ndarray,
    xdot_p: tuple[float, float, float],
    xdot_h: tuple[float, float, float],
    s: np.ndarray,
    lambdas: tuple[float, float, float],
    z_star: np.ndarray,
    use_z: bool,
    eta: np.ndarray,
) -> None:
    """:func:`solve_eq17` with ``J_o`` rotated into the end-effector frame (``R^T J_o``).

    ``e_v`` (eq. 20) is in the end-effector frame, so the angular Jacobian is too.
    """
    J_o = np.empty((3, 10))
    for i in range(3):
        for k in range(10):
            J_o[i, k] = (
                R_world_ee[0, i] * J_o_world[0, k]
                + R_world_ee[1, i] * J_o_world[1, k]
                + R_world_ee[2, i] * J_o_world[2, k]
            )
    solve_eq17(J_p, J_o, xdot_p, xdot_h, s, lambdas[0], lambdas[1], lambdas[2], z_star, use_z,
               eta)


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
    """Whether an arm joint is within ``CFG_MARGIN`` of the limit ``eta`` heads it for."""
    margin = cfg[CFG_MARGIN]
    for i in range(8):
        d = _joint_clearance(q[3 + i], eta[2 + i], cfg[CFG_LOWER + i], cfg[CFG_UPPER + i])
        if not d >= margin:
            return True
    return False


@jit
def _scale_to_limits(out: np.ndarray, cfg: np.ndarray) -> None:
    """``eta`` scaled to the velocity limits (``OUT_SCALE``; 0: non-finite, stopped)."""
    scale = _velocity_scale(out[OUT_ETA:OUT_ETA + 10],
                            cfg[CFG_VELOCITY_LIMITS:CFG_VELOCITY_LIMITS + 10])
    out[OUT_SCALE] = scale
    if scale == 0.0:
        for k in range(10):
            out[OUT_ETA + k] = 0.0
    elif scale < 1.0:
        for k in range(10):
            out[OUT_ETA + k] = out[OUT_ETA + k] * scale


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
    """One controller evaluation: errors (eqs. 18-20), eq. 17, limit checks, scaling.

    Args:
        J_p: Position Jacobian in input space, world frame, shape (3, 10).
        J_o_world: Angular Jacobian in input space, world frame, shape (3, 10).
        R_world_ee: Orientation of the operating end, shape (3, 3).
        p_world_ee: Position of the operating end [m], shape (3,).
        p_world_target: Desired position ``x_rd`` [m], shape (3,).
        quat_world_target: Desired orientation, unit quaternion wxyz, shape (4,).
        q: Configuration ``[x, y, phi, q_1 .. q_8]`` (11,), read for the joint-limit
            check only.
        cfg: Packed gains, dampings, activations and limits (``CFG_*``).
        out: The packed result (``OUT_*``), zeros on entry; ``OUT_STATUS`` says whether
            ``eta`` is final.
    """
    out[OUT_SCALE] = 1.0
    if not (
        R_world_ee.shape[0] == 3 and R_world_ee.shape[1] == 3 and p_world_ee.shape[0] == 3
        and p_world_target.shape[0] == 3 and quat_world_target.shape[0] == 4
        and q.shape[0] == 11 and cfg.shape[0] == CFG_SIZE
    ):
        out[OUT_STATUS] = STATUS_FALLBACK
        return
    _errors(R_world_ee, p_world_ee, p_world_target, quat_world_target, out)
    kp, ko = cfg[CFG_KP], cfg[CFG_KO]
    xdot_p = (kp * out[OUT_E_P], kp * out[OUT_E_P + 1], kp * out[OUT_E_P + 2])  # eq. 18
    xdot_h = (ko * out[OUT_E_V], ko * out[OUT_E_V + 1], ko * out[OUT_E_V + 2])  # eq. 19
    lambdas = (cfg[CFG_LAMBDA_P], cfg[CFG_LAMBDA_O], cfg[CFG_LAMBDA_N])
    s = cfg[CFG_S:CFG_S + 10]
    if not _covered(J_p, J_o_world, R_world_ee, xdot_p, xdot_h, s, lambdas):
        out[OUT_STATUS] = STATUS_FALLBACK
        return
    if cfg[CFG_SINGULAR_C] > 0.0 and not _certified(J_p, cfg[CFG_SINGULAR_C]):
        out[OUT_STATUS] = STATUS_NEAR_SINGULAR
        return
    eta = out[OUT_ETA:OUT_ETA + 10]
    _rotate_and_solve(J_p, J_o_world, R_world_ee, xdot_p, xdot_h, s, lambdas, s, False, eta)
    if cfg[CFG_MARGIN] >= 0.0 and _near_limit(q, eta, cfg):
        out[OUT_STATUS] = STATUS_NEAR_LIMIT
        return
    if cfg[CFG_HAS_VELOCITY_LIMITS] > 0.0:
        _scale_to_limits(out, cfg)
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

    Returns:
        The packed result (``OUT_*``), fresh.
    """
    out = np.zeros(OUT_SIZE)
    if p_world_ee.shape[0] == 3:
        out[OUT_P_EE:OUT_P_EE + 3] = p_world_ee
    _control_core(J_p, J_o_world, R_world_ee, p_world_ee, p_world_target, quat_world_target, q,
                  cfg, out)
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

    The S mapping of eq. 5 (``cfg[CFG_A]`` is ``a``), then :func:`_control_core`.

    Args:
        J_q: Frame Jacobian in ``qdot``, ``LOCAL_WORLD_ALIGNED``, shape (6, 11).
        T_world_ee: Pose of the operating end, homogeneous, shape (4, 4).
        q: Configuration ``[x, y, phi, q_1 .. q_8]``, shape (11,).
        p_world_target: Desired position [m], shape (3,).
        quat_world_target: Desired orientation, unit quaternion wxyz, shape (4,).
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
    J = _map_inputs(J_q, q[2], cfg[CFG_A])
    p_world_ee = T_world_ee[:3, 3]
    out[OUT_P_EE:OUT_P_EE + 3] = p_world_ee
    _control_core(J[:3], J[3:], T_world_ee[:3, :3], p_world_ee, p_world_target, quat_world_target,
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
        e_p.shape[0] == 3 and e_v.shape[0] == 3 and z_star.shape[0] == 10 and prm.shape[0] == 6
    ):
        return out
    use_z = prm[5] > 0.0
    kp, ko = prm[0], prm[1]
    xdot_p = (kp * e_p[0], kp * e_p[1], kp * e_p[2])  # eq. 18
    xdot_h = (ko * e_v[0], ko * e_v[1], ko * e_v[2])  # eq. 19
    lambdas = (prm[2], prm[3], prm[4])
    if not (
        _covered(J_p, J_o_world, R_world_ee, xdot_p, xdot_h, s, lambdas)
        and (not use_z or _all_finite(z_star))
    ):
        return out
    _rotate_and_solve(J_p, J_o_world, R_world_ee, xdot_p, xdot_h, s, lambdas, z_star, use_z,
                      out[:10])
    out[10] = 1.0
    return out


# ------------------------------------------------------------------ compilation


@dataclass(frozen=True)
class Kernels:
    """The compiled entry points (numba dispatchers with one float64 signature each).

    Any float64 array layout is accepted (views, read-only arrays); callers pass
    float64 arrays of the right rank only (another dtype raises ``TypeError``); wrong
    lengths are reported in the status (never read out of bounds).

    Attributes:
        control_step: :func:`_control_step`.
        control_step_q: :func:`_control_step_q`.
        solve: :func:`_solve_world`.
        advance: :func:`_advance`.
        seconds: Time it took to compile them or load them from numba's cache [s].
    """

    control_step: Callable[..., np.ndarray]
    control_step_q: Callable[..., np.ndarray]
    solve: Callable[..., np.ndarray]
    advance: Callable[..., np.ndarray]
    seconds: float


_compile_lock = threading.Lock()


@functools.cache
def _compile() -> Kernels:
    t0 = time.perf_counter()
    logger.debug("loading the compiled controller kernel")
    # a cache hit is quick; say what is going on if it is a compile
    notice = threading.Timer(1.0, logger.info, args=(
        "loading the controller kernel (a compile, after an install or a change, takes a "
        "while)",
    ))
    notice.daemon = True
    notice.start()
    F8, A1, R1, R2 = jit_.F8, jit_.A1, jit_.R1, jit_.R2
    sig_step = A1(R2, R2, R2, R1, R1, R1, R1, R1)
    compiled = Kernels(
        control_step=jit_.jit(_control_step, sig_step),
        control_step_q=jit_.jit(_control_step_q, A1(R2, R2, R1, R1, R1, R1)),
        solve=jit_.jit(_solve_world, sig_step),
        advance=jit_.jit(_advance, A1(R1, R1, F8, F8, R1)),
        seconds=time.perf_counter() - t0,
    )
    notice.cancel()
    if _cache_misses(compiled) > 0:  # numba's own count: a real compile, not a slow load
        logger.info(
            "compiled the controller kernel in %.1f s (cached for later runs)", compiled.seconds
        )
    return compiled


def _cache_misses(compiled: Kernels) -> int:
    """Signatures numba compiled instead of loading them from its cache."""
    dispatchers = (compiled.control_step, compiled.control_step_q, compiled.solve,
                   compiled.advance)
    return sum(sum(getattr(d, "stats").cache_misses.values()) for d in dispatchers)


def kernels() -> Kernels:
    """The compiled kernels, compiled on the first call of the process (thread-safe).

    The machine code is cached on disk (numba's ``cache=True``, next to the source
    files or in numba's user cache directory), so only the first run after an install
    or a change compiles; later processes load it from the cache.
    """
    with _compile_lock:
        return _compile()
