"""Tests of :mod:`mmteleop.io.recording`: MCAP round trip, truncation recovery, errors."""

from __future__ import annotations

import errno
import json
import math
import os
import random
import re
import signal
import struct
import subprocess
import sys
import threading
import time
import zlib
from collections.abc import Callable
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zstandard
from mcap.reader import make_reader
from mcap.writer import Writer

import mmteleop
from mmteleop.exceptions import RecordingError
from mmteleop.io import Recorder, Recording, read_recording
from mmteleop.io import recorder as recording_module
from mmteleop.io.recorder import MAX_BACKLOG
from mmteleop.runtime.commands import StartRecording, StopRecording
from mmteleop.state import SCHEMA_NAME, SCHEMA_VERSION, STATE_TOPIC, StepState, state_json_schema

REPO_ROOT = Path(__file__).resolve().parents[1]


def make_state(i: int, dt: float = 1e-3) -> StepState:
    """A synthetic state whose every field is a distinct, known function of the step index."""
    t = i * dt
    k = np.arange(1, 9, dtype=float)
    half = np.sqrt(0.5)
    return StepState(
        t=t,
        eps=0.5 + 0.5 * np.sin(0.7 * t),
        p_world_target=np.array([1.0 + t, -2.0 * t, 0.5 + 0.1 * np.cos(t)]),
        q_world_target=np.array([np.cos(t / 2), 0.0, 0.0, np.sin(t / 2)]),
        p_world_ee=np.array([np.sin(t), np.cos(t), 0.3 + 1e-3 * t]),
        q_world_ee=np.array([half, half * np.cos(t), half * np.sin(t), 0.0]),
        e_p=np.array([0.1 * np.sin(2 * t), -0.2 * np.cos(3 * t), 0.05 * np.exp(-t)]),
        e_o=np.array([1e-3 * np.sin(t), 2e-3 * np.cos(t), -3e-3 * np.sin(5 * t)]),
        base=np.array([0.2 * t, -0.1 * t, np.pi / 7 + 0.01 * t]),
        v_x=0.3 * np.cos(t),
        omega=-0.2 * np.sin(1.3 * t),
        v_y=0.01 * np.sin(17 * t),
        q=np.sin(k * t) / k,
        dq=np.cos(k * t) + 1e-12 * i,
    )


def assert_states_equal(a: StepState, b: StepState) -> None:
    """Every field bit-for-bit equal."""
    for f in fields(StepState):
        va, vb = getattr(a, f.name), getattr(b, f.name)
        assert np.array_equal(np.asarray(va), np.asarray(vb)), (f.name, va, vb)


