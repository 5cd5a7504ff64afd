"""The recorder in a process of its own (issue 24): the same file as the thread recorder,
and a child that neither loses a recording nor holds what is not its own.

The truth is the thread recorder (:class:`mmteleop.io.Recorder`), fed the same real
states with the same start time: every channel's messages must be the same bytes.
"""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import socket
import subprocess
import sys
import textwrap
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from _procs import gone
from _viser_ws import wait_until
from mcap.reader import make_reader

from mmteleop.exceptions import RecordingError
from mmteleop.io import ProcessRecorder, Recorder, read_recording
from mmteleop.io.foxglove import FoxgloveChannels
from mmteleop.io.master_raw import MasterRawChannel, MasterRawSample
from mmteleop.io.recorder_process import RECORDER_ENV, available, open_recorder
from mmteleop.sim.scenario import paper_scenario, run_scenario
from mmteleop.sim.simulation import Simulation
from mmteleop.state import StepState

pytestmark = pytest.mark.skipif(not available(), reason="needs Linux (fork)")
START_NS = 1_700_000_000_000_000_000


@dataclasses.dataclass(frozen=True)
class Other(StepState):
    """A state of another class (importable: it can be pickled)."""


@pytest.fixture(scope="module")
def states() -> list[StepState]:
    """2 s of the paper scenario at 1 kHz (the first two eps segments' switch inside)."""
    sim = Simulation()
    sim.reset()
    out: list[StepState] = []
    run_scenario(dataclasses.replace(paper_scenario(), duration=2.0), dt=0.001, sim=sim,
                 on_step=out.append)
    return out


def _messages(path: Path) -> dict[str, list[tuple[int, bytes]]]:
    """Every message of every channel, as ``mcap``'s own reader reads it."""
    out: dict[str, list[tuple[int, bytes]]] = {}
    with open(path, "rb") as f:
        for _, channel, message in make_reader(f).iter_messages():
            out.setdefault(channel.topic, []).append((message.log_time, message.data))
    return out


def _record(cls: Callable[..., object], path: Path, states: list[StepState],
            **kwargs: object) -> object:
    raw = MasterRawChannel()
    rec = cls(path, {"scenario": "paper"}, start_ns=START_NS, channels=[raw, *kwargs.pop(
        "channels", ())], **kwargs)
    (forward,) = [c for c in rec.extras if isinstance(c, MasterRawChannel)]  # type: ignore[attr-defined]
    for n, s in enumerate(states):
        if n % 97 == 0:  # a device sample now and then, as a page's session notes them
            forward.note(n, MasterRawSample(0.0, "gamepad", "pad", (n / 1e4, -0.5), (1.0,),
                                            ("KeyW",)))
        rec.write(s)  # type: ignore[attr-defined]
    rec.close()  # type: ignore[attr-defined]
    return rec


@pytest.mark.parametrize(("dt", "start", "paced"), [
    (0.001, "fork", False), (None, "fork", False), (0.001, "spawn", False),
    (0.001, "fork", True)])
def test_the_file_is_the_thread_recorders_message_for_message(
        states: list[StepState], tmp_path: Path, dt: float | None, start: str,
        paced: bool) -> None:
    """States, Foxglove channels and raw device samples: the same bytes at the same log
    times, with the recorder's own time grid (``dt``) and with the states' own ``t``;
    with the child forked and spawned (its arguments pickled); a flat-out caller's
    states packed a block at once, a paced one's (``pace``: the served loop) each as it
    comes."""
    extra = {"channels": [FoxgloveChannels()]} if dt else {}
    thread = _record(Recorder, tmp_path / "thread.mcap", states, dt=dt, **dict(extra))
    extra = {"channels": [FoxgloveChannels()]} if dt else {}
    if paced:
        extra["pace"] = lambda need: 0.0
    process = _record(ProcessRecorder, tmp_path / "process.mcap", states, dt=dt,
                      start=start, **dict(extra))
    a, b = _messages(tmp_path / "thread.mcap"), _messages(tmp_path / "process.mcap")
    assert set(a) == set(b) and len(a["/mmteleop/state"]) == len(states)
    assert len(a["/master/raw"]) == len(range(0, len(states), 97))
    if dt:
        assert {"/tf", "/joint_states", "/scene"} <= set(a)
    for topic in a:
        assert a[topic] == b[topic], topic
    assert isinstance(process, ProcessRecorder) and isinstance(thread, Recorder)
    assert process.started == start
    assert process.error is None and process.n_written == thread.n_written == len(states)
    assert process.elapsed == thread.elapsed
    assert process.bytes_written == (tmp_path / "process.mcap").stat().st_size


