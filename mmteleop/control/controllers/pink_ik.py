"""Pink's QP differential inverse kinematics on the tasks of eq. 17 (``[bench]`` extra).

Not a prioritised CLIK: one least-squares QP over Pinocchio's configuration velocity
``qdot`` (the embedded robot's ``[xdot, ydot, phidot, qdot_1 .. qdot_8]``; any robot's,
:class:`~mmteleop.model.RobotModel`), with

* a frame task on the operating end (position cost 1, orientation cost
  ``orientation_cost``), its horizon chosen so that the solution makes
  ``J qdot = K_p e`` as eq. 18 does;
* a posture task on the section joints (cost ``posture_cost``) towards the first
  configuration it is given (``posture_arm``), none on the base;
* ``W(eps)`` as a cost where it applies: a damping task with per-input cost
  ``damping / sqrt(s_i(eps))`` (``s`` the activations of :mod:`mmteleop.weighting`),
  i.e. ``lambda^2 qdot^T W qdot``; a section with ``s_i = 0`` (an infinite weight) is
  held still by an equality constraint instead (a cost cannot be infinite);
* a skid-steer or differential base's no-slip constraint
  ``-sin(phi) xdot + cos(phi) ydot - a phidot = 0`` (eq. 5: it cannot move sideways)
  and pink's configuration limits.

``eta`` is read back through the base map (eq. 5's ``S(q_M)``):
``v_x = cos(phi) xdot + sin(phi) ydot``, ``omega = phidot`` (a holonomic base's
``v_y = -sin(phi) xdot + cos(phi) ydot``), the joints' velocities copied.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from mmteleop.control.reference import ReferenceController
from mmteleop.control.settings import ControllerSettings, ControlOutput, Gains
from mmteleop.exceptions import MmteleopError
from mmteleop.model import EEKinematics, RobotModel
from mmteleop.quaternion import orientation_error_parts, quat_from_matrix
from mmteleop.weighting import clamp_eps

__all__ = ["ExtraMissingError", "PinkController", "pink_available"]

PINK_EXTRA_HINT = 'pip install -e ".[bench]"'
"""How to install pink and a QP solver."""
_SOLVERS = ("daqp", "proxqp", "quadprog", "osqp")
_MIN_ACTIVATION = 1e-4
"""Activations below this (but above 0) are costed as this, so that costs stay finite."""


class ExtraMissingError(MmteleopError):
    """An optional extra this needs is not installed."""


def _import_pink() -> tuple[Any, str]:
    """``(pink, solver name)``, or :class:`ExtraMissingError` in one line."""
    try:
        import pink
        import qpsolvers
    except ImportError as exc:
        raise ExtraMissingError(
            f"the pink controller needs pink ({exc.name} is missing): {PINK_EXTRA_HINT}"
        ) from None
    solver = next((s for s in _SOLVERS if s in qpsolvers.available_solvers), None)
    if solver is None:
        raise ExtraMissingError(f"the pink controller needs a QP solver: {PINK_EXTRA_HINT}")
    return pink, solver


def pink_available() -> bool:
    """Whether :class:`PinkController` can be built (pink and a QP solver installed)."""
    try:
        _import_pink()
    except ExtraMissingError:
        return False
    return True


def _equality_limit(pink: Any) -> Any:
    """A pink limit class holding ``G qdot = 0`` as two inequalities."""

    class EqualityLimit(pink.limits.Limit):  # type: ignore[misc]
        """``rows(configuration) @ qdot = 0``: ``G dq <= 0`` and ``-G dq <= 0``."""

        def __init__(self, rows: Any) -> None:
            self.rows = rows

        def compute_qp_inequalities(self, configuration: Any, dt: float) -> Any:
            G = self.rows(configuration.q)
            if G.shape[0] == 0:
                return None
            return np.vstack([G, -G]), np.zeros(2 * G.shape[0])

    return EqualityLimit


class PinkController(ReferenceController):
    """Pink's ``solve_ik`` on the frame and posture tasks, weighted by ``W(eps)``.

    Args:
        gains: ``K_p`` of eq. 18 (used for both position and orientation: pink's frame
            task has one gain).
        settings: The weights of ``W(eps)`` (``settings.weights``) and velocity limits
            (``eta`` scaled down as the other controllers do); dampings unused.
        model: The robot model (its Pinocchio model; required).
        damping: ``lambda`` of the damping task (cost ``lambda / sqrt(s_i)``).
        orientation_cost: Cost of the orientation error relative to the position's.
        posture_cost: Cost of the arm's posture task.
        posture_arm: The section joints the posture task pulls towards, in input
            order [rad or m]; None: those of the first configuration :meth:`compute`
            is given.

    Raises:
        ExtraMissingError: pink or a QP solver is not installed.
    """

    def __init__(
        self,
        gains: Gains | None = None,
        settings: ControllerSettings | None = None,
        model: RobotModel | None = None,
        *,
        damping: float = 0.01,
        orientation_cost: float = 0.1,
        posture_cost: float = 1e-4,
        posture_arm: np.ndarray | None = None,
    ) -> None:
        super().__init__(gains, settings, model)
        self._pink, self._solver = _import_pink()
        self.damping = float(damping)
        self.orientation_cost = float(orientation_cost)
        self.posture_cost = float(posture_cost)
        self.posture_arm = None if posture_arm is None else np.array(posture_arm, dtype=float)
        self._built: tuple[RobotModel, Any] | None = None

    def _setup(self, model: RobotModel) -> Any:
        """Pink's configuration, tasks and limits for ``model``, built once."""
        if self._built is not None and self._built[0] is model:
            return self._built[1]
        pink = self._pink
        from pink.tasks import DampingTask, FrameTask, PostureTask

        pm = model.model
        frame = FrameTask(model.description.frame, position_cost=1.0,
                          orientation_cost=self.orientation_cost, gain=1.0)
        posture_cost = np.zeros(pm.nv)
        posture_cost[model.joint_v] = self.posture_cost
        posture = PostureTask(cost=posture_cost)  # type: ignore[arg-type]
        damping = DampingTask(cost=self.damping)
        equality = _equality_limit(pink)
        a, wheeled = model.a, model.n_base == 2
        frozen: list[np.ndarray] = []

        def rows(q: np.ndarray) -> np.ndarray:
            no_slip = np.zeros((1 if wheeled else 0, pm.nv))
            if wheeled:
                phi = float(q[model.yaw_q])
                no_slip[0, list(model.base_v)] = (-np.sin(phi), np.cos(phi), -a)
            return np.vstack([no_slip, *frozen]) if frozen else no_slip

        limits = [equality(rows), pink.limits.ConfigurationLimit(pm)]
        config = pink.Configuration(pm, pm.createData(), model.home_configuration())
        setup = (config, frame, posture, damping, frozen, limits)
        self._built = (model, setup)
        return setup

    def compute(
        self,
        q: np.ndarray | None,
        p_world_target: np.ndarray,
        quat_world_target: np.ndarray,
        eps: float,
        *,
        kin: EEKinematics | None = None,
    ) -> ControlOutput:
        """Inputs ``eta`` from one pink QP towards the target (see the module docstring).

        Args:
            q: Configuration, shape (nq,); required.
            p_world_target: Desired position [m], shape (3,).
            quat_world_target: Desired orientation, unit quaternion wxyz, shape (4,).
            eps: Weighting variable in [0, 1] (clamped).
            kin: Pose and Jacobians at ``q``; evaluated with the model if None.

        Returns:
            The commanded inputs and the errors of eqs. 18-20 at ``q``.

        Raises:
            ValueError: ``q`` or the controller's model is missing.
        """
        import pinocchio as pin

        if q is None or self.model is None:
            raise ValueError("the pink controller needs q and its model")
        eps = clamp_eps(eps)
        q = np.asarray(q, dtype=float)
        if kin is None:
            kin = self.model.kinematics(q)
        model = self.model
        config, frame, posture, damping, frozen, limits = self._setup(model)
        if self.posture_arm is None:
            self.posture_arm = model.joint_positions(q)
        posture.set_target(model.with_joint_positions(q, self.posture_arm))
        s = self.activations(eps)
        s_q = self._per_velocity(s)
        frozen.clear()
        eye = np.eye(model.nv)
        if np.any(s_q == 0.0):
            frozen.append(eye[s_q == 0.0])
        damping.cost = self.damping / np.sqrt(np.maximum(s_q, _MIN_ACTIVATION))
        w, x, y, z = (float(v) for v in quat_world_target)
        frame.set_target(pin.SE3(pin.Quaternion(w, x, y, z).toRotationMatrix(),
                                 np.asarray(p_world_target, dtype=float).copy()))
        config.update(q)
        kp = self.gains.kp
        horizon = 1.0 / kp if kp > 0.0 else 1.0
        frame.gain = 1.0 if kp > 0.0 else 0.0
        v = self._pink.solve_ik(config, [frame, posture, damping], horizon,
                                solver=self._solver, damping=1e-9, limits=limits,
                                safety_break=False)
        eta = self._inputs(q, v)
        eta[s == 0.0] = 0.0  # the equality constraints hold to the solver's tolerance
        return self._output(kin, p_world_target, quat_world_target, eta, s)

    def _per_velocity(self, s: np.ndarray) -> np.ndarray:
        """The activations per velocity coordinate of Pinocchio's ``v`` (base, joints)."""
        model = self.model
        assert model is not None
        s_q = np.ones(model.nv)
        nb = model.n_base
        if nb:  # the base is one section: its x, y, yaw share one activation
            s_q[list(model.base_v)] = s[0]
        s_q[model.joint_v] = s[nb:]
        return s_q

    def _inputs(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """``eta`` from the QP's ``v`` through the base map (eq. 5), joints copied."""
        model = self.model
        assert model is not None
        nb = model.n_base
        eta = np.empty(model.n_inputs)
        if nb:
            phi = float(q[model.yaw_q])
            ix, iy, ip = model.base_v
            c, sn = np.cos(phi), np.sin(phi)
            eta[0] = c * v[ix] + sn * v[iy]
            if nb == 3:
                eta[1] = -sn * v[ix] + c * v[iy]
            eta[nb - 1] = v[ip]
        eta[nb:] = v[model.joint_v]
        return eta

    def _output(self, kin: EEKinematics, p_world_target: np.ndarray,
                quat_world_target: np.ndarray, eta: np.ndarray, s: np.ndarray) -> ControlOutput:
        """The errors of eqs. 18-20 at ``kin`` beside ``eta`` (velocity limits applied)."""
        q_world_ee = quat_from_matrix(kin.R_world_ee)
        r, vx, vy, vz = q_world_ee.tolist()
        rd, dx, dy, dz = np.asarray(quat_world_target, dtype=float).tolist()
        e_r, ex, ey, ez = orientation_error_parts(r, vx, vy, vz, rd, dx, dy, dz)
        scale = 1.0
        limits = self.settings.velocity_limits
        if limits is not None:
            scale = limits.scale(eta)
            eta = np.zeros_like(eta) if scale == 0.0 else eta * min(1.0, scale)
        return ControlOutput(
            eta=eta, e_p=np.asarray(p_world_target, dtype=float) - kin.p_world_ee, e_r=e_r,
            e_v=np.array((ex, ey, ez)), activation=s, q_world_ee=q_world_ee,
            velocity_scale=scale, p_world_ee=kin.p_world_ee,
        )
