"""Settings and results of the controller of eq. 17: gains, dampings, options (values).

Frozen dataclasses (and one named tuple), validated on construction. Numpy only. The
scalar singularity certificate :func:`certified_regular` is the controller's: its
compiled kernel runs this very function.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from mmteleop.control.limits import JointLimits, VelocityLimits
from mmteleop.weighting import WeightParams

__all__ = [
    "MAX_LIMIT_PASSES",
    "ControlOutput",
    "ControllerSettings",
    "Gains",
    "SingularityDamping",
    "TertiaryObjective",
    "certified_regular",
]


def certified_regular(
    m00: float, m01: float, m02: float, m11: float, m12: float, m22: float, c: float
) -> bool:
    """Whether ``M - c I`` is positive definite (Sylvester's criterion), in floats.

    ``M`` is symmetric 3x3 given by its upper triangle: for ``M = J_a J_a^T`` it
    certifies ``sigma_min(J_a)^2 > c`` without an SVD (:class:`SingularityDamping`).
    Plain Python that numba compiles as it is (the kernel's certificate).
    """
    m00 -= c
    m11 -= c
    m22 -= c
    minor2 = m00 * m11 - m01 * m01
    det = m00 * (m11 * m22 - m12 * m12) - m01 * (m01 * m22 - m12 * m02) + m02 * (
        m01 * m12 - m11 * m02
    )
    return m00 > 0.0 and minor2 > 0.0 and det > 0.0


@dataclass(frozen=True)
class Gains:
    """Diagonal gains of eqs. 18-19 (``K_p = kp I``, ``K_o = ko I``) [1/s]."""

    kp: float = 1.5
    ko: float = 1.5

    def __post_init__(self) -> None:
        for name in ("kp", "ko"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"gain {name} must be finite and >= 0, got {value!r}")


@dataclass(frozen=True)
class TertiaryObjective:
    """The tertiary task ``z*`` of eq. 14: the ascent direction of a cost of the arm joints.

    ``z* = -k_centre grad H_c + k_manip grad w``, zero for the platform inputs, with

    * ``H_c(q) = 1/2 sum_i (q_i - m_i)^2 / h_i`` (joint-range centring: ``m_i`` the
      middle and ``h_i`` the half range of joint ``i``), so that
      ``-grad H_c = -(q_i - m_i) / h_i``, in [-1, 1] inside the limits [rad per rad];
    * ``w(q) = sqrt(det(J_a J_a^T))`` Yoshikawa's manipulability of the arm's position
      Jacobian ``J_a = J_p[:, 2:]`` [m^3], its gradient by central differences.

    Attributes:
        k_centre: Gain of joint-range centring [rad/s at a limit], >= 0.
        k_manip: Gain of manipulability ascent [rad^2/(s m^3)], >= 0; needs the
            controller's ``model`` to evaluate the Jacobian at nearby configurations.
        fd_step: Step of the central differences [rad], > 0.
    """

    k_centre: float = 0.0
    k_manip: float = 0.0
    fd_step: float = 1e-6

    def __post_init__(self) -> None:
        for name in ("k_centre", "k_manip"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be finite and >= 0, got {value!r}")
        if not (math.isfinite(self.fd_step) and self.fd_step > 0.0):
            raise ValueError(f"fd_step must be finite and > 0, got {self.fd_step!r}")

    @property
    def enabled(self) -> bool:
        """Whether ``z*`` can be non-zero (any gain > 0)."""
        return self.k_centre > 0.0 or self.k_manip > 0.0


@dataclass(frozen=True)
class SingularityDamping:
    """Variable damping of the null-space projector near singularities (opt-in).

    With ``sigma_min`` the smallest singular value of the arm's position Jacobian
    ``J_a = J_p[:, 2:]`` (3, 8) (a property of the arm's posture alone: it does not
    depend on ``eps``, so a section switching on or off never makes the damping jump;
    the platform adds no singularity of interest), the damping of
    ``N_p = I - J_p^+ J_p`` (and of ``N_o`` of the tertiary term) becomes

    ``lambda_N = max(damping_null, lambda_max (1 - (sigma_min / sigma_0)^2)^2)``

    for ``sigma_min < sigma_0`` (in the style of Nakamura-Hanafusa and Chiaverini, with
    a profile whose slope is 0 at ``sigma_0`` so that the damping sets in smoothly),
    and stays ``damping_null`` elsewhere. Near a singularity the nearly exact projector of the
    default (``damping_null = 1e-3``) changes so fast with ``q`` that the discrete loop
    chatters (``eta`` flips sign every step); the extra damping removes that.

    ``sigma_min`` is 0.196 at the home posture and no lower than 0.052 in the paper
    scenario (which the default leaves untouched); stretched towards a target out of
    reach it falls below 0.01.

    Attributes:
        sigma_0: Singular value below which damping is added [m/s per rad], > 0.
        lambda_max: Damping at ``sigma_min = 0``, >= 0.
    """

    sigma_0: float = 0.04
    lambda_max: float = 0.1

    def __post_init__(self) -> None:
        if not (math.isfinite(self.sigma_0) and self.sigma_0 > 0.0):
            raise ValueError(f"sigma_0 must be finite and > 0, got {self.sigma_0!r}")
        if not (math.isfinite(self.lambda_max) and self.lambda_max >= 0.0):
            raise ValueError(f"lambda_max must be finite and >= 0, got {self.lambda_max!r}")

    @property
    def certificate_c(self) -> float:
        """``c = sigma_0^2 (1 + 1e-6)`` of :func:`certified_regular`."""
        return self.sigma_0 * self.sigma_0 * (1.0 + 1e-6)

    def damping(self, J_p: np.ndarray, base: float, n_base: int = 2) -> float:
        """``lambda_N`` for the position Jacobian ``J_p`` (3, n) and the usual ``base``.

        ``J_a = J_p[:, n_base:]``: the section joints' columns (for a described robot of
        ``k`` sections, every section but the base: TIAGo's torso and arm together).

        Fast path: if ``J_a J_a^T - c I`` with ``c = sigma_0^2 (1 + 1e-6)`` is positive
        definite (Sylvester's criterion on the 3x3, in floats), then ``sigma_min >
        sigma_0`` for certain (the margin exceeds the rounding errors by orders of
        magnitude) and ``base`` is returned without the SVD; otherwise the SVD decides.
        """
        J_a = J_p[:, n_base:]
        (m00, m01, m02), (_, m11, m12), (_, _, m22) = (J_a @ J_a.T).tolist()
        if certified_regular(m00, m01, m02, m11, m12, m22, self.certificate_c):
            return base
        sigma_min = float(np.linalg.svd(J_a, compute_uv=False).min())
        ratio = sigma_min / self.sigma_0
        if ratio >= 1.0:
            return base
        return max(base, self.lambda_max * (1.0 - ratio * ratio) ** 2)


MAX_LIMIT_PASSES = 4
"""Most evaluations of eq. 17 per step when joint limits fade joints out."""


@dataclass(frozen=True)
class ControllerSettings:
    """Numerical settings of the controller.

    Attributes:
        damping_p: ``lambda_p`` of the position pseudo-inverse [m/s per unit input].
            Together with the activations it sets how fast a section fades in near
            its extreme of ``eps``, and it bounds ``eta`` near singularities.
        damping_o: ``lambda_o`` of the orientation pseudo-inverse.
        damping_null: ``lambda_N`` of the pseudo-inverse inside the null-space
            projector ``N_p = I - J_p^+ J_p``. Kept much smaller than ``damping_p`` so
            that ``N_p`` stays (nearly) a projector and the secondary task does not
            leak into the primary one; ``N_p`` is bounded for any ``lambda_N > 0``
            (its eigenvalues lie in [0, 1]).
        weights: Constants of ``W(eps)``.
        tertiary: The ``z*`` term of eq. 14; disabled (all gains 0) by default.
        joint_limits: Arm joint limits to respect, or None (default) to ignore them.
            Used only when the controller's ``compute`` is given ``q``.
        velocity_limits: Input velocity limits, or None (default) for none.
        singularity: Variable damping of the null-space projectors near singular
            configurations, or None (default): always ``damping_null``.
    """

    damping_p: float = 0.1
    damping_o: float = 0.1
    damping_null: float = 1e-3
    weights: WeightParams = field(default_factory=WeightParams)
    tertiary: TertiaryObjective = field(default_factory=TertiaryObjective)
    joint_limits: JointLimits | None = None
    velocity_limits: VelocityLimits | None = None
    singularity: SingularityDamping | None = None

    def __post_init__(self) -> None:
        for name in ("damping_p", "damping_o", "damping_null"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be finite and >= 0, got {value!r}")


class ControlOutput(NamedTuple):
    """Result of one controller evaluation (an immutable value).

    A named tuple rather than a frozen dataclass: it is built at every control step,
    and building a tuple is cheaper.

    Attributes:
        eta: Commanded inputs ``[v_x, omega, qdot_1 .. qdot_8]``, shape (10,).
        e_p: Position error ``x_rd - x_r``, world frame [m], shape (3,).
        e_r: Scalar part of the quaternion error (eq. 20), in [0, 1].
        e_v: Vector part of the quaternion error (eq. 20), end-effector frame, shape (3,).
        activation: Activations used (diagonal of ``W^{-1}``): ``s(eps)`` times the
            joint-limit factors, shape (10,).
        q_world_ee: Current orientation of the operating end, wxyz, shape (4,).
        p_world_ee: Position of the operating end the errors were computed at
            (``x_r`` of eq. 18), world frame [m], shape (3,).
        velocity_scale: Factor in (0, 1] ``eta`` was scaled by to meet the velocity
            limits (1: not limited).
        z_star: The tertiary objective ``z*`` used, shape (10,), or None if disabled.
    """

    eta: np.ndarray
    e_p: np.ndarray
    e_r: float
    e_v: np.ndarray
    activation: np.ndarray
    q_world_ee: np.ndarray
    p_world_ee: np.ndarray
    velocity_scale: float = 1.0
    z_star: np.ndarray | None = None
