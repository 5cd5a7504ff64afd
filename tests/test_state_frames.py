"""The compiled framing of state messages (mmteleop.io.state_frames): the same bytes as
the JSON encoder and the record packing it replaces, or None where it does not apply."""

from __future__ import annotations

import dataclasses
import math
import struct
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from test_state import random_state

from mmteleop.io import Recorder, read_recording
from mmteleop.io.mcap_writer import CountingFile, McapWriter
from mmteleop.io.state_frames import frame_states
from mmteleop.state import StepState, encode_json_batch

_HEADER = struct.Struct("<BQHIQQ")  # the MCAP spec's Message record before its data


def packed(messages: list[bytes], channel: int, log_times: list[int]) -> bytes:
    """The Message records of ``messages``, packed one field at a time per the spec."""
    return b"".join(_HEADER.pack(5, len(m) + 22, channel, 0, t, t) + m
                    for m, t in zip(messages, log_times, strict=True))


@pytest.mark.parametrize("size", [1, 2, 7, 256, 300])
def test_records_are_the_json_messages_packed(size: int) -> None:
    rng = np.random.default_rng(size)
    states = [random_state(rng, special=True) for _ in range(size)]  # odd sources too
    log_times = (rng.integers(0, 2**62, size=size)).astype(np.int64)
    for times in (None, rng.normal(size=size) * 1e3):
        channel = int(rng.integers(1, 2**16))
        got = frame_states(states, times, channel, log_times)
        assert got is not None
        records, sizes = got
        messages = encode_json_batch(states, times)
        assert records == packed(messages, channel, log_times.tolist())
        assert sizes.tolist() == [len(m) + _HEADER.size for m in messages]


def test_a_robot_with_other_joints_is_framed_too() -> None:
    rng = np.random.default_rng(3)
    states = [replace(random_state(rng, special=False), q=rng.normal(size=3),
                      dq=rng.normal(size=3)) for _ in range(20)]
    records, _ = frame_states(states, None, 1, np.arange(20, dtype=np.int64)) or (b"", None)
    assert records == packed(encode_json_batch(states), 1, list(range(20)))


def test_non_finite_values_get_none_and_odd_values_the_same_bytes() -> None:
    """Non-finite values (the JSON encoder writes NaN, Infinity) get None: the caller's
    JSON path encodes them. Odd types or shapes get None or exactly what that path
    writes (a float32 scalar is converted as ``float()`` does)."""
    rng = np.random.default_rng(4)
    states = [random_state(rng, special=False) for _ in range(10)]
    times = np.arange(10, dtype=np.int64)
    for bad in (replace(states[3], v_x=math.nan), replace(states[3], q=np.full(8, math.inf))):
        assert frame_states([*states[:3], bad, *states[4:]], None, 1, times) is None
    framed = 0
    for odd in (replace(states[3], dq=list(range(8))), replace(states[3], q=np.zeros(7)),
                replace(states[3], eps=np.float32(0.1)), replace(states[3], eps_source=None),
                replace(states[3], base=np.arange(6.0)[::2]), replace(states[3], v_y=True)):
        batch = [*states[:3], odd, *states[4:]]
        got = frame_states(batch, None, 1, times)  # type: ignore[arg-type]
        if got is not None:
            framed += 1
            assert got[0] == packed(encode_json_batch(batch), 1, times.tolist())
    assert 0 < framed < 6  # some of each


def test_add_records_writes_the_file_add_messages_writes(tmp_path: Path) -> None:
    """Chunks, message indexes, statistics, summary: the same file, byte for byte, with
    other channels' messages in between."""
    rng = np.random.default_rng(5)
    states = [random_state(rng, special=False) for _ in range(1500)]
    stamps = np.cumsum(rng.integers(1, 10**6, size=len(states))).astype(np.int64)
    files = []
    for framed in (False, True):
        path = tmp_path / f"framed-{framed}.mcap"
        with open(path, "wb") as raw:
            writer = McapWriter(CountingFile(raw), chunk_size=20_000)
            writer.start(library="test")
            state_id = writer.register_channel("/s", "json", writer.register_schema(
                "s", "jsonschema", b"{}"))
            other_id = writer.register_channel("/o", "json", 1)
            for i in range(0, len(states), 97):
                batch, times = states[i:i + 97], stamps[i:i + 97]
                if framed:
                    records, sizes = frame_states(batch, None, state_id, times) or (b"", None)
                    writer.add_records(state_id, times.tolist(), records, sizes)
                else:
                    writer.add_messages(state_id, times.tolist(), encode_json_batch(batch))
                writer.add_messages(other_id, [int(times[0])], [b'{"x":1}'])
            writer.finish()
        files.append(path.read_bytes())
    assert files[0] == files[1]


def test_a_recording_of_simulated_states_reads_back_exactly(tmp_path: Path) -> None:
    """Through the recorder (the framed path), every field of every state, bit for bit."""
    rng = np.random.default_rng(6)
    states = [replace(random_state(rng, special=True), t=k * 1e-3) for k in range(700)]
    with Recorder(tmp_path / "framed.mcap", {}) as rec:
        for s in states:
            rec.write(s)
    back = read_recording(tmp_path / "framed.mcap", validate=False).states  # as written
    assert len(back) == len(states)
    for a, b in zip(states, back, strict=True):
        for f in dataclasses.fields(StepState):
            x, y = getattr(a, f.name), getattr(b, f.name)
            if isinstance(x, str):
                assert x == y
            else:
                assert np.asarray(x, float).tobytes() == np.asarray(y, float).tobytes(), f.name
