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
* **joint position limits**: joints heading for a limit are faded out in ``W^{-1}``
  (:class:`mmteleop.control.limits.JointLimits`);
* **velocity limits**: ``eta`` is scaled down uniformly when any input exceeds its
  limit (:class:`mmteleop.control.limits.VelocityLimits`).

For any robot (:class:`mmteleop.model.RobotModel`): ``W(eps)`` comes from its sections
(:class:`mmteleop.sections.SectionWeighting`), the kernel takes any number of inputs.

:class:`WeightedController` evaluates a step with the compiled
:mod:`mmteleop.control._kernel` wherever it covers it, and otherwise (tertiary
objective, joint-limit fading, the SVD near singularities, undamped settings,
non-finite inputs) as its numpy reference :class:`~mmteleop.control.reference.ReferenceController`
does, with the kernel's eq. 17 inside.
"""

from __future__ import annotations

import numpy as np

from mmteleop.control import _layout as layout
from mmteleop.control._compile import kernels
from mmteleop.control.limits import manipulability_gradient
from mmteleop.control.reference import ReferenceController
from mmteleop.control.settings import (
    MAX_LIMIT_PASSES,
    ControllerSettings,
    ControlOutput,
    Gains,
    SingularityDamping,
    TertiaryObjective,
)
from mmteleop.model import EEKinematics, RobotModel
from mmteleop.weighting import clamp_eps

__all__ = [
    "MAX_LIMIT_PASSES",
    "ControlOutput",
    "ControllerSettings",
    "Gains",
    "ReferenceController",
    "SingularityDamping",
    "TertiaryObjective",
    "WeightedController",
    "manipulability_gradient",
]

_NO_Q = np.zeros(0)
_NO_Q.flags.writeable = False
_FLOAT64 = np.dtype(np.float64)
_STATUS_OK = layout.STATUS_OK
_ETA = layout.OUT_ETA


def _floats(x: object) -> np.ndarray:
    """``x`` as a float64 array: itself if it already is one (no copy)."""
    if type(x) is np.ndarray and x.dtype is _FLOAT64:
        return x
    return np.asarray(x, dtype=float)


def _is_float64(x: object, ndim: int) -> bool:
    """Whether ``x`` is a native float64 array of rank ``ndim`` (any layout)."""
    if type(x) is not np.ndarray or x.ndim != ndim:
        return False
    dtype = x.dtype
    return dtype is _FLOAT64 or dtype == _FLOAT64  # numba's arrays have their own dtype object


def _kernel_takes(kin: EEKinematics) -> bool:
    """Whether the kernel takes ``kin``'s arrays: native float64 of the right rank.

    The one check of types before a kernel call (the kernel itself checks shapes and
    finiteness); what fails it goes the numpy way.
    """
    return (
        _is_float64(kin.p_world_ee, 1) and _is_float64(kin.R_world_ee, 2)
        and _is_float64(kin.J_p, 2) and _is_float64(kin.J_o, 2)
    )


class WeightedController(ReferenceController):
    """The weighted two-level CLIK controller of eq. 17, on the compiled kernel, any robot.

    :meth:`compute` is the one way to evaluate it; it agrees with
    :class:`~mmteleop.control.reference.ReferenceController` (numpy only) to rounding.

    Args:
        gains: ``K_p``, ``K_o`` of eqs. 18-19.
        settings: Damping and weight constants, tertiary objective and limits.
        model: The robot model: its sections give ``W(eps)``; it evaluates the
            kinematics when :meth:`compute` is not given them (the fast path:
            Pinocchio, then one kernel call), and the manipulability term of the
            tertiary objective. :class:`mmteleop.sim.simulation.Simulation` attaches
            its own.
    """

    def __init__(
        self,
        gains: Gains | None = None,
        settings: ControllerSettings | None = None,
        model: RobotModel | None = None,
    ) -> None:
        self._config_cache: (
            tuple[float, bool, Gains, ControllerSettings, np.ndarray] | None
        ) = None
        self._layout = layout.EMBEDDED_LAYOUT
        super().__init__(gains, settings, model)
        compiled = kernels()
        self._control_step = compiled.control_step
        self._control_step_q = compiled.control_step_q
        self._solve_kernel = compiled.solve

    def _model_changed(self) -> None:
        model = self.model
        self._layout = (layout.EMBEDDED_LAYOUT if model is None
                        else layout.KernelLayout.from_model(model))
        self._config_cache = None

    def packed_config(self, eps: float, with_q: bool = True) -> np.ndarray:
        """Gains, dampings, ``s(eps)``, limits and the robot's layout packed for the kernel.

        Cached while the arguments are equal and :attr:`gains` and :attr:`settings`
        stay the same objects (they are frozen; changing them means assigning new
        ones). Read-only.

        Args:
            eps: Weighting variable, already clamped to [0, 1].
            with_q: Whether the configuration will be given (needed for the
                joint-limit check, which is otherwise off).
        """
        gains, settings = self.gains, self.settings
        cache = self._config_cache
        if (
            cache is not None and cache[0] == eps and cache[1] is with_q
            and cache[2] is gains and cache[3] is settings
        ):
            return cache[4]
        cfg = layout.pack_config(gains, settings, self.activations(eps), with_q, self._layout)
        cfg.flags.writeable = False
        self._config_cache = (eps, with_q, gains, settings, cfg)
        return cfg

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

        Without ``kin``, one kernel call on Pinocchio's outputs at ``q`` (no
        :class:`EEKinematics` in between); with ``kin``, one kernel call on it. What
        the kernel does not cover is evaluated as
        :meth:`ReferenceController.compute <mmteleop.control.reference.ReferenceController.compute>`
        does (same arguments, same result to rounding).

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
            ValueError: as :meth:`ReferenceController.compute`.
        """
        eps = float(eps)
        if not 0.0 <= eps <= 1.0:
            eps = clamp_eps(eps)
        q_floats = None if q is None else _floats(q)
        if not self.settings.tertiary.enabled:
            p_floats, quat_floats = _floats(p_world_target), _floats(quat_world_target)
            if kin is None:
                out = self._kernel_step_q(q_floats, p_floats, quat_floats, eps)
            else:
                out = self._kernel_step_kin(kin, q_floats, p_floats, quat_floats, eps)
            if out is not None and out[0] == _STATUS_OK:
                n = self._layout.n  # positional: the fields' order (OUT_* of _layout)
                return ControlOutput(
                    out[_ETA:_ETA + n], out[3:6], float(out[2]), out[6:9], out[_ETA + n:],
                    out[9:13], out[13:16], float(out[1]),
                )
        if kin is None:
            kin = self._kinematics(q_floats)
        return self._compute_from(kin, p_world_target, quat_world_target, eps, q_floats)

    def _kernel_step_q(
        self,
        q: np.ndarray | None,
        p_world_target: np.ndarray,
        quat_world_target: np.ndarray,
        eps: float,
    ) -> np.ndarray | None:
        """The kernel's packed result (``OUT_*``) from Pinocchio's outputs at ``q``.

        None if the kernel does not take the inputs (no ``q`` or model, not vectors).
        """
        model = self.model
        if (
            q is None or model is None or q.ndim != 1 or q.shape[0] != model.nq
            or p_world_target.ndim != 1 or quat_world_target.ndim != 1
        ):
            return None
        T_world_ee, J_q = model.frame_jacobian(q)
        return self._control_step_q(  # type: ignore[no-any-return]
            J_q, T_world_ee, q, p_world_target, quat_world_target, self.packed_config(eps, True),
        )

    def _kernel_step_kin(
        self,
        kin: EEKinematics,
        q: np.ndarray | None,
        p_world_target: np.ndarray,
        quat_world_target: np.ndarray,
        eps: float,
    ) -> np.ndarray | None:
        """The kernel's packed result (``OUT_*``) from ``kin``; None if it does not take them."""
        if not (
            _kernel_takes(kin) and p_world_target.ndim == 1 and quat_world_target.ndim == 1
            and (q is None or (q.ndim == 1 and q.shape[0] == self._layout.nq))
        ):
            return None
        return self._control_step(  # type: ignore[no-any-return]
            kin.J_p, kin.J_o, kin.R_world_ee, kin.p_world_ee, p_world_target, quat_world_target,
            _NO_Q if q is None else q, self.packed_config(eps, q is not None),
        )

    def _solve(
        self,
        kin: EEKinematics,
        xdot_p: np.ndarray,
        xdot_h: np.ndarray,
        s: np.ndarray,
        z_star: np.ndarray | None,
    ) -> np.ndarray:
        """Eq. 17 by the kernel (:func:`mmteleop.control._kernel._solve_world`), else numpy.

        The kernel's algebra is :func:`~mmteleop.control.reference.solve_reference`'s
        without the n x n projector, equal to it to rounding. What the kernel does not
        cover (a damping of 0, which may need the least-squares limit; a non-finite
        value; arrays that are not float64 vectors and matrices) is the reference's.
        """
        xdot_p, xdot_h, s = _floats(xdot_p), _floats(xdot_h), _floats(s)
        z = s if z_star is None else _floats(z_star)
        if (
            _kernel_takes(kin) and xdot_p.ndim == 1 and xdot_h.ndim == 1 and s.ndim == 1
            and z.ndim == 1
        ):
            settings = self.settings
            prm = np.array((settings.damping_p, settings.damping_o, self._damping_null(kin.J_p),
                            0.0 if z_star is None else 1.0))
            res = self._solve_kernel(kin.J_p, kin.J_o, kin.R_world_ee, xdot_p, xdot_h, s, z, prm)
            n = s.shape[0]
            if res[n] == 1.0:
                return res[:n]  # type: ignore[no-any-return]
        return super()._solve(kin, xdot_p, xdot_h, s, z_star)
