"""The closed loop for any described robot: :class:`RobotModel` + :class:`RobotController`.

:class:`RobotSimulation` has the surface of :class:`mmteleop.sim.simulation.Simulation`
that scenarios, recordings and the served loop use (``reset``, ``step``, ``ee_pose``,
``hold_command``, ``set_gains``, ``set_velocity_limits``, ``metadata``, ``q``, ``t``,
``eps``), for a robot of ``k`` sections (docs/robots.md). Its states are
:class:`~mmteleop.state.StepState` with ``base = (x, y, phi)``, ``v_x``, ``omega`` (and
``v_y`` for a holonomic base: a commanded input, not slip), ``q``/``dq`` the section
joints' positions and velocities in input order.

Not for described robots (yet): automatic ``eps`` policies, the random slip, the
tertiary objective (see :mod:`mmteleop.control.any_robot`).
"""

from __future__ import annotations

import logging
from dataclasses import replace
from typing import Any

import numpy as np

from mmteleop._version import __version__
from mmteleop.control.any_robot import RobotController
from mmteleop.control.limits import VelocityLimits
from mmteleop.control.policies import EpsPolicy
from mmteleop.quaternion import quat_from_matrix
from mmteleop.robot.description import RobotDescription
from mmteleop.robot_model import RobotModel
from mmteleop.sim.simulation import Command
from mmteleop.state import StepState
from mmteleop.weighting import clamp_eps

__all__ = ["RobotSimulation", "description_from_metadata", "description_metadata"]

logger = logging.getLogger(__name__)


def description_metadata(desc: RobotDescription) -> dict[str, Any]:
    """The whole description as plain data, for a recording's metadata (``robot_description``)."""
    return {
        "name": desc.name,
        "urdf": str(desc.urdf_path),
        "frame": desc.frame,
        "base": {"kind": desc.base_kind, "a": desc.a, "joints": list(desc.base_joints),
                 "home": list(desc.base_home)},
        "sections": [{"name": s.name, "joints": list(s.joints),
                      "activation": None if s.activation is None
                      else [list(p) for p in s.activation]}
                     for s in desc.all_sections],
        "input_names": list(desc.input_names),
        "joints": list(desc.joints),
        "locked": list(desc.locked),
        "home": {k: v for k, v in desc.home},
        "velocity_limits": list(desc.velocity_limits),
        "weighting": desc.rule,
        "package_dirs": list(desc.package_dirs),
        "source": desc.source,
    }


def description_from_metadata(meta: dict[str, Any]) -> RobotDescription | None:
    """The robot a recording was made with, from its ``robot_description`` metadata.

    None for a recording of the embedded robot, or if the recorded URDF is not found
    on this machine (then the embedded robot is drawn, with a warning by the caller).
    """
    from pathlib import Path

    from mmteleop.exceptions import ParamsError
    from mmteleop.robot.description import parse_description

    rd = meta.get("robot_description")
    if not isinstance(rd, dict) or not isinstance(rd.get("source"), dict):
        return None
    try:
        return parse_description(dict(rd["source"]), f"<recorded {rd.get('name')}>",
                                 Path(str(rd.get("urdf"))),
                                 tuple(str(d) for d in rd.get("package_dirs", [])))
    except (ParamsError, TypeError, ValueError):
        return None


