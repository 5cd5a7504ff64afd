"""The numpy reference of the controller: eq. 17 as written, and its whole evaluation.

:func:`solve_reference` forms every weighted pseudo-inverse
(:func:`~mmteleop.pseudoinverse.weighted_pinv`) and the n x n projectors of eq. 17:

``eta = J_p^+ xdot_p + (I - J_p^+ J_p) Jt_o^+ (xdot_h - J_o J_p^+ xdot_p)``  (eq. 17)

with ``Jt_o = J_o (I - J_p^+ J_p)`` (eq. 14). :class:`ReferenceController` evaluates the
controller around it (errors of eqs. 18-20, tertiary objective, joint-limit fading,
velocity saturation, :mod:`mmteleop.control.saturation`) in numpy, for any robot model.
It is the documentation of the
algebra, the reference the compiled kernel is tested against (tests/test_fastpath.py),
and the path
:class:`~mmteleop.control.controller.WeightedController` falls back on for what its
kernel does not cover.
"""

from __future__ import annotations

import numpy as np

from mmteleop.control.limits import JointLimits, manipulability_gradient
from mmteleop.control.saturation import saturate, velocity_box
from mmteleop.control.settings import (
    MAX_LIMIT_PASSES,
    ControllerSettings,
    ControlOutput,
    Gains,
)
from mmteleop.model import EEKinematics, RobotModel
from mmteleop.pseudoinverse import weighted_pinv
from mmteleop.quaternion import orientation_error_parts, quat_from_matrix
from mmteleop.sections import SectionWeighting
from mmteleop.weighting import WeightParams, activations, clamp_eps

__all__ = ["ReferenceController", "solve_reference"]

_EMBEDDED_BASE = 2
"""Base inputs of the embedded robot: the layout of a controller without a model."""


def solve_reference(
    J_p: np.ndarray,
    J_o: np.ndarray,
    xdot_p: np.ndarray,
    xdot_h: np.ndarray,
    s: np.ndarray,
    damping_p: float,
    damping_o: float,
    damping_null: float,
    z_star: np.ndarray | None = None,
) -> np.ndarray:
    """Eq. 17 as written, plus eq. 14's ``z*`` term if given.

    The tertiary term is ``N_p N_o diag(s) z*`` with ``N_o = I - Jt_o^+ Jt_o``; both
    projectors use ``damping_null``, so with it 0 (and full rank) the term moves
    neither the position nor the orientation. ``diag(s)`` (the weighted gradient,
    ``W^{-1} z*``) keeps a frozen input frozen.

    Args:
        J_p: Position Jacobian in input space, world frame, shape (3, n).
        J_o: Angular Jacobian in input space, *end-effector* frame (the frame of
            ``e_v``, eq. 20), shape (3, n).
        xdot_p: ``K_p e_p`` (eq. 18) [m/s], shape (3,).
        xdot_h: ``K_o e_v`` (eq. 19) [1/s], shape (3,).
        s: Activations, the diagonal of ``W^{-1}`` (eqs. 15-16), shape (n,).
        damping_p, damping_o, damping_null: ``lambda_p, lambda_o, lambda_N``, >= 0.
        z_star: The tertiary gradient ``z*`` (eq. 14), shape (n,), or None.

    Returns:
        ``eta``, shape (n,).
    """
    eta_p = weighted_pinv(J_p, s, damping_p) @ xdot_p  # eq. 15
    n = J_p.shape[1]
    N_p = np.eye(n) - weighted_pinv(J_p, s, damping_null) @ J_p
    Jt_o = J_o @ N_p  # eq. 14
    Jt_o_pinv = weighted_pinv(Jt_o, s, damping_o)  # eq. 16
    eta = eta_p + N_p @ (Jt_o_pinv @ (xdot_h - J_o @ eta_p))  # eq. 17
    if z_star is None:
        return eta
    N_o = np.eye(n) - weighted_pinv(Jt_o, s, damping_null) @ Jt_o
    return eta + N_p @ (N_o @ (s * z_star))  # eq. 14, third term


