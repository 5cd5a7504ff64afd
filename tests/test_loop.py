"""Tests of the control loop: its thread, its clock and the step (no browser)."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
from _viser_ws import wait_until

from mmteleop.runtime import ControlLoop, LoopStats
from mmteleop.runtime.commands import Pause, Reset, Resume, SetEps, SetTarget
from mmteleop.sim.simulation import Simulation


def _far_target(loop: ControlLoop) -> np.ndarray:
    return loop.latest.p_world_ee + np.array([0.5, 0.3, -0.1])


def test_step_once_and_pause_resume() -> None:
    loop = ControlLoop(Simulation(), rate=100.0)
    s0 = loop.step_once()
    s1 = loop.step_once()
    assert s1.t == pytest.approx(s0.t + 0.01)
    loop.call(Pause())
    loop.start()
    try:
        n = loop.step_count
        assert wait_until(lambda: loop.stats().steps > 0, timeout=10.0)
        time.sleep(0.1)  # a step that is not taken can only be watched for a while
        assert loop.step_count == n  # paused: no simulation steps
        assert loop.stats().steps > 0  # but the schedule keeps ticking
        loop.call(Resume())
        assert loop.wait_steps(3)
    finally:
        loop.stop()


def test_achieved_rate_at_200_hz() -> None:
    loop = ControlLoop(Simulation(), rate=200.0, stats_window=1.0)
    loop.call(SetTarget(_far_target(loop)))
    loop.call(SetEps(0.5))
    loop.start()
    try:
        time.sleep(1.5)
        stats = loop.stats()
    finally:
        loop.stop()
    assert isinstance(stats, LoopStats)
    print("200 Hz loop:", stats.summary())
    # Wide band: this is a shared CI machine, not a real-time kernel.
    assert 120.0 <= stats.rate_achieved <= 205.0
    assert stats.step_median_ms < 5.0
    assert stats.step_p99_ms >= stats.step_median_ms
    assert "Hz" in stats.summary()


def test_runs_at_1_khz() -> None:
    loop = ControlLoop(Simulation(), rate=1000.0, stats_window=1.0)
    t0 = time.perf_counter()
    loop.start()
    try:
        time.sleep(1.2)
        stats = loop.stats()
    finally:
        loop.stop()
    elapsed = time.perf_counter() - t0
    print("1 kHz loop:", stats.summary())
    # Measured, not a real-time guarantee: the test machine is shared. The loop must
    # keep up most of the time, and every deadline is either run or counted dropped.
    assert 300.0 <= stats.rate_achieved <= 1010.0
    assert stats.step_median_ms < 1.0
    accounted = stats.steps + stats.dropped_steps
    assert 0.8 * elapsed * 1000.0 <= accounted <= 1.05 * elapsed * 1000.0 + 5


def test_loop_reports_its_scheduling() -> None:
    plain = ControlLoop(Simulation(), rate=200.0)
    assert plain.scheduling == "not started"
    plain.start()
    asked = ControlLoop(Simulation(), rate=200.0, realtime=True, realtime_priority=5)
    asked.start()
    try:
        assert wait_until(lambda: asked.step_count > 5 and plain.step_count > 5)
        assert plain.scheduling == "normal"
        print("real-time loop:", asked.scheduling)
        policy = asked.scheduling.removesuffix(", CPUs kept awake")
        assert policy == "SCHED_FIFO 5" or policy.startswith("normal (real-time refused: ")
        assert asked.stats().rate_achieved > 100.0  # it runs either way
    finally:
        asked.stop()
        plain.stop()
    assert not asked.running


def test_yield_to_step_lets_the_next_step_go_first() -> None:
    loop = ControlLoop(Simulation(), rate=10.0)  # 100 ms period: timing is unambiguous
    assert loop.yield_to_step(1.0) == 0.0  # not running: never sleeps
    loop.start()
    try:
        assert wait_until(lambda: loop.step_count >= 1)
        time.sleep(0.02)  # well inside a period, away from any step
        before = loop.step_count
        due = loop._next_deadline  # perf_counter time of the next step
        # Work that would still hold the GIL when the next step is due: wait it out.
        slept = loop.yield_to_step(0.2)
        returned = time.perf_counter()
        ran = wait_until(lambda: loop.step_count > before, timeout=0.05, period=0.005)
        # Right after a step the next one is ~100 ms away: short work goes ahead.
        far = loop.yield_to_step(0.0)
    finally:
        loop.stop()
    assert 0.0 < slept <= 0.1 + 0.05
    assert returned > due  # not before that step's deadline ...
    assert ran  # ... and that step did run
    assert far == 0.0


def test_rate_is_validated() -> None:
    with pytest.raises(ValueError):
        ControlLoop(Simulation(), rate=0.0)
    with pytest.raises(ValueError):
        ControlLoop(Simulation(), rate=float("nan"))


def test_clean_stop_joins_thread_quickly() -> None:
    loop = ControlLoop(Simulation(), rate=200.0)
    loop.start()
    assert loop.wait_steps(5)
    t0 = time.perf_counter()
    loop.stop()
    assert time.perf_counter() - t0 < 1.0
    assert not loop.running
    assert not any(t.name == "mmteleop-control" for t in threading.enumerate())
    loop.stop()  # idempotent


def test_reset_returns_home_and_clears_history() -> None:
    loop = ControlLoop(Simulation(), rate=100.0, history_rate=100.0)
    home = loop.latest.p_world_ee.copy()
    loop.call(SetTarget(_far_target(loop)))
    for _ in range(50):
        loop.step_once()
    assert len(loop.history) == 50
    loop.call(Reset())
    assert len(loop.history) == 0
    assert loop.latest.t == 0.0
    np.testing.assert_allclose(loop.status().command.p_world_target, home, atol=1e-9)


def test_history_is_decimated_and_windowed() -> None:
    loop = ControlLoop(Simulation(), rate=200.0, history_seconds=1.0, history_rate=50.0)
    assert loop.history.capacity == 50
    for _ in range(400):
        loop.step_once()
    snap = loop.history.snapshot()
    assert len(snap) == 50
    np.testing.assert_allclose(np.diff(snap.t), 0.02)
