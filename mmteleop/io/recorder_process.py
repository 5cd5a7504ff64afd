"""A recorder in a process of its own: recording costs the caller a copy of the state.

:class:`ProcessRecorder` is a :class:`~mmteleop.io.recorder.Recorder` run in a child
process (issue 24). Its :meth:`~ProcessRecorder.write` packs the state into its row's
bytes (the shared state ring's layout, float64, exact): a paced caller's (the served
loop) at once, a flat-out caller's with its block, kept until then (a state is not
changed after it is written, as the thread recorder also assumes) and packed at once
(:meth:`~mmteleop.state_rows.RowPacker.pack_many`); a thread hands blocks of up to
:data:`BLOCK_STATES` states to a pipe (a partial block after :data:`BLOCK_PERIOD`).
The child (:mod:`~mmteleop.io.recorder_child`) gives each block to a plain
``Recorder`` (:meth:`~mmteleop.io.recorder.Recorder.write_block`), which encodes the
JSON straight from the rows and writes, compresses and flushes as in the caller's
process: every channel's messages are the same bytes at the same log times
(tests/test_recorder_process.py), and the encoding's CPU, a third of a headless step
(docs/performance.md), is spent on the other core.

A state the row cannot hold exactly (a string outside its field's codes, a vector of
another length or type, a state of another class) goes whole, pickled, in its place in
the order; raw device samples (``/master/raw``) are forwarded the same way.

The child is forked (:func:`available`: Linux): it inherits the metadata and the channels
(the Foxglove robot) without pickling, and starts in milliseconds. With
``start="spawn"`` it is a fresh interpreter given them pickled (0.2-0.9 s to start), which
spares the caller the copy-on-write page faults a fork costs it afterwards. If the caller's
process dies, the child sees the pipe close, finishes the file and exits; if the child
dies, :attr:`ProcessRecorder.error` says so, and what it flushed stays readable.
:func:`open_recorder` is what the library records with: this recorder for a paced
caller (the served control loop), the thread recorder for a flat-out one.
"""

from __future__ import annotations

import contextlib
import mmap
import os
import pickle
import queue
import subprocess
import sys
import threading
import time
from collections.abc import Mapping, Sequence
from multiprocessing.connection import Connection
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np

from mmteleop.exceptions import RecordingError, one_line
from mmteleop.io.master_raw import MasterRawChannel, MasterRawSample
from mmteleop.io.mcap_writer import Pace
from mmteleop.io.record_batch import ExtraChannels
from mmteleop.io.recorder import Recorder
from mmteleop.io.recorder_child import COUNTERS, fork_child, read_error, spawn_child
from mmteleop.state import StepState
from mmteleop.state_rows import RowPacker, joints_of

BLOCK_STATES = 256
"""Most states sent to the child at a time."""
BLOCK_PERIOD = 0.02
"""Longest time [s] a written state waits in the caller's process before it is sent."""
MAX_QUEUED_BLOCKS = 64
"""Blocks waiting for the pipe above which :meth:`ProcessRecorder.write` waits for it."""
_THROTTLE_MAX_WAIT = 0.1
"""Longest time [s] one :meth:`ProcessRecorder.write` waits for a backlogged pipe."""
_START_TIMEOUT = 60.0
"""Longest time [s] to wait for the child to create the file."""


def available() -> bool:
    """Whether this platform runs recorders in a process of their own (Linux: fork)."""
    return sys.platform.startswith("linux") and hasattr(os, "fork")


class _ForwardedMasterRaw(MasterRawChannel):
    """The caller's side of a ``/master/raw`` channel: :meth:`note` goes to the child."""

    def __init__(self, send: Any) -> None:
        super().__init__()
        self._send = send

    def note(self, index: int, sample: MasterRawSample) -> None:  # noqa: D102
        self._send(("raw", int(index), sample))


