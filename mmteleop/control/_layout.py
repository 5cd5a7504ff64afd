"""The layouts of the kernel's packed vectors: its configuration, its output, its status.

One packed configuration vector (``CFG_*`` offsets, built by :func:`pack_config`) and one
output vector (``OUT_*``) keep the compiled functions' arguments few; this module is the
one place both sides read the offsets from.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from mmteleop.control.settings import ControllerSettings, Gains

__all__ = ["pack_config"]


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



def pack_config(
    gains: Gains, settings: ControllerSettings, s: np.ndarray, with_q: bool, a: float
) -> np.ndarray:
    """The packed configuration vector (``CFG_*``) of :func:`_control_step` and co.

    Args:
        gains: ``K_p``, ``K_o`` of eqs. 18-19.
        settings: Dampings, singularity damping, joint and velocity limits.
        s: The activations ``s(eps)``, shape (10,).
        with_q: Whether the configuration will be given (else no joint-limit check).
        a: The platform offset of eq. 5 [m].

    Returns:
        A fresh array, shape (``CFG_SIZE``,).
    """
    cfg = np.zeros(CFG_SIZE)
    cfg[CFG_A] = a
    cfg[CFG_KP] = gains.kp
    cfg[CFG_KO] = gains.ko
    cfg[CFG_LAMBDA_P] = settings.damping_p
    cfg[CFG_LAMBDA_O] = settings.damping_o
    cfg[CFG_LAMBDA_N] = settings.damping_null
    sing = settings.singularity
    cfg[CFG_SINGULAR_C] = -1.0 if sing is None else sing.certificate_c
    limits = settings.joint_limits
    cfg[CFG_MARGIN] = -1.0 if limits is None or not with_q else limits.margin
    if limits is not None:
        cfg[CFG_LOWER:CFG_LOWER + 8] = limits.lower
        cfg[CFG_UPPER:CFG_UPPER + 8] = limits.upper
    if settings.velocity_limits is not None:
        cfg[CFG_HAS_VELOCITY_LIMITS] = 1.0
        cfg[CFG_VELOCITY_LIMITS:CFG_VELOCITY_LIMITS + 10] = settings.velocity_limits.as_array()
    cfg[CFG_S:CFG_S + 10] = s
    return cfg
