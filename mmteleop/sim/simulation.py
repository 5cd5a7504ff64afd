"""Simulation of the closed loop: model + weighted controller + integration of eq. 4.

Beyond the paper (docs/beyond-the-paper.md): the arm's joint position limits are
always enforced (the default controller fades out joints heading for a limit, and
every step is clipped so that no joint ends beyond one), and the default controller
adds damping to its null-space projector near singular configurations. Both are inert
in the paper scenario (it stays 0.69 rad inside every limit, and the smallest singular
value of the arm's position Jacobian stays above 0.05 > ``sigma_0`` = 0.04), which
therefore runs exactly as with the plain eq. 17. Velocity limits, an automatic ``eps``
policy (:mod:`mmteleop.control.policies`) and a random slip ``v_y`` (:class:`SlipModel`) are
opt-in.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from mmteleop._version import __version__
from mmteleop.control._kernel import kernels
from mmteleop.control.controller import WeightedController
from mmteleop.control.limits import JointLimits, VelocityLimits
from mmteleop.control.policies import EpsPolicy, PolicyContext
from mmteleop.control.reference import ReferenceController
from mmteleop.control.settings import ControllerSettings, Gains, SingularityDamping
from mmteleop.model import MobileManipulator
from mmteleop.quaternion import quat_from_matrix
from mmteleop.robot.joints import N_Q
from mmteleop.state import StepState
from mmteleop.timebase import TimeGrid
from mmteleop.weighting import clamp_eps

HOME_ARM = (1.84, 0.7, -0.35, 0.45, -1.55, 0.25, 0.75, -0.15)
"""Default arm configuration ``q_1 .. q_8`` [rad]: arm forward, elbow bent, away from
singularities and joint limits."""


def home_configuration() -> np.ndarray:
    """Default configuration ``[x, y, phi, q_1 .. q_8]``: platform at the origin, shape (11,)."""
    return np.concatenate([np.zeros(3), np.array(HOME_ARM)])


@dataclass(frozen=True)
class Command:
    """What the operator (or a scenario) asks of the robot for one control step.

    Attributes:
        p_world_target: Desired operating-end position ``x_rd`` [m], shape (3,).
        q_world_target: Desired orientation, unit quaternion wxyz, shape (4,).
        eps: Weighting variable in [0, 1]: 0 platform, 1 arm. Ignored while the
            simulation has an ``eps`` policy (which may read it as ``eps_command``).
        v_y: Lateral slip velocity to inject this step (a disturbance, eq. 4) [m/s];
            added to the simulation's :class:`SlipModel`, if any.
        eps_source: Where ``eps`` came from (recorded as ``StepState.eps_source``).
    """

    p_world_target: np.ndarray
    q_world_target: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0, 0.0]))
    eps: float = 0.0
    v_y: float = 0.0
    eps_source: str = "manual"


@dataclass(frozen=True)
class SlipParams:
    """Lateral slip ``v_y`` of eq. 4 as a disturbance: a constant plus a random walk.

    The random part is an Ornstein-Uhlenbeck process (a random walk pulled back to 0
    with time constant ``tau``) clipped to ``+-v_max``:

    ``u_{k+1} = u_k - (u_k / tau) dt + sigma sqrt(dt) n_k``,  ``n_k ~ N(0, 1)``,
    ``v_y = clip(constant + u, -v_max, v_max)``.

    Attributes:
        constant: Constant slip [m/s].
        sigma: Intensity of the random walk [m/s per sqrt(s)], >= 0 (0: constant only).
        tau: Time constant of the pull back to the constant [s], > 0; the stationary
            standard deviation is ``sigma sqrt(tau / 2)``.
        v_max: Bound of ``|v_y|`` [m/s], > 0.
        seed: Seed of the random numbers (a run is reproducible).
    """

    constant: float = 0.0
    sigma: float = 0.0
    tau: float = 1.0
    v_max: float = 0.5
    seed: int = 0

    def __post_init__(self) -> None:
        values = (self.constant, self.sigma, self.tau, self.v_max)
        if not all(math.isfinite(v) for v in values):
            raise ValueError("slip parameters must be finite")
        if self.sigma < 0.0 or self.tau <= 0.0 or self.v_max <= 0.0:
            raise ValueError("need sigma >= 0, tau > 0 and v_max > 0")


class SlipModel:
    """Seeded generator of the slip ``v_y`` [m/s], one value per control step.

    Args:
        params: Constant, random-walk intensity, bound and seed.
    """

    def __init__(self, params: SlipParams | None = None) -> None:
        self.params = params or SlipParams()
        self.reset()

    def reset(self) -> None:
        """Restart the random walk from 0 with the same seed."""
        self._rng = np.random.default_rng(self.params.seed)
        self._u = 0.0

    def sample(self, dt: float) -> float:
        """The slip for the next step of length ``dt`` [s]."""
        p = self.params
        if p.sigma > 0.0:
            self._u += -(self._u / p.tau) * dt + p.sigma * math.sqrt(dt) * self._rng.normal()
        return float(min(p.v_max, max(-p.v_max, p.constant + self._u)))


class Simulation:
    """The mobile manipulator under the weighted controller, stepped in time.

    The arm's joint position limits (the model's URDF limits, :attr:`joint_limits`)
    are always enforced: as a last resort each step's joint velocities are clipped so
    that no joint ends the step beyond a limit. The default controller also fades out
    joints heading for a limit (``ControllerSettings.joint_limits``), which is inert
    while every joint is more than ``margin`` inside its range, and damps its
    null-space projector near singularities (``ControllerSettings.singularity``),
    inert while the arm's position Jacobian's singular values exceed ``sigma_0``.

    Args:
        model: Kinematic model; defaults to the embedded robot.
        controller: Controller (a :class:`WeightedController`, or its numpy reference
            :class:`ReferenceController`); defaults to :class:`WeightedController`
            defaults plus the model's joint limits and :class:`SingularityDamping`. Its
            ``model`` is set to ``model`` if None; it evaluates the kinematics.
        q0: Initial configuration, shape (11,); defaults to :func:`home_configuration`.
        slip: Random lateral slip added to every command's ``v_y``; None for none.
        eps_policy: Automatic source of ``eps``; None (default) to use the commands'.
    """

    def __init__(
        self,
        model: MobileManipulator | None = None,
        controller: ReferenceController | None = None,
        q0: np.ndarray | None = None,
        slip: SlipModel | None = None,
        eps_policy: EpsPolicy | None = None,
    ) -> None:
        self.model = model or MobileManipulator()
        self.joint_limits = JointLimits.from_model(self.model)
        self._advance = kernels().advance
        self._advance_cache: tuple[JointLimits, float, np.ndarray] | None = None
        if controller is None:
            controller = WeightedController(
                settings=ControllerSettings(
                    joint_limits=self.joint_limits, singularity=SingularityDamping()
                )
            )
        if controller.model is None:
            controller.model = self.model
        self.controller: ReferenceController = controller
        self.q0 = home_configuration() if q0 is None else np.array(q0, dtype=float)
        if self.q0.shape != (N_Q,) or not np.all(np.isfinite(self.q0)):
            raise ValueError(f"q0 must be {N_Q} finite numbers")
        self.q = self.q0.copy()
        self.t = 0.0
        """Simulated time [s]: ``t_base + k dt`` from the step count ``k`` (never summed)."""
        self._restart_clock()
        self.eps = 0.0
        """``eps`` applied at the last step (0 after a reset)."""
        self.slip = slip
        self.eps_policy: EpsPolicy | None = None
        if eps_policy is not None:
            self.set_eps_policy(eps_policy)

    def set_eps_policy(self, policy: EpsPolicy | None, eps0: float | None = None) -> None:
        """Let ``policy`` choose ``eps`` from the next step on (None: the commands' ``eps``).

        The policy starts from ``eps0`` if given, else from the ``eps`` in use, so that
        switching never makes ``eps`` jump.
        """
        if policy is not None:
            policy.reset(self.eps if eps0 is None else clamp_eps(eps0))
        self.eps_policy = policy

    def set_velocity_limits(self, limits: VelocityLimits | None) -> None:
        """Scale ``eta`` down to meet ``limits`` from the next step on (None: no limits)."""
        self.controller.settings = replace(self.controller.settings, velocity_limits=limits)

    def set_gains(self, kp: float | None = None, ko: float | None = None) -> None:
        """Change ``K_p`` and/or ``K_o`` (eqs. 18-19) from the next step on."""
        gains = self.controller.gains
        self.controller.gains = replace(
            gains, kp=gains.kp if kp is None else kp, ko=gains.ko if ko is None else ko
        )

    def ee_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """Current operating-end position (3,) [m] and orientation wxyz (4,)."""
        p, R = self.model.ee_pose(self.q)
        return p, quat_from_matrix(R)

    @property
    def n_joints(self) -> int:
        """Length of a state's ``q`` and ``dq``: the 8 arm joints."""
        return N_Q - 3

    def base_and_joints(self) -> tuple[np.ndarray, np.ndarray]:
        """The platform pose ``(x, y, phi)`` and the arm joints now, fresh copies."""
        return self.q[:3].copy(), self.q[3:].copy()

    def hold_command(self, eps: float) -> Command:
        """A command that holds the current pose: zero errors, so ``eta = 0`` (dead-man)."""
        p, quat = self.ee_pose()
        return Command(p_world_target=p, q_world_target=quat, eps=clamp_eps(eps), v_y=0.0)

    def reset(self, q0: np.ndarray | None = None) -> StepState:
        """Back to the initial (or the given) configuration at ``t = 0``; a zero-velocity state."""
        if q0 is not None:
            q0 = np.array(q0, dtype=float)
            if q0.shape != (N_Q,) or not np.all(np.isfinite(q0)):
                raise ValueError(f"q0 must be {N_Q} finite numbers")
            self.q0 = q0
        self.q = self.q0.copy()
        self.t = 0.0
        self._restart_clock()
        self.eps = 0.0
        if self.slip is not None:
            self.slip.reset()
        if self.eps_policy is not None:
            self.eps_policy.reset(self.eps)
        p, quat = self.ee_pose()
        return StepState(
            t=0.0, p_world_target=p, q_world_target=quat, p_world_ee=p, q_world_ee=quat,
            base=self.q[:3].copy(), q=self.q[3:].copy(),
        )

    def step(self, dt: float, command: Command) -> StepState:
        """One control step of length ``dt`` [s].

        Chooses ``eps`` (the command's, or the policy's), evaluates the controller at
        the current configuration, clips the arm's velocities at the joint limits,
        applies the inputs (and the slip ``v_y``) for ``dt`` and advances time.

        Returns:
            The state at the start of the step together with the inputs applied.
        """
        p_target = np.asarray(command.p_world_target, dtype=float)
        if self.eps_policy is not None:
            kin = self.model.kinematics(self.q)
            context = PolicyContext(
                q=self.q.copy(), p_world_target=p_target, kin=kin,
                eps_command=clamp_eps(command.eps),
            )
            eps = clamp_eps(self.eps_policy.update(self.t, dt, context))
            eps_source = self.eps_policy.name
            self.eps = eps
            out = self.controller.compute(self.q, p_target, command.q_world_target, eps, kin=kin)
        else:  # the fast path: kinematics and controller in one kernel call
            eps = clamp_eps(command.eps)
            eps_source = command.eps_source
            self.eps = eps
            out = self.controller.compute(self.q, p_target, command.q_world_target, eps)
        eta = out.eta
        v_y = float(command.v_y)
        if self.slip is not None:
            v_y += self.slip.sample(dt)
        # clip the arm at its limits as a last resort (stop at the limit), integrate
        # eq. 4, and copy q, in one kernel call: a fresh array, so the state below
        # shares nothing that changes later (the command's arrays are the caller's and
        # the controller's outputs are fresh every step)
        moved = self._advance(self.q, eta, v_y, dt, self._advance_limits())
        v_x, omega = eta[:2].tolist()
        state = StepState(
            t=self.t,
            eps=eps,
            p_world_target=p_target,
            q_world_target=np.asarray(command.q_world_target, dtype=float),
            p_world_ee=out.p_world_ee,
            q_world_ee=out.q_world_ee,
            e_p=out.e_p,
            e_o=out.e_v,
            base=moved[11:14],
            v_x=v_x,
            omega=omega,
            v_y=v_y,
            q=moved[14:22],
            dq=moved[22:30],
            velocity_scale=float(out.velocity_scale),
            eps_source=eps_source,
        )
        self.q = moved[:11]
        self._advance_clock(dt)
        return state

    def _restart_clock(self) -> None:
        """Count steps afresh from the current :attr:`t`."""
        self._t_base = self.t
        self._grid: TimeGrid | None = None
        self._k = 0

    def _advance_clock(self, dt: float) -> None:
        """``t = t_base + k dt`` after one more step of ``dt`` (exact: :class:`TimeGrid`).

        A step of another length than the last ones starts a new count from the
        current ``t``.
        """
        grid = self._grid
        if grid is None or grid.dt != dt:
            self._restart_clock()
            grid = self._grid = TimeGrid.of(dt)
        self._k += 1
        self.t = self._t_base + grid.time(self._k)

    def _advance_limits(self) -> np.ndarray:
        """``[a, lower, upper]`` of :attr:`joint_limits` for ``kernel.advance``, cached."""
        cache = self._advance_cache
        if cache is not None and cache[0] is self.joint_limits and cache[1] == self.model.a:
            return cache[2]
        limits = np.concatenate([[self.model.a], self.joint_limits.lower,
                                 self.joint_limits.upper])
        limits.flags.writeable = False
        self._advance_cache = (self.joint_limits, self.model.a, limits)
        return limits

    def metadata(self) -> dict[str, Any]:
        """Everything needed to interpret a recording of this simulation."""
        settings: ControllerSettings = self.controller.settings
        gains: Gains = self.controller.gains
        w = settings.weights
        return {
            "software_version": __version__,
            "robot": self.model.params.as_dict(),
            "urdf": self.model.urdf_path.name,
            "joint_names": list(self.model.joint_names),
            "q0": [float(v) for v in self.q0],
            "gains": {"kp": gains.kp, "ko": gains.ko},
            "controller": {
                "damping_p": settings.damping_p, "damping_o": settings.damping_o,
                "damping_null": settings.damping_null,
            },
            "singularity": None if settings.singularity is None else {
                "sigma_0": settings.singularity.sigma_0,
                "lambda_max": settings.singularity.lambda_max,
            },
            "tertiary": {
                "k_centre": settings.tertiary.k_centre, "k_manip": settings.tertiary.k_manip,
            },
            "joint_limits": {
                "lower": list(self.joint_limits.lower), "upper": list(self.joint_limits.upper),
                "margin": (
                    settings.joint_limits.margin if settings.joint_limits is not None else None
                ),
            },
            "velocity_limits": (
                None if settings.velocity_limits is None
                else [float(v) for v in settings.velocity_limits.as_array()]
            ),
            "eps_policy": None if self.eps_policy is None else self.eps_policy.name,
            "slip": None if self.slip is None else {
                "constant": self.slip.params.constant, "sigma": self.slip.params.sigma,
                "tau": self.slip.params.tau, "v_max": self.slip.params.v_max,
                "seed": self.slip.params.seed,
            },
            "weights": {
                "b1": w.b1, "b2": w.b2, "a1": w.a1, "a2": w.a2, "a3": w.a3,
                "platform_inputs": list(w.platform_inputs), "arm_inputs": list(w.arm_inputs),
                "normalise": w.normalise,
            },
        }