class _ChildEnd:
    """The child's end of a :class:`ProcessRecorder`: its exit, its replies and the
    status it publishes (set up by :class:`ProcessRecorder`)."""

    _pid: int
    _popen: subprocess.Popen[bytes] | None
    _exitcode: int | None
    child_cpu: float | None
    _reap_lock: threading.Lock
    _status: Connection
    _shared: mmap.mmap
    _counters: np.ndarray
    _send_error: str | None
    _closed: bool
    _final: dict[str, Any] | None
    _identity: tuple[int, int]
    _path: Path
    _n_handed: int
    _n_throttled: int

    def _reap(self, block: bool) -> int | None:
        """The child's exit code once it ended (reaped here), else None."""
        with self._reap_lock:
            if self._exitcode is None:
                try:
                    pid, status, usage = os.wait4(self._pid, 0 if block else os.WNOHANG)
                except ChildProcessError:  # reaped elsewhere
                    self._exitcode = -1
                else:
                    if pid:
                        self._exitcode = os.waitstatus_to_exitcode(status)
                        self.child_cpu = usage.ru_utime + usage.ru_stime
                        if self._popen is not None:  # reaped here, not by subprocess
                            self._popen.returncode = self._exitcode
            return self._exitcode

    def _wait_reply(self, timeout: float | None) -> tuple[Any, Any]:
        """The child's next status message, or ``("error", why)`` if it ended without one."""
        give_up = None if timeout is None else time.monotonic() + timeout
        conn = self._status
        while give_up is None or time.monotonic() < give_up:
            try:
                if conn.poll(0.05):
                    reply = conn.recv()
                    return reply[0], reply[1]
            except (EOFError, OSError):
                break
        code = self._reap(block=False)
        return "error", ("the recorder process did not start in time" if code is None
                         else f"the recorder process ended (exit code {code})")

    # ------------------------------------------------------------------ status

    def _live(self) -> dict[str, Any]:
        counters = dict(zip(COUNTERS, self._counters.tolist(), strict=True))
        error = self._send_error or read_error(self._shared)
        if error is None and not self._closed and self._reap(block=False) is not None:
            error = (f"recording to {self._path} stopped: the recorder process ended "
                     f"(exit code {self._exitcode})")
        return {"n_written": int(counters["n_written"]),
                "bytes_written": int(counters["bytes_written"]),
                "elapsed": counters["elapsed"], "n_encoded": int(counters["n_encoded"]),
                "error": error}

    def _get(self, name: str) -> Any:
        final = self._final
        return (final if final is not None else self._live())[name]

    @property
    def identity(self) -> tuple[int, int]:
        """``(st_dev, st_ino)`` of the file the child created."""
        return self._identity

    @property
    def path(self) -> Path:
        """The recording file."""
        return self._path

    @property
    def n_written(self) -> int:
        """Number of state messages flushed to the file so far."""
        return int(self._get("n_written"))

    @property
    def bytes_written(self) -> int:
        """Size of the file so far [bytes]."""
        return int(self._get("bytes_written"))

    @property
    def elapsed(self) -> float:
        """Simulated time [s] covered by the states flushed so far (see ``Recorder``)."""
        return float(self._get("elapsed"))

    @property
    def backlog(self) -> int:
        """States handed to :meth:`write` and not yet encoded by the child."""
        return max(0, self._n_handed - int(self._get("n_encoded")))

    @property
    def n_throttled(self) -> int:
        """How often :meth:`write` had to wait for the pipe."""
        return self._n_throttled

    @property
    def error(self) -> str | None:
        """Why writing stopped (one line), or None while all is well."""
        error = self._get("error")
        return None if error is None else str(error)

    @property
    def closed(self) -> bool:
        """Whether :meth:`close` was called."""
        return self._closed


