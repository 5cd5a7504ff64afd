"""Any mobile manipulator from a robot description, on Pinocchio (eqs. 1-8 generalised).

The description (:class:`mmteleop.robot.description.RobotDescription`) names the URDF,
the base kind, the sections and the locked joints. :class:`RobotModel`

* loads the URDF; if the description names no base joints, puts virtual planar joints
  ``x, y, yaw`` (a composite of two prismatic joints and a revolute one, world frame,
  as the embedded robot's ``base_x, base_y, base_yaw``) in front of its root;
* locks every movable joint in no section at its home value
  (``pinocchio.buildReducedModel``);
* maps the frame Jacobian in ``qdot`` to the inputs ``eta``: the base's columns through
  the base map ``B(phi)`` (eq. 5's ``S(q_M)`` for ``skid-steer``/``differential``,
  ``[[c, -s, 0], [s, c, 0], [0, 0, 1]]`` for ``holonomic``), the section joints' columns
  copied. ``eta = [base inputs, section 1 joints, ..., section k joints]``.

The configuration ``q`` is Pinocchio's of the reduced model (a continuous joint has two
coordinates ``cos, sin``); :meth:`RobotModel.integrate` advances it.
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin

from mmteleop.exceptions import ParamsError
from mmteleop.model import EEKinematics, platform_step
from mmteleop.robot.description import RobotDescription

__all__ = ["RobotModel", "base_matrix"]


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

    Attributes:
        description: The description it was built from.
        model: The reduced Pinocchio model (locked joints removed).
        n_inputs: Number of inputs ``eta``.
        nq: Size of the configuration ``q``.
    """

    def __init__(self, description: RobotDescription) -> None:
        self.description = desc = description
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
        self.nq, self.nv = model.nq, model.nv
        # velocity indices of (x, y, yaw) and the q index of yaw
        if desc.base_kind == "fixed":
            self.base_v: tuple[int, ...] = ()
            self.yaw_q = -1
        elif desc.base_joints:
            ids = [model.getJointId(n) for n in desc.base_joints]
            self.base_v = tuple(model.joints[i].idx_v for i in ids)
            self.yaw_q = model.joints[ids[2]].idx_q
        else:
            self.base_v = (0, 1, 2)
            self.yaw_q = 2
        self.joint_ids = tuple(model.getJointId(n) for n in desc.joints)
        self.joint_v = np.array([model.joints[i].idx_v for i in self.joint_ids], dtype=np.intp)
        self.joint_nq = tuple(model.joints[i].nq for i in self.joint_ids)
        self._index_joints()
        self._q_home = self._home(q_home)

    def _index_joints(self) -> None:
        """Limits and index arrays of the section joints, built once (vectorised reads)."""
        model, desc = self.model, self.description
        lo, hi = [], []
        for i in self.joint_ids:
            j = model.joints[i]
            if j.nq == 2:
                lo.append(-math.inf)
                hi.append(math.inf)
            else:
                lo.append(float(model.lowerPositionLimit[j.idx_q]))
                hi.append(float(model.upperPositionLimit[j.idx_q]))
        self.joint_lower, self.joint_upper = np.array(lo), np.array(hi)
        self.joint_q = np.array([model.joints[i].idx_q if nq == 1 else -1
                                 for i, nq in zip(self.joint_ids, self.joint_nq)], dtype=np.intp)
        self.velocity_limits = np.array(desc.velocity_limits)
        # vectorised views of the joints: 1-coordinate joints (and their limits), and
        # continuous joints' (cos, sin) coordinates
        one = [k for k, nq in enumerate(self.joint_nq) if nq == 1]
        two = [k for k, nq in enumerate(self.joint_nq) if nq == 2]
        q_idx = [model.joints[i].idx_q for i in self.joint_ids]
        self._one, self._one_q = np.array(one, dtype=np.intp), np.array(
            [q_idx[k] for k in one], dtype=np.intp)
        self._two, self._two_q = np.array(two, dtype=np.intp), np.array(
            [q_idx[k] for k in two], dtype=np.intp)
        self._one_lo = np.array([model.lowerPositionLimit[i] for i in self._one_q])
        self._one_hi = np.array([model.upperPositionLimit[i] for i in self._one_q])
        self._base_q = (0, 1, 2)
        if desc.base_joints:
            self._base_q = tuple(model.joints[model.getJointId(n)].idx_q
                                 for n in desc.base_joints)  # type: ignore[assignment]

    def _home(self, q_full_home: np.ndarray) -> np.ndarray:
        q = pin.neutral(self.model)
        desc = self.description
        for name, value in desc.home:
            if self.model.existJointName(name) and name not in desc.base_joints:
                _set_joint(self.model, q, name, value)
        if self.yaw_q >= 0:
            self.set_base_pose(q, *desc.base_home)
        return q

    # ------------------------------------------------------------------ configuration

    def home_configuration(self) -> np.ndarray:
        """The home configuration ``q`` (a fresh copy), shape (nq,)."""
        return self._q_home.copy()

    def base_pose(self, q: np.ndarray) -> tuple[float, float, float]:
        """The base's ``(x, y, phi)`` [m, m, rad] (zeros for a fixed base)."""
        if self.yaw_q < 0:
            return 0.0, 0.0, 0.0
        ix, iy, iphi = self._base_q
        return float(q[ix]), float(q[iy]), float(q[iphi])

    def set_base_pose(self, q: np.ndarray, x: float, y: float, phi: float) -> None:
        """Write the base's pose into ``q`` (in place)."""
        ix, iy, iphi = self._base_q
        q[ix], q[iy], q[iphi] = x, y, phi

    def joint_positions(self, q: np.ndarray) -> np.ndarray:
        """The section joints' positions [rad or m] in input order, shape (n_inputs - n_base,)."""
        out = np.empty(len(self.joint_ids))
        out[self._one] = q[self._one_q]
        if self._two.size:
            out[self._two] = np.arctan2(q[self._two_q + 1], q[self._two_q])
        return out

    def with_joint_positions(self, q: np.ndarray, values: np.ndarray) -> np.ndarray:
        """A copy of ``q`` with the section joints set to ``values`` (input order)."""
        out = np.array(q, dtype=float)
        for name, value in zip(self.description.joints, values):
            _set_joint(self.model, out, name, float(value))
        return out

    # ------------------------------------------------------------------ kinematics

    def frame_jacobian(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pose ``T_world_ee`` (4, 4), frame Jacobian in ``qdot`` (6, nv) LOCAL_WORLD_ALIGNED."""
        model, data, frame = self.model, self.data, self.ee_frame_id
        pin.computeJointJacobians(model, data, q)
        T_world_ee = pin.updateFramePlacement(model, data, frame).homogeneous
        return T_world_ee, pin.getFrameJacobian(model, data, frame, pin.LOCAL_WORLD_ALIGNED)

    def map_inputs(self, J_q: np.ndarray, q: np.ndarray) -> np.ndarray:
        """A (6, nv) Jacobian in ``qdot`` mapped to the inputs, shape (6, n_inputs)."""
        out = np.empty((J_q.shape[0], self.n_inputs))
        if self.n_base:
            phi = float(q[self.yaw_q])
            out[:, :self.n_base] = J_q[:, list(self.base_v)] @ base_matrix(self.kind, phi, self.a)
        out[:, self.n_base:] = J_q[:, self.joint_v]
        return out

    def kinematics(self, q: np.ndarray) -> EEKinematics:
        """Pose and input-space Jacobians of the operating frame at ``q``."""
        T_world_ee, J_q = self.frame_jacobian(q)
        J = self.map_inputs(J_q, q)
        return EEKinematics(p_world_ee=T_world_ee[:3, 3].copy(),
                            R_world_ee=T_world_ee[:3, :3].copy(), J_p=J[:3], J_o=J[3:])

    def ee_pose(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Operating-frame position (3,) [m] and rotation (3, 3), world frame."""
        pin.framesForwardKinematics(self.model, self.data, q)
        oMf = self.data.oMf[self.ee_frame_id]
        return np.array(oMf.translation), np.array(oMf.rotation)

    # ------------------------------------------------------------------ integration

    def integrate(self, q: np.ndarray, eta: np.ndarray, dt: float) -> np.ndarray:
        """The configuration after applying ``eta`` for ``dt`` [s].

        The base with its heading at mid-step (:func:`mmteleop.model.platform_step` for
        skid-steer and differential; the same rule for holonomic), the joints by
        Pinocchio's ``integrate``, clipped to their position limits.

        Args:
            q: Configuration, shape (nq,).
            eta: Inputs, shape (n_inputs,).
            dt: Step [s].

        Returns:
            A fresh configuration, shape (nq,).
        """
        v = np.zeros(self.nv)
        v[self.joint_v] = eta[self.n_base:]
        out = pin.integrate(self.model, q, v * dt)
        self._clip(out)
        if self.n_base:
            x, y, phi = self.base_pose(q)
            if self.kind == "holonomic":
                v_x, v_y, omega = (float(e) for e in eta[:3])
                pose = platform_step(x, y, phi, v_x, omega, v_y, 0.0, dt)
            else:
                pose = platform_step(x, y, phi, float(eta[0]), float(eta[1]), 0.0, self.a, dt)
            self.set_base_pose(out, *pose)
        return out  # type: ignore[no-any-return]

    def _clip(self, q: np.ndarray) -> None:
        q[self._one_q] = np.minimum(np.maximum(q[self._one_q], self._one_lo), self._one_hi)
