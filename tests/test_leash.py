"""The target's leash (issue 25, item 1): an operator's target stays within a stated
workspace around the robot, whether typed or dragged; scenarios are not leashed."""

from __future__ import annotations

import numpy as np
import pytest

from mmteleop.runtime import ControlLoop, InputLimits, TargetLeash
from mmteleop.runtime.commands import PlayScenario, SetTarget
from mmteleop.sim.simulation import Simulation


def test_a_far_point_is_pulled_onto_the_sphere_along_the_line_to_the_end_effector() -> None:
    leash = TargetLeash(radius=1.5, z_min=0.0, z_max=2.0)
    ee = np.array([1.0, 2.0, 0.5])
    p = leash.apply([1e9, 2.0, 0.5], ee)
    np.testing.assert_allclose(p, [2.5, 2.0, 0.5])  # 1.5 m further along +x
    q = leash.apply(ee + [3.0, 4.0, 0.0], ee)  # 5 m away: scaled to 1.5 m, same direction
    np.testing.assert_allclose(q, ee + [0.9, 1.2, 0.0])


def test_a_near_point_is_unchanged_and_the_height_range_clips() -> None:
    leash = TargetLeash(radius=1.5, z_min=0.0, z_max=2.0)
    ee = np.array([0.0, 0.0, 1.2])
    np.testing.assert_array_equal(leash.apply([0.3, -0.2, 1.0], ee), [0.3, -0.2, 1.0])
    np.testing.assert_allclose(leash.apply([0.0, 0.0, 2.5], ee), [0.0, 0.0, 2.0])
    np.testing.assert_allclose(leash.apply([0.0, 0.5, -0.1], ee), [0.0, 0.5, 0.0])
    # Far and too high: on the sphere first, then clipped; within both bounds.
    p = leash.apply([0.0, 0.0, 40.0], ee)
    assert p[2] == pytest.approx(2.0) and np.linalg.norm(p - ee) <= 1.5


@pytest.mark.parametrize("bad", [dict(radius=0.0), dict(radius=float("nan")),
                                 dict(z_min=1.0, z_max=0.5), dict(z_max=float("inf"))])
def test_a_leash_without_room_is_refused(bad: dict[str, float]) -> None:
    with pytest.raises(ValueError):
        TargetLeash(**bad)


def test_the_loop_keeps_an_operator_target_on_the_leash_of_the_current_end_effector() -> None:
    loop = ControlLoop(Simulation(), rate=200.0, limits=InputLimits())
    leash = loop.status().limits.leash
    ee = np.array(loop.latest.p_world_ee, float)
    p, _ = loop.call(SetTarget(ee + [1e9, 0.0, 0.0]))  # "1e9" typed into x
    np.testing.assert_allclose(p, ee + [leash.radius, 0.0, 0.0])
    np.testing.assert_allclose(loop.status().command.p_world_target, p)
    # The robot moves towards it; the leash moves with the end effector.
    for _ in range(100):
        loop.step_once()
    ee2 = np.array(loop.latest.p_world_ee, float)
    assert ee2[0] > ee[0] + 0.05
    p2, _ = loop.call(SetTarget(ee2 + [0.0, 100.0, 0.0]))
    np.testing.assert_allclose(p2, ee2 + [0.0, leash.radius, 0.0])


def test_the_paper_scenario_is_not_leashed() -> None:
    from mmteleop.sim.scenario import paper_scenario

    loop = ControlLoop(Simulation(), rate=200.0, limits=InputLimits(leash=TargetLeash(0.01)))
    scenario = paper_scenario()
    loop.call(PlayScenario(scenario))
    loop.step_once()
    loop.step_once()
    want = scenario.command_at(0.0).p_world_target  # its first target, metres away
    np.testing.assert_allclose(loop.latest.p_world_target, want)
    assert np.linalg.norm(want - loop.latest.p_world_ee) > 0.1