class ProcessRecorder(_ChildEnd):
    """A :class:`~mmteleop.io.recorder.Recorder` in a child process (see the module doc).

    Takes the same arguments and offers the same interface; ``pace`` is accepted and
    ignored (the child holds no GIL the caller needs). ``start``: ``fork`` (the default:
    the child starts in 30-60 ms) or ``spawn`` (a fresh interpreter, 0.2-0.9 s, which
    spares the caller the fork's copy-on-write faults; arguments that cannot be pickled
    fall back to ``fork``; :attr:`started` says which). :meth:`write` never raises and
    does not block while the child keeps up (it waits at most 0.1 s when more than
    :data:`MAX_QUEUED_BLOCKS` blocks wait for the pipe).

    Raises:
        RecordingError: the file cannot be created, the metadata cannot be stored, or
            the child could not start.
    """

    def __init__(
        self, path: str | Path, metadata: Mapping[str, Any], *, flush_period: float = 0.5,
        pace: Pace | None = None, exclusive: bool = False, dt: float | None = None,
        start_ns: int | None = None, channels: Sequence[ExtraChannels] = (),
        state_class: type[StepState] = StepState, start: str = "fork",
    ) -> None:
        # The child's recorder needs no pace (it shares no GIL with the caller). A paced
        # caller (the served loop) packs each state as it comes, so that no step packs a
        # whole block (256 states: ~1 ms) nor waits for the sender packing one; a
        # flat-out caller packs a block at once (pack_many: cheaper a state).
        self._by_block = pace is None
        if not available():
            raise RecordingError("recording in a process of its own needs Linux (fork)")
        self._path = Path(path)
        self._state_class = state_class
        if start not in ("fork", "spawn"):
            raise RecordingError(f"start={start!r}: use 'fork' or 'spawn'")
        kwargs = dict(flush_period=flush_period, exclusive=exclusive, dt=dt,
                      start_ns=start_ns, channels=tuple(channels), state_class=state_class)
        spawned = spawn_child(self._path, metadata, kwargs) if start == "spawn" else None
        self._popen: subprocess.Popen[bytes] | None = None  # kept: not reaped by subprocess
        if spawned is not None:
            self._popen, self._shared, self._rows, self._status = spawned
            self._pid = self._popen.pid
        else:  # MAP_SHARED: the child's counters and error
            self._shared = mmap.mmap(-1, 4096)
            self._pid, self._rows, self._status = fork_child(self._shared, self._path,
                                                              metadata, kwargs)
        self.started = "fork" if spawned is None else "spawn"
        """How the child was started (``spawn`` falls back to ``fork`` for arguments that
        cannot be pickled)."""
        self._counters = np.frombuffer(self._shared, dtype=np.float64, count=len(COUNTERS))
        self._exitcode: int | None = None
        self.child_cpu: float | None = None
        """The child's CPU time [s] (user and system), once it ended."""
        self._reap_lock = threading.Lock()
        reply = self._wait_reply(_START_TIMEOUT)
        if reply[0] != "ready":
            self._reap(block=True)
            self._rows.close()
            self._status.close()
            raise RecordingError(reply[1])
        self._identity: tuple[int, int] = reply[1]
        self.extras: tuple[ExtraChannels, ...] = tuple(
            _ForwardedMasterRaw(self._enqueue) if isinstance(c, MasterRawChannel) else c
            for c in channels)
        self._lock = threading.Lock()  # the block being filled
        self._parts: list[bytes] = []  # the block's packed rows (one or more a part)
        self._n_block = 0  # states in _parts
        self._pending: list[StepState] = []  # states written since, not packed yet
        self._block_joints = -1
        self._block_since = 0.0
        self._packers: dict[int, RowPacker] = {}
        self._packer: RowPacker | None = None  # the last one used
        self._queue: queue.SimpleQueue[tuple[Any, ...] | None] = queue.SimpleQueue()
        self._qlock = threading.Lock()
        self._n_queued = 0  # blocks and messages queued for the pipe (under _qlock)
        self._n_sent = 0  # of which sent (sender thread only)
        self._closed = False
        self._final: dict[str, Any] | None = None
        self._send_error: str | None = None
        self._n_handed = 0
        self._n_throttled = 0
        self._sender = threading.Thread(target=self._send_loop, daemon=True,
                                        name=f"mmteleop-recorder-pipe:{self._path.name}")
        self._sender.start()

    # ------------------------------------------------------------------ caller side

    def write(self, state: StepState) -> None:
        """Hand one state to the child; ignored after close or error. Never raises."""
        if self._closed or self._send_error is not None:
            return
        try:
            with self._lock:
                self._n_handed += 1
                if (self._by_block and type(state) is self._state_class
                        and self._packer is not None):
                    # kept as it is (a state is never changed after it is written), and
                    # packed with its block: half the cost of a pack each
                    pending = self._pending
                    if not pending and not self._n_block:
                        self._block_since = time.monotonic()
                    pending.append(state)
                    if len(pending) + self._n_block >= BLOCK_STATES:
                        self._pack_pending()
                        self._send_block()
                else:
                    self._pack_pending()
                    self._write_one(state)
            if self._n_queued - self._n_sent > MAX_QUEUED_BLOCKS:
                self._throttle()
        except Exception as exc:  # pragma: no cover - never let the caller see it
            self._send_error = f"recording to {self._path} stopped: {one_line(exc)}"

    def _pack_pending(self) -> None:
        """Pack the states kept since the last block, at once, or one by one if one of
        them does not fit the row (lock held)."""
        pending = self._pending
        if not pending:
            return
        self._pending = []
        packer = self._packer
        data = packer.pack_many(pending) if packer is not None else None
        if data is None or packer is None:
            for state in pending:
                self._write_one(state)
            return
        if packer.row.n_joints != self._block_joints:
            self._send_block()
            self._block_joints = packer.row.n_joints
        self._parts.append(data)
        self._n_block += len(pending)

    def _write_one(self, state: StepState) -> None:
        """Pack one state into the block, or queue it whole (lock held)."""
        cls = self._state_class
        packer = self._packer
        row = packer.pack(state) if packer is not None and type(state) is cls else None
        if row is None and type(state) is cls:  # first state, or other joints: look
            joints = joints_of(state, cls)
            if joints is not None and (packer is None or packer.row.n_joints != joints):
                packer = self._packers.get(joints) or RowPacker.of(cls, joints)
                self._packers[joints] = self._packer = packer
                row = packer.pack(state)
        if row is None or packer is None:  # whole, in its place in the order
            self._send_block()
            self._send_whole(state)
            return
        joints = packer.row.n_joints
        if joints != self._block_joints:
            self._send_block()
        if not self._n_block:
            self._block_since = time.monotonic()
            self._block_joints = joints
        self._parts.append(row)
        self._n_block += 1
        if self._n_block >= BLOCK_STATES:
            self._send_block()

    def _send_whole(self, state: StepState) -> None:
        """Queue a state the row cannot hold, pickled (lock held)."""
        try:
            data = pickle.dumps(state, protocol=pickle.HIGHEST_PROTOCOL)
        except Exception as exc:  # e.g. a class defined inside a function
            self._send_error = (
                f"recording to {self._path} stopped: a {type(state).__name__} cannot be "
                f"sent to the recorder's process ({one_line(exc)}); "
                f"{RECORDER_ENV}=thread records it in this one")
            return
        self._enqueue(("state", data))

    def _throttle(self) -> None:
        """Wait (at most 0.1 s) for the pipe to take the queued blocks."""
        self._n_throttled += 1
        give_up = time.monotonic() + _THROTTLE_MAX_WAIT
        while (self._n_queued - self._n_sent > MAX_QUEUED_BLOCKS and self._sender.is_alive()
               and time.monotonic() < give_up):
            time.sleep(0.001)

    def _send_block(self) -> None:
        """Queue the block being filled (lock held)."""
        if self._parts:
            self._enqueue(("rows", self._block_joints, b"".join(self._parts)))
            self._parts = []
            self._n_block = 0

    def _enqueue(self, message: tuple[Any, ...]) -> None:
        with self._qlock:
            self._n_queued += 1
            self._queue.put(message)

    def close(self) -> None:
        """Send everything written, let the child finish the file, and wait for it.

        Idempotent; does not raise (:attr:`error` says what failed).
        """
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._pack_pending()
            self._send_block()
        self._queue.put(None)
        self._sender.join()
        try:
            reply = self._wait_reply(None)
        finally:
            self._reap(block=True)
            self._status.close()
        if reply[0] == "closed":
            self._final = {**reply[1], "error": self._send_error or reply[1]["error"]}
        else:
            self._final = {**self._live(), "error": reply[1]}

    def __enter__(self) -> ProcessRecorder:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    # ------------------------------------------------------------------ sender thread

    def _send_loop(self) -> None:
        """Send queued blocks to the child; send a partial block once it is old."""
        get = self._queue.get
        try:
            while True:
                try:
                    message = get(timeout=BLOCK_PERIOD)
                except queue.Empty:
                    with self._lock:
                        if ((self._parts or self._pending)
                                and time.monotonic() - self._block_since >= BLOCK_PERIOD):
                            self._pack_pending()
                            self._send_block()
                    continue
                if message is None:
                    self._rows.send(("close",))
                    return
                self._rows.send(message)
                self._n_sent += 1
        except (OSError, EOFError, ValueError) as exc:
            code = self._reap(block=False)
            why = (f"the recorder process ended (exit code {code})" if code is not None
                   else one_line(exc))
            self._send_error = f"recording to {self._path} stopped: {why}"
        finally:
            with contextlib.suppress(OSError):
                self._rows.close()


