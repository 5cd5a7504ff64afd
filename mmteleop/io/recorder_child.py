"""The child's side of :class:`~mmteleop.io.recorder_process.ProcessRecorder`.

:func:`fork_child` forks it; the child points every descriptor it inherited but its
two pipes and stdio at ``/dev/null`` (a page's sockets and the loop's pipes are never
held open by a recording), ignores SIGINT and SIGTERM (the caller ends the recording:
a Ctrl-C sent to the whole process group must not cut the file's last states off),
and runs a plain :class:`~mmteleop.io.recorder.Recorder` fed from the pipe
(:func:`serve`) until the caller closes it or its process is gone (the pipe closes);
then it finishes the file. Its counters and error are in a page of memory shared with
the caller (:data:`COUNTERS`, :func:`read_error`).
"""

from __future__ import annotations

import contextlib
import mmap
import os
import pickle
import signal
import struct
import subprocess
import sys
import time
from collections.abc import Mapping, Sequence
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

import numpy as np

from mmteleop.exceptions import RecordingError, one_line
from mmteleop.io.master_raw import MasterRawChannel
from mmteleop.io.recorder import Recorder
from mmteleop.state_rows import RowBlock

COUNTERS = ("n_written", "bytes_written", "elapsed", "n_encoded")
"""The float64 counters at the start of the shared page, in this order."""
_ERROR_AT = 64  # byte offset of the error text in the shared page
_ERROR_MAX = 4096 - _ERROR_AT - 4
_PIPE_BYTES = 1 << 20
_F_SETPIPE_SZ = 1031


def read_error(shared: mmap.mmap) -> str | None:
    """The child's error in the shared page, or None."""
    n = struct.unpack_from("<I", shared, _ERROR_AT)[0]
    return shared[_ERROR_AT + 4:_ERROR_AT + 4 + n].decode(errors="replace") if n else None


def _write_error(shared: mmap.mmap, text: str) -> None:
    """Put the child's error (one line) in the shared page."""
    data = text.encode()[:_ERROR_MAX]
    shared[_ERROR_AT + 4:_ERROR_AT + 4 + len(data)] = data
    struct.pack_into("<I", shared, _ERROR_AT, len(data))


def fork_child(shared: mmap.mmap, path: Path, metadata: Mapping[str, Any],
                kwargs: dict[str, Any]) -> tuple[int, Connection, Connection]:
    """Fork the child: its pid, the rows' pipe (to it) and the status pipe (from it)."""
    rows_read, rows_write = os.pipe()
    status_read, status_write = os.pipe()
    with contextlib.suppress(OSError, ImportError):  # a bigger pipe: fewer waits
        import fcntl
        fcntl.fcntl(rows_write, _F_SETPIPE_SZ, _PIPE_BYTES)
    pid = os.fork()
    if pid == 0:  # the child: never returns
        code = 1
        try:
            os.close(rows_write)
            os.close(status_read)
            code = _child_main(rows_read, status_write, shared, path, metadata, kwargs)
        finally:
            os._exit(code)
    os.close(rows_read)
    os.close(status_write)
    return pid, Connection(rows_write, readable=False), Connection(status_read, writable=False)


_BOOT = """
import signal, sys
for number in (signal.SIGINT, signal.SIGTERM):
    signal.signal(number, signal.SIG_IGN)
from multiprocessing.connection import Connection
rows = Connection(int(sys.argv[1]), writable=False)
sys.path[:] = rows.recv()
from mmteleop.io.recorder_child import spawned_main
sys.exit(spawned_main(rows, int(sys.argv[2]), int(sys.argv[3])))
"""
"""What a spawned child runs: the caller's ``sys.path`` first (from the pipe), then the
recorder's arguments (:func:`spawned_main`)."""


def spawn_child(path: Path, metadata: Mapping[str, Any], kwargs: dict[str, Any],
                ) -> tuple[subprocess.Popen[bytes], mmap.mmap, Connection, Connection] | None:
    """Start the child as a fresh interpreter (vfork and exec: the caller's memory is not
    shared copy-on-write, which costs a forked child's caller a page fault for every page
    it writes afterwards, ~0.1 s of system CPU in the bench's 30-s scenario); None if the
    arguments cannot be pickled (then fork). The child is ready once it imported the
    recorder (0.2-0.9 s here)."""
    try:
        setup = pickle.dumps((str(path), dict(metadata), kwargs),
                             protocol=pickle.HIGHEST_PROTOCOL)
    except Exception:  # e.g. a class defined inside a function: fork
        return None
    shm = os.memfd_create("mmteleop-recorder")
    rows_read, rows_write = os.pipe()
    status_read, status_write = os.pipe()
    try:
        os.ftruncate(shm, 4096)
        shared = mmap.mmap(shm, 4096)
        with contextlib.suppress(OSError, ImportError):  # a bigger pipe: fewer waits
            import fcntl
            fcntl.fcntl(rows_write, _F_SETPIPE_SZ, _PIPE_BYTES)
        fds = (rows_read, status_write, shm)
        child = subprocess.Popen(
            [sys.executable, "-c", _BOOT, *map(str, fds)], pass_fds=fds,
            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL)
    except BaseException:
        for fd in (rows_write, status_read):
            os.close(fd)
        raise
    finally:
        for fd in (rows_read, status_write, shm):
            os.close(fd)
    rows = Connection(rows_write, readable=False)
    with contextlib.suppress(OSError):  # a child that ended at once: the caller is told
        rows.send(list(sys.path))
        rows.send_bytes(setup)
    return child, shared, rows, Connection(status_read, writable=False)


