"""The control loop in a process of its own (mmteleop.runtime.remote_loop and
loop_process): the same answers as the loop in this process, the dead-man when the
page's process dies, a clear stop when the loop's process dies, clean shutdown."""

from __future__ import annotations

import mmap
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from multiprocessing import shared_memory
from pathlib import Path

import numpy as np
import pytest
from _procs import gone
from _recordings import wait_complete
from _viser_ws import wait_until

from mmteleop.exceptions import InputError, UsageError
from mmteleop.io import recorder_process
from mmteleop.io.recording import read_recording
from mmteleop.runtime import ControlLoop, LoopGone, LoopSpec, RemoteLoop, exchange
from mmteleop.runtime.commands import (
    AddGhost,
    ClearGhosts,
    GetStats,
    Pause,
    PlayScenario,
    Reset,
    Resume,
    SetEps,
    SetEpsSource,
    SetGains,
    SetTarget,
    StartRecording,
    StopRecording,
    StopScenario,
)
from mmteleop.runtime.exchange import Segment

REPO = Path(__file__).resolve().parents[1]
RATE = 500.0
FAR = [3.0, 2.0, 0.9]  # far enough that the robot is still moving seconds later


@pytest.fixture(scope="module")
def remote() -> Iterator[RemoteLoop]:
    loop = RemoteLoop(LoopSpec(rate=RATE, realtime=False))
    loop.start()
    try:
        yield loop
    finally:
        loop.stop()


def test_setters_answer_as_the_loop_in_this_process(remote: RemoteLoop) -> None:
    here = ControlLoop(LoopSpec(rate=RATE, realtime=False).build_sim(), rate=RATE)
    for args in ([99.0, -99.0, 5.0], [1.0, 0.5, 0.7]):
        p_remote, q_remote = remote.call(SetTarget(args))
        p_here, q_here = here.call(SetTarget(args))
        np.testing.assert_array_equal(p_remote, p_here)
        np.testing.assert_array_equal(q_remote, q_here)
        # read at once:
        np.testing.assert_array_equal(remote.status().command.p_world_target, p_here)
    assert remote.call(SetEps(1.7)) == here.call(SetEps(1.7)) == 1.0
    assert remote.status().command.eps == 1.0
    assert remote.call(SetGains(kp=500.0)) == here.call(SetGains(kp=500.0))
    assert remote.status().gains == here.status().gains
    for bad in (float("nan"), "abc", [1.0, 2.0]):
        with pytest.raises(InputError) as theirs:
            here.call(SetEps(bad))
        with pytest.raises(InputError) as mine:
            remote.call(SetEps(bad))
        assert str(mine.value) == str(theirs.value)
    remote.call(SetEpsSource("reach"))
    assert remote.status().eps_source == "reach"
    remote.call(SetEpsSource("manual"))
    remote.call(Pause())
    assert remote.status().paused
    n = remote.step_count
    time.sleep(0.1)
    assert remote.step_count == n  # paused: no step
    remote.call(Resume())
    assert remote.wait_steps(10)


def test_the_page_draws_the_robot_the_loop_published(remote: RemoteLoop) -> None:
    """The robot and the state at rest the loop's process sent at start (issue 23) are
    what this process computes from its own simulation of the same spec."""
    from mmteleop.runtime.loop import initial_state

    sim = LoopSpec(rate=RATE, realtime=False).build_sim()
    here = ControlLoop(sim, rate=RATE)
    mine, theirs = remote.robot, here.robot
    assert mine.description == theirs.description == sim.description
    assert mine.section_names == ("platform", "arm") and mine.has_slip == sim.has_slip
    assert mine.weighting is not None
    for eps in (0.0, 0.3, 1.0):
        np.testing.assert_array_equal(mine.weighting.sections(eps),
                                      sim.controller.weighting().sections(eps))
    assert remote.published is not None
    rest, truth = remote.published.initial, initial_state(sim, here.status().command)
    for name in ("p_world_ee", "q_world_ee", "base", "q", "dq"):
        np.testing.assert_allclose(getattr(rest, name), getattr(truth, name), atol=1e-12)


def test_a_loop_that_cannot_be_built_says_why_in_one_line() -> None:
    """An error building the loop in its process reaches the page as its one line."""
    loop = RemoteLoop(LoopSpec(rate=0.5, realtime=False))  # the description is fine
    with pytest.raises(UsageError) as err:
        loop.start()
    assert "rate must be in [1," in str(err.value) and "\n" not in str(err.value)
    assert loop.process is None and not loop.running