def wait_until(cond: Callable[[], bool], timeout: float = 30.0) -> bool:
    """Poll ``cond`` until true or timeout; return its last value."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.01)
    return cond()


def assert_one_line(exc: pytest.ExceptionInfo[RecordingError]) -> str:
    msg = str(exc.value)
    assert msg and "\n" not in msg and len(msg) < 300, msg
    return msg


METADATA: dict[str, Any] = {
    "scenario": "paper_fig4",
    "dt": 1e-3,
    "gains": {"k_p": [1.5, 1.5, 2.0], "k_o": 0.8},
    "eps_schedule": [[0.0, 0.0], [5.0, 1.0], [12.3, 0.6]],
    "seed": 42,
    "use_slip": False,
    "note": None,
    "unicode": "ε → 1",
}


@pytest.fixture(scope="module")
def multi_chunk_file(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[StepState]]:
    """A finished recording with several chunks (bursts of writes separated by flushes)."""
    path = tmp_path_factory.mktemp("rec") / "multi.mcap"
    states = [make_state(i) for i in range(2000)]
    with Recorder(path, METADATA, flush_period=0.05) as rec:
        for start in range(0, len(states), 250):
            for s in states[start : start + 250]:
                rec.write(s)
            n = start + 250
            assert wait_until(lambda: rec.n_written == n), rec.n_written  # noqa: B023
    return path, states


# ---------------------------------------------------------------------- round trip


def test_round_trip_all_fields_and_metadata(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    states = [make_state(i) for i in range(3000)]  # 3 s at 1 kHz
    meta = dict(METADATA, arr=np.array([1.0, 2.5]), count=np.int64(7))
    with Recorder(path, meta) as rec:
        for s in states:
            rec.write(s)
    assert rec.error is None
    assert rec.n_written == len(states)
    assert rec.bytes_written == path.stat().st_size
    assert rec.elapsed == pytest.approx(states[-1].t - states[0].t)

    recording = read_recording(path)
    assert isinstance(recording, Recording)
    assert recording.path == path
    assert not recording.truncated
    assert recording.warnings == ()
    assert len(recording.states) == len(states)
    for a, b in zip(states, recording.states, strict=True):
        assert_states_equal(a, b)
    expected_meta = dict(METADATA, arr=[1.0, 2.5], count=7)
    expected_meta["schema_version"] = SCHEMA_VERSION
    expected_meta["software_version"] = mmteleop.__version__
    base = recording.metadata.pop("time_base")
    assert recording.metadata == expected_meta
    assert base["t"] == "since_start" and base["dt"] is None
    assert recording.start_ns == base["start_ns"] and not recording.retimed
    assert abs(base["start_ns"] - time.time_ns()) < 600 * 10**9  # the wall clock, not 0


def test_file_layout_matches_spec(tmp_path: Path) -> None:
    """Checked with the plain mcap reader, independently of read_recording."""
    path = tmp_path / "run.mcap"
    states = [make_state(i) for i in range(50)]
    start = 1_797_000_000_123_456_789
    with Recorder(path, {"scenario": "x", "schema_version": 99}, start_ns=start) as rec:
        for s in states:
            rec.write(s)
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        (schema,) = summary.schemas.values()
        assert schema.name == SCHEMA_NAME and schema.encoding == "jsonschema"
        assert json.loads(schema.data) == state_json_schema()
        (channel,) = summary.channels.values()
        assert channel.topic == STATE_TOPIC and channel.message_encoding == "json"
        (meta,) = list(reader.iter_metadata())
        assert meta.name == "mmteleop"
        # caller's "schema_version" is overridden by the real one, values are JSON strings
        assert meta.metadata == {
            "scenario": '"x"',
            "schema_version": json.dumps(SCHEMA_VERSION),
            "software_version": json.dumps(mmteleop.__version__),
            "time_base": json.dumps({"t": "since_start", "start_ns": start,
                                     "start_utc": "2026-12-11T14:40:00.123456789Z",
                                     "dt": None}),
        }
        msgs = list(reader.iter_messages())
    assert len(msgs) == len(states)
    for s, (_, _, m) in zip(states, msgs, strict=True):
        assert m.log_time == m.publish_time == start + round(s.t * 1e9)
        assert json.loads(m.data) == s.to_json_dict()


def test_write_is_cheap_and_encodes_in_background_thread(tmp_path: Path) -> None:
    callers: set[str] = set()

    @dataclass(frozen=True)
    class SpyState(StepState):
        def to_json_dict(self) -> dict[str, Any]:
            callers.add(threading.current_thread().name)
            return super().to_json_dict()

    states = [SpyState(t=i * 1e-3) for i in range(5000)]
    busy = 0.0
    # a recorder given a pace (a control loop's): its writer thread does all the work
    with Recorder(tmp_path / "spy.mcap", {}, pace=lambda need: None) as rec:
        for start in range(0, len(states), 250):  # bursts below MAX_BACKLOG, as a paced loop
            # The caller's own CPU time: what write() costs the control thread, without the
            # time other processes of a busy machine run meanwhile (wall time counts that).
            t0 = time.thread_time()
            for s in states[start : start + 250]:
                rec.write(s)
            busy += time.thread_time() - t0
            assert wait_until(lambda: rec.backlog == 0)
    per_call = busy / len(states)
    assert rec.n_throttled == 0
    assert per_call < 50e-6, f"write() took {per_call * 1e6:.1f} us per call"
    assert callers and threading.current_thread().name not in callers
    assert len(read_recording(tmp_path / "spy.mcap").states) == len(states)


def test_without_pace_the_caller_encodes_full_batches_and_loses_nothing(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A headless caller (no pace) encodes each full batch in its own thread: the
    writer thread never holds a batch's work while the caller waits on the GIL; the
    writer thread writes the rest. Every state is in the file, in order."""
    callers: list[str] = []

    @dataclass(frozen=True)
    class SpyState(StepState):
        def to_json_dict(self) -> dict[str, Any]:
            callers.append(threading.current_thread().name)
            return super().to_json_dict()

    monkeypatch.setattr(recording_module, "_BATCH_PERIOD", 30.0)  # the writer sleeps on
    batch = recording_module._BATCH_MAX
    n = 10 * batch + 7
    states = [SpyState(t=i * 1e-3, eps=i / n) for i in range(n)]
    with Recorder(tmp_path / "inline.mcap", {}, dt=1e-3, flush_period=60.0) as rec:
        for s in states:
            rec.write(s)
            assert rec.backlog < batch  # a full batch never waits for the writer
    main = threading.current_thread().name
    assert callers.count(main) == 10 * batch  # the full batches
    assert len(callers) == n and main not in callers[10 * batch:]  # the rest: at close
    assert rec.error is None and rec.n_written == n
    recording = read_recording(tmp_path / "inline.mcap")
    assert not recording.truncated and len(recording.states) == n
    np.testing.assert_array_equal([s.eps for s in recording.states], [s.eps for s in states])


def test_without_pace_a_failing_write_in_the_caller_stops_the_recorder(tmp_path: Path) -> None:
    """A disk that fills while the caller itself writes a chunk (no pace): write() keeps
    returning, error says why, what was flushed before stays readable."""
    path = tmp_path / "inline_full.mcap"
    states = [make_state(i) for i in range(6000)]
    rec = Recorder(path, METADATA, flush_period=60.0)
    for s in states[:300]:
        rec.write(s)
    rec._work.acquire()  # the writer thread flushes nothing until the failure is armed
    try:
        rec._writer.flush()
        rec._n_written, rec._n_pending = rec._n_pending, 0
        size_before = path.stat().st_size

        def no_space(data: bytes) -> int:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

        rec._file.write = no_space  # type: ignore[method-assign]
    finally:
        rec._work.release()
    for s in states[300:]:  # enough to finish a chunk in write() (CHUNK_SIZE)
        rec.write(s)
    assert rec.error is not None and "No space left on device" in rec.error
    rec.write(states[0])
    rec.close()
    assert path.stat().st_size == size_before
    recording = read_recording(path)
    assert recording.truncated
    flushed = len(recording.states)
    assert 256 <= flushed <= 300, flushed
    for a, b in zip(states, recording.states, strict=False):
        assert_states_equal(a, b)


