"""Kinematic model of the mobile manipulator (eqs. 1-8) on Pinocchio.

The Pinocchio model (from the URDF) has 11 coordinates ``q = [x, y, phi, q_1 .. q_8]``
(eq. 2 and 3). The controller works with the 10 *inputs*
``eta = [v_x, omega, qdot_1 .. qdot_8]``: the platform's columns of the Jacobian are
mapped through ``S(q_M)`` of eq. 5, and the lateral slip ``v_y`` (eq. 4, ``A(q_M)`` of
eq. 6) is not an input but a disturbance the simulation may add.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin

from mmteleop.robot.joints import (
    ARM_INPUTS,
    ARM_JOINTS,
    BASE_JOINTS,
    EE_FRAME,
    N_INPUTS,
    N_Q,
    PLATFORM_INPUTS,
)
from mmteleop.robot.params import DEFAULT_URDF_PATH, RobotParams, default_params

__all__ = [
    "ARM_INPUTS",
    "N_INPUTS",
    "N_Q",
    "PLATFORM_INPUTS",
    "EEKinematics",
    "MobileManipulator",
    "compiled_map_inputs",
    "map_inputs",
    "platform_matrix_A",
    "platform_matrix_S",
    "platform_step",
]


def platform_matrix_S(phi: float, a: float) -> np.ndarray:
    """``S(q_M)`` of eq. 5: ``qdot_M = S v`` for ``v = [v_x, omega]``, shape (3, 2)."""
    c, s = np.cos(phi), np.sin(phi)
    return np.array([[c, -a * s], [s, a * c], [0.0, 1.0]])


def platform_matrix_A(phi: float) -> np.ndarray:
    """``A(q_M)`` of eq. 6: the direction of the lateral slip ``v_y``, shape (3,)."""
    return np.array([-np.sin(phi), np.cos(phi), 0.0])


# ----------------------------------------- plain-Python helpers (numba compiles them)


def platform_step(
    x: float, y: float, phi: float, v_x: float, omega: float, v_y: float, a: float, dt: float
) -> tuple[float, float, float]:
    """The platform pose after ``dt`` [s] of eq. 4, with the heading at mid-step.

    ``qdot_M = S(phi) [v_x, omega] + A(phi) v_y`` (eqs. 4-6) integrated with
    ``phi_mid = phi + omega dt / 2`` (second-order accurate for a constant ``omega``).

    Args:
        x, y, phi: Platform pose [m, m, rad].
        v_x, omega: Platform inputs [m/s, rad/s].
        v_y: Lateral slip [m/s].
        a: Offset ``a`` of eq. 5 [m].
        dt: Step [s].

    Returns:
        The new ``(x, y, phi)``.
    """
    phi_mid = phi + 0.5 * omega * dt
    c, s = math.cos(phi_mid), math.sin(phi_mid)
    return (
        x + (c * v_x - a * s * omega - s * v_y) * dt,
        y + (s * v_x + a * c * omega + c * v_y) * dt,
        phi + omega * dt,
    )


def map_inputs(J_q: np.ndarray, phi: float, a: float) -> np.ndarray:
    """A (6, 11) Jacobian in ``qdot`` mapped to the 10 inputs ``eta`` (``J T(q)``, eq. 5).

    Column ``v_x`` is ``cos(phi) J_x + sin(phi) J_y``, column ``omega`` is
    ``-a sin(phi) J_x + a cos(phi) J_y + J_phi``; the arm's columns are copied.
    Plain Python loops for numba (:func:`compiled_map_inputs`); the controller's
    kernel compiles it too.

    Args:
        J_q: Jacobian in ``qdot``, shape (6, 11).
        phi: Platform heading [rad].
        a: Offset ``a`` of eq. 5 [m].

    Returns:
        A fresh (6, 10) array.

    Raises:
        ValueError: ``J_q`` is not (6, 11).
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


@functools.cache
def compiled_map_inputs() -> Callable[[np.ndarray, float, float], np.ndarray]:
    """:func:`map_inputs` compiled by numba (on the first call of the process)."""
    from mmteleop import _jit  # numba: loaded only when a model is built

    return _jit.jit(map_inputs, _jit.A2(_jit.R2, _jit.F8, _jit.F8))  # type: ignore[no-any-return]


# ------------------------------------------------------------------------- model


@dataclass(frozen=True)
class EEKinematics:
    """Operating-end pose and Jacobians in input space at one configuration.

    Attributes:
        p_world_ee: Position of the operating end in the world frame [m], shape (3,).
        R_world_ee: Orientation of the operating end, rotation matrix, shape (3, 3).
        J_p: Position Jacobian ``d p_world_ee / d eta``, world frame, shape (3, 10),
            [m/s] per input.
        J_o: Angular Jacobian, world frame (``omega_world = J_o eta``), shape (3, 10),
            [rad/s] per input.
    """

    p_world_ee: np.ndarray
    R_world_ee: np.ndarray
    J_p: np.ndarray
    J_o: np.ndarray


