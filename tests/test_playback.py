"""Tests of scenario playback in the loop."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from mmteleop.runtime import ControlLoop
from mmteleop.runtime.commands import (
    PlayScenario,
    SetEps,
    SetEpsSource,
    SetSlipNoise,
    StopScenario,
)
from mmteleop.runtime.playback import Playback
from mmteleop.sim.simulation import Command, Simulation


@dataclass(frozen=True)
class _TwoPointScenario:
    """A short stand-in for the paper scenario: two targets, eps 0 then 1."""

    p1: np.ndarray
    p2: np.ndarray
    name: str = "two points"
    duration: float = 0.2

    def command_at(self, t: float) -> Command:
        if t < 0.1:
            return Command(p_world_target=self.p1, eps=0.0, v_y=0.05)
        return Command(p_world_target=self.p2, eps=1.0, v_y=0.05)


def test_scenario_playback_hands_control_back() -> None:
    loop = ControlLoop(Simulation(), rate=100.0)
    p0 = loop.latest.p_world_ee
    sc = _TwoPointScenario(p1=p0 + [0.3, 0.0, 0.0], p2=p0 + [0.0, 0.2, 0.05])
    loop.call(PlayScenario(sc))  # type: ignore[arg-type]
    assert loop.status().scenario_active
    first = loop.step_once()
    np.testing.assert_allclose(first.p_world_target, sc.p1)
    assert first.eps == 0.0
    # Operator inputs are ignored during playback (the scenario's values come back).
    assert loop.call(SetEps(0.7)) == 0.0
    for _ in range(30):
        last = loop.step_once()
    assert not loop.status().scenario_active
    np.testing.assert_allclose(last.p_world_target, sc.p2)  # last target held
    assert last.eps == 1.0 and last.v_y == 0.0
    # Control is back: the operator can command again.
    assert loop.call(SetEps(0.3)) == 0.3
    assert loop.step_once().eps == 0.3


def test_stop_scenario_holds_current_target() -> None:
    loop = ControlLoop(Simulation(), rate=100.0)
    p0 = loop.latest.p_world_ee
    sc = _TwoPointScenario(p1=p0 + [0.3, 0.0, 0.0], p2=p0, duration=10.0)
    loop.call(PlayScenario(sc))  # type: ignore[arg-type]
    loop.step_once()
    loop.call(StopScenario())
    s = loop.step_once()
    assert not loop.status().scenario_active
    np.testing.assert_allclose(s.p_world_target, sc.p1)
    assert s.v_y == 0.0


def test_paper_scenario_plays() -> None:
    scenario = pytest.importorskip("mmteleop.sim.scenario")
    sc = scenario.paper_scenario()
    loop = ControlLoop(Simulation(), rate=100.0)
    loop.call(PlayScenario())
    loop.step_once()
    assert loop.status().scenario_active
    progress = loop.status().scenario_progress
    assert progress is not None and progress[2] == pytest.approx(sc.duration)


def test_playing_a_scenario_runs_it_as_written() -> None:
    """The paper's timeline sets eps and has no slip: an automatic source and slip noise
    chosen before are switched off when it starts."""
    from mmteleop.runtime import ControlLoop

    loop = ControlLoop(rate=200.0)
    try:
        loop.call(SetEpsSource("reach"))
        loop.call(SetSlipNoise(0.1))
        loop.call(PlayScenario())
        states = [loop.step_once() for _ in range(50)]
        assert loop.status().eps_source == "manual" and loop.status().slip_noise == 0.0
        assert all(s.v_y == 0.0 and s.eps == 0.0 for s in states)  # Section 3 starts at 0
        assert all(s.eps_source == "scripted" for s in states)
    finally:
        loop.stop()


def test_playback_ends_with_the_last_command_and_no_slip() -> None:
    sc = _TwoPointScenario(p1=np.zeros(3), p2=np.ones(3))
    playback = Playback()
    assert not playback.active and playback.command(0.0) is None and playback.progress(0.0) is None
    playback.start(sc, t=1.0)  # type: ignore[arg-type]
    assert playback.active and playback.scenario is sc
    first = playback.command(1.05)
    assert first is not None and first.eps == 0.0 and first.v_y == 0.05
    assert playback.progress(1.05) == ("two points", pytest.approx(0.05), 0.2)
    last = playback.command(1.25)  # past the end: control goes back to the operator
    assert last is not None and not playback.active
    np.testing.assert_allclose(last.p_world_target, sc.p2)
    assert last.eps == 1.0 and last.v_y == 0.0
    playback.start(sc, t=0.0)  # type: ignore[arg-type]
    playback.stop()
    assert not playback.active
