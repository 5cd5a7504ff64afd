"""Tests of the real-time control loop and the operator seat (no browser)."""

from __future__ import annotations

import os
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from _viser_ws import wait_until

from mmteleop.runtime import (
    ControlLoop,
    History,
    HistorySnapshot,
    IdleLatencyRequest,
    InputLimits,
    LoopStats,
    OperatorSeat,
    request_realtime,
    validate_quaternion,
)
from mmteleop.sim.simulation import Command, Simulation
from mmteleop.state import StepState


def _far_target(loop: ControlLoop) -> np.ndarray:
    return loop.latest.p_world_ee + np.array([0.5, 0.3, -0.1])


# ------------------------------------------------------------------ input handoff


def test_setters_validate_clamp_and_return_applied_values() -> None:
    loop = ControlLoop(Simulation(), limits=InputLimits(v_y_max=0.5, gain_max=10.0))
    assert loop.set_eps(1.7) == 1.0
    assert loop.set_eps(-3) == 0.0
    assert loop.set_eps(0.25) == 0.25
    with pytest.raises(ValueError):
        loop.set_eps(float("nan"))
    with pytest.raises(ValueError):
        loop.set_eps("abc")
    assert loop.command.eps == 0.25  # previous value kept after the rejected ones

    assert loop.set_v_y(3.0) == 0.5
    with pytest.raises(ValueError):
        loop.set_v_y(float("inf"))

    p, q = loop.set_target([100.0, -100.0, 5.0], [2.0, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(p, [25.0, -25.0, 2.0])
    np.testing.assert_allclose(q, [1.0, 0.0, 0.0, 0.0])
    with pytest.raises(ValueError):
        loop.set_target([0.0, float("nan"), 0.0])
    with pytest.raises(ValueError):
        loop.set_target([0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0])
    with pytest.raises(ValueError):
        loop.set_target([0.0, 0.0])
    np.testing.assert_allclose(loop.command.p_world_target, [25.0, -25.0, 2.0])

    assert loop.set_gains(kp=50.0) == (10.0, loop.gains.ko)
    with pytest.raises(ValueError):
        loop.set_gains(ko=float("nan"))


def test_validate_quaternion_normalises() -> None:
    q = validate_quaternion([0.0, 0.0, 0.0, 3.0])
    np.testing.assert_allclose(q, [0.0, 0.0, 0.0, 1.0])


def test_input_handoff_from_another_thread_reaches_the_control_thread() -> None:
    loop = ControlLoop(Simulation(), rate=200.0)
    loop.start()
    try:
        target = _far_target(loop)

        def gui() -> None:
            loop.set_eps(0.6)
            loop.set_target(target)
            loop.set_gains(kp=2.5, ko=1.0)

        th = threading.Thread(target=gui)
        th.start()
        th.join()
        assert loop.wait_steps(3)
        s = loop.latest
        assert s.eps == pytest.approx(0.6)
        np.testing.assert_allclose(s.p_world_target, target)
        assert loop.gains.kp == pytest.approx(2.5)
        assert loop.gains.ko == pytest.approx(1.0)
        assert np.linalg.norm(s.dq) > 0.0 or abs(s.v_x) > 0.0
    finally:
        loop.stop()
    assert not loop.running


def test_step_once_and_pause_resume() -> None:
    loop = ControlLoop(Simulation(), rate=100.0)
    s0 = loop.step_once()
    s1 = loop.step_once()
    assert s1.t == pytest.approx(s0.t + 0.01)
    loop.pause()
    loop.start()
    try:
        time.sleep(0.1)
        n = loop.step_count
        time.sleep(0.1)
        assert loop.step_count == n  # paused: no simulation steps
        assert loop.stats().steps > 0  # but the schedule keeps ticking
        loop.resume()
        assert loop.wait_steps(3)
    finally:
        loop.stop()


# ------------------------------------------------------------------ timing


def test_achieved_rate_at_200_hz() -> None:
    loop = ControlLoop(Simulation(), rate=200.0, stats_window=1.0)
    loop.set_target(_far_target(loop))
    loop.set_eps(0.5)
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


def test_request_realtime_applies_fifo_or_says_why() -> None:
    """Applied: the calling thread (only) is SCHED_FIFO at that priority; refused: a
    reason to log, and the thread keeps its normal policy."""
    result: dict[str, Any] = {}

    def probe() -> None:
        result["why"] = request_realtime(7)
        if hasattr(os, "sched_getscheduler"):
            result["policy"] = os.sched_getscheduler(0)
            result["priority"] = os.sched_getparam(0).sched_priority

    th = threading.Thread(target=probe)
    th.start()
    th.join()
    why = result["why"]
    print("request_realtime:", why or "applied")
    if why is None:
        assert result["policy"] == os.SCHED_FIFO and result["priority"] == 7
        # Per thread: the test's own thread is untouched.
        assert os.sched_getscheduler(0) != os.SCHED_FIFO
    else:
        assert isinstance(why, str) and why
        assert result.get("policy", 0) != getattr(os, "SCHED_FIFO", -1)


def test_idle_latency_request_writes_zero_and_ends_on_close(tmp_path: Path) -> None:
    device = tmp_path / "cpu_dma_latency"  # a stand-in for the PM QoS device
    device.write_bytes(b"")
    req = IdleLatencyRequest(device)
    assert req.active and req.why_not is None
    assert device.read_bytes() == (0).to_bytes(4, sys.byteorder)  # 0 us, native int32
    req.close()
    req.close()  # idempotent
    assert not req.active
    missing = IdleLatencyRequest(tmp_path / "absent")
    assert not missing.active and "not present" in str(missing.why_not)
    missing.close()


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


# ------------------------------------------------------------------ dead-man


def test_dead_man_zeroes_velocities_within_one_step() -> None:
    loop = ControlLoop(Simulation(), rate=200.0)
    loop.set_eps(0.5)
    loop.set_target(_far_target(loop))
    loop.set_v_y(0.2)
    for _ in range(20):
        moving = loop.step_once()
    assert np.linalg.norm(moving.dq) > 1e-3 or abs(moving.v_x) > 1e-3
    loop.release_operator()
    held = loop.step_once()  # the very next step
    assert held.v_x == 0.0 and held.omega == 0.0 and held.v_y == 0.0
    np.testing.assert_allclose(held.dq, 0.0, atol=1e-12)
    np.testing.assert_allclose(held.p_world_target, moving.p_world_ee, atol=0.05)
    np.testing.assert_allclose(loop.command.p_world_target, held.p_world_target)


def test_dead_man_while_running() -> None:
    loop = ControlLoop(Simulation(), rate=200.0)
    loop.set_eps(0.5)
    loop.set_target(_far_target(loop))
    loop.start()
    try:
        assert loop.wait_steps(20)
        rev = loop.command_revision
        loop.release_operator()
        # The request is consumed at the start of the next step; the one after that is
        # certainly one that started after the call.
        assert loop.wait_steps(2)
        s = loop.latest
        assert loop.command_revision > rev
    finally:
        loop.stop()
    assert s.v_x == 0.0 and s.omega == 0.0
    np.testing.assert_allclose(s.dq, 0.0, atol=1e-12)


def test_reset_returns_home_and_clears_history() -> None:
    loop = ControlLoop(Simulation(), rate=100.0, history_rate=100.0)
    home = loop.latest.p_world_ee.copy()
    loop.set_target(_far_target(loop))
    for _ in range(50):
        loop.step_once()
    assert len(loop.history) == 50
    loop.reset()
    assert len(loop.history) == 0
    assert loop.latest.t == 0.0
    np.testing.assert_allclose(loop.command.p_world_target, home, atol=1e-9)


# ------------------------------------------------------------------ history


def test_history_ring_buffer_keeps_the_window_in_order() -> None:
    h = History(5)
    for k in range(8):
        h.push(StepState(t=float(k), eps=k / 10))
    snap = h.snapshot()
    assert isinstance(snap, HistorySnapshot)
    np.testing.assert_allclose(snap.t, [3, 4, 5, 6, 7])
    assert snap.dq.shape == (5, 8)
    assert len(HistorySnapshot.from_states([StepState(t=1.0), StepState(t=2.0)])) == 2


def test_history_is_decimated_and_windowed() -> None:
    loop = ControlLoop(Simulation(), rate=200.0, history_seconds=1.0, history_rate=50.0)
    assert loop.history.capacity == 50
    for _ in range(400):
        loop.step_once()
    snap = loop.history.snapshot()
    assert len(snap) == 50
    np.testing.assert_allclose(np.diff(snap.t), 0.02)


# ------------------------------------------------------------------ scenario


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
    loop.play_scenario(sc)  # type: ignore[arg-type]
    assert loop.scenario_active
    first = loop.step_once()
    np.testing.assert_allclose(first.p_world_target, sc.p1)
    assert first.eps == 0.0
    # Operator inputs are ignored during playback (the scenario's values come back).
    assert loop.set_eps(0.7) == 0.0
    for _ in range(30):
        last = loop.step_once()
    assert not loop.scenario_active
    np.testing.assert_allclose(last.p_world_target, sc.p2)  # last target held
    assert last.eps == 1.0 and last.v_y == 0.0
    # Control is back: the operator can command again.
    assert loop.set_eps(0.3) == 0.3
    assert loop.step_once().eps == 0.3


def test_stop_scenario_holds_current_target() -> None:
    loop = ControlLoop(Simulation(), rate=100.0)
    p0 = loop.latest.p_world_ee
    sc = _TwoPointScenario(p1=p0 + [0.3, 0.0, 0.0], p2=p0, duration=10.0)
    loop.play_scenario(sc)  # type: ignore[arg-type]
    loop.step_once()
    loop.stop_scenario()
    s = loop.step_once()
    assert not loop.scenario_active
    np.testing.assert_allclose(s.p_world_target, sc.p1)
    assert s.v_y == 0.0


def test_paper_scenario_plays() -> None:
    scenario = pytest.importorskip("mmteleop.sim.scenario")
    sc = scenario.paper_scenario()
    loop = ControlLoop(Simulation(), rate=100.0)
    loop.play_scenario()
    loop.step_once()
    assert loop.scenario_active
    progress = loop.scenario_progress()
    assert progress is not None and progress[2] == pytest.approx(sc.duration)


# ------------------------------------------------------------------ operator seat


def test_operator_seat_rules() -> None:
    seat = OperatorSeat()
    assert seat.free
    assert seat.connect(1) is True  # first client becomes operator
    assert seat.connect(2) is False
    assert seat.is_operator(1) and not seat.is_operator(2)
    assert not seat.is_operator(None)
    assert seat.take_control(2) is False  # not free
    assert seat.release(2) is False  # not the operator
    assert seat.operator == 1
    assert seat.disconnect(1) is True
    assert seat.free and seat.operator is None
    assert seat.take_control(2) is True
    assert seat.take_control(2) is True  # idempotent for the holder
    assert seat.release(2) is True
    assert seat.free


def test_operator_seat_is_exclusive_under_contention() -> None:
    seat = OperatorSeat()
    winners: list[int] = []
    lock = threading.Lock()
    barrier = threading.Barrier(16)

    def claim(cid: int) -> None:
        barrier.wait()
        if seat.take_control(cid):
            with lock:
                winners.append(cid)

    threads = [threading.Thread(target=claim, args=(i,)) for i in range(16)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    assert len(winners) == 1 and seat.operator == winners[0]


# ------------------------------------------------------------------ recording


class _FakeRecorder:
    def __init__(self, path: Path, metadata: Any) -> None:
        self.path = path
        self.metadata = dict(metadata)
        self.states: list[StepState] = []
        self.closed = False
        self.error: str | None = None
        self.t0 = time.monotonic()

    def write(self, state: StepState) -> None:
        assert not self.closed, "write after close"
        self.states.append(state)

    def close(self) -> None:
        self.closed = True

    @property
    def n_written(self) -> int:
        return len(self.states)

    @property
    def bytes_written(self) -> int:
        return 100 * len(self.states)

    @property
    def elapsed(self) -> float:
        return time.monotonic() - self.t0


def test_recording_start_stop_never_loses_a_recording(tmp_path: Path) -> None:
    made: list[_FakeRecorder] = []

    def factory(path: Path, meta: Any) -> _FakeRecorder:
        made.append(_FakeRecorder(path, meta))
        return made[-1]

    loop = ControlLoop(Simulation(), rate=200.0, recorder_factory=factory)
    path = loop.start_recording(tmp_path / "a.mcap")
    assert path == tmp_path / "a.mcap"
    assert made[0].metadata["loop"]["rate"] == 200.0
    with pytest.raises(RuntimeError):
        loop.start_recording(tmp_path / "b.mcap")  # never replaces one in progress
    loop.start()
    assert loop.wait_steps(10)
    st = loop.recording_status()
    assert st is not None and st.active
    final = loop.stop()  # stop() finalises the recording
    assert final is not None and not final.active and final.n_written >= 10
    assert made[0].closed and len(made) == 1
    assert loop.recording_status() == final
    assert loop.stop_recording() is None


def test_recording_never_overwrites(tmp_path: Path) -> None:
    (tmp_path / "run.mcap").write_bytes(b"precious")
    loop = ControlLoop(Simulation(), recorder_factory=_FakeRecorder)
    path = loop.start_recording(tmp_path / "run.mcap")
    assert path == tmp_path / "run-1.mcap"
    loop.stop_recording()
    assert (tmp_path / "run.mcap").read_bytes() == b"precious"


def test_recording_produces_a_readable_file(tmp_path: Path) -> None:
    recording = pytest.importorskip("mmteleop.io.recording")
    loop = ControlLoop(Simulation(), rate=200.0)
    loop.set_eps(0.4)
    target = _far_target(loop)
    loop.set_target(target)
    loop.start()
    try:
        path = loop.start_recording(tmp_path / "session.mcap")
        assert loop.wait_steps(40)
        status = loop.stop_recording()
        assert loop.wait_steps(5)
    finally:
        loop.stop()
    assert status is not None and status.n_written >= 40
    rec = recording.read_recording(path)
    assert not rec.truncated
    assert len(rec.states) == status.n_written
    assert rec.metadata["loop"]["rate"] == 200.0
    assert all(s.eps == pytest.approx(0.4) for s in rec.states)
    np.testing.assert_allclose(rec.states[-1].p_world_target, target)
    ts = np.array([s.t for s in rec.states])
    np.testing.assert_allclose(np.diff(ts), 0.005, atol=1e-9)


def test_eps_source_switches_to_a_policy_and_back_without_a_jump() -> None:
    """Issue 4: an automatic eps source drives eps; back to manual keeps its value."""
    import pytest as _pytest

    from mmteleop.runtime import EPS_SOURCES, ControlLoop

    loop = ControlLoop(rate=200.0)
    try:
        assert loop.eps_source == "manual" and set(EPS_SOURCES) >= {"reach", "manipulability"}
        loop.set_eps(0.0)
        p, _ = loop.sim.ee_pose()
        loop.set_target(p + np.array([0.05, 0.0, 0.0]))  # a near target: reach -> arm
        loop.set_eps_source("reach")
        states = [loop.step_once() for _ in range(200)]
        eps = np.array([s.eps for s in states])
        assert states[-1].eps_source == "reach"
        assert eps[-1] > 0.5  # moved towards the arm
        assert np.max(np.abs(np.diff(eps))) <= 2.0 * loop.dt + 1e-12  # rate-limited
        live = float(eps[-1])
        loop.set_eps_source("manual")
        after = loop.step_once()
        assert after.eps_source == "manual"
        assert after.eps == _pytest.approx(live, abs=2.0 * loop.dt + 1e-12)
        assert loop.command.eps == _pytest.approx(after.eps)
        with _pytest.raises(ValueError, match="unknown eps source"):
            loop.set_eps_source("telepathy")
    finally:
        loop.stop()


def test_random_walk_slip_and_the_dead_man_switches_it_off() -> None:
    """Issue 4: slip as a random walk in the app's loop; the dead-man stops it."""
    from mmteleop.runtime import ControlLoop

    loop = ControlLoop(rate=200.0)
    try:
        assert loop.slip_noise == 0.0
        assert loop.set_slip_noise(5.0) == loop.limits.v_y_max  # clamped
        assert loop.set_slip_noise(0.1) == 0.1
        with pytest.raises(ValueError):
            loop.set_slip_noise(float("nan"))
        assert loop.slip_noise == 0.1
        v_y = np.array([loop.step_once().v_y for _ in range(200)])
        assert loop.command.v_y == 0.0  # the commanded slip is zero: the noise is extra
        assert np.std(v_y) > 1e-3 and np.all(np.isfinite(v_y))
        loop.release_operator()
        after = [loop.step_once() for _ in range(3)]
        assert loop.slip_noise == 0.0
        assert all(s.v_y == 0.0 for s in after)
        assert np.allclose([after[-1].v_x, after[-1].omega, *after[-1].dq], 0.0, atol=1e-9)
    finally:
        loop.stop()


def test_playing_a_scenario_runs_it_as_written() -> None:
    """The paper's timeline sets eps and has no slip: an automatic source and slip noise
    chosen before are switched off when it starts."""
    from mmteleop.runtime import ControlLoop

    loop = ControlLoop(rate=200.0)
    try:
        loop.set_eps_source("reach")
        loop.set_slip_noise(0.1)
        loop.play_scenario()
        states = [loop.step_once() for _ in range(50)]
        assert loop.eps_source == "manual" and loop.slip_noise == 0.0
        assert all(s.v_y == 0.0 and s.eps == 0.0 for s in states)  # Section 3 starts at 0
        assert all(s.eps_source == "scripted" for s in states)
    finally:
        loop.stop()
