"""Tests of the loop's recording session."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from mmteleop.runtime import ControlLoop
from mmteleop.runtime.commands import SetEps, SetTarget, StartRecording, StopRecording
from mmteleop.runtime.session import RecordingSession
from mmteleop.sim.simulation import Simulation
from mmteleop.state import StepState


def _far_target(loop: ControlLoop) -> np.ndarray:
    return loop.latest.p_world_ee + np.array([0.5, 0.3, -0.1])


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
    path = loop.call(StartRecording(tmp_path / "a.mcap"))
    assert path == tmp_path / "a.mcap"
    assert made[0].metadata["loop"]["rate"] == 200.0
    with pytest.raises(RuntimeError):
        loop.call(StartRecording(tmp_path / "b.mcap"))  # never replaces one in progress
    loop.start()
    assert loop.wait_steps(10)
    st = loop.status().recording_status
    assert st is not None and st.active
    final = loop.stop()  # stop() finalises the recording
    assert final is not None and not final.active and final.n_written >= 10
    assert made[0].closed and len(made) == 1
    assert loop.status().recording_status == final
    assert loop.call(StopRecording()) is None


def test_recording_never_overwrites(tmp_path: Path) -> None:
    (tmp_path / "run.mcap").write_bytes(b"precious")
    loop = ControlLoop(Simulation(), recorder_factory=_FakeRecorder)
    path = loop.call(StartRecording(tmp_path / "run.mcap"))
    assert path == tmp_path / "run-1.mcap"
    loop.call(StopRecording())
    assert (tmp_path / "run.mcap").read_bytes() == b"precious"


def test_recording_produces_a_readable_file(tmp_path: Path) -> None:
    recording = pytest.importorskip("mmteleop.io.recording")
    loop = ControlLoop(Simulation(), rate=200.0)
    loop.call(SetEps(0.4))
    target = _far_target(loop)
    loop.call(SetTarget(target))
    loop.start()
    try:
        path = loop.call(StartRecording(tmp_path / "session.mcap"))
        assert loop.wait_steps(40)
        status = loop.call(StopRecording())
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


def test_a_failed_recorder_is_reaped_and_the_session_goes_on(tmp_path: Path) -> None:
    session = RecordingSession(_FakeRecorder)
    assert session.reap_failed() is None and session.status() is None
    path = session.start(tmp_path / "a.mcap", {})
    path.write_bytes(b"")  # the fake writes nothing: the file exists as a real one would
    session.write(StepState(t=0.0))
    assert session.reap_failed() is None  # healthy: left alone
    rec = session.recorder
    assert isinstance(rec, _FakeRecorder)
    rec.error = "No space left on device"
    status = session.reap_failed()
    assert status is not None and not status.active and status.n_written == 1
    assert status.error == "No space left on device" and rec.closed
    assert not session.active and session.status() == status
    session.write(StepState(t=0.1))  # nothing in progress: dropped, no error


def test_a_recording_whose_file_disappeared_counts_as_failed(tmp_path: Path) -> None:
    session = RecordingSession(_FakeRecorder)
    session.start(tmp_path / "gone.mcap", {})  # the fake never creates the file
    status = session.reap_failed()
    assert status is not None and "the file disappeared" in (status.error or "")
    assert session.stop() is None


def test_a_failing_write_never_raises_in_the_control_thread(tmp_path: Path) -> None:
    class _Broken(_FakeRecorder):
        def write(self, state: StepState) -> None:
            raise OSError("broken pipe")

    session = RecordingSession(_Broken)
    session.start(tmp_path / "b.mcap", {})
    for _ in range(10):
        session.write(StepState())
    final = session.stop()
    assert final is not None and final.n_written == 0 and final.error is None