def test_backlog_stays_bounded_with_a_flat_out_caller(tmp_path: Path) -> None:
    """A caller that never sleeps but keeps releasing the GIL (numpy linear algebra) must not
    starve the writer: the backlog stays near MAX_BACKLOG and chunks keep being flushed."""
    states = [make_state(i) for i in range(12000)]
    m = np.eye(6) + 0.1
    max_backlog = 0
    flushed_counts = set()
    # flush_period: a fraction of the run (~0.4 s unloaded), so that several flushes fall in it
    with Recorder(tmp_path / "flat_out.mcap", {}, flush_period=0.05) as rec:
        for s in states:
            rec.write(s)
            for _ in range(3):
                np.linalg.solve(m, m[0])
            max_backlog = max(max_backlog, rec.backlog)
            flushed_counts.add(rec.n_written)
    assert max_backlog <= MAX_BACKLOG + 200, max_backlog
    # the writer was not starved: it flushed several times while the caller ran flat out
    # (a count of how often, not a timing bound: the machine may be loaded)
    assert len(flushed_counts - {0}) >= 3, sorted(flushed_counts)
    assert rec.n_written == len(states)


def test_close_is_idempotent_and_write_after_close_is_ignored(tmp_path: Path) -> None:
    rec = Recorder(tmp_path / "a.mcap", {})
    rec.write(make_state(0))
    rec.close()
    rec.close()
    rec.write(make_state(1))
    assert rec.closed and rec.error is None
    assert len(read_recording(tmp_path / "a.mcap").states) == 1


def test_empty_recording_reads_back(tmp_path: Path) -> None:
    with Recorder(tmp_path / "empty.mcap", {"k": 1}):
        pass
    recording = read_recording(tmp_path / "empty.mcap")
    assert recording.states == () and not recording.truncated
    assert recording.metadata["k"] == 1


def test_bad_flush_period_and_metadata(tmp_path: Path) -> None:
    with pytest.raises(ValueError):
        Recorder(tmp_path / "a.mcap", {}, flush_period=0.0)
    with pytest.raises(RecordingError) as exc:
        Recorder(tmp_path / "b.mcap", {"obj": object()})
    assert "'obj'" in assert_one_line(exc)


# ---------------------------------------------------------------------- truncation


def test_periodic_flush_makes_unclosed_file_readable(tmp_path: Path) -> None:
    path = tmp_path / "open.mcap"
    rec = Recorder(path, METADATA, flush_period=0.1)
    try:
        states = [make_state(i) for i in range(300)]
        for s in states:
            rec.write(s)
        assert wait_until(lambda: rec.n_written == 300), rec.n_written
        assert rec.bytes_written == path.stat().st_size
        assert rec.elapsed == pytest.approx(0.299)
        recording = read_recording(path)  # no footer yet
        assert recording.truncated
        assert len(recording.states) == 300
        assert_states_equal(recording.states[-1], states[-1])
        assert recording.metadata["scenario"] == "paper_fig4"
        assert recording.warnings[0] == (
            "recording is truncated (process killed?): recovered 300 steps up to t=0.299s"
        )
    finally:
        rec.close()
    assert not read_recording(path).truncated


@pytest.mark.parametrize("fraction", [0.3, 0.6, 0.9, 0.99])
def test_cut_file_recovers_complete_prefix(
    multi_chunk_file: tuple[Path, list[StepState]], tmp_path: Path, fraction: float
) -> None:
    path, states = multi_chunk_file
    data = path.read_bytes()
    cut = tmp_path / f"cut{fraction}.mcap"
    cut.write_bytes(data[: int(len(data) * fraction)])
    recording = read_recording(cut)
    assert recording.truncated
    n = len(recording.states)
    assert 0 < n <= len(states)
    if fraction <= 0.6:
        assert n < len(states)
    if fraction >= 0.9:
        assert n >= 1500
    for a, b in zip(states, recording.states, strict=False):
        assert_states_equal(a, b)
    m = re.fullmatch(
        r"recording is truncated \(process killed\?\): recovered (\d+) steps up to t=([\d.]+)s",
        recording.warnings[0],
    )
    assert m, recording.warnings
    assert int(m.group(1)) == n
    assert float(m.group(2)) == pytest.approx(recording.states[-1].t, abs=1e-3)


