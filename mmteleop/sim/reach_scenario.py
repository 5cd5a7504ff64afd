"""``reach``: a scenario for any robot, built from its home pose and its sections.

Four segments of 8 s, targets relative to the operating frame's home pose (the home
orientation throughout):

1. ``eps = 0`` (first section only): 0.30 m ahead of the base;
2. ``eps = 1`` (last section only): a small move of the tool (0.05, 0.08, -0.06) m;
3. ``eps = 0.5/(k-1)`` (the first two sections share the work): 0.25 m ahead, 0.15 m
   to the side, 0.04 m up;
4. ``eps = 1 - 0.5/(k-1)`` (the last two share it): a small move back (-0.06, 0.05, 0.05).

For ``k = 2`` segments 3 and 4 both use ``eps = 0.5``. ``tests/test_reach_scenario.py``
asserts its claims on every shipped robot: in segment 1 every input but the first
section's is exactly 0, in segment 2 every input but the last section's, in 3-4 at
least two sections move, and the position error falls where the moving sections can
reach.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from mmteleop.sim.scenario import Scenario, Segment

__all__ = ["REACH_SEGMENT", "reach_scenario", "reach_steps"]

REACH_SEGMENT = 8.0
"""Length of each segment [s]."""


def reach_steps(k: int) -> tuple[float, float, float, float]:
    """The four ``eps`` values of :func:`reach_scenario` for ``k`` sections."""
    half = 0.5 / (k - 1)
    return 0.0, 1.0, half, 1.0 - half


def reach_scenario(sim: Any) -> Scenario:
    """The ``reach`` scenario for ``sim``'s robot (a ``Simulation`` or ``RobotSimulation``).

    Args:
        sim: The simulation; its home configuration gives the targets (it is reset).
    """
    sim.reset()
    p0, quat = sim.ee_pose()
    desc = getattr(sim, "description", None)
    if desc is None:  # the embedded robot: platform and arm
        k, phi = 2, float(sim.q0[2])
        name = "embedded"
    else:
        k, phi = len(desc.section_sizes), float(sim.model.base_pose(sim.q0)[2])
        name = desc.name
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
        description=f"reach for {name}: first section only, last only, then shared "
        f"({k} sections)",
        duration=4 * REACH_SEGMENT,
        segments=segments,
    )
