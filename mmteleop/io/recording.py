"""Recording of per-step states to MCAP files, and reading them back.

A recording is an MCAP file with

* one metadata record named ``"mmteleop"`` whose values are JSON-encoded strings (the caller's
  metadata plus ``schema_version`` and ``software_version``), written first;
* one JSON-schema record :data:`~mmteleop.state.SCHEMA_NAME` and one channel on
  :data:`~mmteleop.state.STATE_TOPIC` with ``json`` message encoding;
* one message per control step, ``log_time = publish_time = int(t * 1e9)``.

:class:`Recorder` is safe to feed from a fast control loop: :meth:`Recorder.write` only puts the
state on a queue, a background thread encodes and writes it and finalises a chunk at least every
``flush_period`` seconds, so a killed process loses little. :func:`read_recording` recovers the
complete part of such a truncated file.
"""

from __future__ import annotations

import atexit
import json
import math
import os
import queue
import struct
import threading
import time
import weakref
import zlib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from itertools import chain, repeat
from operator import attrgetter
from pathlib import Path
from types import TracebackType
from typing import IO, Any

import numpy as np
import zstandard
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    McapRecord,
    Message,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)
from mcap.stream_reader import StreamReader

from mmteleop._version import __version__
from mmteleop.exceptions import RecordingError
from mmteleop.state import (
    SCHEMA_NAME,
    SCHEMA_VERSION,
    STATE_TOPIC,
    StepState,
    encode_json_batch,
    state_json_schema,
)

METADATA_NAME = "mmteleop"
"""Name of the MCAP metadata record that marks a file as an mmteleop recording."""

_MAGIC = b"\x89MCAP0\r\n"
"""The 8 bytes an MCAP file starts (and ends) with."""
_BATCH_PERIOD = 0.02
"""Longest time [s] a written state waits in the queue before the writer thread encodes it."""
_BATCH_MAX = 256
"""Most states the writer thread takes from the queue at a time."""
PIECE_STATES = 16
"""Most states encoded in one piece of the writer's work (:func:`encode_json_batch`,
~5 us each): one :data:`Pace` call per piece."""
CHUNK_SIZE = 1 << 18
"""Uncompressed size [bytes] of messages above which a chunk is finished (``mcap``'s
``Writer``: 1 MiB); a flush finishes the chunk in progress whatever its size. Smaller
than ``mcap``'s so that joining and checksumming a chunk (the pieces of the writer's
work that hold the GIL longest, ~1 ns per byte each) stay well under a control period."""

Pace = Callable[[float], object]
"""``pace(need)``: called by the writer thread before a piece of work that holds the GIL
for about ``need`` seconds. It may sleep, so that the piece does not start just before
a control step is due: :meth:`mmteleop.runtime.loop.ControlLoop.yield_to_step`, which the
control loop passes to the recorders it makes."""


def _no_pace(need: float) -> None:
    return None


def _gil_seconds(n_bytes: int) -> float:
    """About how long a copy or checksum of ``n_bytes`` holds the GIL [s]."""
    return 5e-5 + 1e-9 * n_bytes
ZSTD_LEVEL = 1
"""zstd level of the chunks. Measured on the paper scenario's chunks (CPU per message,
compression ratio): ``mcap``'s default 3 4.6 us, 3.5; level 1 2.1 us, 4.1; -1 1.6 us, 2.4;
-3 1.3 us, 2.3; lz4 1.5 us, 2.1. zstandard releases the GIL while it compresses, so on
two cores the compression overlaps the control loop and what counts is the bytes: with
level 1 the paper scenario recorded at 42x real time (254 bytes per state), with -3 at
34x (442 bytes per state), the same run back to back."""
_get_t = attrgetter("t")
MAX_BACKLOG = 500
"""States queued but not yet written above which :meth:`Recorder.write` yields to the writer.

A caller that never sleeps and keeps releasing the GIL briefly (numpy linear algebra does) can
starve the writer thread; past this backlog ``write`` waits until the writer has caught up.
A paced (real-time) control loop never gets here while the writer keeps up.
"""
_THROTTLE_SLEEP = 0.001
_THROTTLE_MAX_WAIT = 0.1
"""Longest time [s] one :meth:`Recorder.write` waits for a backlogged writer."""