class ReferenceController:
    """The weighted two-level CLIK controller of eq. 17, in numpy only, for any robot.

    Args:
        gains: ``K_p``, ``K_o`` of eqs. 18-19.
        settings: Damping and weight constants, tertiary objective and limits (each
            of the robot's size: :meth:`JointLimits.from_model`,
            :meth:`VelocityLimits.from_model`).
        model: The robot model: its sections give ``W(eps)``
            (:meth:`SectionWeighting.for_description`); it evaluates the kinematics
            when :meth:`compute` is not given them, and the manipulability term of the
            tertiary objective. None: the embedded robot's layout (10 inputs) with
            ``kin`` given. :class:`mmteleop.sim.simulation.Simulation` attaches its own.
    """

    def __init__(
        self,
        gains: Gains | None = None,
        settings: ControllerSettings | None = None,
        model: RobotModel | None = None,
    ) -> None:
        self.gains = gains or Gains()
        self.settings = settings or ControllerSettings()
        self._activation_cache: tuple[float, WeightParams, np.ndarray] | None = None
        self.model = model

    @property
    def model(self) -> RobotModel | None:
        """The robot model (None: the embedded robot's layout, ``kin`` given)."""
        return self._model

    @model.setter
    def model(self, model: RobotModel | None) -> None:
        self._model = model
        self._activation_cache = None
        self._model_changed()

    def _model_changed(self) -> None:
        """Hook for subclasses: the model (and with it the layout) changed."""

    @property
    def n_base(self) -> int:
        """Number of base inputs before the section joints in ``eta``."""
        return _EMBEDDED_BASE if self._model is None else self._model.n_base

    def weighting(self) -> SectionWeighting | None:
        """The model's ``W(eps)`` for the settings' constants (None without a model)."""
        if self._model is None:
            return None
        return SectionWeighting.for_description(self._model.description, self.settings.weights)

    def activations(self, eps: float) -> np.ndarray:
        """Per-input activations ``s(eps)``, the diagonal of ``W^{-1}``, cached.

        The model's sections (:meth:`weighting`); without a model the embedded robot's
        (:func:`mmteleop.weighting.activations`, eqs. 9-11). ``eps`` changes rarely (a
        slider, a scripted segment, a rate-limited policy), so the last value is kept;
        the array is read-only (it is shared between steps).
        """
        weights = self.settings.weights
        cache = self._activation_cache
        if cache is not None and cache[0] == eps and cache[1] is weights:
            return cache[2]
        rule = self.weighting()
        s = activations(eps, weights) if rule is None else rule.inputs(eps)
        s.flags.writeable = False
        self._activation_cache = (eps, weights, s)
        return s

    def compute(
        self,
        q: np.ndarray | None,
        p_world_target: np.ndarray,
        quat_world_target: np.ndarray,
        eps: float,
        *,
        kin: EEKinematics | None = None,
    ) -> ControlOutput:
        """Inputs ``eta`` that drive the operating end to the target (eq. 17).

        With the default settings this is eq. 17 exactly, whether or not ``q`` is
        given. The tertiary objective and the joint limits need ``q``; the velocity
        limits do not.

        Args:
            q: Configuration, shape (nq,); may be None only if ``kin`` is given (then
                joint limits are not checked).
            p_world_target: Desired position ``x_rd`` [m], shape (3,).
            quat_world_target: Desired orientation, unit quaternion wxyz, shape (4,).
            eps: Weighting variable in [0, 1] (clamped).
            kin: Pose and Jacobians at ``q`` if already at hand; None: evaluated with
                the controller's ``model``.

        Returns:
            The commanded inputs and the errors they were computed from.

        Raises:
            ValueError: neither ``kin`` nor ``q`` and a ``model`` are given, or the
                tertiary objective is enabled but ``q`` (or, for the manipulability
                term, the controller's ``model``) is missing.
        """
        eps = clamp_eps(eps)
        if kin is None:
            kin = self._kinematics(q)
        return self._compute_from(kin, p_world_target, quat_world_target, eps, q)

    def _joint_positions(self, q: np.ndarray) -> np.ndarray:
        """The section joints' positions in input order (``q[3:]`` without a model)."""
        if self._model is None:
            return np.asarray(q, dtype=float)[3:]
        return self._model.joint_positions(np.asarray(q, dtype=float))

    def tertiary_gradient(self, q: np.ndarray) -> np.ndarray:
        """``z*`` of eq. 14 at configuration ``q`` (see ``TertiaryObjective``).

        Joint-range centring acts on the joints with position limits (a continuous
        joint has no centre); manipulability ascent on every section joint.

        Args:
            q: Configuration, shape (nq,).

        Returns:
            ``z*`` in input space, zero for the base inputs, shape (n,).

        Raises:
            ValueError: the manipulability term is enabled and ``model`` is None.
        """
        obj = self.settings.tertiary
        nb = self.n_base
        q_joints = self._joint_positions(q)
        z = np.zeros(nb + q_joints.shape[0])
        z_joints = z[nb:]
        if obj.k_centre > 0.0:
            limits = self.settings.joint_limits or (
                JointLimits() if self._model is None else JointLimits.from_model(self._model))
            b = limits.bounded
            if b.all():
                z_joints -= obj.k_centre * (q_joints - limits.middle) / limits.half_range
            else:
                mid, half = limits.middle[b], limits.half_range[b]
                z_joints[b] -= obj.k_centre * (q_joints[b] - mid) / half
        if obj.k_manip > 0.0:
            if self._model is None:
                raise ValueError("the manipulability objective needs the controller's model")
            z_joints += obj.k_manip * manipulability_gradient(self._model, q, obj.fd_step)
        return z

    # ----------------------------------------------------------------- the steps

    def _kinematics(self, q: np.ndarray | None) -> EEKinematics:
        """The model's kinematics at ``q`` (for :meth:`compute` without ``kin``)."""
        if q is None:
            raise ValueError("compute needs the configuration q or the kinematics kin")
        if self._model is None:
            raise ValueError("compute without kin needs the controller's model")
        return self._model.kinematics(np.asarray(q, dtype=float))

    def _compute_from(
        self,
        kin: EEKinematics,
        p_world_target: np.ndarray,
        quat_world_target: np.ndarray,
        eps: float,
        q: np.ndarray | None,
    ) -> ControlOutput:
        """:meth:`compute` step by step from the kinematics, ``eps`` already clamped."""
        settings = self.settings
        q_world_ee = quat_from_matrix(kin.R_world_ee)
        r, vx, vy, vz = q_world_ee.tolist()
        rd, dx, dy, dz = np.asarray(quat_world_target, dtype=float).tolist()
        e_r, ex, ey, ez = orientation_error_parts(r, vx, vy, vz, rd, dx, dy, dz)  # eq. 20
        e_v = np.array((ex, ey, ez))
        e_p = np.asarray(p_world_target, dtype=float) - kin.p_world_ee
        xdot_p, xdot_h = self.gains.kp * e_p, self.gains.ko * e_v  # eqs. 18-19
        z_star = None
        if settings.tertiary.enabled:
            if q is None:
                raise ValueError("the tertiary objective needs the configuration q")
            z_star = self.tertiary_gradient(np.asarray(q, dtype=float))
        s = self.activations(eps)
        eta = self._solve(kin, xdot_p, xdot_h, s, z_star)
        if settings.joint_limits is not None and q is not None:
            eta, s = self._fade_joint_limits(kin, xdot_p, xdot_h, s, z_star, q, eta)
        scale = 1.0
        if settings.velocity_limits is not None:  # saturation in the null space
            eta = np.array(eta, dtype=float)
            lo, hi = self._velocity_box(q, eta)
            scale = saturate(kin.J_p, kin.R_world_ee.T @ kin.J_o, np.asarray(s, dtype=float),
                             lo, hi, eta)
        return ControlOutput(
            eta=eta, e_p=e_p, e_r=e_r, e_v=e_v, activation=s, q_world_ee=q_world_ee,
            velocity_scale=scale, z_star=z_star, p_world_ee=kin.p_world_ee,
        )

    def _fade_joint_limits(
        self,
        kin: EEKinematics,
        xdot_p: np.ndarray,
        xdot_h: np.ndarray,
        s_eps: np.ndarray,
        z_star: np.ndarray | None,
        q: np.ndarray,
        eta: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Fade out the joints heading for a limit (ref. [5]): ``(eta, s)`` after the passes.

        Repeated because fading one joint can send another one towards its limit. The
        factors only ever decrease, so this stops; outside every margin there is no
        second pass and ``(eta, s_eps)`` come back unchanged.
        """
        limits = self.settings.joint_limits
        assert limits is not None
        nb = self.n_base
        q_joints = self._joint_positions(q)
        if limits.clear_of_margins(q_joints, eta[nb:]):
            return eta, s_eps
        s = s_eps
        factor = np.ones(s_eps.shape[0])
        for _ in range(MAX_LIMIT_PASSES - 1):
            g = limits.factors(q_joints, eta[nb:])
            if np.all(g >= factor[nb:]):
                break
            new = factor.copy()
            new[nb:] = np.minimum(factor[nb:], g)
            factor = new
            s = s_eps * factor
            eta = self._solve(kin, xdot_p, xdot_h, s, z_star)
        return eta, s

    def _velocity_box(
        self, q: np.ndarray | None, eta: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray]:
        """The bounds of saturation: :func:`~mmteleop.control.saturation.velocity_box`."""
        settings = self.settings
        assert settings.velocity_limits is not None
        vmax = settings.velocity_limits.as_array()
        lo, hi = np.empty_like(vmax), np.empty_like(vmax)
        limits = settings.joint_limits
        if limits is None or q is None:
            velocity_box(vmax, self.n_base, np.zeros(0), vmax, vmax, vmax, eta, lo, hi)
        else:
            velocity_box(vmax, self.n_base, self._joint_positions(np.asarray(q, dtype=float)),
                         limits.lower_array, limits.upper_array, limits.margins, eta, lo, hi)
        return lo, hi

    def _damping_null(self, J_p: np.ndarray) -> float:
        """``lambda_N``: ``damping_null``, raised near singularities if configured."""
        settings = self.settings
        if settings.singularity is None:
            return settings.damping_null
        return settings.singularity.damping(J_p, settings.damping_null, self.n_base)

    def _solve(
        self,
        kin: EEKinematics,
        xdot_p: np.ndarray,
        xdot_h: np.ndarray,
        s: np.ndarray,
        z_star: np.ndarray | None,
    ) -> np.ndarray:
        """Eq. 17 for given tasks (eqs. 18-19) and activations: :func:`solve_reference`.

        ``e_v`` is in the operating end's frame (eq. 20), so the angular Jacobian is
        rotated into that frame: ``J_o^ee = R_world_ee^T J_o^world``.
        """
        settings = self.settings
        return solve_reference(
            kin.J_p, kin.R_world_ee.T @ kin.J_o, xdot_p, xdot_h, s, settings.damping_p,
            settings.damping_o, self._damping_null(kin.J_p), z_star,
        )
