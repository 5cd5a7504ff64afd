"""Ghost robots: other controllers on the operator's input, stepped by the control thread.

A ghost is a :class:`~mmteleop.sim.simulation.Simulation` of its own (its own model,
its own controller from :data:`~mmteleop.control.controllers.CONTROLLERS`, its own
state) that receives, every time it steps, the robot's target and the ``eps`` the
robot applied (whatever chose it: the slider, a policy, a scenario), with the robot's
gains and velocity limits. It starts from the robot's configuration when added, and
goes back to the robot's home configuration with it on a reset.

**The robot is never slowed.** The control thread steps the ghosts after the robot's
own step (its state is already published), and only as much as the period allows: a
ghost steps every ``stride``-th control step (1: every step), the ghosts' turns
spread over the steps, with a step of the simulated time since its last one (so it
stays in time with the robot). The stride is chosen from the ghosts' measured step
times so that on average they take at most :data:`GHOST_BUDGET` of the period; the
page shows the resulting rate (:meth:`GhostSet.status`).
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np

from mmteleop.control.controllers import CONTROLLERS, make_controller
from mmteleop.exceptions import UsageError
from mmteleop.runtime.history import History, HistorySnapshot
from mmteleop.sim.command import Command
from mmteleop.state import StepState

if TYPE_CHECKING:  # a ghost's model and simulation: loaded by the loop, not the page
    from mmteleop.robot.description import RobotDescription
    from mmteleop.sim.simulation import Simulation

__all__ = ["GHOST_BUDGET", "MAX_GHOSTS", "Ghost", "GhostSet", "GhostStatus"]

MAX_GHOSTS = 2
"""Most ghosts at a time."""
GHOST_BUDGET = 0.35
"""Share of the control period the ghosts may take on average."""
MAX_STRIDE = 100
"""Coarsest stride (at 1 kHz: each ghost at 10 Hz)."""
_EMA = 0.05


@dataclass(frozen=True)
class GhostStatus:
    """What the page shows of the ghosts.

    Attributes:
        names: The ghosts' controller names, in the order they were added.
        stride: Each ghost steps every ``stride``-th control step.
        rate: Each ghost's step rate [Hz].
        step_us: Mean time of one ghost step [us], per ghost.
    """

    names: tuple[str, ...]
    stride: int
    rate: float
    step_us: tuple[float, ...]

    def summary(self) -> str:
        """One line: ``"exact-pinv, pink: every step (1000 Hz)"``, or ``"none"``."""
        if not self.names:
            return "none"
        when = "every step" if self.stride == 1 else f"every {self.stride} steps"
        return f"{', '.join(self.names)}: {when} ({self.rate:.0f} Hz)"


class Ghost:
    """One ghost robot: a controller on a simulation of its own.

    Args:
        name: Its controller's name (a key of :data:`CONTROLLERS`).
        q0: Its initial configuration (nq,).
        home: The configuration a reset brings it back to (nq,).
        t0: Its simulated time at the start [s].
        history_rate: Sampling rate of its history [Hz].
        history_capacity: Samples its history holds.
        robot: The robot (a model of its own is built from it); default: the embedded one.
    """

    def __init__(self, name: str, q0: np.ndarray, home: np.ndarray, t0: float,
                 history_rate: float, history_capacity: int,
                 robot: RobotDescription | None = None) -> None:
        from mmteleop.model import RobotModel
        from mmteleop.sim.simulation import Simulation

        model = RobotModel(robot)
        self.name = name
        self.description = CONTROLLERS[name].description
        self.sim = Simulation(model, make_controller(name, model), q0=np.array(home, float))
        self.sim.q = np.array(q0, dtype=float)
        self.sim.t = float(t0)
        self.history = History(history_capacity, self.sim.n_joints)
        self._sample_period = 1.0 / history_rate
        self._next_sample = float(t0)
        self.latest: StepState = self._still_state()
        self.step_seconds = self._warm_up()
        """Running mean of one step's duration [s]."""

    def _warm_up(self) -> float:
        """Evaluate the controller twice where it stands (builds what it builds on its
        first call, e.g. pink's QP); the second call's duration [s]."""
        sim, s = self.sim, self.latest
        sim.controller.compute(sim.q, s.p_world_ee, s.q_world_ee, 0.0)
        start = time.perf_counter()
        sim.controller.compute(sim.q, s.p_world_ee, s.q_world_ee, 0.0)
        return time.perf_counter() - start

    def _still_state(self) -> StepState:
        sim = self.sim
        p, quat = sim.ee_pose()
        base, joints = sim.base_and_joints()
        return StepState(t=sim.t, p_world_target=p, q_world_target=quat, p_world_ee=p,
                         q_world_ee=quat, base=base, q=joints, dq=np.zeros(sim.n_joints))

    def reset(self) -> None:
        """Back to its home configuration at ``t = 0``; its history forgotten."""
        self.latest = self.sim.reset()
        self.history.clear()
        self._next_sample = 0.0

    def step_to(self, t: float, command: Command, like: Simulation) -> None:
        """Step from its time to ``t`` [s] (one step) on ``command``, gains and velocity
        limits as ``like``'s. Nothing happens if it is already at ``t``."""
        sim = self.sim
        dt = t - sim.t
        if dt <= 1e-12:
            return
        ctrl, main = sim.controller, like.controller
        if ctrl.gains is not main.gains:
            ctrl.gains = main.gains
        limits = main.settings.velocity_limits
        if ctrl.settings.velocity_limits is not limits:
            ctrl.settings = replace(ctrl.settings, velocity_limits=limits)
        start = time.perf_counter()
        state = sim.step(dt, command)
        self.step_seconds += _EMA * (time.perf_counter() - start - self.step_seconds)
        self.latest = state
        if state.t >= self._next_sample - 1e-9:
            self.history.push(state)
            self._next_sample = state.t + self._sample_period


