"""Scripted runs: the paper's Section 3 timeline (targets and ``eps`` over time)."""

from __future__ import annotations

import bisect
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from mmteleop.quaternion import quat_from_matrix
from mmteleop.simulation import Command, Simulation
from mmteleop.state import StepState


@dataclass(frozen=True)
class Segment:
    """From ``t_start`` on (until the next segment), hold this ``eps`` and target.

    Attributes:
        t_start: Start time of the segment [s].
        eps: Weighting variable during the segment.
        p_world_target: Target position [m], shape (3,).
        q_world_target: Target orientation wxyz, shape (4,).
    """

    t_start: float
    eps: float
    p_world_target: tuple[float, float, float]
    q_world_target: tuple[float, float, float, float]


@dataclass(frozen=True)
class Scenario:
    """A piecewise-constant timeline of targets and ``eps``.

    Attributes:
        name: Short name (``mmteleop scenario NAME``).
        description: One line for ``--help`` and recordings.
        duration: Length of the run [s].
        segments: Segments sorted by ``t_start``, the first at 0.
        v_y: Lateral slip applied throughout [m/s] (a disturbance).
    """

    name: str
    description: str
    duration: float
    segments: tuple[Segment, ...]
    v_y: float = 0.0

    def segment_at(self, t: float) -> Segment:
        """The segment in force at time ``t``."""
        starts = [s.t_start for s in self.segments]
        i = max(0, bisect.bisect_right(starts, t) - 1)
        return self.segments[i]

    def command_at(self, t: float) -> Command:
        """The command at time ``t`` [s] since the start of the scenario."""
        seg = self.segment_at(t)
        return Command(
            p_world_target=np.array(seg.p_world_target),
            q_world_target=np.array(seg.q_world_target),
            eps=seg.eps,
            v_y=self.v_y,
        )


def _rot_quat(R: np.ndarray) -> tuple[float, float, float, float]:
    q = quat_from_matrix(R)
    return (float(q[0]), float(q[1]), float(q[2]), float(q[3]))


PAPER_TARGET_1 = (1.45, 0.55, 0.50)
"""Section 3, first point [m]: about 1 m from the start in XY and 0.10 m lower, a
change only the arm can make."""
PAPER_TARGET_2 = (1.50, -0.30, 0.35)
"""Section 3, second point [m]: to the right of the platform and low, so that at
``eps = 0.6`` the platform backs up to make room while the arm reaches (Fig. 5)."""
PAPER_TARGET_3 = (1.60, -1.00, 0.70)
"""Section 3, third point [m]: ahead of the platform, 0.35 m higher."""
# Tool pointing straight down, its x axis along world +x: one orientation throughout.
PAPER_ORIENTATION = _rot_quat(np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]]))


def paper_scenario() -> Scenario:
    """Section 3 of the paper: three points, ``eps`` switched in real time.

    ``eps = 0`` on [0, 5), 1 on [5, 10), 0 on [10, 12.3), 0.6 on [12.3, 20), 0.4 on
    [20, 30]; target 1 from t = 0, target 2 from t = 10, target 3 from t = 20; one
    desired orientation throughout.
    """
    o = PAPER_ORIENTATION
    return Scenario(
        name="paper",
        description="Section 3 of the paper: three targets, eps = 0, 1, 0, 0.6, 0.4",
        duration=30.0,
        segments=(
            Segment(0.0, 0.0, PAPER_TARGET_1, o),
            Segment(5.0, 1.0, PAPER_TARGET_1, o),
            Segment(10.0, 0.0, PAPER_TARGET_2, o),
            Segment(12.3, 0.6, PAPER_TARGET_2, o),
            Segment(20.0, 0.4, PAPER_TARGET_3, o),
        ),
    )


SCENARIOS: dict[str, Callable[[], Scenario]] = {"paper": paper_scenario}
"""Scenarios by name."""


def run_scenario(
    scenario: Scenario,
    dt: float = 0.001,
    sim: Simulation | None = None,
    on_step: Callable[[StepState], None] | None = None,
) -> list[StepState]:
    """Run a scenario headless from the simulation's initial configuration.

    Args:
        scenario: The timeline.
        dt: Control period [s].
        sim: The simulation; a default one if None. It is reset first.
        on_step: Called with every state (e.g. a recorder's ``write``).

    Returns:
        One state per control step, ``t`` from 0 to ``duration`` inclusive.
    """
    sim = sim or Simulation()
    sim.reset()
    n_steps = int(round(scenario.duration / dt)) + 1
    states: list[StepState] = []
    for k in range(n_steps):
        state = sim.step(dt, scenario.command_at(k * dt))
        states.append(state)
        if on_step is not None:
            on_step(state)
    return states