def test_states_the_row_cannot_hold_go_whole_in_their_place(
        states: list[StepState], tmp_path: Path) -> None:
    """An eps source outside its codes, a float32 vector, a vector of another length and
    a state of another class are recorded as the thread recorder records them, in order."""
    odd = list(states[:600])
    odd[10] = dataclasses.replace(odd[10], eps_source="a source nobody declared")
    odd[11] = dataclasses.replace(odd[11], dq=odd[11].dq.astype(np.float32))
    odd[300] = dataclasses.replace(odd[300], e_p=np.array([1.0, 2.0]))  # 2 of 3
    odd[301] = Other(**{f.name: getattr(odd[301], f.name) for f in dataclasses.fields(StepState)})
    for cls in (Recorder, ProcessRecorder):
        with cls(tmp_path / f"{cls.__name__}.mcap", {}, start_ns=START_NS) as rec:
            for s in odd:
                rec.write(s)
        assert rec.error is None
    a = _messages(tmp_path / "Recorder.mcap")["/mmteleop/state"]
    b = _messages(tmp_path / "ProcessRecorder.mcap")["/mmteleop/state"]
    assert len(a) == len(b) == len(odd)
    # The same values at the same log times. (Not always the same bytes: a batch holding
    # an odd state is written state by state, and json.dumps spells some exponents
    # otherwise than orjson, "1e-07" for "1e-7"; the two recorders batch differently.)
    assert [(t, json.loads(m)) for t, m in a] == [(t, json.loads(m)) for t, m in b]
    assert b"a source nobody declared" in b[10][1] and b'"e_p":[1.0,2.0]' in b[300][1]
    assert json.loads(b[11][1])["dq"] == odd[11].dq.astype(float).tolist()


def test_a_state_that_cannot_be_sent_stops_the_recording_with_one_line(
        states: list[StepState], tmp_path: Path) -> None:
    @dataclasses.dataclass(frozen=True)
    class Local(StepState):  # a class inside a function cannot be pickled
        pass

    rec = ProcessRecorder(tmp_path / "local.mcap", {})
    for s in states[:5]:
        rec.write(s)
    rec.write(Local(t=1.0))
    rec.write(states[5])  # ignored after the error
    rec.close()
    assert rec.error is not None and "Local" in rec.error
    assert "MMTELEOP_RECORDER=thread" in rec.error
    assert "\n" not in rec.error
    assert len(read_recording(tmp_path / "local.mcap").states) == 5


@dataclasses.dataclass(frozen=True)
class Unreadable(StepState):
    """A state that pickles but cannot be read back (in the recorder's child)."""

    def __setstate__(self, state: object) -> None:
        raise ValueError("this state cannot be read back")


def test_a_message_the_child_cannot_take_stops_it_and_the_caller_is_told(
        states: list[StepState], tmp_path: Path) -> None:
    """The child's own failure reaches the caller, also after close (the child's last
    status must not report the recording as well)."""
    rec = ProcessRecorder(tmp_path / "unreadable.mcap", {})
    for s in states[:300]:
        rec.write(s)
    rec.write(Unreadable(t=1.0))
    rec.close()
    assert rec.error is not None and "cannot be read back" in rec.error
    assert "\n" not in rec.error
    assert len(read_recording(tmp_path / "unreadable.mcap").states) == 300


def test_a_file_that_cannot_be_created_is_the_same_one_line_error(tmp_path: Path) -> None:
    for target in (tmp_path / "missing" / "x.mcap", tmp_path):
        with pytest.raises(RecordingError) as thread:
            Recorder(target, {})
        with pytest.raises(RecordingError) as process:
            ProcessRecorder(target, {})
        assert str(process.value) == str(thread.value) and "\n" not in str(process.value)
    (tmp_path / "taken.mcap").write_bytes(b"")
    with pytest.raises(RecordingError, match="taken.mcap"):
        ProcessRecorder(tmp_path / "taken.mcap", {}, exclusive=True)


