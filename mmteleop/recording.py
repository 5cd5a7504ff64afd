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
import threading
import time
import weakref
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import IO, Any, cast

import numpy as np
from mcap.records import Channel, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import Writer

from mmteleop._version import __version__
from mmteleop.state import SCHEMA_NAME, SCHEMA_VERSION, STATE_TOPIC, StepState, state_json_schema

METADATA_NAME = "mmteleop"
"""Name of the MCAP metadata record that marks a file as an mmteleop recording."""

_MAGIC = b"\x89MCAP0\r\n"
"""The 8 bytes an MCAP file starts (and ends) with."""
_BATCH_PERIOD = 0.02
"""Longest time [s] a written state waits in the queue before the writer thread encodes it."""
MAX_BACKLOG = 500
"""States queued but not yet written above which :meth:`Recorder.write` yields to the writer.

A caller that never sleeps and keeps releasing the GIL briefly (numpy linear algebra does) can
starve the writer thread; past this backlog ``write`` waits until the writer has caught up.
A paced (real-time) control loop never gets here while the writer keeps up.
"""
_THROTTLE_SLEEP = 0.001
_THROTTLE_MAX_WAIT = 0.1
"""Longest time [s] one :meth:`Recorder.write` waits for a backlogged writer."""


class RecordingError(Exception):
    """A recording cannot be written or read. The message is one user-facing line."""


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

    Raises:
        RecordingError: the file cannot be created, or the metadata cannot be stored.
    """

    def __init__(
        self, path: str | Path, metadata: Mapping[str, Any], *, flush_period: float = 0.5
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
            self._writer = Writer(cast(IO[bytes], self._file))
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
        if self._queue.qsize() > MAX_BACKLOG:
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
        """Writer-thread main loop: wake every ``_BATCH_PERIOD`` to encode and write what is
        queued, flush every ``flush_period``, finish the file when :meth:`close` says so.

        Waking in batches rather than per message keeps GIL hand-overs with the control thread
        rare.
        """
        batch_period = min(_BATCH_PERIOD, self._flush_period)
        next_flush = time.monotonic() + self._flush_period
        try:
            while True:
                stopping = self._stop.wait(
                    timeout=max(0.0, min(batch_period, next_flush - time.monotonic()))
                )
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
        n = 0
        while True:
            try:
                state = self._queue.get_nowait()
            except queue.Empty:
                return
            self._add(state)
            n += 1
            if deadline is not None and n % 32 == 0 and time.monotonic() >= deadline:
                return

    def _add(self, state: StepState) -> None:
        """Encode one state and hand it to the MCAP writer."""
        t = float(state.t)
        # the bytes of json.dumps(state.to_json_dict(), separators=(",", ":")), faster
        data = state.to_json_bytes()
        stamp = int(t * 1e9)
        self._writer.add_message(
            channel_id=self._channel_id, log_time=stamp, data=data, publish_time=stamp
        )
        self._n_pending += 1
        if self._t_pending is not None and t > self._t_pending:
            self._elapsed_pending += t - self._t_pending
        self._t_pending = t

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