class RobotSimulation:
    """A described robot under the weighted controller, stepped in time.

    Args:
        description: The robot.
        controller: Its controller; default :class:`RobotController` (velocity limits
            from the description off until :meth:`set_velocity_limits`).
    """

    def __init__(
        self, description: RobotDescription, controller: RobotController | None = None
    ) -> None:
        self.description = description
        self.model = RobotModel(description)
        self.controller = controller or RobotController(self.model, velocity_limits=False)
        self.q0 = self.model.home_configuration()
        self.q = self.q0.copy()
        self.t = 0.0
        self.eps = 0.0
        self.slip = None
        self.eps_policy: EpsPolicy | None = None

    # ------------------------------------------------------------------ settings

    def set_eps_policy(self, policy: EpsPolicy | None, eps0: float | None = None) -> None:
        """Only None: automatic ``eps`` policies are the embedded robot's (for now); a
        policy given (the page's ε source) is ignored with a warning, ``eps`` stays manual.
        """
        if policy is not None:
            logger.warning("automatic eps policies need the embedded robot (for now); "
                           "eps stays manual")
        self.eps_policy = None

    def set_velocity_limits(self, limits: VelocityLimits | bool | None) -> None:
        """Scale ``eta`` to the description's velocity limits (anything but None/False: on)."""
        self.controller.use_velocity_limits = limits is not None and limits is not False

    def set_gains(self, kp: float | None = None, ko: float | None = None) -> None:
        """Change ``K_p`` and/or ``K_o`` (eqs. 18-19) from the next step on."""
        g = self.controller.gains
        self.controller.gains = replace(g, kp=g.kp if kp is None else kp,
                                        ko=g.ko if ko is None else ko)

    # ------------------------------------------------------------------ stepping

    def ee_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """Current operating-frame position (3,) [m] and orientation wxyz (4,)."""
        p, R = self.model.ee_pose(self.q)
        return p, quat_from_matrix(R)

    @property
    def n_joints(self) -> int:
        """Length of a state's ``q`` and ``dq``: the section joints."""
        return self.model.n_inputs - self.model.n_base

    def base_and_joints(self) -> tuple[np.ndarray, np.ndarray]:
        """The base pose ``(x, y, phi)`` and the section joints' positions now."""
        return np.array(self.model.base_pose(self.q)), self.model.joint_positions(self.q)

    def hold_command(self, eps: float) -> Command:
        """A command that holds the current pose (zero errors, ``eta = 0``)."""
        p, quat = self.ee_pose()
        return Command(p_world_target=p, q_world_target=quat, eps=clamp_eps(eps), v_y=0.0)

    def reset(self, q0: np.ndarray | None = None) -> StepState:
        """Back to the home (or the given) configuration at ``t = 0``."""
        if q0 is not None:
            q0 = np.array(q0, dtype=float)
            if q0.shape != (self.model.nq,) or not np.all(np.isfinite(q0)):
                raise ValueError(f"q0 must be {self.model.nq} finite numbers")
            self.q0 = q0
        self.q = self.q0.copy()
        self.t, self.eps = 0.0, 0.0
        p, quat = self.ee_pose()
        return StepState(
            t=0.0, p_world_target=p, q_world_target=quat, p_world_ee=p, q_world_ee=quat,
            base=np.array(self.model.base_pose(self.q)), q=self.model.joint_positions(self.q),
            dq=np.zeros(self.model.n_inputs - self.model.n_base),
        )

    def step(self, dt: float, command: Command) -> StepState:
        """One control step of length ``dt`` [s]: controller, then integration.

        Returns:
            The state at the start of the step together with the inputs applied.
        """
        eps = clamp_eps(command.eps)
        self.eps = eps
        p_target = np.asarray(command.p_world_target, dtype=float)
        quat_target = np.asarray(command.q_world_target, dtype=float)
        out = self.controller.compute(self.q, p_target, quat_target, eps)
        m = self.model
        eta = np.asarray(out.eta)
        base_u = eta[:m.n_base].tolist()
        v_x, omega, v_y = 0.0, 0.0, 0.0
        if m.n_base == 2:
            v_x, omega = base_u
        elif m.n_base == 3:
            v_x, v_y, omega = base_u
        q_next = m.integrate(self.q, eta, dt)
        joints = m.joint_positions(self.q)
        dq = (m.joint_positions(q_next) - joints) / dt  # after the limit clip
        state = StepState(
            t=self.t, eps=eps, p_world_target=p_target, q_world_target=quat_target,
            p_world_ee=out.p_world_ee, q_world_ee=out.q_world_ee, e_p=out.e_p, e_o=out.e_v,
            base=np.array(m.base_pose(self.q)), v_x=v_x, omega=omega, v_y=v_y, q=joints,
            dq=np.where(np.isfinite(m.joint_lower), dq, eta[m.n_base:]),
            velocity_scale=float(out.velocity_scale), eps_source=command.eps_source,
        )
        self.q = q_next
        self.t += dt
        return state

    def metadata(self) -> dict[str, Any]:
        """Everything needed to interpret a recording of this simulation."""
        st, g = self.controller.settings, self.controller.gains
        desc = self.description
        return {
            "software_version": __version__,
            "robot_description": description_metadata(desc),
            "urdf": desc.urdf_path.name,
            "joint_names": ["x", "y", "phi", *desc.joints],
            "q0": [float(v) for v in self.q0],
            "gains": {"kp": g.kp, "ko": g.ko},
            "controller": {"damping_p": st.damping_p, "damping_o": st.damping_o,
                           "damping_null": st.damping_null},
            "velocity_limits": (list(desc.velocity_limits)
                                if self.controller.use_velocity_limits else None),
            "eps_policy": None,
            "slip": None,
            "weights": {"b1": st.weights.b1, "b2": st.weights.b2, "a1": st.weights.a1,
                        "a2": st.weights.a2, "a3": st.weights.a3,
                        "normalise": st.weights.normalise, "rule": desc.rule,
                        "section_sizes": list(desc.section_sizes)},
        }
