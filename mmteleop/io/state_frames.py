"""A batch of state messages laid out as MCAP Message records by one compiled call.

:func:`frame_states` returns the bytes that
``McapWriter.add_messages(channel, log_times, encode_json_batch(states, t))`` adds to a
chunk (each message's record header, then its JSON text), byte for byte, for a batch of
states as the simulation makes them. ``orjson`` writes each numeric field's values for
the whole batch, one call per field (:func:`~mmteleop.state.json_field_texts`, as
:func:`~mmteleop.state.encode_json_batch` does), and :func:`_assemble`, compiled by numba
(cached, without the GIL), cuts those texts at the numbers and lays out the records with
the keys in between: no Python object per state, where joining the pieces in Python
costs several microseconds a state (docs/performance.md). A batch the fast path does
not take (odd types or shapes, a non-finite value) gets None: the caller encodes it with
``encode_json_batch``.
"""

from __future__ import annotations

import functools
import json
import threading
from collections.abc import Sequence
from typing import Any

import numpy as np

from mmteleop import _jit as jit_
from mmteleop.state import _JSON_END, _JSON_PREFIXES, StepState, json_field_texts

__all__ = ["frame_states", "framer"]

RECORD_HEADER = 31
"""Bytes of a Message record before its data: opcode, record length, channel id,
sequence, log time, publish time (``<BQHIQQ``, https://mcap.dev/spec)."""
_OPCODE_MESSAGE = 5
_N_NUMERIC = len(_JSON_PREFIXES) - 1
"""Numeric fields of a message (all but the last, ``eps_source``)."""
_PREFIXES = np.frombuffer(b"".join(_JSON_PREFIXES[:_N_NUMERIC]), dtype=np.uint8)
_PREFIX_ENDS = np.cumsum([len(p) for p in _JSON_PREFIXES[:_N_NUMERIC]]).astype(np.int64)
_VECTOR = np.array([p.endswith(b"[") for p in _JSON_PREFIXES[:_N_NUMERIC]], dtype=np.int64)
"""1 for a vector field (its text ``[[a,b],[c,d]]``), 0 for a scalar (``[a,c]``)."""


def _assemble(text: np.ndarray, starts: np.ndarray, vector: np.ndarray,
              prefixes: np.ndarray, prefix_ends: np.ndarray, tails: np.ndarray,
              tail_ends: np.ndarray, codes: np.ndarray, channel: int,
              log_times: np.ndarray, out: np.ndarray, sizes: np.ndarray) -> int:
    """Lay out the Message records of ``n = len(codes)`` states in ``out``; bytes used.

    Args:
        text: The fields' orjson texts, one after the other (uint8).
        starts: Where each field's text starts in ``text``, and its end (F + 1,).
        vector: 1 for a vector field, 0 for a scalar (F,).
        prefixes: The text before each field's value, one after the other (uint8).
        prefix_ends: The end of each prefix in ``prefixes`` (F,).
        tails: The text after the last numeric field for each distinct ``eps_source``
            (``,"eps_source":"..."}``), one after the other (uint8).
        tail_ends: The end of each tail in ``tails``.
        codes: Which tail each state has (n,).
        channel: The channel id.
        log_times: Each record's log (and publish) time [ns] (n,).
        out: Room for the records (uint8, at least ``len(text)`` plus the prefixes,
            tails and headers of ``n`` records).
        sizes: Set to each record's size [bytes] (n,).
    """
    n_fields = vector.shape[0]
    n = codes.shape[0]
    cursor = np.empty(n_fields, np.int64)  # where each field's next value starts
    for f in range(n_fields):
        cursor[f] = starts[f] + 1 + vector[f]  # after "[" or "[["
    pos = 0
    for k in range(n):
        record = pos
        pos += 31
        p0 = 0
        for f in range(n_fields):
            for j in range(p0, prefix_ends[f]):
                out[pos] = prefixes[j]
                pos += 1
            p0 = prefix_ends[f]
            # copy the value up to its end: "]" ends a row of a vector, "," or the
            # closing "]" a scalar (a number holds neither)
            i = cursor[f]
            if vector[f]:
                while text[i] != 93:
                    out[pos] = text[i]
                    pos += 1
                    i += 1
                cursor[f] = i + 3  # past "],["
            else:
                while text[i] != 44 and text[i] != 93:
                    out[pos] = text[i]
                    pos += 1
                    i += 1
                cursor[f] = i + 1  # past ","
        c = codes[k]
        for j in range(0 if c == 0 else tail_ends[c - 1], tail_ends[c]):
            out[pos] = tails[j]
            pos += 1
        out[record] = _OPCODE_MESSAGE
        length = pos - record - 9  # the record's length counts what follows it
        stamp = log_times[k]
        for b in range(8):  # little-endian: length, channel id, sequence 0, log and
            out[record + 1 + b] = (length >> (8 * b)) & 255  # publish time
            out[record + 15 + b] = (stamp >> (8 * b)) & 255
            out[record + 23 + b] = (stamp >> (8 * b)) & 255
        out[record + 9] = channel & 255
        out[record + 10] = (channel >> 8) & 255
        for b in range(11, 15):
            out[record + b] = 0
        sizes[k] = pos - record
    return pos