RECORDER_ENV = "MMTELEOP_RECORDER"
"""Environment variable: ``process`` or ``thread`` forces the recorder
:func:`open_recorder` gives, ``spawn`` the process recorder with its child started
without fork; ``auto`` (the default) chooses by the caller."""


def open_recorder(path: str | Path, metadata: Mapping[str, Any],
                  **kwargs: Any) -> Recorder | ProcessRecorder:
    """The recorder the library records with; both kinds take the same arguments.

    By default (:data:`RECORDER_ENV` unset or ``auto``): a paced caller (a ``pace``
    given: a real-time control loop, which sleeps between steps) gets a
    :class:`ProcessRecorder` where :func:`available` (the loop's process never runs the
    encoder, and a killed loop leaves a complete file); a caller running flat out (no
    ``pace``: ``mmteleop scenario``, the bench, ``compare``, ``collect``) gets the thread
    :class:`~mmteleop.io.recorder.Recorder`, which encodes each full batch in the
    caller's thread. Measured on this project's 2-core machine (docs/performance.md,
    "Fourth round" and "Fifth round"): the process recorder costs a flat-out caller less
    CPU (the stepping thread's CPU 1.29x the run without recording with a spawned child,
    1.37x forked, 1.48x with the thread recorder), but its child needs a core of its own
    (~0.5 s of CPU for the 30-s scenario, ~1 s spawned): on a machine with none free it
    was slower in wall time, and a spawned child takes 0.2-0.9 s to start.

    Raises:
        RecordingError: :data:`RECORDER_ENV` is none of ``auto``, ``process``,
            ``spawn``, ``thread``; or see either class.
    """
    choice = os.environ.get(RECORDER_ENV, "auto").strip().lower() or "auto"
    if choice not in ("auto", "process", "spawn", "thread"):
        raise RecordingError(
            f"{RECORDER_ENV}={choice!r}: use 'auto', 'process', 'spawn' or 'thread'")
    wanted = choice in ("process", "spawn") or (choice == "auto"
                                               and kwargs.get("pace") is not None)
    if wanted and available():
        start = "spawn" if choice == "spawn" else "fork"
        return ProcessRecorder(path, metadata, start=start, **kwargs)
    return Recorder(path, metadata, **kwargs)
