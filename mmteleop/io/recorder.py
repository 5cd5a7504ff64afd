"""The recorder: per-step states to an MCAP file, from a background thread.

:meth:`Recorder.write` only puts the state on a queue; a writer thread encodes batches of
states (:func:`~mmteleop.state.encode_json_batch`), writes them with
:class:`~mmteleop.io.mcap_writer.McapWriter` and finalises a chunk at least every
``flush_period`` seconds, so a killed process loses at most about that much and
:func:`~mmteleop.io.recording.read_recording` recovers the rest. The file layout is
described in :mod:`mmteleop.io.recording`.

Threads: given a ``pace`` (a paced control loop, which sleeps between steps), the writer
thread does all the work, in pieces of :data:`PIECE_STATES` states. Without one (a
headless run, flat out), :meth:`Recorder.write` encodes and writes each full batch of
:data:`_BATCH_MAX` states in the caller's thread (the chunks are compressed on a thread
of their own: :class:`~mmteleop.io.mcap_writer.McapWriter`'s ``overlap``), and the writer
thread only writes the rest and flushes on its periods. The GIL would serialise the two
threads' work anyway, and a writer thread busy with a batch takes the GIL at each release
of the caller's (the compiled kernel, numpy) and gives it back only at the next switch
interval: the caller then waits on it at every step (docs/performance.md).

Times: given the control period ``dt``, the recorder writes the ``n``-th state it is
handed with ``t = n dt`` (:class:`~mmteleop.timebase.TimeGrid`: exact, from the index)
whatever the simulation's clock said (a page's loop has run since the server started,
and a reset sets it back to 0), and every message's log time is the wall-clock start
plus ``n dt`` in integer nanoseconds. The start is in the metadata
(:func:`~mmteleop.io.metadata.time_base_metadata`).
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
from collections.abc import Mapping, Sequence
from pathlib import Path
from types import TracebackType
from typing import IO, Any

from mmteleop._version import __version__
from mmteleop.exceptions import RecordingError, one_line
from mmteleop.io.mcap_writer import CountingFile, McapWriter, Pace, no_pace
from mmteleop.io.metadata import (
    METADATA_NAME,
    TIME_BASE_KEY,
    encode_metadata,
    time_base_metadata,
)
from mmteleop.io.record_batch import ExtraChannels, encode_batch, forward_sum
from mmteleop.state import (
    SCHEMA_NAME,
    STATE_TOPIC,
    StepState,
    state_json_schema,
)
from mmteleop.state_rows import RowBlock
from mmteleop.timebase import TimeGrid

_BATCH_PERIOD = 0.02
"""Longest time [s] a written state waits in the queue before the writer thread encodes it."""
_BATCH_MAX = 256
"""Most states the writer thread takes from the queue at a time."""
PIECE_STATES = 16
"""Most states encoded in one piece of the writer's work (:func:`encode_json_batch`):
one :data:`Pace` call per piece, for a recorder given a ``pace`` (a paced control loop:
each piece then holds the GIL well under a control period). Without a ``pace`` a piece
is a whole batch (:data:`_BATCH_MAX`): the work per state is a third less
(docs/performance.md)."""
MAX_BACKLOG = 500
"""States queued but not yet written above which :meth:`Recorder.write` yields to the writer.

