"""The weaknesses found by attacking the server and the file readers (issue 11), one test each.

Each test reproduces an attack from ``docs/reliability.md`` on a small scale and checks
the defence: loopback only, bounded in count and time.
"""

from __future__ import annotations

import argparse
import json
import math
import socket
import subprocess
import sys
import zlib
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zstandard
from _viser_ws import WsClient, connect, wait_until
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import Channel, Chunk, DataEnd, Footer, Header, Message, Metadata, Schema

from mmteleop.cli import TOKEN_ENV, _check_port_free, build_parser, operator_token
from mmteleop.exceptions import InputError, RecordingError, UsageError
from mmteleop.io import Recorder, read_recording
from mmteleop.io.mcap_writer import MCAP_MAGIC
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
    applied = served.loop.set_slip_noise(0.5)  # as an operator could send it
    assert applied == served.loop.limits.slip_noise_max
    client, view = connect(served)  # a browser arriving afterwards gets all its controls
    try:
        assert view.slip_noise.max == served.loop.limits.slip_noise_max
        assert view.slip_noise.value == applied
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
