"""Simulation of the closed loop: model + weighted controller + integration of eq. 4."""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from mmteleop._version import __version__
from mmteleop.controller import ControllerSettings, Gains, WeightedController
from mmteleop.model import N_Q, MobileManipulator
from mmteleop.quaternion import quat_from_matrix
from mmteleop.state import StepState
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
        eps: Weighting variable in [0, 1]: 0 platform, 1 arm.
        v_y: Lateral slip velocity to inject this step (a disturbance, eq. 4) [m/s].
    """

    p_world_target: np.ndarray
    q_world_target: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0, 0.0]))
    eps: float = 0.0
    v_y: float = 0.0


class Simulation:
    """The mobile manipulator under the weighted controller, stepped in time.

    Args:
        model: Kinematic model; defaults to the embedded robot.
        controller: Controller; defaults to :class:`WeightedController` defaults.
        q0: Initial configuration, shape (11,); defaults to :func:`home_configuration`.
    """

    def __init__(
        self,
        model: MobileManipulator | None = None,
        controller: WeightedController | None = None,
        q0: np.ndarray | None = None,
    ) -> None:
        self.model = model or MobileManipulator()
        self.controller = controller or WeightedController()
        self.q0 = home_configuration() if q0 is None else np.array(q0, dtype=float)
        if self.q0.shape != (N_Q,) or not np.all(np.isfinite(self.q0)):
            raise ValueError(f"q0 must be {N_Q} finite numbers")
        self.q = self.q0.copy()
        self.t = 0.0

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

    def hold_command(self, eps: float) -> Command:
        """A command that holds the current pose: zero errors, so ``eta = 0`` (dead-man)."""
        p, quat = self.ee_pose()
        return Command(p_world_target=p, q_world_target=quat, eps=clamp_eps(eps), v_y=0.0)

    def reset(self, q0: np.ndarray | None = None) -> StepState:
        """Back to the initial (or the given) configuration at ``t = 0``; a zero-velocity state."""
        if q0 is not None:
            self.q0 = np.array(q0, dtype=float)
        self.q = self.q0.copy()
        self.t = 0.0
        p, quat = self.ee_pose()
        return StepState(
            t=0.0, p_world_target=p, q_world_target=quat, p_world_ee=p, q_world_ee=quat,
            base=self.q[:3].copy(), q=self.q[3:].copy(),
        )

    def step(self, dt: float, command: Command) -> StepState:
        """One control step of length ``dt`` [s].

        Evaluates the controller at the current configuration, applies the inputs (and
        the slip ``v_y``) for ``dt`` and advances time.

        Returns:
            The state at the start of the step together with the inputs applied.
        """
        eps = clamp_eps(command.eps)
        kin = self.model.kinematics(self.q)
        out = self.controller.compute(kin, command.p_world_target, command.q_world_target, eps)
        eta = out.eta
        state = StepState(
            t=self.t,
            eps=eps,
            p_world_target=np.asarray(command.p_world_target, dtype=float),
            q_world_target=np.asarray(command.q_world_target, dtype=float),
            p_world_ee=kin.p_world_ee,
            q_world_ee=out.q_world_ee,
            e_p=out.e_p,
            e_o=out.e_v,
            base=self.q[:3].copy(),
            v_x=float(eta[0]),
            omega=float(eta[1]),
            v_y=float(command.v_y),
            q=self.q[3:].copy(),
            dq=eta[2:].copy(),
        )
        self.q = self.model.integrate(self.q, eta, command.v_y, dt)
        self.t += dt
        return state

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
            "controller": {"damping_p": settings.damping_p, "damping_o": settings.damping_o},
            "weights": {
                "b1": w.b1, "b2": w.b2, "a1": w.a1, "a2": w.a2, "a3": w.a3,
                "platform_inputs": list(w.platform_inputs), "arm_inputs": list(w.arm_inputs),
                "normalise": w.normalise,
            },
        }