A caller that never sleeps and keeps releasing the GIL briefly (numpy linear algebra does) can
starve the writer thread; past this backlog ``write`` waits until the writer has caught up.
A paced (real-time) control loop never gets here while the writer keeps up.
"""
_THROTTLE_SLEEP = 0.001
_THROTTLE_MAX_WAIT = 0.1
"""Longest time [s] one :meth:`Recorder.write` waits for a backlogged writer."""


def _check_target(path: Path) -> None:
    """Raise :class:`RecordingError` if ``path`` cannot be a new recording file."""
    if path.is_symlink():
        raise RecordingError(f"cannot record to {path}: it is a symbolic link")
    folder = path.parent
    if not folder.exists():
        raise RecordingError(f"cannot record to {path}: folder {folder} does not exist")
    if not folder.is_dir():
        raise RecordingError(f"cannot record to {path}: {folder} is not a folder")
    if path.is_dir():
        raise RecordingError(f"cannot record to {path}: it is a folder")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise RecordingError(f"cannot record to {path}: folder {folder} is not writable")


def check_default_folder(folder: Path) -> None:
    """Refuse a default recordings folder (``runs/``) that is a symbolic link.

    A link there would send every recording of the page somewhere nobody chose (on a
    shared machine: somewhere another user chose). A folder given explicitly
    (``serve --record DIR/NAME.mcap``) may be a link.

    Raises:
        RecordingError: ``folder`` is a symbolic link.
    """
    if folder.is_symlink():
        raise RecordingError(
            f"cannot record to {folder}/: it is a symbolic link (to record there anyway, "
            f"start with --record {folder}/NAME.mcap)")


def _create(path: Path, exclusive: bool) -> IO[bytes]:
    """Open ``path`` for writing without following a symbolic link at its last component."""
    flags = os.O_WRONLY | os.O_CREAT | (os.O_EXCL if exclusive else os.O_TRUNC)
    flags |= getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_CLOEXEC", 0)
    fd = os.open(path, flags, 0o644)
    return os.fdopen(fd, "wb")


def _open_target(path: Path, exclusive: bool) -> IO[bytes]:
    """:func:`_create` a new recording file at ``path``.

    Raises:
        RecordingError: it cannot be a recording file, or it cannot be created.
    """
    _check_target(path)
    try:
        return _create(path, exclusive)
    except OSError as exc:
        raise RecordingError(f"cannot record to {path}: {one_line(exc)}") from None


def _start_file(file: CountingFile, pace: Pace, metadata: dict[str, str],
                extras: Sequence[ExtraChannels], overlap: bool,
                state_class: type[StepState]) -> tuple[McapWriter, int]:
    """Write a recording's header, metadata and channels: the writer and the state
    channel's id.

    Raises:
        OSError: the file cannot be written.
    """
    writer = McapWriter(file, pace=pace, overlap=overlap)
    writer.start(library=f"mmteleop {__version__}")
    writer.add_metadata(METADATA_NAME, metadata)
    schema_id = writer.register_schema(name=SCHEMA_NAME, encoding="jsonschema",
                                       data=json.dumps(state_json_schema(state_class)).encode())
    channel_id = writer.register_channel(topic=STATE_TOPIC, message_encoding="json",
                                         schema_id=schema_id)
    for extra in extras:
        extra.register(writer, pace)
    file.flush()
    return writer, channel_id


class Recorder:
    """Writes :class:`~mmteleop.state.StepState` messages to an MCAP file from a background thread.

    :meth:`write` never raises and does not block while the writer keeps up (it waits at
    most 0.1 s when more than :data:`MAX_BACKLOG` states are queued); if the file cannot be
    written any more (folder removed, disk full, ...) the recorder stops, :attr:`error`
    tells why, and everything flushed so far stays readable with :func:`read_recording`.

    Args:
        path: The ``.mcap`` file to create (overwritten if it exists, unless
            ``exclusive``). A symbolic link is never followed: recording to one fails.
        metadata: Run description (parameters, scenario, ...); each value must be
            JSON-serializable (numpy values are converted). ``schema_version`` and
            ``software_version`` are always added and override keys of the same name.
        flush_period: Longest time [s] between finalising a chunk and flushing it to the OS.
        pace: Called by the writer thread before each piece of its work (see
            :data:`Pace`). None: no waits, and the caller's thread encodes full batches.
        exclusive: Fail if ``path`` exists at all (``O_EXCL``): the caller chose a new name
            and nothing may have taken it in between.
        dt: The control period [s]: the ``n``-th state written gets ``t = n dt`` (exact,
            the time since the recording started). None: each state keeps its own ``t``
            (then the time since the start is the caller's business).
        start_ns: Wall-clock time of the first state [ns since the Unix epoch], the
            origin of the MCAP log times; defaults to now.
        channels: More channels to write beside the states (e.g.
            :class:`~mmteleop.io.foxglove.FoxgloveChannels`), fed from the writer thread.
        state_class: The states' class: its field table gives the schema record.

    Raises:
        RecordingError: the file cannot be created, or the metadata cannot be stored.
    """

    def __init__(
        self, path: str | Path, metadata: Mapping[str, Any], *, flush_period: float = 0.5,
        pace: Pace | None = None, exclusive: bool = False, dt: float | None = None,
        start_ns: int | None = None, channels: Sequence[ExtraChannels] = (),
        state_class: type[StepState] = StepState,
    ) -> None:
        if not flush_period > 0 or not math.isfinite(flush_period):
            raise ValueError(f"flush_period must be a positive number of seconds: {flush_period}")
        self._path = Path(path)
        self._flush_period = float(flush_period)
        self._grid = None if dt is None else TimeGrid.of(dt)
        self._start_ns = time.time_ns() if start_ns is None else int(start_ns)
        self.extras = tuple(channels)  # public: a session feeds its /master/raw
        encoded = encode_metadata(metadata)
        encoded[TIME_BASE_KEY] = json.dumps(time_base_metadata(self._start_ns, dt))
        raw = _open_target(self._path, exclusive)  # closed by the writer thread
        st = os.fstat(raw.fileno())
        self._identity = (st.st_dev, st.st_ino)
        self._file = CountingFile(raw)
        self._pace: Pace = pace or no_pace
        self._inline = pace is None  # write() encodes each full batch itself
        self._piece = _BATCH_MAX if pace is None else PIECE_STATES
        self._work = threading.Lock()  # held to encode or write: writer thread or write()
        self._drained_at = 0.0  # when write() last encoded a batch
        try:
            self._writer, self._channel_id = _start_file(
                self._file, self._pace, encoded, self.extras, self._inline, state_class)
        except OSError as exc:
            raw.close()
            raise RecordingError(f"cannot record to {self._path}: {one_line(exc)}") from None

        self._queue: queue.SimpleQueue[StepState] = queue.SimpleQueue()
        self._lock = threading.Lock()
        self._closed = False
        self._stop = threading.Event()
        self._wake = threading.Event()
        """Set by :meth:`write` (a full batch waits) and :meth:`close`: the writer starts."""
        self._error: str | None = None
        self._n_pending = 0
        self._n_throttled = 0
        self._n_written = 0
        self._bytes_written = self._file.count
        self._n_added = 0  # states handed to the MCAP writer (writer thread)
        self._t_pending: float | None = None
        self._elapsed_pending = 0.0
        self._elapsed = 0.0
        self._thread = threading.Thread(target=self._run, daemon=True,
                                        name=f"mmteleop-recorder:{self._path.name}")
        self._thread.start()
        # Finish the file if the program exits without closing the recorder.
        self._atexit = _make_atexit_closer(self)
        atexit.register(self._atexit)

    # ------------------------------------------------------------------ caller side

    def write(self, state: StepState) -> None:
        """Queue one state for writing; ignored after close or error. Never raises.

        A queue put, non-blocking while the writer keeps up; if more than :data:`MAX_BACKLOG`
        states wait, it waits (at most 0.1 s) for the writer (this bounds memory and what a
        killed process loses). Without a ``pace`` it encodes each full batch itself.
        """
        if self._closed or self._error is not None:
            return
        self._queue.put(state)
        backlog = self._queue.qsize()
        if backlog < _BATCH_MAX:
            return
        if self._inline:
            self._encode_here()
            return
        # A caller faster than real time fills a batch well within the writer's period:
        # wake it now, not once the backlog reached MAX_BACKLOG (the caller would wait).
        if not self._wake.is_set():
            self._wake.set()
        if backlog > MAX_BACKLOG:
            # Wait in short sleeps (they release the GIL) for the writer to catch up, so the
            # backlog stays bounded; give up soon, so a stalled writer never stalls the caller.
            self._n_throttled += 1
            give_up = time.monotonic() + _THROTTLE_MAX_WAIT
            while (self._queue.qsize() > MAX_BACKLOG and self._error is None
                   and self._thread.is_alive() and time.monotonic() < give_up):
                time.sleep(_THROTTLE_SLEEP)

    def write_block(self, block: RowBlock) -> None:
        """Write many states, as rows (:class:`~mmteleop.state_rows.RowBlock`: from
        :mod:`~mmteleop.io.recorder_process`), after those queued. Only without ``pace``."""
        if not self._inline:
            raise ValueError("write_block needs a recorder without a pace")
        if not (self._closed or self._error is not None):
            self._encode_here(block)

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

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    @property
    def identity(self) -> tuple[int, int]:
        """``(st_dev, st_ino)`` of the file it created: a download checks that it sends
        that file (not a finished file swapped for a link)."""
        return self._identity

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
        """Simulated time [s] covered by the states flushed so far: the sum of the forward
        steps of ``t`` (a reset of the simulation, ``t`` back to 0, does not count back)."""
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
        """
        batch_period = min(_BATCH_PERIOD, self._flush_period)
        next_flush: float | None = time.monotonic() + self._flush_period
        try:
            while next_flush is not None:
                self._wake.wait(timeout=max(0.0, min(batch_period, next_flush - time.monotonic())))
                self._wake.clear()  # before draining: a write() after this wakes the next wait
                stopping = self._stop.is_set()
                with self._work:
                    if self._error is not None:  # write() failed (no pace)
                        return
                    busy = self._inline and time.monotonic() - self._drained_at < batch_period
                    try:
                        next_flush = self._work_once(stopping, next_flush, busy)
                    except Exception as exc:  # any failure stops the recorder, never the caller
                        self._fail(exc)
                        return
        finally:
            try:
                self._file.close()
            except OSError as exc:
                if self._error is None:
                    self._error = f"recording to {self._path} stopped: {one_line(exc)}"

    def _work_once(self, stopping: bool, next_flush: float, busy: bool) -> float | None:
        """One wake of the writer thread: the next flush time, None once the file is finished.
        ``busy``: a caller that encodes its own batches is running: leave them to it."""
        if stopping or not busy or time.monotonic() >= next_flush:
            self._drain(deadline=None if stopping else next_flush)
        if stopping:
            self._writer.finish()
            self._file.flush()
            self._mark_flushed()
            return None
        if time.monotonic() >= next_flush:
            if self._n_pending:
                self._writer.flush()
                self._mark_flushed()
            next_flush = time.monotonic() + self._flush_period
        return next_flush

    def _encode_here(self, block: RowBlock | None = None) -> None:
        """Encode and write the queued states (then ``block``) in the caller's thread."""
        with self._work:
            if self._error is not None or self._stop.is_set():
                return
            try:
                self._drain(deadline=None)
                for i in range(0, 0 if block is None else len(block), _BATCH_MAX):
                    self._add(block[i:i + _BATCH_MAX])  # type: ignore[index]
                self._drained_at = time.monotonic()
            except Exception as exc:  # any failure stops the recorder, never the caller
                self._fail(exc)

    def _fail(self, exc: Exception) -> None:
        """Stop the recorder: :attr:`error` says why (the first failure)."""
        if self._error is None:
            self._error = f"recording to {self._path} stopped: {one_line(exc)}"
        self._wake.set()  # (from write()) the writer thread ends and closes the file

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
            piece = self._piece
            for i in range(0, len(batch), piece):
                self._pace(piece * 8e-6)
                self._add(batch[i:i + piece])
            if len(batch) < _BATCH_MAX:
                return
            if deadline is not None and time.monotonic() >= deadline:
                return

    def _add(self, batch: Sequence[StepState]) -> None:
        """Encode states (and the extra channels' messages) and hand them to the writer.

        Raises:
            ValueError: see :func:`~mmteleop.io.record_batch.encode_batch`.
        """
        t, log_times, encoded = encode_batch(batch, self._grid, self._n_added, self._start_ns)
        self._writer.add_messages(self._channel_id, log_times, encoded)
        for extra in self.extras:
            for channel_id, times, datas in extra.messages(batch, t, log_times):
                self._writer.add_messages(channel_id, times, datas)
        self._n_added += len(batch)
        self._n_pending += len(batch)
        self._elapsed_pending = forward_sum(self._elapsed_pending, self._t_pending, t)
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
