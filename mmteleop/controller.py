"""The weighted closed-loop inverse kinematics of eq. 17 (a two-level task priority).

Primary task: the operating end's position (eq. 18). Secondary task, in the primary's
null space: its orientation from the quaternion error (eqs. 19-21). Every
pseudo-inverse is weighted by ``W(eps)`` (eqs. 15-16) through the activations of
:mod:`mmteleop.weighting`:

``eta = J_p^+ xdot_p + (I - J_p^+ J_p) Jt_o^+ (xdot_h - J_o J_p^+ xdot_p)``  (eq. 17)

with ``xdot_p = K_p e_p`` (eq. 18), ``xdot_h = K_o e_v`` (eq. 19) and
``Jt_o = J_o (I - J_p^+ J_p)`` (eq. 14, read as the definition of ``Jt_o``, not of its
pseudo-inverse: a typo in the paper).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from mmteleop.model import N_INPUTS, EEKinematics
from mmteleop.pseudoinverse import weighted_pinv
from mmteleop.quaternion import orientation_error, quat_from_matrix
from mmteleop.weighting import WeightParams, activations, clamp_eps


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
    """

    damping_p: float = 0.1
    damping_o: float = 0.1
    damping_null: float = 1e-3
    weights: WeightParams = field(default_factory=WeightParams)

    def __post_init__(self) -> None:
        for name in ("damping_p", "damping_o", "damping_null"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be finite and >= 0, got {value!r}")


@dataclass(frozen=True)
class ControlOutput:
    """Result of one controller evaluation.

    Attributes:
        eta: Commanded inputs ``[v_x, omega, qdot_1 .. qdot_8]``, shape (10,).
        e_p: Position error ``x_rd - x_r``, world frame [m], shape (3,).
        e_r: Scalar part of the quaternion error (eq. 20), in [0, 1].
        e_v: Vector part of the quaternion error (eq. 20), end-effector frame, shape (3,).
        activation: Activations ``s(eps)`` used (diagonal of ``W^{-1}``), shape (10,).
        q_world_ee: Current orientation of the operating end, wxyz, shape (4,).
    """

    eta: np.ndarray
    e_p: np.ndarray
    e_r: float
    e_v: np.ndarray
    activation: np.ndarray
    q_world_ee: np.ndarray


class WeightedController:
    """The weighted two-level CLIK controller of eq. 17.

    Args:
        gains: ``K_p``, ``K_o`` of eqs. 18-19.
        settings: Damping and weight constants.
    """

    def __init__(
        self, gains: Gains | None = None, settings: ControllerSettings | None = None
    ) -> None:
        self.gains = gains or Gains()
        self.settings = settings or ControllerSettings()

    def compute(
        self,
        kin: EEKinematics,
        p_world_target: np.ndarray,
        q_world_target: np.ndarray,
        eps: float,
    ) -> ControlOutput:
        """Inputs ``eta`` that drive the operating end to the target (eq. 17).

        Args:
            kin: Pose and Jacobians at the current configuration.
            p_world_target: Desired position ``x_rd`` [m], shape (3,).
            q_world_target: Desired orientation, unit quaternion wxyz, shape (4,).
            eps: Weighting variable in [0, 1] (clamped).

        Returns:
            The commanded inputs and the errors they were computed from.
        """
        s = activations(clamp_eps(eps), self.settings.weights)
        q_world_ee = quat_from_matrix(kin.R_world_ee)
        e_p = np.asarray(p_world_target, dtype=float) - kin.p_world_ee
        e_r, e_v = orientation_error(q_world_ee, q_world_target)
        eta = self.solve(kin, e_p, e_v, s)
        return ControlOutput(
            eta=eta, e_p=e_p, e_r=e_r, e_v=e_v, activation=s, q_world_ee=q_world_ee
        )

    def solve(
        self, kin: EEKinematics, e_p: np.ndarray, e_v: np.ndarray, s: np.ndarray
    ) -> np.ndarray:
        """Eq. 17 for given errors and activations.

        ``e_v`` is in the operating end's frame (eq. 20), so the angular Jacobian is
        rotated into that frame: ``J_o^ee = R_world_ee^T J_o^world``.

        Returns:
            ``eta``, shape (10,).
        """
        xdot_p = self.gains.kp * e_p  # eq. 18
        xdot_h = self.gains.ko * e_v  # eq. 19
        J_p = kin.J_p
        J_o = kin.R_world_ee.T @ kin.J_o
        settings = self.settings
        eta_p = weighted_pinv(J_p, s, settings.damping_p) @ xdot_p  # eq. 15
        N_p = np.eye(N_INPUTS) - weighted_pinv(J_p, s, settings.damping_null) @ J_p
        Jt_o = J_o @ N_p  # eq. 14
        Jt_o_pinv = weighted_pinv(Jt_o, s, settings.damping_o)  # eq. 16
        return eta_p + N_p @ (Jt_o_pinv @ (xdot_h - J_o @ eta_p))  # eq. 17