def _one_line(exc: BaseException) -> str:
    """Short one-line description of an exception (``strerror`` for OSErrors)."""
    if isinstance(exc, OSError) and exc.strerror:
        text = exc.strerror
    else:
        text = str(exc) or type(exc).__name__
    return " ".join(text.split())


def _json_default(value: Any) -> Any:
    """``json.dumps`` fallback for numpy values in metadata."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"{type(value).__name__} is not JSON-serializable")


def _encode_metadata(metadata: Mapping[str, Any]) -> dict[str, str]:
    """JSON-encode each metadata value and add the version keys.

    Raises:
        RecordingError: a key is not a string or a value is not JSON-serializable.
    """
    out: dict[str, str] = {}
    for key, value in metadata.items():
        if not isinstance(key, str):
            raise RecordingError(f"metadata keys must be strings, got {key!r}")
        try:
            out[key] = json.dumps(value, default=_json_default)
        except (TypeError, ValueError) as exc:
            raise RecordingError(f"metadata {key!r} cannot be stored: {_one_line(exc)}") from None
    out["schema_version"] = json.dumps(SCHEMA_VERSION)
    out["software_version"] = json.dumps(__version__)
    return out


class _CountingFile:
    """Thin wrapper of a binary file that counts the bytes handed to it.

    A plain Python object, so that tests can replace ``write`` on the instance.
    """

    def __init__(self, raw: IO[bytes]) -> None:
        self.raw = raw
        self.count = 0

    def write(self, data: bytes) -> int:
        n = self.raw.write(data)
        self.count += len(data)
        return n

    def tell(self) -> int:
        return self.raw.tell()

    def flush(self) -> None:
        self.raw.flush()

    def close(self) -> None:
        self.raw.close()


_MESSAGE_HEADER = struct.Struct("<BQHIQQ")
"""A Message record up to its data: opcode, record length, channel id, sequence, log time,
publish time (the MCAP spec, https://mcap.dev/spec)."""
_MESSAGE_INDEX_HEADER = struct.Struct("<BQHI")
"""A Message Index record up to its entries: opcode, record length, channel id, byte length
of the entries (each a little-endian uint64 log time and uint64 offset in the chunk)."""
_FOOTER_PREFIX = struct.Struct("<BQQQ")
"""The part of a Footer record the summary CRC covers: opcode, length, two offsets."""


def _record_bytes(*records: McapRecord) -> bytes:
    """The serialised records (``mcap``'s own encoding of each record type)."""
    builder = RecordBuilder()
    for record in records:
        record.write(builder)
    return bytes(builder.end())


class _McapWriter:
    """Writes an MCAP file (https://mcap.dev/spec), adding messages many at a time.

    The layout of ``mcap.writer.Writer`` with its defaults (zstd-compressed chunks of
    about :data:`CHUNK_SIZE`, a message index after each chunk, a summary with schemas,
    channels, statistics, chunk and metadata indexes and the summary offsets, a footer
    with the summary CRC), with two differences: schema and channel records are written
    in the data section outside any chunk, right away (so that a file cut anywhere after
    them still says what its messages are), and :meth:`add_messages` packs each message
    record with one ``struct`` call and builds the message index with numpy, where
    ``Writer.add_message`` costs ~4 us of Python per message before compression. Every
    other record is serialised by ``mcap``'s own record classes.

    Everything goes through ``out.write`` (never cached: tests replace it to simulate a
    full disk); the first exception stops the writer's user, which must then only close
    ``out``.

    Args:
        out: Binary file-like object, written sequentially from its current position 0.
        chunk_size: Uncompressed message bytes [bytes] above which a chunk is finished.
        pace: Called before each piece of a chunk's finishing that holds the GIL.
    """

    def __init__(
        self, out: _CountingFile, chunk_size: int = CHUNK_SIZE, pace: Pace = _no_pace
    ) -> None:
        self._out = out
        self._pace = pace
        self._position = 0
        self._chunk_size = chunk_size
        self._compressor = zstandard.ZstdCompressor(level=ZSTD_LEVEL)
        self._schemas: list[Schema] = []
        self._channels: list[Channel] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._chunk_indexes: list[ChunkIndex] = []
        self._message_count = 0
        self._channel_message_counts: dict[int, int] = {}
        self._message_start_time = 0
        self._message_end_time = 0
        self._new_chunk()

    def _new_chunk(self) -> None:
        self._parts: list[bytes] = []
        self._chunk_bytes = 0
        self._chunk_start_time = 0
        self._chunk_end_time = 0
        self._chunk_index: dict[int, list[tuple[np.ndarray, np.ndarray]]] = {}

    def _emit(self, data: bytes) -> None:
        self._out.write(data)
        self._position += len(data)

    def start(self, library: str, profile: str = "") -> None:
        """Write the magic bytes and the Header record."""
        self._emit(_MAGIC + _record_bytes(Header(profile=profile, library=library)))

    def add_metadata(self, name: str, metadata: dict[str, str]) -> None:
        """Write a Metadata record (indexed in the summary)."""
        data = _record_bytes(Metadata(name=name, metadata=metadata))
        self._metadata_indexes.append(
            MetadataIndex(offset=self._position, length=len(data), name=name)
        )
        self._emit(data)

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        """Write a Schema record; returns its id (1, 2, ...)."""
        schema = Schema(id=len(self._schemas) + 1, name=name, encoding=encoding, data=data)
        self._schemas.append(schema)
        self._emit(_record_bytes(schema))
        return schema.id

    def register_channel(self, topic: str, message_encoding: str, schema_id: int) -> int:
        """Write a Channel record; returns its id (1, 2, ...)."""
        channel = Channel(
            id=len(self._channels) + 1, topic=topic, message_encoding=message_encoding,
            schema_id=schema_id, metadata={},
        )
        self._channels.append(channel)
        self._emit(_record_bytes(channel))
        return channel.id

    def add_messages(
        self, channel_id: int, log_times: Sequence[int], datas: Sequence[bytes]
    ) -> None:
        """Add messages to the chunk in progress (``publish_time = log_time``, sequence 0).

        Finishes the chunk when it holds more than ``chunk_size`` bytes.

        Args:
            channel_id: A registered channel.
            log_times: Log time of each message [ns], each in ``[0, 2**64)``.
            datas: The messages.
        """
        n = len(datas)
        if n == 0:
            return
        lengths = np.fromiter(map(len, datas), dtype=np.int64, count=n)
        headers = map(
            _MESSAGE_HEADER.pack, repeat(Opcode.MESSAGE, n), (lengths + 22).tolist(),
            repeat(channel_id, n), repeat(0, n), log_times, log_times,
        )
        self._parts += chain.from_iterable(zip(headers, datas))
        ends = np.cumsum(lengths + _MESSAGE_HEADER.size) + self._chunk_bytes
        offsets = ends - (lengths + _MESSAGE_HEADER.size)
        times = np.array(log_times, dtype=np.uint64)
        self._chunk_index.setdefault(channel_id, []).append((times, offsets))
        lo, hi = min(log_times), max(log_times)
        if self._chunk_bytes == 0:
            self._chunk_start_time, self._chunk_end_time = lo, hi
        else:
            self._chunk_start_time = min(self._chunk_start_time, lo)
            self._chunk_end_time = max(self._chunk_end_time, hi)
        if self._message_count == 0:
            self._message_start_time, self._message_end_time = lo, hi
        else:
            self._message_start_time = min(self._message_start_time, lo)
            self._message_end_time = max(self._message_end_time, hi)
        self._chunk_bytes = int(ends[-1])
        self._message_count += n
        self._channel_message_counts[channel_id] = (
            self._channel_message_counts.get(channel_id, 0) + n
        )
        if self._chunk_bytes > self._chunk_size:
            self._finish_chunk()

    def _finish_chunk(self) -> None:
        """Compress and write the chunk in progress and its message index (if it has any)."""
        if not self._parts:
            return
        pace, need = self._pace, _gil_seconds(self._chunk_bytes)
        pace(need)
        data = b"".join(self._parts)
        compressed = self._compressor.compress(data)  # zstandard lets go of the GIL
        pace(need)
        crc = zlib.crc32(data)
        pace(_gil_seconds(len(compressed)))
        chunk = _record_bytes(
            Chunk(
                compression="zstd", data=compressed,
                message_start_time=self._chunk_start_time,
                message_end_time=self._chunk_end_time,
                uncompressed_crc=crc, uncompressed_size=len(data),
            )
        )
        chunk_start = self._position
        self._emit(chunk)
        index_start = self._position
        indexes: list[bytes] = []
        index_offsets: dict[int, int] = {}
        for channel_id, batches in sorted(self._chunk_index.items()):
            entries = np.empty((sum(len(t) for t, _ in batches), 2), dtype="<u8")
            entries[:, 0] = np.concatenate([t for t, _ in batches])
            entries[:, 1] = np.concatenate([o for _, o in batches])
            body = entries.tobytes()
            index_offsets[channel_id] = index_start + sum(map(len, indexes))
            head = _MESSAGE_INDEX_HEADER.pack(
                Opcode.MESSAGE_INDEX, 6 + len(body), channel_id, len(body)
            )
            indexes.append(head + body)
        index = b"".join(indexes)
        self._emit(index)
        self._chunk_indexes.append(
            ChunkIndex(
                message_start_time=self._chunk_start_time,
                message_end_time=self._chunk_end_time,
                chunk_start_offset=chunk_start, chunk_length=len(chunk),
                message_index_offsets=index_offsets, message_index_length=len(index),
                compression="zstd", compressed_size=len(compressed),
                uncompressed_size=len(data),
            )
        )
        self._new_chunk()

    def flush(self) -> None:
        """Finish the chunk in progress (if any) and flush ``out``."""
        self._finish_chunk()
        self._out.flush()

    def finish(self) -> None:
        """Finish the chunk in progress, write Data End, the summary and the footer.

        Does not flush or close ``out``.
        """
        self._finish_chunk()
        self._emit(_record_bytes(DataEnd(data_section_crc=0)))
        summary_start = self._position
        statistics = Statistics(
            message_count=self._message_count, schema_count=len(self._schemas),
            channel_count=len(self._channels), attachment_count=0,
            metadata_count=len(self._metadata_indexes), chunk_count=len(self._chunk_indexes),
            message_start_time=self._message_start_time,
            message_end_time=self._message_end_time,
            channel_message_counts=dict(self._channel_message_counts),
        )
        groups: list[tuple[Opcode, Sequence[McapRecord]]] = [
            (Opcode.SCHEMA, self._schemas),
            (Opcode.CHANNEL, self._channels),
            (Opcode.STATISTICS, [statistics]),
            (Opcode.CHUNK_INDEX, self._chunk_indexes),
            (Opcode.METADATA_INDEX, self._metadata_indexes),
        ]
        summary = b""
        offsets: list[McapRecord] = []
        for opcode, records in groups:
            if records:
                data = _record_bytes(*records)
                offsets.append(
                    SummaryOffset(
                        group_opcode=opcode, group_start=summary_start + len(summary),
                        group_length=len(data),
                    )
                )
                summary += data
        summary_offset_start = summary_start + len(summary)
        summary += _record_bytes(*offsets)
        crc = zlib.crc32(
            _FOOTER_PREFIX.pack(Opcode.FOOTER, 20, summary_start, summary_offset_start),
            zlib.crc32(summary),
        )
        footer = Footer(
            summary_start=summary_start, summary_offset_start=summary_offset_start,
            summary_crc=crc,
        )
        self._emit(summary + _record_bytes(footer) + _MAGIC)


def _check_target(path: Path) -> None:
    """Raise :class:`RecordingError` if ``path`` cannot be a new recording file."""
    folder = path.parent
    if not folder.exists():
        raise RecordingError(f"cannot record to {path}: folder {folder} does not exist")
    if not folder.is_dir():
        raise RecordingError(f"cannot record to {path}: {folder} is not a folder")
    if path.is_dir():
        raise RecordingError(f"cannot record to {path}: it is a folder")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise RecordingError(f"cannot record to {path}: folder {folder} is not writable")


class Recorder:
    """Writes :class:`~mmteleop.state.StepState` messages to an MCAP file from a background thread.

    :meth:`write` never raises and does not block while the writer keeps up (it waits at
    most 0.1 s when more than :data:`MAX_BACKLOG` states are queued); if the file cannot be
    written any more (folder removed, disk full, ...) the recorder stops, :attr:`error`
    tells why, and everything flushed so far stays readable with :func:`read_recording`.

    Args:
        path: The ``.mcap`` file to create (overwritten if it exists).
        metadata: Run description (parameters, scenario, ...); each value must be
            JSON-serializable (numpy values are converted). ``schema_version`` and
            ``software_version`` are always added and override keys of the same name.
        flush_period: Longest time [s] between finalising a chunk and flushing it to the OS.
        pace: Called by the writer thread before each piece of its work (see
            :data:`Pace`); the default never waits.

    Raises:
        RecordingError: the file cannot be created, or the metadata cannot be stored.
    """

    def __init__(
        self, path: str | Path, metadata: Mapping[str, Any], *, flush_period: float = 0.5,
        pace: Pace | None = None,
    ) -> None:
        if not flush_period > 0 or not math.isfinite(flush_period):
            raise ValueError(f"flush_period must be a positive number of seconds: {flush_period}")
        self._path = Path(path)
        self._flush_period = float(flush_period)
        encoded = _encode_metadata(metadata)
        _check_target(self._path)
        try:
            raw = open(self._path, "wb")  # closed by the writer thread
        except OSError as exc:
            raise RecordingError(f"cannot record to {self._path}: {_one_line(exc)}") from None
        self._file = _CountingFile(raw)
        try:
            self._pace: Pace = pace or _no_pace
            self._writer = _McapWriter(self._file, pace=self._pace)
            self._writer.start(library=f"mmteleop {__version__}")
            self._writer.add_metadata(METADATA_NAME, encoded)
            schema_id = self._writer.register_schema(
                name=SCHEMA_NAME,
                encoding="jsonschema",
                data=json.dumps(state_json_schema()).encode(),
            )
            self._channel_id = self._writer.register_channel(
                topic=STATE_TOPIC, message_encoding="json", schema_id=schema_id
            )
            self._file.flush()
        except OSError as exc:
            raw.close()
            raise RecordingError(f"cannot record to {self._path}: {_one_line(exc)}") from None

        self._queue: queue.SimpleQueue[StepState] = queue.SimpleQueue()
        self._lock = threading.Lock()
        self._closed = False
        self._stop = threading.Event()
        self._wake = threading.Event()
        """Set by :meth:`write` when a full batch waits, and by :meth:`close`: the writer
        thread starts at once instead of at the end of its period."""
        self._error: str | None = None
        self._n_pending = 0
        self._n_throttled = 0
        self._n_written = 0
        self._bytes_written = self._file.count
        self._t_pending: float | None = None
        self._elapsed_pending = 0.0
        self._elapsed = 0.0
        self._thread = threading.Thread(
            target=self._run, name=f"mmteleop-recorder:{self._path.name}", daemon=True
        )
        self._thread.start()
        # Finish the file if the program exits without closing the recorder.
        self._atexit = _make_atexit_closer(self)
        atexit.register(self._atexit)

    # ------------------------------------------------------------------ caller side

    def write(self, state: StepState) -> None:
        """Queue one state for writing; ignored after close or error. Never raises.

        Cheap (a queue put) and non-blocking while the writer thread keeps up; only if more than
        :data:`MAX_BACKLOG` states wait does it wait (at most 0.1 s) for the writer to catch up
        (this bounds memory and what a killed process loses when the caller runs flat out).
        """
        if self._closed or self._error is not None:
            return
        self._queue.put(state)
        backlog = self._queue.qsize()
        if backlog < _BATCH_MAX:
            return
        # A caller faster than real time (a headless scenario) fills a batch well within
        # the writer's period: wake it now rather than let the backlog reach MAX_BACKLOG
        # while it sleeps (the caller would then sleep too, waiting for it).
        if not self._wake.is_set():
            self._wake.set()
        if backlog > MAX_BACKLOG:
            # Wait (in short sleeps that release the GIL) until the writer has caught up, so
            # the backlog stays bounded even on a loaded machine; give up after a while so a
            # stalled writer can never stall the caller for long.
            self._n_throttled += 1
            give_up = time.monotonic() + _THROTTLE_MAX_WAIT
            while (
                self._queue.qsize() > MAX_BACKLOG
                and self._error is None
                and self._thread.is_alive()
                and time.monotonic() < give_up
            ):
                time.sleep(_THROTTLE_SLEEP)

    def close(self) -> None:
        """Write everything queued, finish the MCAP file (summary, footer) and close it.

        Idempotent. Does not raise: if finishing fails, :attr:`error` says why.
        """
        with self._lock:
            if self._closed:
                return
            self._closed = True
        self._stop.set()
        self._wake.set()
        self._thread.join()
        atexit.unregister(self._atexit)

    def __enter__(self) -> Recorder:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    @property
    def path(self) -> Path:
        """The recording file."""
        return self._path

    @property
    def n_written(self) -> int:
        """Number of messages flushed to the file so far."""
        return self._n_written

    @property
    def backlog(self) -> int:
        """Number of states queued by :meth:`write` and not yet encoded."""
        return self._queue.qsize()

    @property
    def n_throttled(self) -> int:
        """How often :meth:`write` had to pause because the backlog was too long."""
        return self._n_throttled

    @property
    def bytes_written(self) -> int:
        """Size of the file so far [bytes]."""
        return self._bytes_written

    @property
    def elapsed(self) -> float:
        """Simulated time [s] covered by the states flushed to the file so far.

        The sum of the forward steps of ``t``: a reset of the simulation (``t`` back to 0)
        does not count backwards.
        """
        return self._elapsed

    @property
    def error(self) -> str | None:
        """Why writing stopped (one line), or ``None`` while all is well."""
        return self._error

    @property
    def closed(self) -> bool:
        """Whether :meth:`close` was called."""
        return self._closed

    # ------------------------------------------------------------------ writer thread

    def _run(self) -> None:
        """Writer-thread main loop: wake every ``_BATCH_PERIOD`` (or as soon as :meth:`write`
        has queued a batch of :data:`_BATCH_MAX`) to encode and write what is queued, flush
        every ``flush_period``, finish the file when :meth:`close` says so.

        Waking in batches rather than per message keeps GIL hand-overs with the control thread
        rare.
        """
        batch_period = min(_BATCH_PERIOD, self._flush_period)
        next_flush = time.monotonic() + self._flush_period
        try:
            while True:
                self._wake.wait(timeout=max(0.0, min(batch_period, next_flush - time.monotonic())))
                self._wake.clear()  # before draining: a write() after this wakes the next wait
                stopping = self._stop.is_set()
                self._drain(deadline=None if stopping else next_flush)
                if stopping:
                    self._writer.finish()
                    self._file.flush()
                    self._mark_flushed()
                    return
                if time.monotonic() >= next_flush:
                    if self._n_pending:
                        self._writer.flush()
                        self._mark_flushed()
                    next_flush = time.monotonic() + self._flush_period
        except Exception as exc:  # any failure stops the recorder, never the caller
            self._error = f"recording to {self._path} stopped: {_one_line(exc)}"
        finally:
            try:
                self._file.close()
            except OSError as exc:
                if self._error is None:
                    self._error = f"recording to {self._path} stopped: {_one_line(exc)}"

    def _drain(self, deadline: float | None) -> None:
        """Encode and write queued states until the queue is empty or ``deadline`` passed."""
        get = self._queue.get_nowait
        while True:
            batch: list[StepState] = []
            try:
                while len(batch) < _BATCH_MAX:
                    batch.append(get())
            except queue.Empty:
                pass
            for i in range(0, len(batch), PIECE_STATES):
                self._pace(PIECE_STATES * 8e-6)
                self._add(batch[i:i + PIECE_STATES])
            if len(batch) < _BATCH_MAX:
                return
            if deadline is not None and time.monotonic() >= deadline:
                return

    def _add(self, batch: list[StepState]) -> None:
        """Encode states and hand them to the MCAP writer.

        Raises:
            ValueError: ``t * 1e9`` of a state is not a log time (NaN, negative, 2**63 ns or
                more); a ``t`` that is no number raises numpy's TypeError or ValueError.
        """
        t = np.array(list(map(_get_t, batch)), dtype=float)
        stamps = t * 1e9
        valid = (stamps > -1.0) & (stamps < 2.0**63)  # int() of (-1, 0) is 0, like the old code
        if not valid.all():
            bad = float(t[np.flatnonzero(~valid)[0]])
            raise ValueError(f"a state's time t = {bad!r} s is not a valid MCAP log time")
        log_times = stamps.astype(np.int64).tolist()  # = int(t * 1e9): truncation
        self._writer.add_messages(self._channel_id, log_times, encode_json_batch(batch))
        self._n_pending += len(batch)
        # elapsed: the sum of the forward steps of t, in order (as one step at a time)
        previous = t[0] if self._t_pending is None else self._t_pending
        before = np.concatenate(([previous], t[:-1]))
        forward = np.where(t > before, t - before, 0.0)
        self._elapsed_pending = float(
            np.add.accumulate(np.concatenate(([self._elapsed_pending], forward)))[-1]
        )
        self._t_pending = float(t[-1])

    def _mark_flushed(self) -> None:
        """Publish counters after the pending messages reached the OS."""
        self._n_written += self._n_pending
        self._n_pending = 0
        self._elapsed += self._elapsed_pending
        self._elapsed_pending = 0.0
        self._bytes_written = self._file.count


def _make_atexit_closer(recorder: Recorder) -> Any:
    """An exit hook that closes ``recorder`` if it still exists, without keeping it alive."""
    ref = weakref.ref(recorder)

    def _close() -> None:
        rec = ref()
        if rec is not None:
            rec.close()

    return _close


# ---------------------------------------------------------------------- reading


@dataclass(frozen=True)
class Recording:
    """A recording read back from disk.

    Attributes:
        path: The file read.
        metadata: The ``"mmteleop"`` metadata record, values JSON-decoded.
        states: The recorded states in file order.
        truncated: The file has no valid end (e.g. the recording process was killed); the
            states are the complete ones before the damage.
        warnings: Human-readable notes about problems that did not prevent reading.
    """

    path: Path
    metadata: dict[str, Any]
    states: tuple[StepState, ...]
    truncated: bool
    warnings: tuple[str, ...] = ()

    @property
    def duration(self) -> float:
        """Simulated time span [s] from the first to the last state (0 if fewer than two)."""
        if len(self.states) < 2:
            return 0.0
        return self.states[-1].t - self.states[0].t


@dataclass(frozen=True)
class _RawContents:
    """Records collected from one sequential pass over an MCAP file."""

    metadata: dict[str, str] | None
    schemas: dict[int, Schema]
    channels: dict[int, Channel]
    messages: list[Message]
    complete: bool


def _scan(path: Path) -> _RawContents:
    """Read all records of ``path`` in order, stopping quietly at the first damaged record."""
    metadata: dict[str, str] | None = None
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    messages: list[Message] = []
    complete = False
    with open(path, "rb") as stream:
        if stream.read(len(_MAGIC)) != _MAGIC:
            raise RecordingError(f"not an MCAP file: {path}")
        stream.seek(0)
        reader = StreamReader(stream, validate_crcs=True, record_size_limit=2**31)
        records = reader.records
        try:
            for record in records:
                if isinstance(record, Metadata) and record.name == METADATA_NAME:
                    if metadata is None:
                        metadata = dict(record.metadata)
                elif isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    channels[record.id] = record
                elif isinstance(record, Message):
                    messages.append(record)
                elif isinstance(record, Footer):
                    complete = True
        except Exception:  # any failure here means damage from here on
            complete = False
    return _RawContents(metadata, schemas, channels, messages, complete)


def _decode_metadata(raw: dict[str, str], warnings: list[str]) -> dict[str, Any]:
    """JSON-decode metadata values; undecodable values are kept as strings with a warning."""
    out: dict[str, Any] = {}
    for key, text in raw.items():
        try:
            out[key] = json.loads(text)
        except ValueError:
            out[key] = text
            warnings.append(f"metadata {key!r} is not JSON; kept as text")
    return out


def read_recording(path: str | Path) -> Recording:
    """Read a recording written by :class:`Recorder`.

    A file without a valid end (killed recorder, copy cut short) is read up to the damage; the
    result then has ``truncated=True`` and a warning.

    Raises:
        RecordingError: the file is missing, empty, not MCAP, not an mmteleop recording, of
            another schema version, or holds a state message that does not decode.
    """
    path = Path(path)
    if not path.exists():
        raise RecordingError(f"no such recording: {path}")
    if path.is_dir():
        raise RecordingError(f"{path} is a folder, not a recording")
    try:
        size = path.stat().st_size
        if size == 0:
            raise RecordingError(f"recording {path} is empty (0 bytes)")
        raw = _scan(path)
    except OSError as exc:
        raise RecordingError(f"cannot read {path}: {_one_line(exc)}") from None

    if raw.metadata is None:
        if raw.complete or raw.messages or raw.channels:
            raise RecordingError(
                f"not an mmteleop recording (no {METADATA_NAME!r} metadata): {path}"
            )
        raise RecordingError(f"{path} is damaged or cut short before any mmteleop data")

    warnings: list[str] = []
    metadata = _decode_metadata(raw.metadata, warnings)
    if "schema_version" not in metadata:
        raise RecordingError(f"not an mmteleop recording (no schema_version in metadata): {path}")
    version = metadata["schema_version"]
    if version != SCHEMA_VERSION:
        raise RecordingError(
            f"{path} was recorded with schema version {version}, "
            f"this mmteleop reads version {SCHEMA_VERSION}"
        )

    state_channels: set[int] = set()
    for channel in raw.channels.values():
        if channel.topic != STATE_TOPIC:
            continue
        schema = raw.schemas.get(channel.schema_id)
        if schema is None or schema.name != SCHEMA_NAME or channel.message_encoding != "json":
            raise RecordingError(
                f"not an mmteleop recording ({STATE_TOPIC} does not carry {SCHEMA_NAME} JSON): "
                f"{path}"
            )
        state_channels.add(channel.id)

    states: list[StepState] = []
    n_other = 0
    for message in raw.messages:
        if message.channel_id not in state_channels:
            n_other += 1
            continue
        try:
            data = json.loads(message.data)
            if not isinstance(data, dict):
                raise ValueError("not a JSON object")
            states.append(StepState.from_json_dict(data))
        except (ValueError, RecursionError) as exc:  # RecursionError: absurdly nested JSON
            raise RecordingError(
                f"{path}: state message {len(states) + 1} "
                f"(log time {message.log_time / 1e9:.3f}s) does not decode: {_one_line(exc)}"
            ) from None
    if n_other:
        warnings.append(f"ignored {n_other} messages on other topics than {STATE_TOPIC}")

    truncated = not raw.complete
    if truncated:
        last = f" up to t={states[-1].t:.3f}s" if states else ""
        warnings.insert(
            0, f"recording is truncated (process killed?): recovered {len(states)} steps{last}"
        )
    return Recording(
        path=path,
        metadata=metadata,
        states=tuple(states),
        truncated=truncated,
        warnings=tuple(warnings),
    )
