"""What the served control loop is built from, as a value another process can build it
from (:mod:`mmteleop.runtime.loop_process`)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from mmteleop.model import RobotModel
    from mmteleop.robot.description import RobotDescription
    from mmteleop.runtime.loop import ControlLoop
    from mmteleop.sim.simulation import Simulation


@dataclass(frozen=True)
class LoopSpec:
    """The served loop (``mmteleop serve``): the robot, the rate, the scheduling.

    The default simulation has the velocity limits of
    :class:`~mmteleop.control.limits.VelocityLimits` on, so that no target (too far, too
    high, beyond the arm's reach) can command more than a real robot could do; plots
    and trails are sampled at ``history_rate``.

    Attributes:
        rate: Control rate [Hz].
        realtime: Real-time scheduling where permitted (``SCHED_FIFO``; see
            :class:`~mmteleop.runtime.loop.ControlLoop`).
        keep_cpus_awake: With ``realtime``, also keep CPUs out of deep idle states
            while the loop runs (``serve --realtime``; costs power; off by default).
        robot: A shipped robot's name or a description file (docs/robots.md); None or
            ``"embedded"``: the embedded robot. A described robot's velocity limits are
            its description's.
        history_rate: Sampling rate of the plots' and trails' history [Hz].
        stats_window: Window of the loop's timing statistics [s].
    """

    rate: float = 200.0
    realtime: bool = True
    keep_cpus_awake: bool = False
    robot: str | None = None
    history_rate: float = 20.0
    stats_window: float = 5.0

    def describe(self) -> RobotDescription:
        """The robot's description alone: quick, neither Pinocchio nor a kernel (the
        page's process checks it before it starts the loop's: issue 23).

        Raises:
            MmteleopError: the robot's description cannot be read (one line).
        """
        from mmteleop.robot.shipped import robot_description

        return robot_description(self.robot)

    def build_sim(self, model: RobotModel | None = None) -> Simulation:
        """The simulation alone, velocity-limited (of ``model``, if given)."""
        from mmteleop.sim.simulation import Simulation

        sim = Simulation(model) if model is not None else Simulation.for_robot(self.robot)
        sim.set_velocity_limits(True)
        return sim

    def build(self) -> ControlLoop:
        """The loop, not started."""
        from mmteleop.runtime.loop import ControlLoop

        return ControlLoop(self.build_sim(), rate=self.rate, history_rate=self.history_rate,
                           realtime=self.realtime, keep_cpus_awake=self.keep_cpus_awake,
                           stats_window=self.stats_window)
