"""Scripted runs: the paper's Section 3 timeline (targets and ``eps`` over time)."""

from __future__ import annotations

import bisect
import math
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, replace
from functools import cached_property
from typing import TYPE_CHECKING

import numpy as np

from mmteleop.control.limits import VelocityLimits
from mmteleop.control.policies import EpsPolicy, ReachEps
from mmteleop.control.settings import TertiaryObjective
from mmteleop.exceptions import UsageError
from mmteleop.quaternion import quat_from_matrix
from mmteleop.sim.command import Command
from mmteleop.state import StepState

if TYPE_CHECKING:  # the names and scripts of the scenarios load no kernel (issue 23)
    from mmteleop.sim.simulation import Simulation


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
        eps_policy: Factory of an automatic ``eps`` policy (:mod:`mmteleop.control.policies`)
            that overrides the segments' ``eps`` (which it sees as ``eps_command``);
            None (default): the segments' ``eps`` are applied as they are.
        velocity_limits: Input velocity limits for the run; None (default): the
            simulation's own (none unless set).
        tertiary: Tertiary objective ``z*`` (eq. 14) for the run; None (default): the
            simulation's own (disabled unless set).
    """

    name: str
    description: str
    duration: float
    segments: tuple[Segment, ...]
    v_y: float = 0.0
    eps_policy: Callable[[], EpsPolicy] | None = None
    velocity_limits: VelocityLimits | None = None
    tertiary: TertiaryObjective | None = None

    def n_steps(self, dt: float) -> int:
        """Control steps of a run at period ``dt``: ``t = 0, dt, ...`` up to ``duration``."""
        return math.floor(self.duration / dt + 1e-9) + 1

    def segment_at(self, t: float) -> Segment:
        """The segment in force at time ``t``."""
        return self.segments[self._segment_index(t)]

    def command_at(self, t: float) -> Command:
        """The command at time ``t`` [s] since the start of the scenario.

        One command per segment, built once and returned for every ``t`` in it (a scenario
        runs ~1000 steps per second through here): its target arrays are read-only, so that
        the states that share them (:attr:`StepState.p_world_target` is the command's array)
        cannot be changed through one another.
        """
        return self._commands[self._segment_index(t)]

    def _segment_index(self, t: float) -> int:
        return max(0, bisect.bisect_right(self._starts, t) - 1)

    @cached_property
    def _starts(self) -> tuple[float, ...]:
        """``t_start`` of every segment [s] (cached: the dataclass is frozen)."""
        return tuple(s.t_start for s in self.segments)

    @cached_property
    def _commands(self) -> tuple[Command, ...]:
        """The command of every segment, in order (cached: the dataclass is frozen)."""
        return tuple(self._segment_command(seg) for seg in self.segments)

    def _segment_command(self, seg: Segment) -> Command:
        p = np.array(seg.p_world_target, dtype=float)
        q = np.array(seg.q_world_target, dtype=float)
        p.flags.writeable = False
        q.flags.writeable = False
        return Command(
            p_world_target=p, q_world_target=q, eps=seg.eps, v_y=self.v_y, eps_source="scripted"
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
        description="Section 3 of the paper: five eps segments (0, 1, 0, 0.6, 0.4), three targets",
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


@contextmanager
def scenario_settings(sim: Simulation, scenario: Scenario) -> Iterator[Simulation]:
    """Apply a scenario's ``eps`` policy, velocity limits and ``z*`` to ``sim`` for a while.

    The simulation's ``eps`` policy becomes the scenario's (a fresh one from
    ``scenario.eps_policy``, starting at the first segment's ``eps``) or none, and its
    velocity limits and tertiary objective become the scenario's if it has them; all are
    restored on exit.
    """
    saved_policy = sim.eps_policy
    saved_settings = sim.controller.settings
    policy = scenario.eps_policy() if scenario.eps_policy is not None else None
    sim.set_eps_policy(policy, eps0=scenario.segments[0].eps)
    if scenario.velocity_limits is not None:
        sim.set_velocity_limits(scenario.velocity_limits)
    if scenario.tertiary is not None:
        sim.controller.settings = replace(sim.controller.settings, tertiary=scenario.tertiary)
    try:
        yield sim
    finally:
        sim.eps_policy = saved_policy
        sim.controller.settings = saved_settings


def run_scenario(
    scenario: Scenario,
    dt: float = 0.001,
    sim: Simulation | None = None,
    on_step: Callable[[StepState], None] | None = None,
) -> list[StepState]:
    """Run a scenario headless from the simulation's initial configuration.

    The scenario's own settings apply for the run (:func:`scenario_settings`).

    Args:
        scenario: The timeline.
        dt: Control period [s].
        sim: The simulation; a default one if None. It is reset first.
        on_step: Called with every state (e.g. a recorder's ``write``).

    Returns:
        One state per control step, ``t`` from 0 to ``duration`` inclusive.
    """
    if sim is None:
        from mmteleop.sim.simulation import Simulation

        sim = Simulation()
    sim.reset()
    n_steps = scenario.n_steps(dt)
    states: list[StepState] = []
    with scenario_settings(sim, scenario):
        for k in range(n_steps):
            state = sim.step(dt, scenario.command_at(k * dt))
            states.append(state)
            if on_step is not None:
                on_step(state)
    return states


# --- Beyond the paper (docs/beyond-the-paper.md) -----------------------------------------

AUTO_REACH_TARGETS = (
    (0.55, 0.30, 0.45),
    (2.60, 1.20, 0.55),
    (2.30, 1.55, 0.85),
    (0.60, -0.90, 0.65),
)
"""Targets of :func:`auto_reach_scenario` [m]: near (within the arm's reach at the start),
far, near again (0.45 m from the previous one) and far behind on the right."""


def auto_reach_scenario() -> Scenario:
    """Only the :class:`~mmteleop.control.policies.ReachEps` policy sets ``eps``.

    Four targets 10 s apart, near and far from the arm base; the platform drives to
    the far ones (``eps`` falls towards 0) and hands over to the arm when the target is
    within reach (``eps`` rises towards 1). Velocity limits on.
    """
    o = PAPER_ORIENTATION
    return Scenario(
        name="auto-reach",
        description="eps chosen automatically from the distance to the target (ReachEps)",
        duration=40.0,
        segments=tuple(
            # The segments' eps is only where the policy starts (1: the first target is
            # within reach); ReachEps ignores it afterwards.
            Segment(10.0 * i, 1.0 if i == 0 else 0.0, target, o)
            for i, target in enumerate(AUTO_REACH_TARGETS)
        ),
        eps_policy=ReachEps,
        velocity_limits=VelocityLimits(),
    )


LIMITS_TARGETS = (
    (-0.45, 0.10, 0.60),
    (0.10, 0.15, 0.05),
    (0.20, -0.05, 1.80),
    (0.61, -0.03, 0.60),
)
"""Targets of :func:`limits_scenario` [m]: behind the arm (turning its yaw joint the short
way needs more than its +170 deg), at the foot of the column, far above (out of reach:
a singular, stretched arm) and back in front at the home position."""


def limits_scenario() -> Scenario:
    """Targets with the platform frozen (``eps = 1``) that push arm joints to their limits.

    The joint-limit fading and the step clipping of :class:`~mmteleop.sim.simulation.Simulation`
    keep every joint inside its range; velocity limits on; joint-range centring
    (``k_centre = 0.5``) in the null space lets the arm work its way off the limits
    instead of getting trapped against them.
    """
    o = PAPER_ORIENTATION
    return Scenario(
        name="limits",
        description="targets that drive arm joints into their position limits (eps = 1)",
        duration=32.0,
        segments=tuple(
            Segment(8.0 * i, 1.0, target, o) for i, target in enumerate(LIMITS_TARGETS)
        ),
        velocity_limits=VelocityLimits(),
        tertiary=TertiaryObjective(k_centre=0.5),
    )


SCENARIOS["auto-reach"] = auto_reach_scenario
SCENARIOS["limits"] = limits_scenario


def scenario_for(name: str, sim: Simulation) -> Scenario:
    """The scenario ``name`` for ``sim``'s robot: ``reach`` for any robot (built from its
    home pose), the others (targets in the embedded robot's workspace) for the embedded
    robot.

    Raises:
        UsageError: an unknown name, or a scenario of the embedded robot's for another.
    """
    check_scenario(name, sim.description.name)
    if name == "reach":
        return reach_scenario(sim)
    return SCENARIOS[name]()


def check_scenario(name: str, robot_name: str) -> None:
    """Whether scenario ``name`` is one for robot ``robot_name`` (see :func:`scenario_for`;
    quick: the command line asks before it builds the simulation).

    Raises:
        UsageError: an unknown name, or a scenario of the embedded robot's for another.
    """
    if name == "reach":
        return
    if name not in SCENARIOS:
        raise UsageError(f"unknown scenario {name!r}; known: reach, {', '.join(SCENARIOS)}")
    if robot_name != "embedded":
        raise UsageError(f"scenario {name} has targets in the embedded robot's workspace; "
                         f"for {robot_name} use the reach scenario")


# ------------------------------------------------------------------ reach (any robot)

REACH_SEGMENT = 8.0
"""Length of each segment of :func:`reach_scenario` [s]."""


def reach_steps(k: int) -> tuple[float, float, float, float]:
    """The four ``eps`` values of :func:`reach_scenario` for ``k`` sections."""
    half = 0.5 / (k - 1)
    return 0.0, 1.0, half, 1.0 - half


def reach_scenario(sim: Simulation) -> Scenario:
    """``reach``: a scenario for any robot, built from its home pose and its sections.

    Four segments of :data:`REACH_SEGMENT`, targets relative to the operating frame's
    home pose (the home orientation throughout):

    1. ``eps = 0`` (first section only): 0.30 m ahead of the base;
    2. ``eps = 1`` (last section only): a small move of the tool (0.05, 0.08, -0.06) m;
    3. ``eps = 0.5/(k-1)`` (the first two sections share the work): 0.25 m ahead,
       0.15 m to the side, 0.04 m up;
    4. ``eps = 1 - 0.5/(k-1)`` (the last two share it): a small move back
       (-0.06, 0.05, 0.05).

    For ``k = 2`` segments 3 and 4 both use ``eps = 0.5``. ``tests/test_scenario.py``
    asserts its claims on every shipped robot.

    Args:
        sim: The simulation; its home configuration gives the targets (it is reset).
    """
    sim.reset()
    p0, quat = sim.ee_pose()
    desc = sim.description
    k, phi = len(desc.section_sizes), sim.model.base_pose(sim.q0)[2]
    fwd = np.array([math.cos(phi), math.sin(phi), 0.0])
    side = np.array([-math.sin(phi), math.cos(phi), 0.0])
    t1 = p0 + 0.30 * fwd
    t2 = t1 + 0.05 * fwd + 0.08 * side + np.array([0.0, 0.0, -0.06])
    t3 = t2 + 0.25 * fwd + 0.15 * side + np.array([0.0, 0.0, 0.04])
    t4 = t3 - 0.06 * fwd + 0.05 * side + np.array([0.0, 0.0, 0.05])
    o = tuple(float(v) for v in quat)
    segments = tuple(
        Segment(REACH_SEGMENT * i, eps, tuple(float(v) for v in target), o)  # type: ignore[arg-type]
        for i, (eps, target) in enumerate(zip(reach_steps(k), (t1, t2, t3, t4)))
    )
    return Scenario(
        name="reach",
        description=f"reach for {desc.name}: first section only, last only, then shared "
        f"({k} sections)",
        duration=4 * REACH_SEGMENT,
        segments=segments,
    )