def spawned_main(rows: Connection, status_fd: int, shm_fd: int) -> int:
    """A spawned child's life (see :data:`_BOOT`): :func:`_child_main`'s, with the
    arguments from the pipe; its exit code."""
    shared = mmap.mmap(shm_fd, 4096)
    path, metadata, kwargs = pickle.loads(rows.recv_bytes())
    return _child_main(rows, status_fd, shared, Path(path), metadata, kwargs)


def _quiet_inherited_fds(keep: set[int]) -> None:
    """Point every inherited descriptor but ``keep`` and stderr at ``/dev/null``: the
    child holds no socket, pipe or file of its caller's open (a test or a shell waiting
    for the end of ``serve``'s output would otherwise wait for the recorder too)."""
    try:
        fds = [int(name) for name in os.listdir("/proc/self/fd")]
    except OSError:  # no /proc: every possible number
        fds = list(range(min(int(os.sysconf("SC_OPEN_MAX")), 65536)))
    null = os.open(os.devnull, os.O_RDWR)
    try:
        for fd in fds:
            if fd not in keep and fd not in (2, null):
                with contextlib.suppress(OSError):
                    os.fstat(fd)  # open (else OSError: skipped)
                    os.dup2(null, fd)
    finally:
        os.close(null)


def _child_main(rows_in: int | Connection, status_fd: int, shared: mmap.mmap, path: Path,
                metadata: Mapping[str, Any], kwargs: dict[str, Any]) -> int:
    """The child: a :class:`~mmteleop.io.recorder.Recorder` fed from the pipe (its
    descriptor: forked; its connection: spawned, which inherited no other); its exit code."""
    if isinstance(rows_in, int):
        _quiet_inherited_fds({rows_in, status_fd})
    # The caller ends the recording (close, or its own end: the pipe closes); a Ctrl-C or
    # SIGTERM sent to the whole process group must not cut the file's last states off.
    for number in (signal.SIGINT, signal.SIGTERM):
        signal.signal(number, signal.SIG_IGN)
    rows = Connection(rows_in, writable=False) if isinstance(rows_in, int) else rows_in
    status = Connection(status_fd, readable=False)
    counters = np.frombuffer(shared, dtype=np.float64, count=len(COUNTERS))
    try:
        rec = Recorder(path, metadata, **kwargs)
    except Exception as exc:
        status.send(("error", str(exc) if isinstance(exc, RecordingError) else one_line(exc)))
        return 0
    status.send(("ready", rec.identity))
    state_class = kwargs["state_class"]
    raw = [c for c in rec.extras if isinstance(c, MasterRawChannel)]
    failure: str | None = None

    def publish(n_encoded: int) -> None:
        counters[:] = (rec.n_written, rec.bytes_written, rec.elapsed, n_encoded)
        error = failure or rec.error
        if error is not None:
            _write_error(shared, error)

    encoded, failure = serve(rec, rows, publish, state_class, raw)
    rec.close()
    publish(encoded)
    with contextlib.suppress(OSError):
        status.send(("closed", {"n_written": rec.n_written, "bytes_written": rec.bytes_written,
                                "elapsed": rec.elapsed, "n_encoded": encoded,
                                "error": failure or rec.error}))
    return 0


def serve(rec: Recorder, rows: Connection, publish: Any, state_class: type,
          raw: Sequence[MasterRawChannel]) -> tuple[int, str | None]:
    """Feed ``rec`` from the pipe until the caller closes it or goes: the states handed
    to it, and why it stopped early (a message it could not take), else None."""
    encoded = 0
    last = 0.0
    while True:
        try:
            message = rows.recv() if rows.poll(0.05) else None
        except (EOFError, OSError):  # the caller's process is gone: finish the file
            return encoded, None
        now = time.monotonic()
        if message is None or now - last > 0.05:
            publish(encoded)
            last = now
        if message is None:
            continue
        kind = message[0]
        try:
            if kind == "rows":
                block = RowBlock.from_bytes(message[2], state_class, message[1])
                rec.write_block(block)
                encoded += len(block)
            elif kind == "state":
                rec.write(pickle.loads(message[1]))
                encoded += 1
            elif kind == "raw":
                for channel in raw:
                    channel.note(message[1], message[2])
            elif kind == "close":
                return encoded, None
        except Exception as exc:  # stop, and say why (the caller reads it)
            return encoded, f"recording to {rec.path} stopped: {one_line(exc)}"