def test_history_and_latest_follow_the_ring(remote: RemoteLoop) -> None:
    remote.call(Reset())
    remote.call(SetTarget(FAR))
    assert remote.wait_steps(int(3 * RATE), timeout=30.0)
    snap = remote.history.snapshot()
    dec = round(RATE / remote.status().history_rate)
    assert len(snap) >= 3 * remote.status().history_rate - 1
    # the loop's own samples: every dec-th step since the reset, at t = n * dt
    np.testing.assert_allclose(np.diff(snap.t), dec / RATE, atol=1e-9)
    assert 0.0 <= snap.t[0] < dec / RATE  # the reset restarted the history
    latest = remote.latest
    assert latest.t >= snap.t[-1]
    assert np.linalg.norm(latest.e_p) < np.linalg.norm(snap.e_p, axis=1).max()  # it moves


def test_a_recording_in_the_loops_process_has_every_step(
        remote: RemoteLoop, tmp_path: Path) -> None:
    path = remote.call(StartRecording(tmp_path / "r.mcap"))
    assert remote.status().recording and remote.status().recording_status.path == path
    with pytest.raises(RuntimeError, match="already"):
        remote.call(StartRecording(tmp_path / "again.mcap"))
    assert remote.wait_steps(int(RATE))
    final = remote.call(StopRecording())
    assert final is not None and not final.active
    rec = read_recording(path)
    assert not rec.truncated
    t = np.array([s.t for s in rec.states])
    assert len(t) == final.n_written > RATE * 0.9
    np.testing.assert_allclose(np.diff(t), 1.0 / RATE, atol=1e-9)  # no step missing
    assert remote.status().recording_status.active is False


def test_ghosts_run_in_the_loops_process(remote: RemoteLoop) -> None:
    remote.call(AddGhost("exact-pinv"))
    assert wait_until(lambda: [g.name for g in remote.ghosts.ghosts] == ["exact-pinv"])
    assert remote.ghosts.status().names == ("exact-pinv",)
    assert wait_until(lambda: len(remote.ghosts.snapshots()[0][2]) > 3)
    remote.call(ClearGhosts())
    assert wait_until(lambda: remote.ghosts.ghosts == [])


def test_stats_and_scheduling_come_from_the_loop(remote: RemoteLoop) -> None:
    stats = remote.call(GetStats())
    assert stats.rate_target == RATE and stats.steps > 0
    assert f"process {remote.process.pid}" in remote.scheduling  # type: ignore[union-attr]
    assert remote.yield_to_step(1.0) == 0.0
    with pytest.raises(RuntimeError):
        remote.step_once()


def test_when_the_loops_process_dies_the_page_is_told_and_the_recording_stays(
        tmp_path: Path) -> None:
    loop = RemoteLoop(LoopSpec(rate=RATE, realtime=False))
    loop.start()
    try:
        loop.call(SetTarget(FAR))
        path = loop.call(StartRecording(tmp_path / "killed.mcap"))
        assert loop.wait_steps(int(1.5 * RATE), timeout=30.0)
        published = loop.step_count
        name = loop.segment.name  # type: ignore[union-attr]
        os.kill(loop.process.pid, signal.SIGKILL)  # type: ignore[union-attr]
        assert wait_until(lambda: loop.gone is not None, timeout=5.0)
        assert "exit code -9" in loop.gone and str(path) in loop.gone  # type: ignore[operator]
        assert loop.last_error == loop.gone and not loop.running
        with pytest.raises(LoopGone, match="exit code -9"):
            loop.call(SetEps(0.5))
        assert loop.latest.t > 0.0  # the last state published stays readable
    finally:
        loop.stop()
    # The recorder's own process saw its pipe close and finished the file: complete,
    # with every step the loop handed it (the thread recorder: every chunk flushed).
    rec = wait_complete(path)
    if recorder_process.available():
        assert not rec.truncated
        # lost: at most the states not yet sent down the pipe (a block waits <= 20 ms)
        assert len(rec.states) >= published - 0.5 * RATE
    else:  # pragma: no cover - the thread recorder, on other platforms
        assert rec.truncated
        assert len(rec.states) >= published - RATE  # at most about a second lost
    assert not os.path.exists(f"/dev/shm/{name}")  # the exchange is released