class MobileManipulator:
    """The skid-steer platform plus 8-joint arm, loaded from a URDF into Pinocchio.

    Args:
        urdf_path: URDF of the robot; defaults to the embedded ``assets/mm_robot.urdf``.
        params: Robot parameters; only ``a`` (eq. 5) is used here. Defaults to the
            embedded ``assets/robot.toml``.
    """

    def __init__(
        self, urdf_path: str | Path | None = None, params: RobotParams | None = None
    ) -> None:
        self.urdf_path = Path(urdf_path) if urdf_path is not None else DEFAULT_URDF_PATH
        self.params = params if params is not None else default_params()
        self.model = pin.buildModelFromUrdf(str(self.urdf_path))
        self.data = self.model.createData()
        names = tuple(self.model.names[1:])
        expected = BASE_JOINTS + ARM_JOINTS
        if names != expected or self.model.nq != N_Q or self.model.nv != N_Q:
            raise ValueError(
                f"{self.urdf_path}: expected joints {expected} with nq = nv = {N_Q}, got {names}"
            )
        if not self.model.existFrame(EE_FRAME):
            raise ValueError(f"{self.urdf_path}: no frame named {EE_FRAME!r}")
        self.ee_frame_id = self.model.getFrameId(EE_FRAME)
        self.joint_names: tuple[str, ...] = names
        self._map_inputs = compiled_map_inputs()
        self.arm_lower = np.array(self.model.lowerPositionLimit[3:])
        self.arm_upper = np.array(self.model.upperPositionLimit[3:])

    @property
    def a(self) -> float:
        """Offset ``a`` of eq. 5 [m]."""
        return self.params.a

    def input_matrix(self, q: np.ndarray) -> np.ndarray:
        """``qdot = T(q) eta``: ``blockdiag(S(q_M), I_8)`` of eqs. 4-7, shape (11, 10)."""
        T = np.zeros((N_Q, N_INPUTS))
        T[:3, :2] = platform_matrix_S(q[2], self.a)
        T[3:, 2:] = np.eye(8)
        return T

    def frame_jacobian(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pinocchio's pose and Jacobian of the operating end, in ``qdot`` (not inputs).

        Args:
            q: Configuration ``[x, y, phi, q_1 .. q_8]``, float64, shape (11,).

        Returns:
            ``T_world_ee`` (4, 4), homogeneous, and the frame Jacobian ``J_q`` (6, 11),
            ``LOCAL_WORLD_ALIGNED`` (linear rows first, then angular): both fresh.
        """
        model, data, frame = self.model, self.data, self.ee_frame_id
        pin.computeJointJacobians(model, data, q)
        T_world_ee = pin.updateFramePlacement(model, data, frame).homogeneous  # a copy
        return T_world_ee, pin.getFrameJacobian(model, data, frame, pin.LOCAL_WORLD_ALIGNED)

    def kinematics(self, q: np.ndarray) -> EEKinematics:
        """Pose and input-space Jacobians of the operating end.

        Pinocchio's joint Jacobians and frame placement, then the compiled
        :func:`map_inputs` (``J T(q)`` of eqs. 4-7 without the zeros). The arrays are
        fresh: views of two new arrays that no later call changes.

        Args:
            q: Configuration ``[x, y, phi, q_1 .. q_8]``, float64, shape (11,).
        """
        T_world_ee, J_q = self.frame_jacobian(q)
        # the platform's generalised velocities (xdot, ydot, phidot) through S (eq. 5)
        J = self._map_inputs(J_q, float(q[2]), self.a)
        return EEKinematics(
            p_world_ee=T_world_ee[:3, 3], R_world_ee=T_world_ee[:3, :3], J_p=J[:3], J_o=J[3:]
        )

    def ee_pose(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Operating-end position (3,) [m] and rotation matrix (3, 3) in the world frame."""
        pin.framesForwardKinematics(self.model, self.data, q)
        oMf = self.data.oMf[self.ee_frame_id]
        return np.array(oMf.translation), np.array(oMf.rotation)

    def integrate(self, q: np.ndarray, eta: np.ndarray, v_y: float, dt: float) -> np.ndarray:
        """Configuration after applying ``eta`` and slip ``v_y`` for ``dt`` seconds (eq. 4).

        The platform by :func:`platform_step` (heading at mid-step); the arm integrates
        ``qdot`` directly.

        Args:
            q: Configuration, shape (11,).
            eta: Inputs ``[v_x, omega, qdot_1 .. qdot_8]``, shape (10,).
            v_y: Lateral slip velocity [m/s].
            dt: Time step [s].

        Returns:
            The new configuration, shape (11,).
        """
        v_x, omega = eta[:2].tolist()  # the platform in plain floats, as numpy would
        x, y, phi = q[:3].tolist()
        out = q.copy()
        out[:3] = platform_step(x, y, phi, v_x, omega, v_y, self.a, dt)
        out[3:] += eta[2:] * dt
        return out
