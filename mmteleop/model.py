"""The kinematic model of any mobile manipulator, on Pinocchio (eqs. 1-8, generalised).

One model for every robot: the embedded one of the paper (``assets/robots/embedded.toml``,
Table 1) as well as TIAGo, PR2 or any description (:mod:`mmteleop.robot.description`,
docs/robots.md). :class:`RobotModel`

* loads the URDF; if the description names no base joints, puts virtual planar joints
  ``x, y, yaw`` (a composite of two prismatic joints and a revolute one, world frame,
  as the embedded robot's ``base_x, base_y, base_yaw``) in front of its root;
* locks every movable joint in no section at its home value
  (``pinocchio.buildReducedModel``);
* maps the frame Jacobian in ``qdot`` to the inputs ``eta``: the base's columns through
  the base map ``B(phi)`` (eq. 5's ``S(q_M)`` for ``skid-steer``/``differential``,
  ``[[c, -s, 0], [s, c, 0], [0, 0, 1]]`` for ``holonomic``), the section joints' columns
  copied. ``eta = [base inputs, section 1 joints, ..., section k joints]``.

For the embedded robot ``q = [x, y, phi, q_1 .. q_8]`` (11, eqs. 2-3) and
``eta = [v_x, omega, qdot_1 .. qdot_8]`` (10, eq. 5); the lateral slip ``v_y`` (eq. 4,
``A(q_M)`` of eq. 6) is not an input but a disturbance the simulation may add. In
general ``q`` is Pinocchio's configuration of the reduced model (a continuous joint has
two coordinates ``cos, sin``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin

from mmteleop.exceptions import ParamsError
from mmteleop.robot.description import RobotDescription
from mmteleop.robot.joints import ARM_INPUTS, N_INPUTS, N_Q, PLATFORM_INPUTS
from mmteleop.robot.params import RobotParams
from mmteleop.robot.shipped import embedded_description

__all__ = [
    "ARM_INPUTS",
    "BASE_CODES",
    "N_INPUTS",
    "N_Q",
    "PLATFORM_INPUTS",
    "EEKinematics",
    "MobileManipulator",
    "RobotModel",
    "base_matrix",
    "platform_matrix_A",
    "platform_matrix_S",
    "platform_step",
]

BASE_CODES = {"fixed": 0, "skid-steer": 1, "differential": 1, "holonomic": 2}
"""The base kinds as the compiled kernels know them (0 fixed, 1 ``v_x, omega``, 2 holonomic)."""


def platform_matrix_S(phi: float, a: float) -> np.ndarray:
    """``S(q_M)`` of eq. 5: ``qdot_M = S v`` for ``v = [v_x, omega]``, shape (3, 2)."""
    c, s = np.cos(phi), np.sin(phi)
    return np.array([[c, -a * s], [s, a * c], [0.0, 1.0]])


def platform_matrix_A(phi: float) -> np.ndarray:
    """``A(q_M)`` of eq. 6: the direction of the lateral slip ``v_y``, shape (3,)."""
    return np.array([-np.sin(phi), np.cos(phi), 0.0])


def base_matrix(kind: str, phi: float, a: float) -> np.ndarray:
    """``B(phi)``: ``(xdot, ydot, phidot) = B u`` for the base inputs ``u``, shape (3, n_b).

    ``skid-steer``/``differential``: eq. 5's ``S(q_M)`` (``u = [v_x, omega]``, ``a = 0``
    for differential); ``holonomic``: ``u = [v_x, v_y, omega]`` in the base frame;
    ``fixed``: shape (3, 0).
    """
    c, s = math.cos(phi), math.sin(phi)
    if kind in ("skid-steer", "differential"):
        return np.array([[c, -a * s], [s, a * c], [0.0, 1.0]])
    if kind == "holonomic":
        return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return np.zeros((3, 0))


def platform_step(
    x: float, y: float, phi: float, v_x: float, omega: float, v_y: float, a: float, dt: float
) -> tuple[float, float, float]:
    """The platform pose after ``dt`` [s] of eq. 4, with the heading at mid-step.

    ``qdot_M = S(phi) [v_x, omega] + A(phi) v_y`` (eqs. 4-6) integrated with
    ``phi_mid = phi + omega dt / 2`` (second-order accurate for a constant ``omega``).
    Plain Python that numba compiles as it is (:mod:`mmteleop.control._advance`).

    Args:
        x, y, phi: Platform pose [m, m, rad].
        v_x, omega: Platform inputs [m/s, rad/s].
        v_y: Lateral velocity [m/s]: slip, or a holonomic base's input.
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