class GhostSet:
    """The ghosts of one control loop (up to :data:`MAX_GHOSTS`).

    :meth:`add`, :meth:`remove` and :meth:`clear` may be called from any thread (a
    ghost is built in the caller's thread, then swapped in); :meth:`step` and
    :meth:`reset` are the control thread's.

    Args:
        period: The control period [s].
        history_rate: Sampling rate of the ghosts' histories [Hz].
        history_capacity: Samples each ghost's history holds.
        budget: Share of the period the ghosts may take on average.
    """

    def __init__(self, period: float, history_rate: float, history_capacity: int,
                 budget: float = GHOST_BUDGET) -> None:
        self.period = float(period)
        self.budget = float(budget)
        self.history_rate = float(history_rate)
        self.history_capacity = int(history_capacity)
        self._ghosts: tuple[Ghost, ...] = ()
        self._lock = threading.Lock()
        self._tick = 0
        self.stride = 1
        self.last_error: str | None = None
        """Why the last ghost that failed was dropped (a step raised)."""

    @property
    def ghosts(self) -> tuple[Ghost, ...]:
        """The ghosts now (an immutable snapshot)."""
        return self._ghosts

    def add(self, name: str, like: Simulation) -> Ghost:
        """A new ghost running controller ``name``, from ``like``'s configuration and time.

        Raises:
            ValueError: :data:`MAX_GHOSTS` ghosts already, or ``name`` already runs.
            UsageError: an unknown controller.
            ExtraMissingError: the controller's extra is not installed.
        """
        if name not in CONTROLLERS:  # (a browser may send any text for the dropdown)
            shown = name if len(name) <= 40 else name[:40] + "…"
            raise UsageError(f"unknown controller {shown!r}; choose one of "
                             f"{', '.join(sorted(CONTROLLERS))}")
        if len(self._ghosts) >= MAX_GHOSTS:
            raise ValueError(f"at most {MAX_GHOSTS} ghosts")
        if any(g.name == name for g in self._ghosts):
            raise ValueError(f"a {name} ghost already runs")
        ghost = Ghost(name, like.q.copy(), like.q0.copy(), like.t, self.history_rate,
                      self.history_capacity, like.description)
        with self._lock:
            if len(self._ghosts) >= MAX_GHOSTS:
                raise ValueError(f"at most {MAX_GHOSTS} ghosts")
            self._ghosts = (*self._ghosts, ghost)
        return ghost

    def remove(self, name: str) -> bool:
        """Drop the ghost running ``name``; False if there is none."""
        with self._lock:
            kept = tuple(g for g in self._ghosts if g.name != name)
            removed = len(kept) != len(self._ghosts)
            self._ghosts = kept
        return removed

    def clear(self) -> None:
        """Drop every ghost."""
        with self._lock:
            self._ghosts = ()
        self.stride = 1

    def reset(self) -> None:
        """Every ghost back to its home configuration at ``t = 0`` (control thread)."""
        for ghost in self._ghosts:
            ghost.reset()

    def step(self, state: StepState, command: Command, like: Simulation) -> None:
        """Let the ghosts whose turn it is catch up with the robot's step ``state``.

        Each gets ``command``'s target and ``state.eps`` (the ``eps`` the robot applied)
        and steps to the robot's time after the step. Control thread only.
        """
        ghosts = self._ghosts
        if not ghosts:
            return
        self._tick += 1
        stride = self.stride
        cmd = Command(command.p_world_target, command.q_world_target, state.eps,
                      command.v_y, state.eps_source)
        t_end = like.t
        n = len(ghosts)
        for i, ghost in enumerate(ghosts):
            # turns spread over the stride: ghost i on ticks i*stride/n apart
            if (self._tick + (i * stride) // n) % stride == 0:
                try:
                    ghost.step_to(t_end, cmd, like)
                except Exception as exc:  # a ghost never stops the robot: drop it
                    self.last_error = f"{ghost.name}: {type(exc).__name__}: {exc}"
                    self.remove(ghost.name)
        cost = sum(g.step_seconds for g in ghosts)
        self.stride = min(MAX_STRIDE, max(1, math.ceil(cost / (self.budget * self.period))))

    def snapshots(self) -> list[tuple[str, StepState, HistorySnapshot]]:
        """``(name, latest state, history)`` of every ghost, for the page."""
        return [(g.name, g.latest, g.history.snapshot()) for g in self._ghosts]

    def status(self) -> GhostStatus:
        """Names, stride, rate and step times of the ghosts now."""
        ghosts = self._ghosts
        stride = self.stride if ghosts else 1
        return GhostStatus(tuple(g.name for g in ghosts), stride,
                           1.0 / (self.period * stride),
                           tuple(g.step_seconds * 1e6 for g in ghosts))
