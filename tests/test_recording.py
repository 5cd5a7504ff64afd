"""Tests of :mod:`mmteleop.recording`: MCAP round trip, truncation recovery, errors."""

from __future__ import annotations

import errno
import json
import os
import random
import re
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import Writer

import mmteleop
from mmteleop.recording import (
    MAX_BACKLOG,
    Recorder,
    Recording,
    RecordingError,
    read_recording,
)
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


def wait_until(cond: Callable[[], bool], timeout: float = 5.0) -> bool:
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
    assert recording.metadata == expected_meta


def test_file_layout_matches_spec(tmp_path: Path) -> None:
    """Checked with the plain mcap reader, independently of read_recording."""
    path = tmp_path / "run.mcap"
    states = [make_state(i) for i in range(50)]
    with Recorder(path, {"scenario": "x", "schema_version": 99}) as rec:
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
        }
        msgs = list(reader.iter_messages())
    assert len(msgs) == len(states)
    for s, (_, _, m) in zip(states, msgs, strict=True):
        assert m.log_time == m.publish_time == int(s.t * 1e9)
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
    with Recorder(tmp_path / "spy.mcap", {}) as rec:
        for start in range(0, len(states), 250):  # bursts below MAX_BACKLOG, as a paced loop
            t0 = time.perf_counter()
            for s in states[start : start + 250]:
                rec.write(s)
            busy += time.perf_counter() - t0
            assert wait_until(lambda: rec.backlog == 0)
    per_call = busy / len(states)
    assert rec.n_throttled == 0
    assert per_call < 50e-6, f"write() took {per_call * 1e6:.1f} us per call"
    assert callers and threading.current_thread().name not in callers
    assert len(read_recording(tmp_path / "spy.mcap").states) == len(states)


def test_backlog_stays_bounded_with_a_flat_out_caller(tmp_path: Path) -> None:
    """A caller that never sleeps but keeps releasing the GIL (numpy linear algebra) must not
    starve the writer: the backlog stays near MAX_BACKLOG and chunks keep being flushed."""
    states = [make_state(i) for i in range(6000)]
    m = np.eye(6) + 0.1
    max_backlog = 0
    flushed_counts = set()
    with Recorder(tmp_path / "flat_out.mcap", {}, flush_period=0.1) as rec:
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
        assert wait_until(lambda: rec.n_written == 300, timeout=2.0), rec.n_written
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
from mmteleop.recording import Recorder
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
    try:
        assert proc.stdout is not None
        first = proc.stdout.readline()
        assert first.strip() == "ready", first + (proc.stderr.read() if proc.stderr else "")
        time.sleep(1.5)
        proc.send_signal(signal.SIGKILL)
        out, _ = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == -signal.SIGKILL
    reported = [float(line) for line in out.split()]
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
