"""Simulation of the closed loop for any robot: model + weighted controller + eq. 4.

One :class:`Simulation` for every robot (:class:`mmteleop.model.RobotModel`: the embedded
robot of the paper by default, TIAGo, PR2 or any description). Its states are
:class:`~mmteleop.state.StepState` with ``base = (x, y, phi)``, ``v_x``, ``omega``, ``v_y``
(the slip, plus a holonomic base's lateral input), ``q``/``dq`` the section joints'
positions and velocities in input order.

Beyond the paper (docs/beyond-the-paper.md): the joints' position limits are always
enforced (the default controller fades out joints heading for a limit, and every step
is clipped so that no joint ends beyond one), and the default controller adds damping
to its null-space projector near singular configurations. Both are inert in the paper
scenario (it stays 0.69 rad inside every limit, and the smallest singular value of the
arm's position Jacobian stays above 0.05 > ``sigma_0`` = 0.04), which therefore runs
exactly as with the plain eq. 17. Velocity limits, an automatic ``eps`` policy
(:mod:`mmteleop.control.policies`) and a random slip ``v_y`` (:class:`SlipModel`) are
opt-in.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from mmteleop._version import __version__
from mmteleop.control._advance import pack_advance
from mmteleop.control._compile import kernels
from mmteleop.control.controller import WeightedController
from mmteleop.control.limits import JointLimits, VelocityLimits
from mmteleop.control.policies import EpsPolicy, PolicyContext
from mmteleop.control.reference import ReferenceController
from mmteleop.control.settings import ControllerSettings, Gains, SingularityDamping
from mmteleop.model import BASE_CODES, RobotModel
from mmteleop.quaternion import quat_from_matrix
from mmteleop.robot.description import RobotDescription
from mmteleop.robot.shipped import embedded_description, robot_description
from mmteleop.sim.command import Command
from mmteleop.state import StepState
from mmteleop.timebase import TimeGrid
from mmteleop.weighting import clamp_eps


@functools.cache
def _embedded_home() -> tuple[float, ...]:
    desc = embedded_description()
    home = desc.home_map
    return (*desc.base_home, *(home[j] for j in desc.joints))


def home_configuration() -> np.ndarray:
    """The embedded robot's home ``[x, y, phi, q_1 .. q_8]`` (``embedded.toml``), shape (11,)."""
    return np.array(_embedded_home())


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
    """A robot under the weighted controller, stepped in time (any robot).

    The joints' position limits (the model's URDF limits, :attr:`joint_limits`) are
    always enforced: as a last resort each step's joint velocities are clipped so that
    no joint ends the step beyond a limit. The default controller also fades out
    joints heading for a limit (``ControllerSettings.joint_limits``), which is inert
    while every joint is more than ``margin`` inside its range, and damps its
    null-space projector near singularities (``ControllerSettings.singularity``),
    inert while the joints' position Jacobian's singular values exceed ``sigma_0``.

    Args:
        model: Kinematic model; defaults to the embedded robot.
        controller: Controller (a :class:`WeightedController`, or its numpy reference
            :class:`ReferenceController`); defaults to :class:`WeightedController`
            defaults plus the model's joint limits and :class:`SingularityDamping`. Its
            ``model`` is set to ``model`` if None; it evaluates the kinematics.
        q0: Initial configuration, shape (nq,); defaults to the model's home.
        slip: Random lateral slip added to every command's ``v_y``; None for none.
            Not for a fixed base (ValueError).
        eps_policy: Automatic source of ``eps``; None (default) to use the commands'.
    """

    def __init__(
        self,
        model: RobotModel | None = None,
        controller: ReferenceController | None = None,
        q0: np.ndarray | None = None,
        slip: SlipModel | None = None,
        eps_policy: EpsPolicy | None = None,
    ) -> None:
        self.model = model or RobotModel()
        m = self.model
        self.joint_limits = JointLimits.from_model(m)
        self._advance = kernels().advance
        self._robot = pack_advance(BASE_CODES[m.kind], m.a, m.nq, m.n_base, m.base_q,
                                   m.joint_q, m.joint_nq, self.joint_limits.lower_array,
                                   self.joint_limits.upper_array)
        if controller is None:
            controller = WeightedController(
                settings=ControllerSettings(
                    joint_limits=self.joint_limits, singularity=SingularityDamping()
                )
            )
        if controller.model is None:
            controller.model = m
        self.controller: ReferenceController = controller
        self.q0 = m.home_configuration() if q0 is None else self._checked_q(q0)
        self.q = self.q0.copy()
        self.t = 0.0
        """Simulated time [s]: ``t_base + k dt`` from the step count ``k`` (never summed)."""
        self._restart_clock()
        self.eps = 0.0
        """``eps`` applied at the last step (0 after a reset)."""
        self.slip: SlipModel | None = None
        self.set_slip(slip)
        self.eps_policy: EpsPolicy | None = None
        if eps_policy is not None:
            self.set_eps_policy(eps_policy)

    @classmethod
    def for_robot(cls, robot: str | Path | RobotDescription | None = None) -> Simulation:
        """The simulation of a shipped robot by name, a description file or a description."""
        desc = robot if isinstance(robot, RobotDescription) else robot_description(robot)
        return cls(RobotModel(desc))

    @property
    def description(self) -> RobotDescription:
        """The robot's description (its sections, base, limits: docs/robots.md)."""
        return self.model.description

    @property
    def home_reach(self) -> float:
        """Horizontal distance from the base to the operating end at ``q0`` [m]."""
        p, _ = self.model.ee_pose(self.q0)
        x, y, _ = self.model.base_pose(self.q0)
        return float(math.hypot(p[0] - x, p[1] - y))

    @property
    def has_slip(self) -> bool:
        """Whether the robot's base can slip (any base but a fixed one)."""
        return self.model.n_base > 0

    def _checked_q(self, q0: np.ndarray) -> np.ndarray:
        q0 = np.array(q0, dtype=float)
        if q0.shape != (self.model.nq,) or not np.all(np.isfinite(q0)):
            raise ValueError(f"q0 must be {self.model.nq} finite numbers")
        return q0

    def set_slip(self, slip: SlipModel | None) -> None:
        """The random lateral slip from the next step on (None: none).

        Raises:
            ValueError: a fixed base has no slip.
        """
        if slip is not None and not self.has_slip:
            raise ValueError(f"{self.description.name} has a fixed base: it cannot slip")
        self.slip = slip

    def set_eps_policy(self, policy: EpsPolicy | None, eps0: float | None = None) -> None:
        """Let ``policy`` choose ``eps`` from the next step on (None: the commands' ``eps``).

        The policy starts from ``eps0`` if given, else from the ``eps`` in use, so that
        switching never makes ``eps`` jump.
        """
        if policy is not None:
            policy.reset(self.eps if eps0 is None else clamp_eps(eps0))
        self.eps_policy = policy

    def set_velocity_limits(self, limits: VelocityLimits | bool | None) -> None:
        """Hold ``eta`` within ``limits`` from the next step on.

        Args:
            limits: The limits; True: the model's own (its description's,
                :meth:`VelocityLimits.from_model`); None or False: no limits.
        """
        if limits is True:
            limits = VelocityLimits.from_model(self.model)
        elif limits is False:
            limits = None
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
        """Length of a state's ``q`` and ``dq``: the section joints."""
        return self.model.n_joints

    def base_and_joints(self) -> tuple[np.ndarray, np.ndarray]:
        """The base pose ``(x, y, phi)`` and the section joints' positions now, fresh."""
        return np.array(self.model.base_pose(self.q)), self.model.joint_positions(self.q)

    def hold_command(self, eps: float) -> Command:
        """A command that holds the current pose: zero errors, so ``eta = 0`` (dead-man)."""
        p, quat = self.ee_pose()
        return Command(p_world_target=p, q_world_target=quat, eps=clamp_eps(eps), v_y=0.0)

    def reset(self, q0: np.ndarray | None = None) -> StepState:
        """Back to the initial (or the given) configuration at ``t = 0``; a zero-velocity state."""
        if q0 is not None:
            self.q0 = self._checked_q(q0)
        self.q = self.q0.copy()
        self.t = 0.0
        self._restart_clock()
        self.eps = 0.0
        if self.slip is not None:
            self.slip.reset()
        if self.eps_policy is not None:
            self.eps_policy.reset(self.eps)
        p, quat = self.ee_pose()
        base, joints = self.base_and_joints()
        return StepState(
            t=0.0, p_world_target=p, q_world_target=quat, p_world_ee=p, q_world_ee=quat,
            base=base, q=joints, dq=np.zeros(self.n_joints),
        )

    def step(self, dt: float, command: Command) -> StepState:
        """One control step of length ``dt`` [s].

        Chooses ``eps`` (the command's, or the policy's), evaluates the controller at
        the current configuration, clips the joints' velocities at their limits,
        applies the inputs (and the slip ``v_y``) for ``dt`` and advances time.

        Returns:
            The state at the start of the step together with the inputs applied.
        """
        p_target = np.asarray(command.p_world_target, dtype=float)
        if self.eps_policy is not None:
            kin = self.model.kinematics(self.q)
            context = PolicyContext(
                q=self.q.copy(), p_world_target=p_target, kin=kin,
                eps_command=clamp_eps(command.eps), n_base=self.model.n_base,
                base=self.model.base_pose(self.q),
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
        v_y = 0.0
        if self.has_slip:  # a fixed base cannot slip
            v_y = float(command.v_y)
            if self.slip is not None:
                v_y += self.slip.sample(dt)
        # clip the joints at their limits as a last resort (stop at the limit), integrate
        # eq. 4, and copy the pose and joints before the step, in one kernel call: a fresh
        # array, so the state below shares nothing that changes later (the command's
        # arrays are the caller's and the controller's outputs are fresh every step)
        moved = self._advance(self.q, eta, v_y, dt, self._robot)
        m = self.model
        nq, nj = m.nq, m.n_joints
        if m.n_base == 3:
            v_x, v_lat, omega = eta[:3].tolist()
            v_y += v_lat
        elif m.n_base == 2:
            v_x, omega = eta[:2].tolist()
        else:
            v_x, omega = 0.0, 0.0
        state = StepState(
            t=self.t,
            eps=eps,
            p_world_target=p_target,
            q_world_target=np.asarray(command.q_world_target, dtype=float),
            p_world_ee=out.p_world_ee,
            q_world_ee=out.q_world_ee,
            e_p=out.e_p,
            e_o=out.e_v,
            base=moved[nq:nq + 3],
            v_x=v_x,
            omega=omega,
            v_y=v_y,
            q=moved[nq + 3:nq + 3 + nj],
            dq=moved[nq + 3 + nj:],
            velocity_scale=float(out.velocity_scale),
            eps_source=eps_source,
        )
        self.q = moved[:nq]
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

    def metadata(self) -> dict[str, Any]:
        """Everything needed to interpret a recording of this simulation."""
        return _metadata(self)


def _metadata(sim: Simulation) -> dict[str, Any]:
    """Everything needed to interpret a recording of ``sim`` (:meth:`Simulation.metadata`)."""
    from mmteleop.robot.recorded import description_metadata

    settings: ControllerSettings = sim.controller.settings
    gains: Gains = sim.controller.gains
    w = settings.weights
    desc = sim.description
    base_names = desc.base_joints or (() if desc.base_kind == "fixed" else ("x", "y", "phi"))
    return {
        "software_version": __version__,
        "robot_description": description_metadata(desc),
        "urdf": desc.urdf_path.name,
        "joint_names": [*base_names, *desc.joints],
        "q0": [float(v) for v in sim.q0],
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
            # JSON has no infinity: a continuous joint's missing limit is null
            "lower": [float(v) if math.isfinite(v) else None for v in sim.joint_limits.lower],
            "upper": [float(v) if math.isfinite(v) else None for v in sim.joint_limits.upper],
            "margin": (
                settings.joint_limits.margin if settings.joint_limits is not None else None
            ),
        },
        "velocity_limits": (
            None if settings.velocity_limits is None
            else [float(v) for v in settings.velocity_limits.as_array()]
        ),
        "eps_policy": None if sim.eps_policy is None else sim.eps_policy.name,
        "slip": None if sim.slip is None else {
            "constant": sim.slip.params.constant, "sigma": sim.slip.params.sigma,
            "tau": sim.slip.params.tau, "v_max": sim.slip.params.v_max,
            "seed": sim.slip.params.seed,
        },
        "weights": {
            "b1": w.b1, "b2": w.b2, "a1": w.a1, "a2": w.a2, "a3": w.a3,
            "normalise": w.normalise, "rule": desc.rule,
            "section_sizes": list(desc.section_sizes),
        },
    }