_PAGE = """
import sys, time
from pathlib import Path
from mmteleop.runtime import LoopSpec, RemoteLoop, SetTarget, StartRecording
if __name__ == "__main__":
    loop = RemoteLoop(LoopSpec(rate={rate}, realtime=False))
    loop.start()
    loop.call(SetTarget({far}))
    loop.call(StartRecording(Path(sys.argv[1])))
    loop.wait_steps(int({rate}))
    print(loop.segment.name, loop.process.pid, flush=True)
    time.sleep(600)
"""


def test_when_the_pages_process_dies_the_loop_holds_and_finalises(tmp_path: Path) -> None:
    script = tmp_path / "page.py"
    script.write_text(_PAGE.format(rate=RATE, far=FAR))
    record = tmp_path / "orphan.mcap"
    page = subprocess.Popen([sys.executable, str(script), str(record)], cwd=tmp_path,
                            stdout=subprocess.PIPE, text=True)
    try:
        line = page.stdout.readline().split()  # type: ignore[union-attr]
        assert len(line) == 2, line
        name, pid = line[0], int(line[1])
        seg = _attach(name, pid)
        before = seg.ring.count
        page.kill()
        page.wait(10)  # reaped: its children were handed to init before
        at_death = seg.ring.count
        # the loop's process notices within a step, holds, finalises, ends
        assert wait_until(lambda: gone(pid), timeout=30.0)
        after = seg.ring.count
        held = seg.held
        last = seg.ring.read(after - 1)
        seg.close()
    finally:
        if page.poll() is None:
            page.kill()
    # held within a step of the death (the step running then, and the hold itself)
    assert held == after and after - at_death <= 2, (before, at_death, after, held)
    assert last is not None and last.v_x == last.omega == 0.0 and not np.any(last.dq)
    # no name left to leak: the page unlinked it once the loop had attached (issue 26, H2)
    assert not os.path.exists(f"/dev/shm/{name}")
    rec = read_recording(record)
    assert not rec.truncated, rec.warnings  # finalised, footer and all
    end = rec.states[-1]
    assert end.v_x == end.omega == 0.0 and not np.any(end.dq)  # eta = 0 recorded
    moving = rec.states[-2]
    assert abs(moving.v_x) + abs(moving.omega) + np.abs(moving.dq).sum() > 0  # until then
    assert end.t == pytest.approx(moving.t + 1.0 / RATE, abs=1e-9)  # the very next step


def _attach(name: str, pid: int) -> Segment:
    """Attach to the exchange that process ``pid`` has mapped. Its name was unlinked once
    both processes had attached (issue 26, H2), so it is opened through the process's
    own file descriptor (``/proc/PID/fd``), which still leads to the same memory."""
    layout = RemoteLoop(LoopSpec(rate=RATE, realtime=False)).layout
    for fd in os.listdir(f"/proc/{pid}/fd"):
        try:
            if os.readlink(f"/proc/{pid}/fd/{fd}") == f"/dev/shm/{name} (deleted)":
                break
        except OSError:
            continue
    else:
        raise AssertionError(f"process {pid} has no deleted /dev/shm/{name} open")
    own = os.open(f"/proc/{pid}/fd/{fd}", os.O_RDWR)
    shm = shared_memory.SharedMemory.__new__(shared_memory.SharedMemory)
    shm._name, shm._fd, shm._size = "/" + name, own, os.fstat(own).st_size  # type: ignore[attr-defined]
    shm._flags, shm._mode, shm._prepend_leading_slash = os.O_RDWR, 0o600, True  # type: ignore[attr-defined]
    shm._mmap = mmap.mmap(own, shm._size)  # type: ignore[attr-defined]
    shm._buf = memoryview(shm._mmap)  # type: ignore[attr-defined]
    real = exchange._attach
    exchange._attach = lambda _name: shm  # type: ignore[assignment]
    try:
        return Segment(layout, name)
    finally:
        exchange._attach = real  # type: ignore[assignment]


def test_a_scenario_plays_in_the_loops_process(remote: RemoteLoop) -> None:
    remote.call(PlayScenario())  # the paper's, built in the loop's process
    assert remote.status().scenario_active
    assert wait_until(lambda: (remote.status().scenario_progress or ("", 0.0, 0.0))[1] > 0.1)
    name, elapsed, duration = remote.status().scenario_progress  # type: ignore[misc]
    assert name == "paper" and duration == 30.0 and 0.0 < elapsed < duration
    assert wait_until(lambda: remote.latest.eps_source == "scripted")
    remote.call(StopScenario())  # taken at the next step, as in the loop's own thread
    assert wait_until(lambda: not remote.status().scenario_active
                      and remote.status().scenario_progress is None)
