"""The layouts of the kernel's packed vectors: its configuration, its output, its status.

One packed configuration vector (``CFG_*`` offsets, built by :func:`pack_config`) and one
output vector (``OUT_*``) keep the compiled functions' arguments few, for any number of
inputs ``n``; this module is the one place both sides read the offsets from.

The configuration is a head of fixed size, then the per-input arrays (activations,
velocity limits: ``n`` each) and the per-joint arrays (``m = n - n_base`` each: velocity
index, ``q`` index, lower and upper limit). The output has ``eta`` last.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from mmteleop.control.settings import ControllerSettings, Gains
    from mmteleop.model import RobotModel

__all__ = ["EMBEDDED_LAYOUT", "KernelLayout", "cfg_offsets", "pack_config"]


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
"""1.0: hold inputs at their velocity limits (saturation in the null space); 0.0: none."""
CFG_KIND = 8
"""Base kind: 0 fixed, 1 ``v_x, omega`` (skid-steer, differential), 2 holonomic."""
CFG_A = 9
"""The platform offset ``a`` of eq. 5 [m] (for the mapping of :func:`_control_step_q`)."""
CFG_YAW_Q = 10
"""Index of the base's yaw in ``q``."""
CFG_BASE_V = 11
"""Velocity indices of the base's ``x, y, yaw`` in Pinocchio's ``v`` (3)."""
CFG_N = 14
"""Number of inputs ``n``."""
CFG_NB = 15
"""Number of base inputs ``n_base``."""
CFG_NQ = 16
"""Size of the configuration ``q``."""
CFG_NV = 17
"""Size of Pinocchio's velocity (the columns of its frame Jacobian)."""
CFG_HEAD = 18
"""Where the activations ``s`` (n) start; then the velocity limits (n), and per joint
(m each): velocity index, ``q`` index (-1: continuous, no limits), lower, upper limit,
margin of the joint-limit fading."""

OUT_STATUS = 0
"""One of the ``STATUS_*`` codes."""
OUT_SCALE = 1
"""The velocity-limit scale in (0, 1] (0: non-finite ``eta``, stopped)."""
OUT_E_R = 2
"""``e_r``: scalar part of the quaternion error, in [0, 1] (eq. 20)."""
OUT_E_P = 3
"""``e_p`` (3): position error, world frame [m] (eq. 18)."""
OUT_E_V = 6
"""``e_v`` (3): vector part of the quaternion error, end-effector frame (eq. 20)."""
OUT_Q_EE = 9
"""The operating end's orientation, unit quaternion wxyz (4), ``w >= 0``."""
OUT_P_EE = 13
"""The operating end's position, world frame [m] (3)."""
OUT_ETA = 16
"""``eta`` (n): the commanded inputs (scaled to the velocity limits); then the
activations used (n): ``s(eps)`` times the joint-limit fading's factors."""

STATUS_OK = 0
"""``eta`` is final."""
STATUS_FALLBACK = 1
"""Not for the kernel (a damping of 0, a non-finite input): use the numpy reference."""
STATUS_NEAR_SINGULAR = 2
"""The singularity certificate failed: ``lambda_N`` needs the SVD (errors are filled in)."""
STATUS_NEAR_LIMIT = 3
"""Kept for old callers: the kernel now runs the joint-limit fading passes itself."""


def cfg_offsets(n: int, nb: int) -> tuple[int, int, int, int, int, int, int, int]:
    """``(s, vmax, joint_v, joint_q, lower, upper, margin, size)`` offsets for ``n`` inputs."""
    m = n - nb
    s0 = CFG_HEAD
    v0 = s0 + n
    jv = v0 + n
    jq = jv + m
    lo = jq + m
    hi = lo + m
    mg = hi + m
    return s0, v0, jv, jq, lo, hi, mg, mg + m