def test_the_recorder_choice_follows_the_environment(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """By default a paced caller (a real-time loop) records in a process of its own and
    a flat-out one in a thread; the variable forces either."""
    monkeypatch.delenv(RECORDER_ENV, raising=False)
    with open_recorder(tmp_path / "a.mcap", {}, pace=lambda need: None) as rec:
        assert type(rec) is ProcessRecorder
    with open_recorder(tmp_path / "b.mcap", {}) as rec:
        assert type(rec) is Recorder
    monkeypatch.setenv(RECORDER_ENV, "thread")
    with open_recorder(tmp_path / "c.mcap", {}, pace=lambda need: None) as rec:
        assert type(rec) is Recorder
    monkeypatch.setenv(RECORDER_ENV, "process")
    with open_recorder(tmp_path / "d.mcap", {}) as rec:
        assert type(rec) is ProcessRecorder
    monkeypatch.setenv(RECORDER_ENV, "spawn")
    with open_recorder(tmp_path / "s.mcap", {}) as rec:
        assert type(rec) is ProcessRecorder and rec.started == "spawn"
        rec.write(StepState(t=0.5))
    assert [s.t for s in read_recording(tmp_path / "s.mcap").states] == [0.5]
    monkeypatch.setenv(RECORDER_ENV, "fast")
    with pytest.raises(RecordingError, match="MMTELEOP_RECORDER='fast'"):
        open_recorder(tmp_path / "e.mcap", {})


def test_a_killed_child_is_an_error_and_what_it_flushed_reads(
        states: list[StepState], tmp_path: Path) -> None:
    path = tmp_path / "killed.mcap"
    rec = ProcessRecorder(path, {}, flush_period=0.05)
    for s in states[:1000]:
        rec.write(s)
    assert wait_until(lambda: rec.n_written >= 1000, timeout=60.0)
    assert rec.n_written == 1000
    os.kill(rec._pid, signal.SIGKILL)
    assert wait_until(lambda: rec.error is not None, timeout=60.0)
    assert rec.error is not None and "recorder process ended" in rec.error
    rec.write(states[1000])  # ignored, no exception
    rec.close()
    assert rec.error is not None and "\n" not in rec.error
    back = read_recording(path)
    assert back.truncated and len(back.states) == 1000


@pytest.mark.parametrize("start", ["fork", "spawn"])
def test_the_child_finishes_the_file_when_the_callers_process_dies(tmp_path: Path,
                                                                   start: str) -> None:
    """A process that records and dies without closing (``os._exit``): the child sees
    the pipe close and writes the file's end; every state it was sent is in the file."""
    path = tmp_path / "orphan.mcap"
    script = textwrap.dedent(f"""
        import os, time
        from mmteleop.io import ProcessRecorder
        from mmteleop.state import StepState
        rec = ProcessRecorder({str(path)!r}, {{}}, start={start!r})
        assert rec.started == {start!r}
        for n in range(700):
            rec.write(StepState(t=n * 0.001))
        while rec.backlog:  # every state has reached the child
            time.sleep(0.01)
        print(rec._pid, flush=True)
        os._exit(0)
    """)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          env=env, timeout=120, check=True)
    child = int(done.stdout.split()[-1])
    assert wait_until(lambda: gone(child), timeout=60.0)
    back = read_recording(path)
    assert not back.truncated and len(back.states) == 700
    assert back.states[-1].t == pytest.approx(0.699)


@pytest.mark.parametrize("start", ["fork", "spawn"])
def test_the_child_holds_none_of_the_callers_sockets(tmp_path: Path, start: str) -> None:
    """A page's listening socket closed while a recording runs is closed: the child did
    not keep a copy of it open."""
    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen()
    port = server.getsockname()[1]
    with ProcessRecorder(tmp_path / "s.mcap", {}, start=start) as rec:
        # stdin and stdout too (a shell waiting for the end of serve's output would wait
        # for the recorder); stderr is kept for a crash's last words
        links = {fd: os.readlink(f"/proc/{rec._pid}/fd/{fd}")
                 for fd in map(int, os.listdir(f"/proc/{rec._pid}/fd"))}
        assert links[0] == links[1] == "/dev/null"
        assert not any(link.startswith("socket:") for link in links.values()), links
        server.close()
        with pytest.raises(ConnectionRefusedError):
            socket.create_connection(("127.0.0.1", port), timeout=10.0)
        rec.write(StepState(t=0.0))
    assert len(read_recording(tmp_path / "s.mcap").states) == 1


def test_a_spawned_child_that_cannot_be_given_its_arguments_is_forked(
        tmp_path: Path) -> None:
    """A state class defined inside a function cannot be pickled for a fresh interpreter:
    the child is forked instead, and records it."""

    @dataclasses.dataclass(frozen=True)
    class Local(StepState):
        pass

    with ProcessRecorder(tmp_path / "l.mcap", {}, start="spawn", state_class=Local) as rec:
        assert rec.started == "fork"
        rec.write(Local(t=0.25))
    assert rec.error is None and rec.n_written == 1
    with pytest.raises(RecordingError, match="start='vfork'"):
        ProcessRecorder(tmp_path / "v.mcap", {}, start="vfork")