_compile_lock = threading.Lock()


@functools.cache
def _compiled() -> Any:
    import numba as nb

    bytes_in = nb.types.Array(nb.uint8, 1, "C", readonly=True)
    ints_in = nb.types.Array(nb.int64, 1, "C", readonly=True)
    return jit_.jit(_assemble, nb.int64(
        bytes_in, ints_in, ints_in, bytes_in, ints_in, bytes_in, ints_in, ints_in, nb.int64,
        ints_in, nb.uint8[:], nb.int64[:]))


def framer() -> Any:
    """The compiled :func:`_assemble`: compiled on the first call of the process (some
    seconds after an install or a change), later loaded from numba's cache (a fraction of
    a second). A process that must not stall later (a served loop) calls this first."""
    with _compile_lock:
        return _compiled()


def frame_states(states: Sequence[StepState], t: np.ndarray | None, channel_id: int,
                 log_times: np.ndarray) -> tuple[bytes, np.ndarray] | None:
    """The Message records of a batch of states, or None (see the module doc).

    Args:
        states: The states (at least one).
        t: The time [s] to write for each state instead of its own; None: their own.
        channel_id: The state channel's id.
        log_times: Each message's log time [ns] (int64, ``(n,)``).

    Returns:
        The records, one after the other, and each one's size [bytes] (int64).
    """
    got = json_field_texts(states, t)
    if got is None:
        return None
    texts, sources = got
    table: dict[str, int] = {}
    codes = np.fromiter(map(lambda s: table.setdefault(s, len(table)), sources),
                        dtype=np.int64, count=len(sources))
    tails = [_JSON_PREFIXES[-1] + json.dumps(s).encode() + _JSON_END for s in table]
    starts = np.zeros(len(texts) + 1, dtype=np.int64)
    np.cumsum([len(text) for text in texts], out=starts[1:])
    n = len(states)
    room = int(starts[-1]) + n * (RECORD_HEADER + int(_PREFIX_ENDS[-1]) + max(map(len, tails)))
    out = np.empty(room, dtype=np.uint8)
    sizes = np.empty(n, dtype=np.int64)
    used = framer()(
        np.frombuffer(b"".join(texts), dtype=np.uint8), starts, _VECTOR, _PREFIXES,
        _PREFIX_ENDS, np.frombuffer(b"".join(tails), dtype=np.uint8),
        np.cumsum([len(tail) for tail in tails]).astype(np.int64), codes, int(channel_id),
        np.ascontiguousarray(log_times, dtype=np.int64), out, sizes)
    return out[:used].tobytes(), sizes
