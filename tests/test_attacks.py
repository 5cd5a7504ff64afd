"""The weaknesses found by attacking the server and the file readers (issue 11), one test each.

Each test reproduces an attack from ``docs/reliability.md`` on a small scale and checks
the defence: loopback only, bounded in count and time.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import socket
import subprocess
import sys
import time
import zlib
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zstandard
from _viser_ws import WsClient, connect, uuid, wait_until
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import Channel, Chunk, DataEnd, Footer, Header, Message, Metadata, Schema

from mmteleop.cli import TOKEN_ENV, _check_port_free, build_parser, operator_token
from mmteleop.exceptions import InputError, RecordingError, UsageError
from mmteleop.io import Recorder, read_recording
from mmteleop.io.mcap_writer import MCAP_MAGIC
from mmteleop.runtime.commands import SetSlipNoise, StopRecording
from mmteleop.runtime.inputs import finite_float, finite_vector, validate_quaternion
from mmteleop.state import SCHEMA_NAME, SCHEMA_VERSION, STATE_TOPIC, StepState, state_json_schema


def _time_wait_port() -> int:
    """A loopback port whose last connection the server side closed first (TIME_WAIT)."""
    srv = socket.socket()
    srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    srv.bind(("127.0.0.1", 0))
    srv.listen(1)
    port = srv.getsockname()[1]
    client = socket.create_connection(("127.0.0.1", port))
    conn, _ = srv.accept()
    conn.close()  # the server side closes first, so its end of the connection waits
    client.recv(1)
    client.close()
    srv.close()
    return port


def test_w12_a_port_in_time_wait_is_free_for_a_restart() -> None:
    port = _time_wait_port()
    with socket.socket() as plain:  # the attack's premise: a plain bind is refused
        with pytest.raises(OSError):
            plain.bind(("127.0.0.1", port))
    _check_port_free("127.0.0.1", port)  # the server itself could listen: no error


def test_w12_a_port_really_in_use_is_still_refused() -> None:
    with socket.socket() as srv:
        srv.bind(("127.0.0.1", 0))
        srv.listen(1)
        with pytest.raises(UsageError, match="cannot listen"):
            _check_port_free("127.0.0.1", srv.getsockname()[1])


def _serve_args(*argv: str) -> argparse.Namespace:
    return build_parser().parse_args(["serve", *argv])


def test_w8_token_from_a_file_or_the_environment(tmp_path: Path,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "token"
    path.write_text("s3cret-token\nignored second line\n", encoding="utf-8")
    assert operator_token(_serve_args("--token-file", str(path)), {}) == "s3cret-token"
    assert operator_token(_serve_args(), {TOKEN_ENV: "from-env"}) == "from-env"
    assert operator_token(_serve_args(), {}) is None
    assert capsys.readouterr().err == ""  # neither way warns


def test_w8_a_token_on_the_command_line_warns(capsys: pytest.CaptureFixture[str]) -> None:
    assert operator_token(_serve_args("--token", "visible"), {}) == "visible"
    assert "process list" in capsys.readouterr().err


@pytest.mark.parametrize("content", ["", "\n", "has space\n"])
def test_w8_a_bad_token_file_is_one_line(tmp_path: Path, content: str) -> None:
    path = tmp_path / "token"
    path.write_text(content, encoding="utf-8")
    with pytest.raises(UsageError, match="--token-file"):
        operator_token(_serve_args("--token-file", str(path)), {})
    with pytest.raises(UsageError, match="cannot read"):
        operator_token(_serve_args("--token-file", str(tmp_path / "missing")), {})


def test_w8_token_and_token_file_exclude_each_other(tmp_path: Path) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "mmteleop", "serve", "--token", "a", "--token-file", "f"],
        check=False, capture_output=True, text=True, timeout=60,
    )
    assert proc.returncode == 2
    assert "not allowed with" in proc.stderr
    assert "Traceback" not in proc.stderr


# ------------------------------------------------------------------ untrusted recordings


def _record_bytes(*records: object) -> bytes:
    builder = RecordBuilder()
    for record in records:
        record.write(builder)  # type: ignore[attr-defined]
    return bytes(builder.end())


def _state_message(k: int, **fields: float) -> Message:
    data = StepState(t=k * 1e-3, eps=0.5).to_json_dict()
    data.update(fields)
    return Message(channel_id=1, log_time=k * 10**6, data=json.dumps(data).encode(),
                   publish_time=k * 10**6, sequence=k)


def _chunk(payload: bytes, declared: int | None = None, t: int = 0) -> Chunk:
    size = len(payload) if declared is None else declared
    return Chunk(compression="zstd", data=payload, message_start_time=t, message_end_time=t,
                 uncompressed_crc=0, uncompressed_size=size)


def _good_chunk(messages: list[Message]) -> Chunk:
    inner = _record_bytes(*messages)
    return Chunk(compression="zstd", data=zstandard.compress(inner),
                 message_start_time=messages[0].log_time, message_end_time=messages[-1].log_time,
                 uncompressed_crc=zlib.crc32(inner), uncompressed_size=len(inner))


def _zeros_frame(n_bytes: int) -> bytes:
    """A zstd frame of ``n_bytes`` zeros, made without holding them in memory."""
    compressor = zstandard.ZstdCompressor(level=1).compressobj()
    piece = bytes(1 << 20)
    parts = [compressor.compress(piece) for _ in range(n_bytes >> 20)]
    return b"".join(parts) + compressor.flush()


def _crafted(path: Path, *chunks: Chunk) -> Path:
    """An mmteleop recording made of the given chunks, framed like the recorder's files."""
    head = _record_bytes(
        Header(profile="", library="test"),
        Metadata(name="mmteleop", metadata={"schema_version": json.dumps(SCHEMA_VERSION)}),
        Schema(id=1, data=json.dumps(state_json_schema()).encode(), encoding="jsonschema",
               name=SCHEMA_NAME),
        Channel(id=1, topic=STATE_TOPIC, message_encoding="json", metadata={}, schema_id=1),
    )
    tail = _record_bytes(*chunks, DataEnd(data_section_crc=0),
                         Footer(summary_start=0, summary_offset_start=0, summary_crc=0))
    path.write_bytes(MCAP_MAGIC + head + tail + MCAP_MAGIC)
    return path


