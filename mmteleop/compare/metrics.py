"""What the compare table measures of one run, per ``eps`` segment of its scenario.

For each segment ``[t_start, t_end)`` of a :class:`~mmteleop.sim.scenario.Scenario` and
each run (a list of :class:`~mmteleop.state.StepState`, one per control step of
``dt``): the integrated errors ``int |e_p| dt`` [m s] (eq. 18) and ``int |e_v| dt`` [s]
(eq. 20, departure 10), the errors at the segment's last step, the platform's travel
[m] and turning [rad], the arm's joint travel (sum over the joints of ``int |qdot_i|
dt``) [rad], and for a segment where one section should be still (Section 3: the arm
at ``eps = 0``, the platform at ``eps = 1``) the largest speed of that section's inputs
(``|qdot_i|`` [rad/s] or ``max(|v_x|, |omega|)`` [m/s, rad/s]) and whether it was
exactly 0 at every step.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from mmteleop.sim.scenario import Scenario
from mmteleop.state import StepState

__all__ = ["SegmentMetrics", "segment_metrics", "still_section"]


def still_section(eps: float) -> str | None:
    """The section that Section 3 keeps still at ``eps``: ``"arm"`` at 0, ``"platform"``
    at 1, None in between."""
    if eps <= 0.0:
        return "arm"
    if eps >= 1.0:
        return "platform"
    return None


@dataclass(frozen=True)
class SegmentMetrics:
    """One row of the compare table: one controller over one ``eps`` segment.

    Attributes:
        controller: The controller's short name.
        t_start, t_end: The segment [s].
        eps: Its ``eps``.
        int_e_p: ``int |e_p| dt`` [m s].
        int_e_o: ``int |e_v| dt`` [s].
        final_e_p: ``|e_p|`` at the last step [m].
        final_e_z: ``e_p``'s Z component at the last step [m].
        final_e_o: ``|e_v|`` at the last step.
        platform_travel: Path length of the platform's point ``(x, y)`` [m].
        platform_turn: ``int |omega| dt`` [rad].
        arm_travel: ``sum_i int |qdot_i| dt`` [rad].
        still: The section that should be still (``"arm"``, ``"platform"``) or None.
        still_max_speed: Largest speed of that section's inputs (0 when ``still`` is None).
        still_exact: Whether that section's inputs were exactly 0 at every step (None
            when ``still`` is None).
    """

    controller: str
    t_start: float
    t_end: float
    eps: float
    int_e_p: float
    int_e_o: float
    final_e_p: float
    final_e_z: float
    final_e_o: float
    platform_travel: float
    platform_turn: float
    arm_travel: float
    still: str | None
    still_max_speed: float
    still_exact: bool | None


def _row(controller: str, states: Sequence[StepState], dt: float, eps: float,
         t_start: float, t_end: float) -> SegmentMetrics:
    e_p = np.array([s.e_p for s in states]).reshape(-1, 3)
    e_o = np.array([s.e_o for s in states]).reshape(-1, 3)
    base = np.array([s.base for s in states]).reshape(-1, 3)
    dq = np.array([s.dq for s in states]).reshape(len(states), -1)
    v_x = np.array([s.v_x for s in states])
    omega = np.array([s.omega for s in states])
    n_p, n_o = np.linalg.norm(e_p, axis=1), np.linalg.norm(e_o, axis=1)
    # base is the pose after each step (the first step's own motion, 1 ms, is left out)
    travel = float(np.sum(np.linalg.norm(np.diff(base[:, :2], axis=0), axis=1)))
    still = still_section(eps)
    speeds = (np.abs(dq) if still == "arm" else np.abs(np.column_stack([v_x, omega]))
              if still == "platform" else np.zeros((len(states), 1)))
    return SegmentMetrics(
        controller=controller, t_start=t_start, t_end=t_end, eps=eps,
        int_e_p=float(np.sum(n_p) * dt), int_e_o=float(np.sum(n_o) * dt),
        final_e_p=float(n_p[-1]), final_e_z=float(e_p[-1, 2]), final_e_o=float(n_o[-1]),
        platform_travel=travel, platform_turn=float(np.sum(np.abs(omega)) * dt),
        arm_travel=float(np.sum(np.abs(dq)) * dt), still=still,
        still_max_speed=float(speeds.max()) if speeds.size else 0.0,
        still_exact=None if still is None else bool(np.all(speeds == 0.0)),
    )


def segment_metrics(
    controller: str, states: Sequence[StepState], scenario: Scenario, dt: float
) -> list[SegmentMetrics]:
    """One :class:`SegmentMetrics` per segment of ``scenario`` that the run reached.

    Args:
        controller: The controller's name (copied into the rows).
        states: The run, one state per step (``t`` = the step's start).
        scenario: Its timeline; a segment holds the steps with ``t_start <= t < t_end``
            (the last one up to the end of the run).
        dt: The control period [s].
    """
    t = np.array([s.t for s in states])
    starts = [seg.t_start for seg in scenario.segments]
    ends = [*starts[1:], max(scenario.duration, float(t[-1]) + dt) if len(t) else 0.0]
    rows = []
    for seg, t0, t1 in zip(scenario.segments, starts, ends, strict=True):
        idx = np.flatnonzero((t >= t0 - 1e-9) & (t < t1 - 1e-9))
        if idx.size == 0:
            continue
        part = [states[int(i)] for i in idx]
        rows.append(_row(controller, part, dt, float(seg.eps), t0, min(t1, scenario.duration)))
    return rows
