"""Ghost robots: same input as the robot, own controller and state, never in its way."""

from __future__ import annotations

import numpy as np
import pytest

from mmteleop.runtime import MAX_GHOSTS, ControlLoop
from mmteleop.runtime.commands import (
    AddGhost,
    ClearGhosts,
    RemoveGhost,
    Reset,
    SetEps,
    SetTarget,
)
from mmteleop.runtime.ghosts import MAX_STRIDE, GhostSet
from mmteleop.sim.scenario import PAPER_ORIENTATION, PAPER_TARGET_1

TARGET = np.array(PAPER_TARGET_1)


@pytest.fixture()
def loop() -> ControlLoop:
    loop = ControlLoop(rate=200.0)
    loop.call(SetTarget(TARGET, np.array(PAPER_ORIENTATION)))
    loop.call(SetEps(0.0))
    loop.ghosts.budget = 1e9  # every step, however busy the machine (the stride is tested below)
    return loop


def test_a_weighted_ghost_follows_the_robot_exactly(loop: ControlLoop) -> None:
    loop.step_once()
    ghost = loop.ghosts.add("weighted", loop.sim)
    for _ in range(300):
        state = loop.step_once()
    g = ghost.latest
    assert g.t == pytest.approx(state.t) and len(ghost.history) > 10
    np.testing.assert_allclose(g.base, state.base, atol=1e-9)
    np.testing.assert_allclose(g.q, state.q, atol=1e-9)
    np.testing.assert_array_equal(g.p_world_target, state.p_world_target)
    assert g.eps == state.eps == 0.0


def test_an_exact_pinv_ghost_moves_its_arm_where_the_robot_does_not(loop: ControlLoop) -> None:
    ghost = loop.ghosts.add("exact-pinv", loop.sim)
    for _ in range(400):  # 2 s at 200 Hz
        state = loop.step_once()
    assert np.all(state.dq == 0.0) and state.e_p[2] < -0.09
    assert np.abs(ghost.latest.dq).max() > 1e-3 and abs(ghost.latest.e_p[2]) < 0.03
    assert loop.ghosts.status().summary() == "exact-pinv: every step (200 Hz)"


def test_reset_resets_every_ghost(loop: ControlLoop) -> None:
    ghost = loop.ghosts.add("unweighted", loop.sim)
    for _ in range(100):
        loop.step_once()
    assert np.abs(ghost.sim.q[:2]).max() > 0.01
    loop.call(Reset())
    state = loop.step_once()
    assert state.t == 0.0 and ghost.sim.t == pytest.approx(loop.dt)
    np.testing.assert_allclose(ghost.latest.base, state.base, atol=1e-12)
    assert len(ghost.history) <= 1


def test_at_most_two_ghosts_each_once(loop: ControlLoop) -> None:
    assert MAX_GHOSTS == 2
    loop.call(AddGhost("literal"))
    with pytest.raises(ValueError, match="already"):
        loop.call(AddGhost("literal"))
    loop.call(AddGhost("unweighted"))
    with pytest.raises(ValueError, match="at most 2"):
        loop.call(AddGhost("exact-pinv"))
    assert loop.call(RemoveGhost("literal")) and not loop.call(RemoveGhost("literal"))
    assert [g.name for g in loop.ghosts.ghosts] == ["unweighted"]
    loop.call(ClearGhosts())
    assert loop.ghosts.status().summary() == "none"


def test_slow_ghosts_step_less_often_and_keep_time(loop: ControlLoop) -> None:
    ghosts = GhostSet(period=1e-7, history_rate=20.0, history_capacity=100)
    loop.ghosts = ghosts  # a period no ghost step fits in
    a, b = loop.ghosts.add("weighted", loop.sim), loop.ghosts.add("unweighted", loop.sim)
    counts = {a.name: 0, b.name: 0}
    for _ in range(3 * MAX_STRIDE):
        before = {g.name: g.sim.t for g in ghosts.ghosts}
        state = loop.step_once()
        for g in ghosts.ghosts:
            counts[g.name] += g.sim.t != before[g.name]
    assert ghosts.stride == MAX_STRIDE
    assert 2 <= counts["weighted"] <= 4 and 2 <= counts["unweighted"] <= 4
    for g in (a, b):  # each step catches up with the robot's time
        assert state.t + loop.dt - g.sim.t < MAX_STRIDE * loop.dt + 1e-9
    assert "every 100 steps" in loop.ghosts.status().summary()


def test_a_failing_ghost_is_dropped_and_the_robot_goes_on(
    loop: ControlLoop, monkeypatch: pytest.MonkeyPatch
) -> None:
    ghost = loop.ghosts.add("literal", loop.sim)

    def boom(*args: object) -> None:
        raise RuntimeError("broken")

    monkeypatch.setattr(ghost.sim, "step", boom)
    before = loop.step_count
    loop.step_once()
    assert loop.step_count == before + 1 and loop.ghosts.ghosts == ()
    assert loop.ghosts.last_error == "literal: RuntimeError: broken"