_PEAK_RSS_CHILD = """
import re, sys
from mmteleop.exceptions import RecordingError
from mmteleop.io import read_recording
try:
    rec = read_recording(sys.argv[1])
    print(len(rec.states), *rec.warnings, sep="\\n")
except RecordingError as exc:
    print("error:", exc)
# the peak RSS of this program (VmHWM: per address space, so unlike getrusage's
# ru_maxrss it does not count the parent's pages a forked child started with)
status = open("/proc/self/status").read()
print("peak_mb", int(re.search(r"VmHWM:\\s+(\\d+) kB", status).group(1)) / 1024)
"""


def _read_in_child(path: Path) -> tuple[list[str], float]:
    proc = subprocess.run([sys.executable, "-c", _PEAK_RSS_CHILD, str(path)],
                          check=False, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr
    lines = proc.stdout.splitlines()
    return lines[:-1], float(lines[-1].split()[1])


@pytest.mark.parametrize("declared", [1 << 30, 1000], ids=["declared-1GiB", "understated"])
def test_w9_a_decompression_bomb_is_refused_in_bounded_memory(tmp_path: Path,
                                                              declared: int) -> None:
    bomb = _zeros_frame(1 << 30)  # 1 GiB of zeros in about 40 kB
    good = _good_chunk([_state_message(k) for k in range(1, 4)])
    path = _crafted(tmp_path / "bomb.mcap", _chunk(bomb, declared), good)
    assert path.stat().st_size < 200_000
    lines, peak_mb = _read_in_child(path)
    assert lines[0] == "3", lines  # the good chunk after the bomb is still read
    assert any("skipped damaged chunk 1" in line for line in lines), lines
    # the limit is 64 MiB a chunk; the interpreter with numpy and mcap takes ~100 MB:
    # a generous bound that a decompressed GiB cannot meet
    assert peak_mb < 400, peak_mb


def test_w9_an_absurd_record_length_stops_the_scan_with_a_reason(tmp_path: Path) -> None:
    good = _good_chunk([_state_message(k) for k in range(1, 4)])
    path = _crafted(tmp_path / "huge.mcap", good)
    data = path.read_bytes()
    # a record that declares 2**40 bytes right after the good chunk
    at = data.index(_record_bytes(DataEnd(data_section_crc=0)))
    path.write_bytes(data[:at] + bytes([Opcode.CHUNK]) + (1 << 40).to_bytes(8, "little")
                     + data[at:])
    rec = read_recording(path)
    assert len(rec.states) == 3
    assert any("declares more than" in w for w in rec.warnings), rec.warnings


def test_w10_non_finite_states_are_skipped_with_one_warning(tmp_path: Path) -> None:
    messages = [_state_message(1), _state_message(2, eps=math.nan),
                _state_message(3, t=math.inf), _state_message(4, eps=7.0), _state_message(5)]
    path = _crafted(tmp_path / "nan.mcap", _good_chunk(messages))
    rec = read_recording(path)
    # an old-style file (no time base, no period): shifted to start at 0
    assert [s.t for s in rec.states] == [0.0, 5e-3 - 1e-3] and rec.retimed
    assert sum("non-finite t" in w for w in rec.warnings) == 1, rec.warnings
    assert len(read_recording(path, validate=False).states) == 5  # the file keeps them all
    proc = subprocess.run([sys.executable, "-m", "mmteleop", "export", str(path), "--csv",
                           str(tmp_path / "nan.csv")], check=False, capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr
    assert len((tmp_path / "nan.csv").read_text().splitlines()) == 3  # header + 2 rows


def test_w11_one_damaged_chunk_loses_only_that_chunk(tmp_path: Path) -> None:
    path = tmp_path / "long.mcap"
    states = [StepState(t=k * 1e-3, eps=0.5, q=np.full(8, k * 1e-3)) for k in range(6000)]
    with Recorder(path, {"scenario": "w11"}) as rec:
        for s in states:
            rec.write(s)
    with open(path, "rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes  # type: ignore[union-attr]
    assert len(chunks) >= 4
    data = bytearray(path.read_bytes())
    first = chunks[0]
    data[first.chunk_start_offset + first.chunk_length // 2] ^= 0xFF  # one flipped byte
    path.write_bytes(bytes(data))
    got = read_recording(path)
    assert 0 < len(states) - len(got.states) < len(states) / 2
    assert got.states[-1].t == states[-1].t  # everything after the damage is back
    assert any("damaged chunk 1" in w for w in got.warnings), got.warnings
    assert not any("process killed" in w for w in got.warnings), got.warnings


# ------------------------------------------------------------------ files the server writes


def test_w5_recording_never_follows_a_symbolic_link(tmp_path: Path) -> None:
    outside = tmp_path / "outside"
    outside.mkdir()
    runs = tmp_path / "runs"
    runs.mkdir()
    dangling = runs / "x.mcap"
    dangling.symlink_to(outside / "pwned.mcap")  # points at a file that does not exist yet
    with pytest.raises(RecordingError, match="symbolic link"):
        Recorder(dangling, {})
    victim = outside / "victim.mcap"
    victim.write_bytes(b"precious")
    (runs / "y.mcap").symlink_to(victim)
    with pytest.raises(RecordingError, match="symbolic link"):
        Recorder(runs / "y.mcap", {})
    assert not (outside / "pwned.mcap").exists()
    assert victim.read_bytes() == b"precious"


def test_w5_an_exclusive_recording_refuses_an_existing_name(tmp_path: Path) -> None:
    path = tmp_path / "taken.mcap"
    path.write_bytes(b"")
    with pytest.raises(RecordingError, match="exists"):
        Recorder(path, {}, exclusive=True)
    with Recorder(tmp_path / "new.mcap", {}, exclusive=True) as rec:
        rec.write(StepState())
    assert len(read_recording(tmp_path / "new.mcap").states) == 1


# ------------------------------------------------------------------ the served page


@pytest.fixture()
def served() -> Any:
    from mmteleop_app.teleop import TeleopApp

    app = TeleopApp(port=0, rate=200.0, realtime=False)
    app.loop.start()
    try:
        yield app
    finally:
        app.close()


def test_w6_a_value_the_loop_accepts_never_breaks_a_widget(served: Any) -> None:
    applied = served.loop.call(SetSlipNoise(0.5))  # as an operator could send it
    assert applied == served.loop.status().limits.slip_noise_max
    client, view = connect(served)  # a browser arriving afterwards gets all its controls
    try:
        assert view.robot.slip_noise.max == served.loop.status().limits.slip_noise_max
        assert view.robot.slip_noise.value == applied
    finally:
        client.close()


def test_w4_connections_aborted_at_once_leave_no_ghost_views(served: Any) -> None:
    for _ in range(40):
        WsClient(served.port).close(abort=True)
    client, _ = connect(served)  # the server has caught up with every connect before it
    try:
        assert wait_until(lambda: served.viewer_count() == 1, timeout=60.0), served.views
    finally:
        client.close()
    assert wait_until(lambda: served.viewer_count() == 0, timeout=60.0), served.views


def test_w7_a_huge_but_finite_quaternion_is_a_rotation_not_zero() -> None:
    np.testing.assert_array_equal(validate_quaternion([0, 0, 1e200, 0]), [0.0, 0.0, 1.0, 0.0])
    q = validate_quaternion([1e308, 1e308, 0, 0])
    np.testing.assert_allclose(q, [2**-0.5, 2**-0.5, 0.0, 0.0], rtol=1e-15)
    for zero in ([0, 0, 0, 0], [0.0, -0.0, 0.0, 0.0]):
        with pytest.raises(InputError, match="zero length"):
            validate_quaternion(zero)


@pytest.mark.parametrize("value", [[0.5] * 1_000_000, "9" * 100_000, {"a": list(range(10**5))}])
def test_w2_a_rejected_value_is_named_in_one_short_line(value: Any) -> None:
    for check in (lambda: finite_float(value, "eps"),
                  lambda: finite_vector(value, 3, "target position")):
        with pytest.raises(InputError) as info:
            check()
        assert len(str(info.value)) < 200 and "\n" not in str(info.value)


def _notes(view: Any) -> list[tuple[str, str]]:
    notes: list[tuple[str, str]] = []
    view.notify = lambda title, body, color="red": notes.append((title, body))
    return notes


def _finished_recording(app: Any, path: Path, size: int) -> bytes:
    """A finished recording of ``size`` random bytes, as the page's stop leaves it."""
    content = np.random.default_rng(3).bytes(size)
    path.write_bytes(content)
    st = path.stat()
    app.last_recording, app.last_identity = path, (st.st_dev, st.st_ino)
    return content


def test_w3_a_download_arrives_whole_in_paced_parts(served: Any, tmp_path: Path) -> None:
    from mmteleop_app.downloads import PART_BYTES

    content = _finished_recording(served, tmp_path / "run.mcap", 3 * PART_BYTES + 1234)
    client, view = connect(served, keep_files=True)
    try:
        client.click(uuid(view.download_btn))
        assert wait_until(lambda: any(f.complete for f in client.files.values()), 60.0)
        (got,) = client.files.values()
        assert got.filename == "run.mcap" and got.part_count == 4
        assert got.content == content
    finally:
        client.close()


def test_w3_a_stuck_viewer_clicking_download_100_times_costs_one_part(
        served: Any, tmp_path: Path) -> None:
    from mmteleop_app._viser_private import transfer_pending
    from mmteleop_app.downloads import PART_BYTES

    _finished_recording(served, tmp_path / "run.mcap", 4 << 20)
    client, view = connect(served, read_delay=None)  # never reads a byte
    notes = _notes(view)
    try:
        for _ in range(100):
            client.click(uuid(view.download_btn))
        assert wait_until(lambda: len(notes) == 99, 60.0), notes[:3]
        assert {body for _, body in notes} == {"your previous download is still in progress"}
        assert served.downloads.active(view.id) == 1 and served.downloads.active() == 1
        buffer = view.client._websock_connection.get_message_buffer()
        with buffer.buffer_lock:
            queued = [m for m in buffer.message_from_id.values()
                      if type(m).__name__ == "FileTransferPart"]
        assert sum(len(m.content) for m in queued) <= PART_BYTES
        assert transfer_pending(view.client, "no-such-transfer") is False
    finally:
        client.close(abort=True)
    # The viewer left: its transfer ends, and another viewer may download.
    assert wait_until(lambda: served.downloads.active() == 0, 60.0)


def test_w5_a_finished_recording_swapped_for_another_file_is_not_sent(
        served: Any, tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    _finished_recording(served, path, 1000)
    secret = tmp_path / "secret.txt"
    secret.write_text("not a recording")
    client, view = connect(served, keep_files=True)
    notes = _notes(view)
    try:
        path.rename(tmp_path / "kept.mcap")  # kept: its inode cannot be reused below
        path.symlink_to(secret)  # a link in its place
        client.click(uuid(view.download_btn))
        assert wait_until(lambda: len(notes) == 1, 30.0)
        path.unlink()
        path.write_text("another file under the same name")  # a new inode
        client.click(uuid(view.download_btn))
        assert wait_until(lambda: len(notes) == 2, 30.0)
        assert [t for t, _ in notes] == ["Download not started"] * 2
        assert "was replaced" in notes[1][1]
        assert client.files == {}
    finally:
        client.close()


def test_w5_a_default_recordings_folder_that_is_a_link_is_refused(
        served: Any, tmp_path: Path) -> None:
    from mmteleop_app.controls.record import start_recording

    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    (tmp_path / "runs").symlink_to(elsewhere)
    served.recordings_dir, served.recordings_dir_explicit = tmp_path / "runs", False
    client, view = connect(served)
    notes = _notes(view)
    try:
        start_recording(view)
        assert notes and notes[0][0] == "Recording not started"
        assert "symbolic link" in notes[0][1] and not served.loop.status().recording
        assert list(elsewhere.iterdir()) == []
        served.recordings_dir_explicit = True  # given with --record: the user chose it
        start_recording(view)
        assert served.loop.status().recording
        served.loop.call(StopRecording())
        assert len(list(elsewhere.iterdir())) == 1
    finally:
        client.close()


def test_w5_a_dangling_link_never_gets_a_recording(tmp_path: Path) -> None:
    from mmteleop.runtime.session import RecordingSession, default_recorder_factory

    outside = tmp_path / "outside"
    outside.mkdir()
    runs = tmp_path / "runs"
    runs.mkdir()
    (runs / "x.mcap").symlink_to(outside / "pwned.mcap")  # dangling
    session = RecordingSession(default_recorder_factory)
    path = session.start(runs / "x.mcap", {"scenario": "w5"})
    session.stop()
    assert path == runs / "x-1.mcap" and path.is_file() and not path.is_symlink()
    assert list(outside.iterdir()) == []


def _raw_send(client: WsClient, data: bytes) -> None:
    import asyncio

    asyncio.run_coroutine_threadsafe(client._ws.send(data), client._loop).result(10)


def _closed(client: WsClient) -> bool:
    return client._ws.state.name == "CLOSED"


def _viser_registry() -> int:
    import viser.infra._messages as messages

    # Python keeps one key per distinct warning text shown (and a "version" key).
    return len([k for k in getattr(messages, "__warningregistry__", {}) if k != "version"])


def test_w2_an_oversize_frame_closes_only_its_connection(served: Any) -> None:
    from mmteleop_app.noise import MAX_FRAME_BYTES

    good, _ = connect(served)
    bad, _ = connect(served)
    registry = _viser_registry()
    try:
        pose = [0.5] * (MAX_FRAME_BYTES // 4)  # ~9 bytes each in msgpack: over the cap
        bad.send({"type": "TransformControlsUpdateMessage", "name": "/target",
                  "wxyz": pose, "position": [0, 0, 0], "owner": ""})
        assert wait_until(lambda: _closed(bad), 30.0)
        assert bad._ws.close_code == 1009  # message too big, refused before decoding
        assert wait_until(lambda: served.viewer_count() == 1, 30.0)
        assert not _closed(good) and served.loop.running
        assert _viser_registry() == registry
    finally:
        good.close()
        bad.close()


def test_w2_mistyped_values_are_short_lines_and_not_remembered(
        served: Any, caplog: pytest.LogCaptureFixture) -> None:
    from mmteleop_app.noise import held

    client, _ = connect(served)
    registry = _viser_registry()
    try:
        with caplog.at_level(logging.WARNING, logger="mmteleop_app.clients"):
            for i in range(30):  # 30 distinct texts: each used to stay in the registry
                client.send({"type": "TransformControlsUpdateMessage", "name": "/target",
                             "wxyz": [0.5] * 2000 + [i], "position": [0, 0, 0], "owner": ""})
            assert wait_until(lambda: any("mistyped" in r.getMessage()
                                          for r in caplog.records), 30.0)
            assert wait_until(lambda: held("mistyped") >= 29, 30.0)
        lines = [r.getMessage() for r in caplog.records if r.name == "mmteleop_app.clients"]
        assert len(lines) == 1 and len(lines[0]) < 300, lines
        assert _viser_registry() == registry
        assert not _closed(client) and served.viewer_count() == 1
    finally:
        client.close()


def test_w13_malformed_frames_are_one_line_not_a_traceback_each(
        served: Any, caplog: pytest.LogCaptureFixture) -> None:
    from mmteleop_app.noise import held

    with caplog.at_level(logging.INFO):
        for _ in range(5):
            bad = WsClient(served.port)
            _raw_send(bad, b"\xc1 not msgpack")
            assert wait_until(lambda bad=bad: _closed(bad), 30.0)
            bad.close()
        assert wait_until(lambda: held("handler:DecodeError") >= 4, 30.0)
    dropped = [r for r in caplog.records if "connection was dropped" in r.getMessage()]
    assert len(dropped) == 1 and "DecodeError" in dropped[0].getMessage()
    assert not any(r.exc_info for r in caplog.records if r.name.startswith("websockets"))


def test_w13_message_events_are_set_on_their_own_loop_only() -> None:
    """viser sets an asyncio.Event from foreign threads; Event.set iterates its waiters,
    which the loop mutates meanwhile ("deque mutated during iteration")."""
    import asyncio
    import collections
    import threading

    from viser.infra._async_message_buffer import AsyncMessageBuffer

    from mmteleop_app._viser_private import make_buffer_thread_safe

    loop = asyncio.new_event_loop()
    loop_thread = threading.Thread(target=loop.run_forever, daemon=True)
    loop_thread.start()
    buffer = AsyncMessageBuffer(loop, persistent_messages=False)
    event = buffer.message_event
    foreign: list[int] = []

    class Watched(collections.deque):  # type: ignore[type-arg]
        def __iter__(self) -> Any:
            if threading.current_thread() is not loop_thread:
                foreign.append(threading.get_ident())
            return super().__iter__()

    woken = 0

    async def waiter() -> None:
        nonlocal woken
        while woken < 200:
            await event.wait()
            event.clear()
            woken += 1

    async def install_watch() -> None:
        event._waiters = Watched()

    asyncio.run_coroutine_threadsafe(install_watch(), loop).result(5)
    assert make_buffer_thread_safe(buffer)
    task = asyncio.run_coroutine_threadsafe(waiter(), loop)
    try:
        deadline = time.monotonic() + 60.0
        while not task.done() and time.monotonic() < deadline:
            event.set()  # from this (foreign) thread, as viser's push does
            time.sleep(0.0001)
        task.result(5)
    finally:
        loop.call_soon_threadsafe(loop.stop)
        loop_thread.join(5)
    assert foreign == [] and woken == 200