@dataclass(frozen=True)
class EEKinematics:
    """Operating-end pose and Jacobians in input space at one configuration.

    Attributes:
        p_world_ee: Position of the operating end in the world frame [m], shape (3,).
        R_world_ee: Orientation of the operating end, rotation matrix, shape (3, 3).
        J_p: Position Jacobian ``d p_world_ee / d eta``, world frame, shape (3, n),
            [m/s] per input.
        J_o: Angular Jacobian, world frame (``omega_world = J_o eta``), shape (3, n),
            [rad/s] per input.
    """

    p_world_ee: np.ndarray
    R_world_ee: np.ndarray
    J_p: np.ndarray
    J_o: np.ndarray


def _set_joint(model: pin.Model, q: np.ndarray, name: str, value: float) -> None:
    joint = model.joints[model.getJointId(name)]
    if joint.nq == 2:  # continuous (unbounded revolute): cos, sin
        q[joint.idx_q], q[joint.idx_q + 1] = math.cos(value), math.sin(value)
    else:
        q[joint.idx_q] = value


def _load(desc: RobotDescription) -> pin.Model:
    path = str(desc.urdf_path)
    try:
        if desc.base_kind == "fixed" or desc.base_joints:
            return pin.buildModelFromUrdf(path)
        root = pin.JointModelComposite(3)
        root.addJoint(pin.JointModelPX())
        root.addJoint(pin.JointModelPY())
        root.addJoint(pin.JointModelRZ())
        return pin.buildModelFromUrdf(path, root)
    except (RuntimeError, ValueError) as exc:
        text = " ".join(str(exc).split())
        raise ParamsError(f"{path}: Pinocchio cannot load it: {text}") from None