@dataclass(frozen=True)
class KernelLayout:
    """What the kernels need to know of a robot's coordinates (no Pinocchio model).

    Attributes:
        n: Number of inputs.
        n_base: Number of base inputs (2, 3 or 0).
        kind: Base code of :data:`mmteleop.model.BASE_CODES`.
        a: Offset ``a`` of eq. 5 [m].
        yaw_q: Index of the base's yaw in ``q`` (-1: fixed base).
        base_v: Velocity indices of the base's ``x, y, yaw`` (or ``()``).
        joint_v: Velocity index of each section joint, in input order.
        joint_q: ``q`` index of each section joint (-1: continuous, no position limits).
        nq: Size of ``q``.
        nv: Size of Pinocchio's velocity ``v``.
    """

    n: int
    n_base: int
    kind: int
    a: float
    yaw_q: int
    base_v: tuple[int, ...]
    joint_v: tuple[int, ...]
    joint_q: tuple[int, ...]
    nq: int
    nv: int

    @classmethod
    def from_model(cls, model: RobotModel) -> KernelLayout:
        """The layout of a robot model."""
        from mmteleop.model import BASE_CODES

        return cls(
            n=model.n_inputs, n_base=model.n_base, kind=BASE_CODES[model.kind], a=model.a,
            yaw_q=model.yaw_q, base_v=tuple(model.base_v),
            joint_v=tuple(int(v) for v in model.joint_v),
            joint_q=tuple(int(iq) if nq == 1 else -1
                          for iq, nq in zip(model.joint_q, model.joint_nq)),
            nq=model.nq, nv=model.nv,
        )


EMBEDDED_LAYOUT = KernelLayout(
    n=10, n_base=2, kind=1, a=0.0, yaw_q=2, base_v=(0, 1, 2), joint_v=tuple(range(3, 11)),
    joint_q=tuple(range(3, 11)), nq=11, nv=11,
)
"""The embedded robot's layout, for a controller evaluated without a model (``kin`` given:
no mapping, so no ``a``)."""


def pack_config(
    gains: Gains,
    settings: ControllerSettings,
    s: np.ndarray,
    with_q: bool,
    layout: KernelLayout,
) -> np.ndarray:
    """The packed configuration vector (``CFG_*``) of the kernel's entry points.

    Args:
        gains: ``K_p``, ``K_o`` of eqs. 18-19.
        settings: Dampings, singularity damping, joint and velocity limits.
        s: The activations ``s(eps)``, shape (n,).
        with_q: Whether the configuration will be given (else no joint-limit check).
        layout: The robot's coordinates.

    Returns:
        A fresh array.

    Raises:
        ValueError: ``s``, the joint limits or the velocity limits are not of the
            robot's size.
    """
    n, nb = layout.n, layout.n_base
    m = n - nb
    s0, v0, jv, jq, lo, hi, mg, size = cfg_offsets(n, nb)
    if s.shape != (n,):
        raise ValueError(f"expected {n} activations, got shape {s.shape}")
    cfg = np.zeros(size)
    cfg[CFG_KP], cfg[CFG_KO] = gains.kp, gains.ko
    cfg[CFG_LAMBDA_P] = settings.damping_p
    cfg[CFG_LAMBDA_O] = settings.damping_o
    cfg[CFG_LAMBDA_N] = settings.damping_null
    sing = settings.singularity
    cfg[CFG_SINGULAR_C] = -1.0 if sing is None else sing.certificate_c
    cfg[CFG_KIND], cfg[CFG_A], cfg[CFG_YAW_Q] = layout.kind, layout.a, layout.yaw_q
    cfg[CFG_BASE_V:CFG_BASE_V + len(layout.base_v)] = layout.base_v
    cfg[CFG_N], cfg[CFG_NB], cfg[CFG_NQ], cfg[CFG_NV] = n, nb, layout.nq, layout.nv
    cfg[s0:s0 + n] = s
    cfg[jv:jv + m] = layout.joint_v
    cfg[jq:jq + m] = layout.joint_q
    cfg[lo:lo + m], cfg[hi:hi + m] = -1e300, 1e300
    limits = settings.joint_limits
    cfg[CFG_MARGIN] = -1.0 if limits is None or not with_q else limits.margin
    if limits is not None:
        if limits.n != m:
            raise ValueError(f"joint limits for {limits.n} joints, the robot has {m}")
        cfg[lo:lo + m] = np.where(limits.bounded, limits.lower_array, -1e300)
        cfg[hi:hi + m] = np.where(limits.bounded, limits.upper_array, 1e300)
        cfg[mg:mg + m] = np.where(limits.bounded, limits.margins, 0.0)
    cfg[v0:v0 + n] = 1.0
    if settings.velocity_limits is not None:
        vmax = settings.velocity_limits.as_array()
        if vmax.shape != (n,):
            raise ValueError(f"velocity limits for {vmax.shape[0]} inputs, the robot has {n}")
        cfg[CFG_HAS_VELOCITY_LIMITS] = 1.0
        cfg[v0:v0 + n] = vmax
    return cfg