def test_cut_anywhere_never_crashes(
    multi_chunk_file: tuple[Path, list[StepState]], tmp_path: Path
) -> None:
    """Every cut gives a clean RecordingError or a prefix that grows with the kept size."""
    path, states = multi_chunk_file
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    previous = 0
    offsets = sorted({1, 7, 8, 20, 60, 120, 200, *range(300, len(data), len(data) // 25)})
    for offset in offsets:
        cut.write_bytes(data[:offset])
        try:
            recording = read_recording(cut)
        except RecordingError as exc:
            assert "\n" not in str(exc)
            assert previous == 0, f"error after recovering data at offset {offset}: {exc}"
            continue
        assert recording.truncated
        n = len(recording.states)
        assert n >= previous, offset
        previous = n
        if n:
            assert_states_equal(recording.states[-1], states[n - 1])
    assert previous > 0


CHILD = r"""
import sys, time
import numpy as np
from mmteleop.io import Recorder
from mmteleop.state import StepState

rec = Recorder(sys.argv[1], {"child": True}, flush_period=0.2)
print("ready", flush=True)
i = 0
start = time.monotonic()
while True:
    t = i * 1e-3
    rec.write(StepState(t=t, eps=0.5, q=np.full(8, float(i))))
    if i % 20 == 0:
        print(repr(t), flush=True)
    i += 1
    lag = i * 1e-3 - (time.monotonic() - start)
    if lag > 0:
        time.sleep(lag)
"""


def test_killed_recorder_process_is_recovered(tmp_path: Path) -> None:
    path = tmp_path / "killed.mcap"
    env = dict(
        os.environ, PYTHONPATH=os.pathsep.join([str(REPO_ROOT), os.environ.get("PYTHONPATH", "")])
    )
    proc = subprocess.Popen(
        [sys.executable, "-c", CHILD, str(path)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    lines: list[str] = []
    # The child's reports are read on a thread, so the test can wait for them.
    reader = threading.Thread(target=lambda: lines.extend(proc.stdout or ()), daemon=True)
    try:
        assert proc.stdout is not None
        first = proc.stdout.readline()
        assert first.strip() == "ready", first + (proc.stderr.read() if proc.stderr else "")
        reader.start()
        # 1.5 s of steps written (however long a busy machine takes), then the kill.
        assert wait_until(lambda: bool(lines) and float(lines[-1]) >= 1.5, timeout=60.0)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
        reader.join(timeout=30)  # the reports still in the pipe
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == -signal.SIGKILL
    reported = [float(line) for line in lines]
    assert reported, "child reported no writes"
    last_reported = reported[-1]
    assert last_reported > 0.5

    recording = read_recording(path)
    assert recording.truncated
    assert recording.metadata["child"] is True
    assert recording.states, recording.warnings
    last_t = recording.states[-1].t
    assert last_reported - 1.0 <= last_t <= last_reported + 0.1, (last_t, last_reported)
    for i, s in enumerate(recording.states):
        assert s.t == i * 1e-3 and s.q[0] == float(i)
    assert "truncated" in recording.warnings[0]


# ---------------------------------------------------------------------- write errors


def test_recorder_into_missing_folder_raises(tmp_path: Path) -> None:
    with pytest.raises(RecordingError) as exc:
        Recorder(tmp_path / "nope" / "run.mcap", {})
    msg = assert_one_line(exc)
    assert "does not exist" in msg and "nope" in msg


def test_recorder_into_file_or_folder_path_raises(tmp_path: Path) -> None:
    (tmp_path / "afile").write_text("x")
    with pytest.raises(RecordingError) as exc:
        Recorder(tmp_path / "afile" / "run.mcap", {})
    assert "not a folder" in assert_one_line(exc)
    with pytest.raises(RecordingError) as exc:
        Recorder(tmp_path, {})
    assert "is a folder" in assert_one_line(exc)


def test_recorder_into_unwritable_folder_raises(tmp_path: Path) -> None:
    if os.geteuid() != 0:
        folder = tmp_path / "ro"
        folder.mkdir()
        folder.chmod(0o555)
    elif Path("/sys").is_dir():
        folder = Path("/sys")  # not writable even for root
    else:  # pragma: no cover
        pytest.skip("no unwritable folder available as root")
    try:
        with pytest.raises(RecordingError) as exc:
            Recorder(folder / "run.mcap", {})
        msg = assert_one_line(exc)
        assert msg.startswith(f"cannot record to {folder / 'run.mcap'}")
    finally:
        if folder != Path("/sys"):
            folder.chmod(0o755)


def test_disk_full_mid_run_sets_error_and_keeps_flushed_part(tmp_path: Path) -> None:
    path = tmp_path / "full.mcap"
    states = [make_state(i) for i in range(1000)]
    rec = Recorder(path, METADATA, flush_period=0.05)
    for s in states[:400]:
        rec.write(s)
    assert wait_until(lambda: rec.n_written == 400)
    size_before = path.stat().st_size

    def no_space(data: bytes) -> int:
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    rec._file.write = no_space  # type: ignore[method-assign]
    for s in states[400:]:
        rec.write(s)  # must keep returning
    assert wait_until(lambda: rec.error is not None)
    assert rec.error is not None and "\n" not in rec.error
    assert "No space left on device" in rec.error and str(path) in rec.error
    rec.write(states[0])  # still harmless after the error
    rec.close()  # does not raise either
    assert rec.n_written == 400
    assert path.stat().st_size == size_before

    recording = read_recording(path)
    assert recording.truncated
    assert len(recording.states) == 400
    for a, b in zip(states, recording.states, strict=False):
        assert_states_equal(a, b)


def test_failure_when_finishing_sets_error(tmp_path: Path) -> None:
    path = tmp_path / "fin.mcap"
    rec = Recorder(path, {}, flush_period=10.0)
    for i in range(10):
        rec.write(make_state(i))

    def broken(data: bytes) -> int:
        raise OSError(errno.EIO, os.strerror(errno.EIO))

    rec._file.write = broken  # type: ignore[method-assign]
    rec.close()
    assert rec.error is not None and "Input/output error" in rec.error
    assert rec.n_written == 0


# ---------------------------------------------------------------------- read errors


def _write_foreign(path: Path, metadata: dict[str, str] | None, message: bytes = b"{}") -> None:
    """An MCAP file written with the plain mcap Writer."""
    with open(path, "wb") as f:
        writer = Writer(f)
        writer.start()
        if metadata is not None:
            writer.add_metadata("mmteleop", metadata)
        schema_id = writer.register_schema(
            name=SCHEMA_NAME, encoding="jsonschema", data=json.dumps(state_json_schema()).encode()
        )
        channel_id = writer.register_channel(STATE_TOPIC, "json", schema_id)
        writer.add_message(channel_id, log_time=0, data=message, publish_time=0)
        writer.finish()


def test_read_missing_file(tmp_path: Path) -> None:
    with pytest.raises(RecordingError) as exc:
        read_recording(tmp_path / "missing.mcap")
    assert "no such recording" in assert_one_line(exc)


def test_read_empty_file(tmp_path: Path) -> None:
    (tmp_path / "e.mcap").write_bytes(b"")
    with pytest.raises(RecordingError) as exc:
        read_recording(tmp_path / "e.mcap")
    assert "empty" in assert_one_line(exc)


@pytest.mark.parametrize("size", [3, 4096])
def test_read_random_bytes(tmp_path: Path, size: int) -> None:
    (tmp_path / "r.mcap").write_bytes(random.Random(size).randbytes(size))
    with pytest.raises(RecordingError) as exc:
        read_recording(tmp_path / "r.mcap")
    assert "not an MCAP file" in assert_one_line(exc)


def test_read_other_schema_version(tmp_path: Path) -> None:
    path = tmp_path / "v.mcap"
    good = json.dumps(make_state(0).to_json_dict()).encode()
    _write_foreign(path, {"schema_version": json.dumps(SCHEMA_VERSION + 1)}, good)
    with pytest.raises(RecordingError) as exc:
        read_recording(path)
    msg = assert_one_line(exc)
    assert (
        f"recorded with schema version {SCHEMA_VERSION + 1}, "
        f"this mmteleop reads version {SCHEMA_VERSION}"
    ) in msg


def test_read_foreign_mcap(tmp_path: Path) -> None:
    path = tmp_path / "foreign.mcap"
    with open(path, "wb") as f:
        writer = Writer(f)
        writer.start()
        writer.add_metadata("something_else", {"a": "b"})
        sid = writer.register_schema("foo.Bar", "jsonschema", b"{}")
        cid = writer.register_channel("/foo", "json", sid)
        writer.add_message(cid, log_time=0, data=b"{}", publish_time=0)
        writer.finish()
    with pytest.raises(RecordingError) as exc:
        read_recording(path)
    assert "not an mmteleop recording" in assert_one_line(exc)


def test_read_our_topic_with_foreign_schema(tmp_path: Path) -> None:
    path = tmp_path / "foreign2.mcap"
    with open(path, "wb") as f:
        writer = Writer(f)
        writer.start()
        writer.add_metadata("mmteleop", {"schema_version": json.dumps(SCHEMA_VERSION)})
        sid = writer.register_schema("foo.Bar", "jsonschema", b"{}")
        cid = writer.register_channel(STATE_TOPIC, "json", sid)
        writer.add_message(cid, log_time=0, data=b"{}", publish_time=0)
        writer.finish()
    with pytest.raises(RecordingError) as exc:
        read_recording(path)
    assert "not an mmteleop recording" in assert_one_line(exc)


@pytest.mark.parametrize("payload", [b"{not json", b"[1, 2]", json.dumps({"t": 0.0}).encode()])
def test_read_undecodable_message(tmp_path: Path, payload: bytes) -> None:
    path = tmp_path / "bad.mcap"
    _write_foreign(path, {"schema_version": json.dumps(SCHEMA_VERSION)}, payload)
    with pytest.raises(RecordingError) as exc:
        read_recording(path)
    assert "does not decode" in assert_one_line(exc)


def test_read_folder(tmp_path: Path) -> None:
    with pytest.raises(RecordingError) as exc:
        read_recording(tmp_path)
    assert "folder" in assert_one_line(exc)


def test_elapsed_counts_forward_time_across_a_reset(tmp_path: Path) -> None:
    """A served session may reset the simulation (t back to 0): elapsed keeps counting."""
    with Recorder(tmp_path / "reset.mcap", {}, flush_period=0.05) as rec:
        for k in range(1501):  # 0 .. 15 s
            rec.write(make_state(k, dt=0.01))
        for k in range(51):  # reset: 0 .. 0.5 s
            rec.write(make_state(k, dt=0.01))
    assert rec.elapsed == pytest.approx(15.5, abs=1e-6)


def test_elapsed_is_the_forward_time_summed_in_order(tmp_path: Path) -> None:
    """Across batches, with steps back and repeated times: the sum of the forward steps,
    added one after the other (bit for bit what a per-state loop gives)."""
    rng = np.random.default_rng(3)
    t = np.cumsum(rng.normal(1e-3, 2e-3, size=1500))
    t[700:705] = t[699]  # no step
    expected = 0.0
    for previous, now in zip(t[:-1], t[1:]):
        if now > previous:
            expected += now - previous
    with Recorder(tmp_path / "walk.mcap", {}, flush_period=100.0) as rec:  # one flush: close
        for x in t:
            rec.write(StepState(t=float(x)))
    assert rec.elapsed == expected


# ---------------------------------------------------------------------- file format


def _records(data: bytes, start: int, end: int) -> list[tuple[int, int, bytes]]:
    """``(offset, opcode, body)`` of the MCAP records in ``data[start:end]`` (spec framing:
    opcode uint8, body length uint64, body)."""
    out = []
    pos = start
    while pos < end:
        opcode, length = struct.unpack_from("<BQ", data, pos)
        out.append((pos, opcode, data[pos + 9 : pos + 9 + length]))
        pos += 9 + length
    assert pos == end
    return out


def _string(body: bytes, pos: int) -> tuple[str, int]:
    (n,) = struct.unpack_from("<I", body, pos)
    return body[pos + 4 : pos + 4 + n].decode(), pos + 4 + n


def test_file_is_consistent_mcap(tmp_path: Path) -> None:  # noqa: PLR0915 - one check per field
    """Every offset, length, count, time range and CRC that readers (Foxglove, mcap) use to
    seek, checked against the records themselves, parsed from the bytes per the spec."""
    path = tmp_path / "big.mcap"
    states = [make_state(i) for i in range(4000)]
    with Recorder(path, METADATA, flush_period=100.0, start_ns=0) as rec:  # chunks end by size
        for start in range(0, 4000, 500):
            for s in states[start : start + 500]:
                rec.write(s)
            assert wait_until(lambda: rec.backlog == 0)  # noqa: B023
    data = path.read_bytes()
    assert data[:8] == data[-8:] == b"\x89MCAP0\r\n"
    # footer: opcode 2, length 20, summary start, summary offset start, summary CRC
    footer_at = len(data) - 8 - 29
    opcode, length, summary_start, offsets_start, crc = struct.unpack_from(
        "<BQQQI", data, footer_at
    )
    assert (opcode, length) == (0x02, 20)
    assert crc == zlib.crc32(data[summary_start : footer_at + 1 + 8 + 16])
    top = _records(data, 8, summary_start)
    opcodes = [op for _, op, _ in top]
    assert opcodes[:4] == [0x01, 0x0C, 0x03, 0x04]  # header, metadata, schema, channel
    assert opcodes[-1] == 0x0F  # data end
    chunks = [(off, body) for off, op, body in top if op == 0x06]
    assert len(chunks) >= 3  # ~3.5 MB of messages in chunks of 1 MiB
    assert set(opcodes[4:-1]) == {0x06, 0x07}  # chunks, each followed by its message index

    summary = _records(data, summary_start, footer_at)
    groups: dict[int, list[tuple[int, bytes]]] = {}
    for off, op, body in summary:
        groups.setdefault(op, []).append((off, body))
    # summary offsets: each names a group of records of one opcode, exactly
    for off, body in groups[0x0E]:
        group_opcode, group_start, group_length = struct.unpack("<BQQ", body)
        inside = [(op, b) for o, op, b in summary if group_start <= o < group_start + group_length]
        assert inside and {op for op, _ in inside} == {group_opcode}
        assert sum(9 + len(b) for _, b in inside) == group_length
    assert offsets_start == groups[0x0E][0][0]
    # statistics
    (stats,) = groups[0x0B]
    n_msg, n_schema, n_channel, n_attach, n_meta, n_chunk, t0, t1 = struct.unpack_from(
        "<QHIIIIQQ", stats[1]
    )
    assert (n_msg, n_schema, n_channel, n_attach, n_meta) == (4000, 1, 1, 0, 1)
    assert n_chunk == len(chunks) == len(groups[0x08])
    assert (t0, t1) == (round(states[0].t * 1e9), round(states[-1].t * 1e9))
    assert stats[1][42:] == struct.pack("<IHQ", 10, 1, 4000)  # channel 1: 4000 messages
    # metadata index -> the metadata record
    ((_, meta_index),) = groups[0x0D]
    meta_off, meta_len = struct.unpack_from("<QQ", meta_index)
    assert _string(meta_index, 16)[0] == "mmteleop"
    assert data[meta_off] == 0x0C and 9 + len(top[1][2]) == meta_len and top[1][0] == meta_off
    # chunk indexes -> chunks and message indexes -> messages
    log_times = []
    by_offset = dict(chunks)
    for _, index in groups[0x08]:
        start_t, end_t, chunk_off, chunk_len, map_len = struct.unpack_from("<QQQQI", index)
        assert map_len == 10
        channel_id, mi_off = struct.unpack_from("<HQ", index, 36)
        mi_len = struct.unpack_from("<Q", index, 46)[0]
        compression, pos = _string(index, 54)
        compressed_size, uncompressed_size = struct.unpack_from("<QQ", index, pos)
        body = by_offset[chunk_off]
        assert chunk_len == 9 + len(body)
        c_start, c_end, c_size, c_crc = struct.unpack_from("<QQQI", body)
        c_compression, pos = _string(body, 28)
        (records_len,) = struct.unpack_from("<Q", body, pos)
        packed = body[pos + 8 :]
        assert (c_compression, compression) == ("zstd", "zstd") and len(packed) == records_len
        assert compressed_size == records_len and (c_start, c_end) == (start_t, end_t)
        inner = zstandard.ZstdDecompressor().decompress(packed, max_output_size=c_size)
        assert len(inner) == c_size == uncompressed_size and zlib.crc32(inner) == c_crc
        messages = _records(inner, 0, len(inner))
        assert {op for _, op, _ in messages} == {0x05}
        # the message index right after the chunk
        assert mi_off == chunk_off + chunk_len
        ((_, op, mi),) = _records(data, mi_off, mi_off + mi_len)
        assert op == 0x07
        mi_channel, entries_len = struct.unpack_from("<HI", mi)
        entries = np.frombuffer(mi[6:], dtype="<u8").reshape(-1, 2)
        assert mi_channel == channel_id == 1 and entries_len == 16 * len(entries)
        assert entries[:, 1].tolist() == [off for off, _, _ in messages]
        for (off, _, msg), (log_time, _) in zip(messages, entries.tolist(), strict=True):
            ch, seq, lt, pt = struct.unpack_from("<HIQQ", msg)
            assert (ch, seq, lt, pt) == (1, 0, log_time, log_time)
            log_times.append(lt)
        assert (start_t, end_t) == (min(entries[:, 0]), max(entries[:, 0]))
    assert log_times == [round(s.t * 1e9) for s in states]
    # and the mcap library agrees
    with open(path, "rb") as f:
        reader = make_reader(f)
        got = [(m.log_time, m.data) for _, _, m in reader.iter_messages()]
    assert [t for t, _ in got] == log_times
    assert all(json.loads(d) == s.to_json_dict() for (_, d), s in zip(got, states, strict=True))


def test_log_times_are_the_start_plus_t_to_the_nearest_ns(tmp_path: Path) -> None:
    """Without ``dt`` the states keep their ``t``; log times round it (never truncate)."""
    times = [0.0, -1e-12, 1e-10, 0.1 + 0.2, 1.0000000000000007, 123.456, 1e9, 0.5, 12.001]
    start = 5 * 10**18
    with Recorder(tmp_path / "times.mcap", {}, start_ns=start) as rec:
        for t in times:
            rec.write(StepState(t=t))
    with open(tmp_path / "times.mcap", "rb") as f:
        got = [(m.log_time, m.publish_time) for _, _, m in make_reader(f).iter_messages(
            log_time_order=False
        )]
    assert got == [(start + round(t * 1e9),) * 2 for t in times]
    assert got[-1][0] == start + 12_001_000_000  # int(12.001 * 1e9) is 12_000_999_999


@pytest.mark.parametrize("bad_t", [math.nan, -1.0, 1e10])
def test_a_time_that_is_no_log_time_stops_the_recorder(tmp_path: Path, bad_t: float) -> None:
    path = tmp_path / "bad_t.mcap"
    rec = Recorder(path, {}, flush_period=0.05)
    for i in range(100):
        rec.write(make_state(i))
    assert wait_until(lambda: rec.n_written == 100)
    rec.write(StepState(t=bad_t))
    assert wait_until(lambda: rec.error is not None)
    assert rec.error is not None and "not a valid MCAP log time" in rec.error
    rec.write(make_state(101))  # harmless
    rec.close()
    recording = read_recording(path)
    assert recording.truncated and len(recording.states) == 100


def test_a_full_batch_wakes_the_writer_before_its_period(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A caller faster than real time must not wait for the writer's next period."""
    monkeypatch.setattr(recording_module, "_BATCH_PERIOD", 30.0)
    batch = recording_module._BATCH_MAX
    with Recorder(tmp_path / "wake.mcap", {}, flush_period=60.0) as rec:
        time.sleep(0.1)  # the writer is asleep for its (30-s) period
        for i in range(batch - 1):
            rec.write(make_state(i))
        # A non-event needs a wait: a writer that wrongly woke would drain the queue in
        # this time; a busy machine can only make the writer slower, never wake it.
        time.sleep(0.3)
        assert rec.backlog == batch - 1  # less than a batch: it sleeps on
        rec.write(make_state(batch - 1))
        assert wait_until(lambda: rec.backlog == 0)
    assert len(read_recording(tmp_path / "wake.mcap").states) == batch


def _write_like_the_first_recorder(path: Path, states: list[StepState], finish: bool) -> None:
    """A recording as mmteleop wrote them before the batch writer: mcap's Writer (schema and
    channel inside the first chunk, zstd level 3), messages from json.dumps."""
    with open(path, "wb") as f:
        writer = Writer(f)
        writer.start(library="mmteleop 0.1.0")
        writer.add_metadata(
            "mmteleop",
            {"scenario": json.dumps("paper"), "schema_version": json.dumps(SCHEMA_VERSION),
             "software_version": json.dumps("0.1.0")},
        )
        schema_id = writer.register_schema(
            name=SCHEMA_NAME, encoding="jsonschema", data=json.dumps(state_json_schema()).encode()
        )
        channel_id = writer.register_channel(STATE_TOPIC, "json", schema_id)
        for k, s in enumerate(states):
            stamp = int(s.t * 1e9)
            data = json.dumps(s.to_json_dict(), separators=(",", ":")).encode()
            writer.add_message(channel_id, log_time=stamp, data=data, publish_time=stamp)
            if k % 500 == 499:
                writer.flush()
        if finish:
            writer.finish()
        else:
            writer.flush()


@pytest.mark.parametrize("finish", [True, False])
def test_recordings_of_the_first_format_still_read(tmp_path: Path, finish: bool) -> None:
    path = tmp_path / "old.mcap"
    states = [make_state(i) for i in range(1200)]
    states[7] = StepState(t=states[7].t, v_y=math.nan, q=np.array([math.inf] + [0.0] * 7))
    _write_like_the_first_recorder(path, states, finish)
    recording = read_recording(path)
    assert recording.truncated is not finish
    assert recording.metadata["scenario"] == "paper"
    assert len(recording.states) == 1200
    for a, b in zip(states, recording.states, strict=False):
        for f in fields(StepState):
            x, y = getattr(a, f.name), getattr(b, f.name)
            if isinstance(x, str):
                assert x == y
            else:
                assert np.asarray(x, dtype=float).tobytes() == np.asarray(y).tobytes(), f.name


def test_writer_paces_its_pieces_and_loses_nothing(tmp_path: Path) -> None:
    """The writer thread calls ``pace(need)`` before each piece of its work (encoding up
    to PIECE_STATES states, joining, checksumming, framing a chunk), with each piece's
    GIL time bounded well under a control period; a slow pace only delays the file."""
    calls: list[tuple[str, float]] = []

    def pace(need: float) -> None:
        calls.append((threading.current_thread().name, need))
        time.sleep(0.0002)  # as yield_to_step may: the writer must cope

    path = tmp_path / "paced.mcap"
    states = [make_state(i) for i in range(3000)]
    with Recorder(path, METADATA, flush_period=0.1, pace=pace) as rec:
        for s in states:
            rec.write(s)
    assert rec.error is None and rec.n_written == len(states)
    recording = read_recording(path)
    assert not recording.truncated and len(recording.states) == len(states)
    for a, b in zip(states, recording.states, strict=True):
        assert_states_equal(a, b)
    main = threading.current_thread().name
    assert calls and all(name != main for name, _ in calls)  # the writer thread's own
    needs = np.array([need for _, need in calls])
    assert np.all(needs > 0) and needs.max() < 5e-4
    # At least one pace per PIECE_STATES states encoded, plus three per chunk.
    assert len(calls) >= len(states) / recording_module.PIECE_STATES


@pytest.mark.parametrize("kind", ["auto", "thread"])
def test_control_loop_records_in_a_process_of_its_own_or_paces_its_recorder(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, kind: str) -> None:
    """The loop's recorder runs in a process of its own where it can (Linux); the
    thread recorder (``MMTELEOP_RECORDER=thread``, other platforms) is paced by the loop."""
    from mmteleop.io import ProcessRecorder
    from mmteleop.io.recorder_process import RECORDER_ENV, available
    from mmteleop.runtime import ControlLoop
    from mmteleop.sim.simulation import Simulation

    monkeypatch.setenv(RECORDER_ENV, kind)
    loop = ControlLoop(Simulation(), rate=200.0)
    loop.start()
    try:
        loop.call(StartRecording(tmp_path / "loop.mcap"))
        rec = loop.session.recorder
        if kind == "auto" and available():
            assert isinstance(rec, ProcessRecorder)
        else:
            assert isinstance(rec, Recorder)
            assert rec._pace == loop.yield_to_step
        assert loop.wait_steps(60, timeout=60.0)
        status = loop.call(StopRecording())
    finally:
        loop.stop()
    assert status is not None and status.error is None and status.n_written > 10
    assert len(read_recording(tmp_path / "loop.mcap").states) == status.n_written


@pytest.mark.parametrize("flush_every", [0, 3, 7])
def test_mcap_writer_overlap_writes_the_same_bytes(tmp_path: Path, flush_every: int) -> None:
    """Compressing chunks on the pool (``overlap``, headless recorders) changes when a
    chunk reaches the file, never its bytes: the same file, record for record, and
    ``mcap``'s own reader reads every message back."""
    from mmteleop.io.mcap_writer import CountingFile, McapWriter

    rng = random.Random(5)
    batches = [[bytes(rng.randrange(256) for _ in range(rng.randrange(20, 400)))
                for _ in range(rng.randrange(1, 60))] for _ in range(40)]
    files = []
    for overlap in (False, True):
        path = tmp_path / f"overlap-{overlap}.mcap"
        with open(path, "wb") as raw:
            writer = McapWriter(CountingFile(raw), chunk_size=4096, overlap=overlap)
            writer.start(library="test")
            schema = writer.register_schema("s", "jsonschema", b"{}")
            channel = writer.register_channel("/x", "json", schema)
            t = 0
            for k, datas in enumerate(batches):
                writer.add_messages(channel, list(range(t, t + len(datas))), datas)
                t += len(datas)
                if flush_every and k % flush_every == 0:
                    writer.flush()
            writer.finish()
        files.append(path.read_bytes())
    assert files[0] == files[1]
    with open(tmp_path / "overlap-True.mcap", "rb") as f:
        got = [m.data for _, _, m in make_reader(f).iter_messages()]
    assert got == [d for datas in batches for d in datas]


EXITING_CHILD = r"""
import sys
import numpy as np
from mmteleop.io import Recorder
from mmteleop.state import StepState

rec = Recorder(sys.argv[1], {"child": True}, flush_period=60.0)
for i in range(5000):  # several chunks, compressed on the writer's pool (no pace)
    rec.write(StepState(t=i * 1e-3, eps=0.5, q=np.full(8, float(i))))
"""


def test_a_program_that_exits_without_closing_keeps_every_state(tmp_path: Path) -> None:
    """The exit hook finishes the file even though the chunk pool takes no work at
    interpreter exit: every state, and the summary (not truncated)."""
    path = tmp_path / "exited.mcap"
    env = dict(
        os.environ, PYTHONPATH=os.pathsep.join([str(REPO_ROOT), os.environ.get("PYTHONPATH", "")])
    )
    done = subprocess.run([sys.executable, "-c", EXITING_CHILD, str(path)], env=env,
                          capture_output=True, text=True, timeout=300, check=False)
    assert done.returncode == 0, done.stderr
    recording = read_recording(path)
    assert not recording.truncated and len(recording.states) == 5000
    assert [s.q[0] for s in recording.states] == [float(i) for i in range(5000)]