class RobotModel:
    """A mobile manipulator of ``k`` sections from its description.

    Args:
        description: The robot; default: the embedded robot.

    Attributes:
        description: The description it was built from.
        model: The reduced Pinocchio model (locked joints removed).
        n_base: Number of base inputs (2 for ``v_x, omega``, 3 holonomic, 0 fixed).
        n_inputs: Number of inputs ``eta``.
        n_joints: Number of section joints (``n_inputs - n_base``).
        nq, nv: Sizes of Pinocchio's configuration and velocity.
        joint_lower, joint_upper: Position limits of the section joints in input order
            [rad or m], shape (n_joints,); infinite for continuous joints.
        velocity_limits: Velocity limit of every input, shape (n_inputs,).
    """

    def __init__(self, description: RobotDescription | None = None) -> None:
        self.description = desc = description or embedded_description()
        full = _load(desc)
        q_home = pin.neutral(full)
        for name, value in desc.home:
            if full.existJointName(name):
                _set_joint(full, q_home, name, value)
        locked = [full.getJointId(n) for n in desc.locked if full.existJointName(n)]
        self.model = pin.buildReducedModel(full, locked, q_home) if locked else full
        self.data = self.model.createData()
        model = self.model
        if not model.existFrame(desc.frame):
            raise ParamsError(f"{desc.urdf_path}: no frame {desc.frame!r} after loading")
        self.ee_frame_id = model.getFrameId(desc.frame)
        self.kind, self.a = desc.base_kind, desc.a
        self.n_base = len(desc.base_inputs)
        self.n_inputs = len(desc.input_names)
        self.n_joints = self.n_inputs - self.n_base
        self.nq, self.nv = model.nq, model.nv
        self.joint_names: tuple[str, ...] = tuple(model.names[1:])
        """Pinocchio's joint names of the reduced model (base joints first if the URDF has them)."""
        # velocity indices of (x, y, yaw) and the q indices of the base's pose
        if desc.base_kind == "fixed":
            self.base_v: tuple[int, ...] = ()
            self.base_q: tuple[int, ...] = ()
        elif desc.base_joints:
            ids = [model.getJointId(n) for n in desc.base_joints]
            self.base_v = tuple(model.joints[i].idx_v for i in ids)
            self.base_q = tuple(model.joints[i].idx_q for i in ids)
        else:
            self.base_v = self.base_q = (0, 1, 2)
        self.yaw_q = self.base_q[2] if self.base_q else -1
        self.joint_ids = tuple(model.getJointId(n) for n in desc.joints)
        self.joint_v = np.array([model.joints[i].idx_v for i in self.joint_ids], dtype=np.intp)
        self.joint_nq = tuple(model.joints[i].nq for i in self.joint_ids)
        self.joint_q = np.array([model.joints[i].idx_q for i in self.joint_ids], dtype=np.intp)
        """The first ``q`` index of each section joint (of ``cos`` for a continuous one)."""
        lo, hi = [], []
        for i, nq in zip(self.joint_ids, self.joint_nq):
            j = model.joints[i]
            bounded = nq == 1
            lo.append(float(model.lowerPositionLimit[j.idx_q]) if bounded else -math.inf)
            hi.append(float(model.upperPositionLimit[j.idx_q]) if bounded else math.inf)
        self.joint_lower, self.joint_upper = np.array(lo), np.array(hi)
        self.velocity_limits = np.array(desc.velocity_limits)
        self._one = np.array([k for k, nq in enumerate(self.joint_nq) if nq == 1], dtype=np.intp)
        self._two = np.array([k for k, nq in enumerate(self.joint_nq) if nq == 2], dtype=np.intp)
        self._q_home = self._home()

    @property
    def name(self) -> str:
        """The robot's name (``"embedded"``, ``"tiago"``, ...)."""
        return self.description.name

    @property
    def urdf_path(self) -> Path:
        """The URDF file."""
        return self.description.urdf_path

    def _home(self) -> np.ndarray:
        q = pin.neutral(self.model)
        desc = self.description
        for name, value in desc.home:
            if self.model.existJointName(name) and name not in desc.base_joints:
                _set_joint(self.model, q, name, value)
        if self.base_q:
            self.set_base_pose(q, *desc.base_home)
        return q

    # ------------------------------------------------------------------ configuration

    def home_configuration(self) -> np.ndarray:
        """The home configuration ``q`` (a fresh copy), shape (nq,)."""
        return self._q_home.copy()

    def base_pose(self, q: np.ndarray) -> tuple[float, float, float]:
        """The base's ``(x, y, phi)`` [m, m, rad] (zeros for a fixed base)."""
        if not self.base_q:
            return 0.0, 0.0, 0.0
        ix, iy, iphi = self.base_q
        return float(q[ix]), float(q[iy]), float(q[iphi])

    def set_base_pose(self, q: np.ndarray, x: float, y: float, phi: float) -> None:
        """Write the base's pose into ``q`` (in place; nothing for a fixed base)."""
        if self.base_q:
            ix, iy, iphi = self.base_q
            q[ix], q[iy], q[iphi] = x, y, phi

    def joint_positions(self, q: np.ndarray) -> np.ndarray:
        """The section joints' positions [rad or m] in input order, shape (n_joints,)."""
        out = np.empty(self.n_joints)
        out[self._one] = q[self.joint_q[self._one]]
        if self._two.size:
            iq = self.joint_q[self._two]
            out[self._two] = np.arctan2(q[iq + 1], q[iq])
        return out

    def with_joint_positions(self, q: np.ndarray, values: np.ndarray) -> np.ndarray:
        """A copy of ``q`` with the section joints set to ``values`` (input order)."""
        out = np.array(q, dtype=float)
        for name, value in zip(self.description.joints, values):
            _set_joint(self.model, out, name, float(value))
        return out

    def displaced(self, q: np.ndarray, joint: int, step: float) -> np.ndarray:
        """A copy of ``q`` with section joint ``joint`` (input order) moved by ``step``.

        ``q[i] + step`` for a one-coordinate joint (the bits of a plain addition), a
        rotation of ``(cos, sin)`` for a continuous one.
        """
        out = np.array(q, dtype=float)
        iq = int(self.joint_q[joint])
        if self.joint_nq[joint] == 1:
            out[iq] += step
        else:
            angle = math.atan2(out[iq + 1], out[iq]) + step
            out[iq], out[iq + 1] = math.cos(angle), math.sin(angle)
        return out

    # ------------------------------------------------------------------ kinematics

    def frame_jacobian(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pinocchio's pose and Jacobian of the operating frame, in ``qdot`` (not inputs).

        Args:
            q: Configuration, float64, shape (nq,).

        Returns:
            ``T_world_ee`` (4, 4), homogeneous, and the frame Jacobian ``J_q`` (6, nv),
            ``LOCAL_WORLD_ALIGNED`` (linear rows first, then angular): both fresh.
        """
        model, data, frame = self.model, self.data, self.ee_frame_id
        pin.computeJointJacobians(model, data, q)
        T_world_ee = pin.updateFramePlacement(model, data, frame).homogeneous  # a copy
        return T_world_ee, pin.getFrameJacobian(model, data, frame, pin.LOCAL_WORLD_ALIGNED)

    def map_inputs(self, J_q: np.ndarray, q: np.ndarray) -> np.ndarray:
        """A (6, nv) Jacobian in ``qdot`` mapped to the inputs ``J B``, shape (6, n_inputs).

        The operations of the compiled kernel's mapping, column by column (the same
        bits): for ``v_x, omega`` (eq. 5) column ``v_x`` is ``c J_x + s J_y`` and column
        ``omega`` is ``(-a s) J_x + (a c) J_y + J_phi``; holonomic ``v_y`` is
        ``-s J_x + c J_y``; the joints' columns are copied.
        """
        J_q = np.asarray(J_q, dtype=float)
        out = np.empty((J_q.shape[0], self.n_inputs))
        if self.n_base:
            phi = float(q[self.yaw_q])
            c, sn, a = math.cos(phi), math.sin(phi), self.a
            ix, iy, ip = self.base_v
            jx, jy, jp = J_q[:, ix], J_q[:, iy], J_q[:, ip]
            out[:, 0] = c * jx + sn * jy
            if self.n_base == 2:
                out[:, 1] = (-a * sn) * jx + (a * c) * jy + jp
            else:
                out[:, 1] = -sn * jx + c * jy
                out[:, 2] = jp
        out[:, self.n_base:] = J_q[:, self.joint_v]
        return out

    def kinematics(self, q: np.ndarray) -> EEKinematics:
        """Pose and input-space Jacobians of the operating frame at ``q`` (fresh arrays)."""
        q = np.asarray(q, dtype=float)
        T_world_ee, J_q = self.frame_jacobian(q)
        J = self.map_inputs(J_q, q)
        return EEKinematics(p_world_ee=T_world_ee[:3, 3], R_world_ee=T_world_ee[:3, :3],
                            J_p=J[:3], J_o=J[3:])

    def ee_pose(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Operating-frame position (3,) [m] and rotation matrix (3, 3), world frame."""
        pin.framesForwardKinematics(self.model, self.data, q)
        oMf = self.data.oMf[self.ee_frame_id]
        return np.array(oMf.translation), np.array(oMf.rotation)

    # ------------------------------------------------------------------ integration

    def integrate(
        self, q: np.ndarray, eta: np.ndarray, dt: float, v_y: float = 0.0
    ) -> np.ndarray:
        """The configuration after applying ``eta`` (and slip ``v_y``) for ``dt`` [s].

        The base with its heading at mid-step (:func:`platform_step`; a holonomic base's
        ``v_y`` input plus the slip), the joints by Pinocchio's ``integrate``, without a
        joint-limit clip (the simulation's compiled step, :mod:`mmteleop.control._advance`,
        clips).

        Args:
            q: Configuration, shape (nq,).
            eta: Inputs, shape (n_inputs,).
            dt: Step [s].
            v_y: Lateral slip [m/s] (eq. 4).

        Returns:
            A fresh configuration, shape (nq,).
        """
        eta = np.asarray(eta, dtype=float)
        v = np.zeros(self.nv)
        v[self.joint_v] = eta[self.n_base:]
        out = np.array(pin.integrate(self.model, q, v * dt))
        if self.n_base:
            x, y, phi = self.base_pose(q)
            if self.n_base == 3:
                v_x, v_lat, omega = (float(e) for e in eta[:3])
                pose = platform_step(x, y, phi, v_x, omega, v_lat + v_y, 0.0, dt)
            else:
                pose = platform_step(x, y, phi, float(eta[0]), float(eta[1]), v_y, self.a, dt)
            self.set_base_pose(out, *pose)
        return out


class MobileManipulator(RobotModel):
    """The embedded robot (the paper's Table 1): :class:`RobotModel` of its description.

    Args:
        urdf_path: URDF of the robot; defaults to the embedded ``assets/mm_robot.urdf``.
        params: Robot parameters; only ``a`` (eq. 5) is used here. Defaults to
            ``assets/robots/embedded.toml``'s.
    """

    def __init__(
        self, urdf_path: str | Path | None = None, params: RobotParams | None = None
    ) -> None:
        super().__init__(embedded_description(urdf_path, params))
        if self.nq != N_Q or self.n_inputs != N_INPUTS:
            raise ValueError(f"{self.urdf_path}: expected nq = {N_Q} and {N_INPUTS} inputs")
