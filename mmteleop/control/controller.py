"""The weighted closed-loop inverse kinematics of eq. 17 (a two-level task priority).

Primary task: the operating end's position (eq. 18). Secondary task, in the primary's
null space: its orientation from the quaternion error (eqs. 19-21). Every
pseudo-inverse is weighted by ``W(eps)`` (eqs. 15-16) through the activations of
:mod:`mmteleop.weighting`:

``eta = J_p^+ xdot_p + (I - J_p^+ J_p) Jt_o^+ (xdot_h - J_o J_p^+ xdot_p)``  (eq. 17)

with ``xdot_p = K_p e_p`` (eq. 18), ``xdot_h = K_o e_v`` (eq. 19) and
``Jt_o = J_o (I - J_p^+ J_p)`` (eq. 14, read as the definition of ``Jt_o``, not of its
pseudo-inverse: a typo in the paper).

Beyond the paper (all off by default, so that the default controller is eq. 17 exactly;
see docs/beyond-the-paper.md):

* a **tertiary objective** (the ``z*`` term of eq. 14), projected through both null
  spaces: ``eta += (I - J_p^+ J_p)(I - Jt_o^+ Jt_o) diag(s) z*`` with ``z*`` the gradient
  of a cost (:class:`TertiaryObjective`);
* **joint position limits**: arm joints heading for a limit are faded out in ``W^{-1}``
  (:class:`mmteleop.control.limits.JointLimits`);
* **velocity limits**: ``eta`` is scaled down uniformly when any input exceeds its
  limit (:class:`mmteleop.control.limits.VelocityLimits`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from mmteleop.control import _kernel as kernel
from mmteleop.control.limits import JointLimits, VelocityLimits, manipulability
from mmteleop.model import ARM_INPUTS, N_INPUTS, EEKinematics, MobileManipulator
from mmteleop.pseudoinverse import weighted_pinv
from mmteleop.quaternion import orientation_error_floats, quat_from_rows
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

    def damping(self, J_p: np.ndarray, base: float) -> float:
        """``lambda_N`` for the position Jacobian ``J_p`` (3, 10) and the usual ``base``.

        Fast path: if ``J_a J_a^T - c I`` with ``c = sigma_0^2 (1 + 1e-6)`` is positive
        definite (Sylvester's criterion on the 3x3, in floats), then ``sigma_min >
        sigma_0`` for certain (the margin exceeds the rounding errors by orders of
        magnitude) and ``base`` is returned without the SVD; otherwise the SVD decides.
        """
        J_a = J_p[:, ARM_INPUTS]
        (m00, m01, m02), (_, m11, m12), (_, _, m22) = (J_a @ J_a.T).tolist()
        c = self.sigma_0 * self.sigma_0 * (1.0 + 1e-6)
        m00 -= c
        m11 -= c
        m22 -= c
        minor2 = m00 * m11 - m01 * m01
        det = m00 * (m11 * m22 - m12 * m12) - m01 * (m01 * m22 - m12 * m02) + m02 * (
            m01 * m12 - m11 * m02
        )
        if m00 > 0.0 and minor2 > 0.0 and det > 0.0:
            return base
        sigma_min = float(np.linalg.svd(J_a, compute_uv=False).min())
        ratio = sigma_min / self.sigma_0
        if ratio >= 1.0:
            return base
        return max(base, self.lambda_max * (1.0 - ratio * ratio) ** 2)


_ZEROS10 = np.zeros(N_INPUTS)
_ZEROS10.flags.writeable = False
_NO_Q = np.zeros(11)
_NO_Q.flags.writeable = False
_FLOAT64 = np.dtype(np.float64)
_OUT_STATUS = kernel.OUT_STATUS
_STATUS_OK = kernel.STATUS_OK


def _floats(x: object) -> np.ndarray:
    """``x`` as a float64 array: itself if it already is one (no copy)."""
    if type(x) is np.ndarray and x.dtype is _FLOAT64:
        return x
    return np.asarray(x, dtype=float)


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
            Used only when :meth:`WeightedController.compute` is given ``q``.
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
    and a tuple is built in a third of the time (~0.9 against ~2.7 us, measured).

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


class WeightedController:
    """The weighted two-level CLIK controller of eq. 17.

    Args:
        gains: ``K_p``, ``K_o`` of eqs. 18-19.
        settings: Damping and weight constants, tertiary objective and limits.
        model: The robot model; needed only for the manipulability term of the
            tertiary objective (Jacobians at nearby configurations).
            :class:`mmteleop.sim.simulation.Simulation` attaches its own.
        use_kernel: Evaluate eq. 17 with the compiled :mod:`mmteleop.control._kernel` (default);
            False uses only the numpy reference (:meth:`solve_reference`), which is
            ~10x slower and agrees to rounding.
    """

    def __init__(
        self,
        gains: Gains | None = None,
        settings: ControllerSettings | None = None,
        model: MobileManipulator | None = None,
        *,
        use_kernel: bool = True,
    ) -> None:
        self.gains = gains or Gains()
        self.settings = settings or ControllerSettings()
        self.model = model
        self._activation_cache: tuple[float, WeightParams, np.ndarray] | None = None
        self._config_cache: (
            tuple[float, bool, float, Gains, ControllerSettings, np.ndarray] | None
        ) = None
        self.use_kernel = use_kernel
        """False: numpy only (:meth:`solve_reference`, eq. 17 as written), for comparison."""
        compiled = kernel.kernels()
        self._control_step = compiled.control_step
        self._control_step_q = compiled.control_step_q
        self._solve = compiled.solve

    def activations(self, eps: float) -> np.ndarray:
        """``s(eps)`` of :func:`mmteleop.weighting.activations` (eqs. 9-11), cached.

        ``eps`` changes rarely (a slider, a scripted segment, a rate-limited policy), so
        the last value is kept; the array is read-only (it is shared between steps).
        """
        weights = self.settings.weights
        cache = self._activation_cache
        if cache is not None and cache[0] == eps and cache[1] is weights:
            return cache[2]
        s = activations(eps, weights)
        s.flags.writeable = False
        self._activation_cache = (eps, weights, s)
        return s

    def packed_config(self, eps: float, with_q: bool = True, a: float = 0.0) -> np.ndarray:
        """Gains, dampings, ``s(eps)`` and limits packed for the kernel (``kernel.CFG_*``).

        Cached while the arguments are equal and :attr:`gains` and :attr:`settings`
        stay the same objects (they are frozen; changing them means assigning new
        ones). Read-only.

        Args:
            eps: Weighting variable, already clamped to [0, 1].
            with_q: Whether the configuration will be given (needed for the
                joint-limit check, which is otherwise off).
            a: The platform offset of eq. 5 [m] (used by :meth:`compute_at`).
        """
        gains, settings = self.gains, self.settings
        cache = self._config_cache
        if (
            cache is not None and cache[0] == eps and cache[1] is with_q and cache[2] == a
            and cache[3] is gains and cache[4] is settings
        ):
            return cache[5]
        cfg = np.zeros(kernel.CFG_SIZE)
        cfg[kernel.CFG_A] = a
        cfg[kernel.CFG_KP] = gains.kp
        cfg[kernel.CFG_KO] = gains.ko
        cfg[kernel.CFG_LAMBDA_P] = settings.damping_p
        cfg[kernel.CFG_LAMBDA_O] = settings.damping_o
        cfg[kernel.CFG_LAMBDA_N] = settings.damping_null
        sing = settings.singularity
        cfg[kernel.CFG_SINGULAR_C] = (
            -1.0 if sing is None else sing.sigma_0 * sing.sigma_0 * (1.0 + 1e-6)
        )
        limits = settings.joint_limits
        cfg[kernel.CFG_MARGIN] = -1.0 if limits is None or not with_q else limits.margin
        if limits is not None:
            cfg[kernel.CFG_LOWER:kernel.CFG_LOWER + 8] = limits.lower
            cfg[kernel.CFG_UPPER:kernel.CFG_UPPER + 8] = limits.upper
        if settings.velocity_limits is not None:
            cfg[kernel.CFG_HAS_VELOCITY_LIMITS] = 1.0
            cfg[kernel.CFG_VELOCITY_LIMITS:kernel.CFG_VELOCITY_LIMITS + 10] = (
                settings.velocity_limits.as_array()
            )
        cfg[kernel.CFG_S:kernel.CFG_S + 10] = self.activations(eps)
        cfg.flags.writeable = False
        self._config_cache = (eps, with_q, a, gains, settings, cfg)
        return cfg

    def compute_at(
        self,
        model: MobileManipulator,
        q: np.ndarray,
        p_world_target: np.ndarray,
        q_world_target: np.ndarray,
        eps: float,
    ) -> ControlOutput:
        """:meth:`compute` at configuration ``q``, kinematics included: the fast path.

        ``compute(model.kinematics(q), p_world_target, q_world_target, eps, q=q)`` to
        rounding, in one kernel call on Pinocchio's outputs (no :class:`EEKinematics`
        in between); :attr:`ControlOutput.p_world_ee` gives the position.

        Args:
            model: The robot model.
            q: Configuration ``[x, y, phi, q_1 .. q_8]``, shape (11,).
            p_world_target: Desired position ``x_rd`` [m], shape (3,).
            q_world_target: Desired orientation, unit quaternion wxyz, shape (4,).
            eps: Weighting variable in [0, 1] (clamped).
        """
        eps = float(eps)
        if not 0.0 <= eps <= 1.0:  # (the fast path does not call clamp_eps: 0.3 us)
            eps = clamp_eps(eps)
        q = _floats(q)
        if self.use_kernel and not self.settings.tertiary.enabled:
            T_world_ee, J_q = model.frame_jacobian(q)
            try:
                out = self._control_step_q(
                    J_q, T_world_ee, q, _floats(p_world_target), _floats(q_world_target),
                    self.packed_config(eps, True, model.a),
                )
            except TypeError:  # not float64 arrays
                out = None
            if out is not None and out[_OUT_STATUS] == _STATUS_OK:
                # positional: the fields' order (faster than keywords)
                return ControlOutput(
                    out[:10], out[10:13], float(out[16]), out[13:16], self.activations(eps),
                    out[17:21], out[23:26], float(out[21]),
                )
        kin = model.kinematics(q)
        return self._compute_general(kin, p_world_target, q_world_target, eps, q)

    def compute(
        self,
        kin: EEKinematics,
        p_world_target: np.ndarray,
        q_world_target: np.ndarray,
        eps: float,
        q: np.ndarray | None = None,
    ) -> ControlOutput:
        """Inputs ``eta`` that drive the operating end to the target (eq. 17).

        With the default settings this is eq. 17 exactly, whether or not ``q`` is
        given. The tertiary objective and the joint limits need ``q``; the velocity
        limits do not.

        Args:
            kin: Pose and Jacobians at the current configuration.
            p_world_target: Desired position ``x_rd`` [m], shape (3,).
            q_world_target: Desired orientation, unit quaternion wxyz, shape (4,).
            eps: Weighting variable in [0, 1] (clamped).
            q: The configuration ``kin`` was computed at, ``[x, y, phi, q_1 .. q_8]``,
                shape (11,), or None.

        Returns:
            The commanded inputs and the errors they were computed from.

        Raises:
            ValueError: the tertiary objective is enabled but ``q`` (or, for the
                manipulability term, the controller's ``model``) is missing.
        """
        settings = self.settings
        eps = clamp_eps(eps)
        if self.use_kernel and not settings.tertiary.enabled:
            # the compiled kernel: errors, eq. 17, limit checks and scaling in one call
            cfg = self.packed_config(eps, q is not None)
            try:
                out = self._control_step(
                    kin.J_p, kin.J_o, kin.R_world_ee, kin.p_world_ee,
                    _floats(p_world_target), _floats(q_world_target),
                    _NO_Q if q is None else _floats(q), cfg,
                )
            except TypeError:  # not float64 arrays (e.g. a hand-made EEKinematics)
                out = None
            if out is not None and out[kernel.OUT_STATUS] == kernel.STATUS_OK:
                return ControlOutput(
                    eta=out[:10], e_p=out[10:13], e_r=float(out[16]), e_v=out[13:16],
                    activation=self.activations(eps), q_world_ee=out[17:21],
                    velocity_scale=float(out[21]), p_world_ee=out[23:26],
                )
        return self._compute_general(kin, p_world_target, q_world_target, eps, q)

    def _compute_general(
        self,
        kin: EEKinematics,
        p_world_target: np.ndarray,
        q_world_target: np.ndarray,
        eps: float,
        q: np.ndarray | None,
    ) -> ControlOutput:
        """:meth:`compute` step by step: the tertiary objective, joint-limit fading passes,
        the SVD near singularities, and whatever the kernel leaves to the reference."""
        settings = self.settings
        s_eps = self.activations(eps)
        # quaternion and its error (eq. 20) in plain floats: numpy costs ~1 us per call
        q_world_ee = quat_from_rows(kin.R_world_ee.tolist())
        e_r, ex, ey, ez = orientation_error_floats(
            q_world_ee, np.asarray(q_world_target, dtype=float)
        )
        e_v = np.array((ex, ey, ez))
        e_p = np.asarray(p_world_target, dtype=float) - kin.p_world_ee
        z_star = None
        if settings.tertiary.enabled:
            if q is None:
                raise ValueError("the tertiary objective needs the configuration q")
            z_star = self.tertiary_gradient(np.asarray(q, dtype=float))
        s = s_eps
        eta = self.solve(kin, e_p, e_v, s, z_star)
        limits = settings.joint_limits
        if (
            limits is not None
            and q is not None
            and not limits.clear_of_margins(np.asarray(q, dtype=float)[3:], eta[ARM_INPUTS])
        ):
            # Fade out the joints heading for a limit (ref. [5]); repeat because fading
            # one joint can send another one towards its limit. The factors only ever
            # decrease, so this stops; outside every margin it is a single pass.
            q_arm = np.asarray(q, dtype=float)[3:]
            factor = np.ones(N_INPUTS)
            for _ in range(MAX_LIMIT_PASSES - 1):
                g = limits.factors(q_arm, eta[ARM_INPUTS])
                if np.all(g >= factor[ARM_INPUTS]):
                    break
                new = factor.copy()
                new[ARM_INPUTS] = np.minimum(factor[ARM_INPUTS], g)
                factor = new
                s = s_eps * factor
                eta = self.solve(kin, e_p, e_v, s, z_star)
        scale = 1.0
        if settings.velocity_limits is not None:
            scale = settings.velocity_limits.scale(eta)
            if scale == 0.0:  # non-finite eta: stop (NaN * 0 would still be NaN)
                eta = np.zeros_like(eta)
            elif scale < 1.0:
                eta = eta * scale
        return ControlOutput(
            eta=eta, e_p=e_p, e_r=e_r, e_v=e_v, activation=s, q_world_ee=q_world_ee,
            velocity_scale=scale, z_star=z_star, p_world_ee=kin.p_world_ee,
        )

    def tertiary_gradient(self, q: np.ndarray) -> np.ndarray:
        """``z*`` of eq. 14 at configuration ``q`` (see :class:`TertiaryObjective`).

        Args:
            q: Configuration ``[x, y, phi, q_1 .. q_8]``, shape (11,).

        Returns:
            ``z*`` in input space, zero for the platform inputs, shape (10,).

        Raises:
            ValueError: the manipulability term is enabled and ``model`` is None.
        """
        obj = self.settings.tertiary
        z = np.zeros(N_INPUTS)
        if obj.k_centre > 0.0:
            limits = self.settings.joint_limits or JointLimits()
            z[ARM_INPUTS] -= obj.k_centre * (q[3:] - limits.middle) / limits.half_range
        if obj.k_manip > 0.0:
            if self.model is None:
                raise ValueError("the manipulability objective needs the controller's model")
            z[ARM_INPUTS] += obj.k_manip * manipulability_gradient(self.model, q, obj.fd_step)
        return z

    def solve(
        self,
        kin: EEKinematics,
        e_p: np.ndarray,
        e_v: np.ndarray,
        s: np.ndarray,
        z_star: np.ndarray | None = None,
    ) -> np.ndarray:
        """Eq. 17 for given errors and activations, plus eq. 14's ``z*`` term if given.

        The compiled kernel (:func:`mmteleop.control._kernel.solve_eq17`): :meth:`solve_reference`'s
        algebra without the 10x10 projector, equal to it to rounding. Whatever the
        kernel does not cover (a damping of 0, which may need the least-squares limit;
        a non-finite value; arrays that are not float64) is :meth:`solve_reference`'s.

        ``e_v`` is in the operating end's frame (eq. 20), so the angular Jacobian is
        rotated into that frame: ``J_o^ee = R_world_ee^T J_o^world``. The tertiary term
        is ``N_p N_o diag(s) z*`` with ``N_o = I - Jt_o^+ Jt_o``; both projectors use
        ``damping_null``, so with it 0 (and full rank) the term moves neither the
        position nor the orientation. ``diag(s)`` (the weighted gradient,
        ``W^{-1} z*``) keeps a frozen input frozen.

        Returns:
            ``eta``, shape (10,).
        """
        if not self.use_kernel:
            return self.solve_reference(kin, e_p, e_v, s, z_star)
        settings = self.settings
        damping_null = settings.damping_null
        if settings.singularity is not None:
            damping_null = settings.singularity.damping(kin.J_p, damping_null)
        prm = np.array((
            self.gains.kp, self.gains.ko, settings.damping_p, settings.damping_o,
            damping_null, 0.0 if z_star is None else 1.0,
        ))
        try:
            res = self._solve(
                kin.J_p, kin.J_o, kin.R_world_ee, _floats(e_p), _floats(e_v), _floats(s),
                _ZEROS10 if z_star is None else _floats(z_star), prm,
            )
        except TypeError:  # not float64 arrays
            res = None
        if res is not None and res[10] == 1.0:
            return res[:10]
        return self.solve_reference(kin, e_p, e_v, s, z_star)

    def solve_reference(
        self,
        kin: EEKinematics,
        e_p: np.ndarray,
        e_v: np.ndarray,
        s: np.ndarray,
        z_star: np.ndarray | None = None,
    ) -> np.ndarray:
        """Eq. 17 as written: the reference of :meth:`solve` (same arguments and result).

        Forms every pseudo-inverse (:func:`~mmteleop.pseudoinverse.weighted_pinv`) and the
        10x10 projectors; kept for tests and as the documentation of the algebra.

        ``e_v`` is in the operating end's frame (eq. 20), so the angular Jacobian is
        rotated into that frame: ``J_o^ee = R_world_ee^T J_o^world``. The tertiary term
        is ``N_p N_o diag(s) z*`` with ``N_o = I - Jt_o^+ Jt_o``; both projectors use
        ``damping_null``, so with it 0 (and full rank) the term moves neither the
        position nor the orientation. ``diag(s)`` (the weighted gradient,
        ``W^{-1} z*``) keeps a frozen input frozen.

        Returns:
            ``eta``, shape (10,).
        """
        xdot_p = self.gains.kp * e_p  # eq. 18
        xdot_h = self.gains.ko * e_v  # eq. 19
        J_p = kin.J_p
        J_o = kin.R_world_ee.T @ kin.J_o
        settings = self.settings
        damping_null = settings.damping_null
        if settings.singularity is not None:
            damping_null = settings.singularity.damping(J_p, damping_null)
        eta_p = weighted_pinv(J_p, s, settings.damping_p) @ xdot_p  # eq. 15
        N_p = np.eye(N_INPUTS) - weighted_pinv(J_p, s, damping_null) @ J_p
        Jt_o = J_o @ N_p  # eq. 14
        Jt_o_pinv = weighted_pinv(Jt_o, s, settings.damping_o)  # eq. 16
        eta = eta_p + N_p @ (Jt_o_pinv @ (xdot_h - J_o @ eta_p))  # eq. 17
        if z_star is None:
            return eta
        N_o = np.eye(N_INPUTS) - weighted_pinv(Jt_o, s, damping_null) @ Jt_o
        return eta + N_p @ (N_o @ (s * z_star))  # eq. 14, third term


def manipulability_gradient(
    model: MobileManipulator, q: np.ndarray, step: float = 1e-6
) -> np.ndarray:
    """Gradient of Yoshikawa's ``w = sqrt(det(J_a J_a^T))`` w.r.t. ``q_1 .. q_8``.

    Central differences of :func:`mmteleop.control.limits.manipulability` (16 evaluations of
    the Jacobian). ``w`` does not depend on the platform pose.

    Args:
        model: The robot model.
        q: Configuration ``[x, y, phi, q_1 .. q_8]``, shape (11,).
        step: Difference step [rad].

    Returns:
        ``dw/dq_arm`` [m^3/rad], shape (8,).
    """
    grad = np.empty(8)
    for i in range(8):
        qp = np.array(q, dtype=float)
        qm = qp.copy()
        qp[3 + i] += step
        qm[3 + i] -= step
        w_p = manipulability(model.kinematics(qp).J_p)
        w_m = manipulability(model.kinematics(qm).J_p)
        grad[i] = (w_p - w_m) / (2.0 * step)
    return grad
