"""Eq. 17 for any robot description: ``k`` sections, any number of inputs.

:class:`RobotController` is :class:`~mmteleop.control.controller.WeightedController`'s
algebra (eq. 17 with the damped weighted pseudo-inverses of departure 2,
docs/paper-departures.md) on a :class:`~mmteleop.robot_model.RobotModel`: the activations
come from :class:`mmteleop.sections.SectionWeighting` (``k`` sections), the step is one
compiled call (:mod:`mmteleop.control._kernel_any`), and what it does not cover (an
undamped pseudo-inverse, a non-finite value) is the numpy reference's
(:func:`mmteleop.control.reference.solve_reference`).

Joint limits: the simulation clips joints at their position limits
(:meth:`RobotModel.integrate`), and a joint held at a limit that ``eta`` would drive
beyond it gets activation 0 for that step (the other joints do its share). Not here
(yet) for described robots: the tertiary objective, the smooth joint-limit fading and
the singularity damping of the embedded robot's controller.
"""

from __future__ import annotations

import numpy as np

from mmteleop.control import _kernel_any as kany
from mmteleop.control.reference import solve_reference
from mmteleop.control.settings import ControllerSettings, ControlOutput, Gains
from mmteleop.quaternion import orientation_error_parts, quat_from_matrix
from mmteleop.robot_model import RobotModel
from mmteleop.sections import ActivationTable, SectionWeighting
from mmteleop.weighting import clamp_eps

__all__ = ["RobotController", "section_weighting"]


def section_weighting(model: RobotModel, settings: ControllerSettings) -> SectionWeighting:
    """The ``W(eps)`` of a described robot: its sections, rule and activation tables."""
    desc = model.description
    tables = tuple(
        None if s.activation is None else ActivationTable.from_points(s.activation)
        for s in desc.all_sections
    )
    return SectionWeighting(
        sizes=desc.section_sizes, rule=desc.rule, params=settings.weights,
        tables=tables if any(t is not None for t in tables) else None,
    )


class RobotController:
    """The weighted two-level CLIK controller (eq. 17) for a described robot.

    Args:
        model: The robot.
        gains: ``K_p``, ``K_o`` of eqs. 18-19.
        settings: Dampings and the weight constants (eqs. 10-11); its joint and
            velocity limits (written for the embedded robot) are not used.
        velocity_limits: Scale ``eta`` to the description's velocity limits.
    """

    def __init__(
        self,
        model: RobotModel,
        gains: Gains | None = None,
        settings: ControllerSettings | None = None,
        velocity_limits: bool = True,
    ) -> None:
        self.model = model
        self.gains = gains or Gains()
        self.settings = settings or ControllerSettings()
        self.weighting = section_weighting(model, self.settings)
        self._step = kany.any_step()
        self._cache: tuple[float, Gains, ControllerSettings, np.ndarray, np.ndarray] | None = None
        self._use_velocity_limits = bool(velocity_limits)

    @property
    def use_velocity_limits(self) -> bool:
        """Whether ``eta`` is scaled to the description's velocity limits."""
        return self._use_velocity_limits

    @use_velocity_limits.setter
    def use_velocity_limits(self, on: bool) -> None:
        self._use_velocity_limits = bool(on)
        self._cache = None  # the kernel's packed configuration carries the flag

    def activations(self, eps: float) -> np.ndarray:
        """Per-input activations ``s(eps)``, shape (n_inputs,)."""
        return self.weighting.inputs(eps)

    def _config(self, eps: float) -> tuple[np.ndarray, np.ndarray]:
        c = self._cache
        if c is not None and c[0] == eps and c[1] is self.gains and c[2] is self.settings:
            return c[3], c[4]
        m, st = self.model, self.settings
        s = self.activations(eps)
        s.flags.writeable = False
        cfg = kany.pack_any_config(
            self.gains.kp, self.gains.ko, (st.damping_p, st.damping_o, st.damping_null),
            m.kind, m.a, m.yaw_q, m.base_v, s,
            m.velocity_limits if self.use_velocity_limits else None, m.joint_v,
            m.joint_q, m.joint_lower, m.joint_upper,
        )
        cfg.flags.writeable = False
        self._cache = (eps, self.gains, self.settings, cfg, s)
        return cfg, s

    def compute(
        self, q: np.ndarray, p_world_target: np.ndarray, quat_world_target: np.ndarray,
        eps: float,
    ) -> ControlOutput:
        """Inputs ``eta`` that drive the operating frame to the target (eq. 17).

        Args:
            q: Configuration, shape (nq,).
            p_world_target: Desired position [m], shape (3,).
            quat_world_target: Desired orientation, unit quaternion wxyz, shape (4,).
            eps: Weighting variable (clamped to [0, 1]).
        """
        eps = clamp_eps(eps)
        cfg, s = self._config(eps)
        q = np.asarray(q, dtype=float)
        p_t = np.asarray(p_world_target, dtype=float)
        quat_t = np.asarray(quat_world_target, dtype=float)
        T, J_q = self.model.frame_jacobian(q)
        out = self._step(J_q, T, q, p_t, quat_t, cfg)
        if out[kany.ANY_OUT_STATUS] == kany.STATUS_OK:
            return ControlOutput(
                out[kany.ANY_OUT_ETA:], out[3:6], float(out[2]), out[6:9], s, out[9:13],
                out[13:16], float(out[1]),
            )
        return self._reference(q, p_t, quat_t, s)

    def _reference(
        self, q: np.ndarray, p_t: np.ndarray, quat_t: np.ndarray, s: np.ndarray
    ) -> ControlOutput:
        """The numpy reference of the same step (undamped settings, non-finite values)."""
        kin = self.model.kinematics(q)
        q_ee = quat_from_matrix(kin.R_world_ee)
        e_r, ex, ey, ez = orientation_error_parts(*q_ee.tolist(), *quat_t.tolist())
        e_v = np.array((ex, ey, ez))
        e_p = p_t - kin.p_world_ee
        st = self.settings
        eta = solve_reference(kin.J_p, kin.R_world_ee.T @ kin.J_o, self.gains.kp * e_p,
                              self.gains.ko * e_v, s, st.damping_p, st.damping_o,
                              st.damping_null)
        scale = 1.0
        if self.use_velocity_limits:
            worst = float(np.max(np.abs(eta) / self.model.velocity_limits))
            scale = 0.0 if not np.isfinite(worst) else min(1.0, 1.0 / worst) if worst else 1.0
            eta = eta * scale
        return ControlOutput(eta, e_p, e_r, e_v, s, q_ee, kin.p_world_ee, scale)
