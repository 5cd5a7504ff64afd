"""Pink's QP differential inverse kinematics on the tasks of eq. 17 (``[bench]`` extra).

Not a prioritised CLIK: one least-squares QP over the configuration velocity
``qdot = [xdot, ydot, phidot, qdot_1 .. qdot_8]`` (11,) (Pinocchio's tangent space),
with

* a frame task on the operating end (position cost 1, orientation cost
  ``orientation_cost``), its horizon chosen so that the solution makes
  ``J qdot = K_p e`` as eq. 18 does;
* a posture task on the arm joints (cost ``posture_cost``) towards the first
  configuration it is given (``posture_arm``), none on the platform;
* ``W(eps)`` as a cost where it applies: a damping task with per-input cost
  ``damping / sqrt(s_i(eps))`` (``s`` the activations of :mod:`mmteleop.weighting`),
  i.e. ``lambda^2 qdot^T W qdot``; a section with ``s_i = 0`` (an infinite weight) is
  held still by an equality constraint instead (a cost cannot be infinite);
* the skid-steer's no-slip constraint ``-sin(phi) xdot + cos(phi) ydot - a phidot = 0``
  (eq. 5: the platform cannot move sideways) and pink's configuration limits.

``eta = [v_x, omega, qdot_arm]`` is read back through ``S(q_M)`` of eq. 5:
``v_x = cos(phi) xdot + sin(phi) ydot``, ``omega = phidot``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from mmteleop.control.reference import ReferenceController
from mmteleop.control.settings import ControllerSettings, ControlOutput, Gains
from mmteleop.exceptions import MmteleopError
from mmteleop.model import EEKinematics, MobileManipulator
from mmteleop.quaternion import orientation_error_parts, quat_from_matrix
from mmteleop.robot.joints import EE_FRAME, N_INPUTS, N_Q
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
        posture_arm: The arm joints the posture task pulls towards (8,) [rad]; None:
            those of the first configuration :meth:`compute` is given.

    Raises:
        ExtraMissingError: pink or a QP solver is not installed.
    """

    def __init__(
        self,
        gains: Gains | None = None,
        settings: ControllerSettings | None = None,
        model: MobileManipulator | None = None,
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
        self._built: tuple[MobileManipulator, Any] | None = None

    def _setup(self, model: MobileManipulator) -> Any:
        """Pink's configuration, tasks and limits for ``model``, built once."""
        if self._built is not None and self._built[0] is model:
            return self._built[1]
        pink = self._pink
        from pink.tasks import DampingTask, FrameTask, PostureTask

        pm = model.model
        frame = FrameTask(EE_FRAME, position_cost=1.0, orientation_cost=self.orientation_cost,
                          gain=1.0)
        posture_cost = np.full(pm.nv, self.posture_cost)
        posture_cost[:3] = 0.0
        posture = PostureTask(cost=posture_cost)  # type: ignore[arg-type]
        damping = DampingTask(cost=self.damping)
        equality = _equality_limit(pink)
        a = model.a
        frozen: list[np.ndarray] = []

        def rows(q: np.ndarray) -> np.ndarray:
            phi = float(q[2])
            no_slip = np.zeros((1, pm.nv))
            no_slip[0, :3] = (-np.sin(phi), np.cos(phi), -a)
            return np.vstack([no_slip, *frozen]) if frozen else no_slip

        limits = [equality(rows), pink.limits.ConfigurationLimit(pm)]
        config = pink.Configuration(pm, pm.createData(), np.zeros(N_Q))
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
            q: Configuration ``[x, y, phi, q_1 .. q_8]``, shape (11,); required.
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
        config, frame, posture, damping, frozen, limits = self._setup(self.model)
        if self.posture_arm is None:
            self.posture_arm = q[3:].copy()
        posture.set_target(np.concatenate([q[:3], self.posture_arm]))
        s = self.activations(eps)
        s_q = np.concatenate([[s[0], s[0], s[1]], s[2:]])  # x, y, phi, arm joints
        frozen.clear()
        eye = np.eye(N_Q)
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
        phi = float(q[2])
        eta = np.empty(N_INPUTS)
        eta[0] = np.cos(phi) * v[0] + np.sin(phi) * v[1]
        eta[1] = v[2]
        eta[2:] = v[3:]
        eta[s == 0.0] = 0.0  # the equality constraints hold to the solver's tolerance
        return self._output(kin, p_world_target, quat_world_target, eta, s)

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
