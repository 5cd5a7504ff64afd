"""Paced file downloads: one transfer per client, streamed part by part (issue 11, W3/W5).

viser's ``send_file_download`` takes a whole file as ``bytes`` and queues every part at
once, so a viewer that never reads and clicks *Download* 100 times made the server hold
100 copies of the last recording. Here each transfer

* reads the file itself part by part (``os.pread``; nothing holds the whole file), from
  a descriptor opened with ``O_NOFOLLOW`` whose device and inode must be the ones the
  recorder wrote (a finished recording swapped for a link, or for another file, is
  refused: W5);
* queues one part and waits until viser has taken it for sending before it reads the
  next, so a client that does not read costs at most one part;
* is the only one of its client (a second click is refused until the first is done),
  and at most ``max_active`` run at once.
"""

from __future__ import annotations

import logging
import mimetypes
import os
import stat
import threading
import time
import uuid
from collections.abc import Callable
from pathlib import Path

import viser

from mmteleop.exceptions import one_line

from ._viser_private import queue_file_part, queue_file_start, transfer_pending

logger = logging.getLogger(__name__)

PART_BYTES = 256 * 1024
"""Bytes per queued part: what a client that does not read can cost at most."""
MAX_ACTIVE = 8
"""Transfers running at once, all clients together."""
STALL_SECONDS = 300.0
"""A transfer whose client took no part for this long is abandoned [s]."""

Reader = Callable[[int, int], bytes]
"""``read(offset, size)``: bytes of the content being sent."""


def open_recording(path: Path, identity: tuple[int, int] | None) -> tuple[int, int]:
    """Open ``path`` for a download: ``(fd, size)``.

    Args:
        path: The finished recording.
        identity: ``(st_dev, st_ino)`` of the file the recorder wrote, if known.

    Raises:
        OSError: it cannot be opened, is a symbolic link (``O_NOFOLLOW``), is not a
            regular file, or is not the file the recorder wrote.
    """
    flags = os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_CLOEXEC", 0)
    fd = os.open(path, flags)
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise OSError(f"{path.name} is not a regular file")
        if identity is not None and (st.st_dev, st.st_ino) != tuple(identity):
            raise OSError(f"{path.name} was replaced after it was recorded")
    except BaseException:
        os.close(fd)
        raise
    return fd, st.st_size


class Downloads:
    """The downloads in progress, at most one per client. Thread-safe.

    Args:
        part_bytes: Bytes per part.
        max_active: Transfers at once, all clients together.
        stall_seconds: Abandon a transfer whose client took nothing for this long [s].
        poll: How often a transfer checks whether its part was taken [s].
    """

    def __init__(self, *, part_bytes: int = PART_BYTES, max_active: int = MAX_ACTIVE,
                 stall_seconds: float = STALL_SECONDS, poll: float = 0.02) -> None:
        self.part_bytes = int(part_bytes)
        self.max_active = int(max_active)
        self.stall_seconds = float(stall_seconds)
        self.poll = float(poll)
        self._active: dict[int, threading.Thread] = {}
        self._lock = threading.Lock()
        self._stop = threading.Event()

    def active(self, client_id: int | None = None) -> int:
        """Transfers in progress (of ``client_id`` only, if given)."""
        with self._lock:
            if client_id is None:
                return len(self._active)
            return int(client_id in self._active)

    def send_file(self, client: viser.ClientHandle, path: Path,
                  identity: tuple[int, int] | None = None) -> str | None:
        """Start sending the recording at ``path`` to ``client``.

        Returns:
            None if the transfer started, else why not (one line, for the page).
        """
        refusal = self._refusal(client.client_id)
        if refusal is not None:
            return refusal
        try:
            fd, size = open_recording(path, identity)
        except OSError as exc:
            return f"cannot read {path.name}: {one_line(exc)}"

        def read(offset: int, n: int) -> bytes:
            return os.pread(fd, n, offset)

        if not self._start(client, path.name, size, read, lambda: os.close(fd)):
            os.close(fd)
            return self._refusal(client.client_id) or "a download is in progress"
        return None

    def send_bytes(self, client: viser.ClientHandle, filename: str,
                   content: bytes) -> str | None:
        """Start sending ``content`` as ``filename`` to ``client`` (see :meth:`send_file`)."""
        refusal = self._refusal(client.client_id)
        if refusal is not None:
            return refusal
        view = memoryview(content)
        if not self._start(client, filename, len(content),
                           lambda offset, n: bytes(view[offset:offset + n]), view.release):
            return self._refusal(client.client_id) or "a download is in progress"
        return None

    def close(self, timeout: float = 2.0) -> None:
        """Abandon every transfer and wait for their threads."""
        self._stop.set()
        with self._lock:
            threads = list(self._active.values())
        for th in threads:
            th.join(timeout)

    # ------------------------------------------------------------ internals

    def _refusal(self, client_id: int) -> str | None:
        with self._lock:
            if client_id in self._active:
                return "your previous download is still in progress"
            if len(self._active) >= self.max_active:
                return f"{self.max_active} downloads are in progress; try again shortly"
        return None

    def _start(self, client: viser.ClientHandle, filename: str, size: int, read: Reader,
               release: Callable[[], object]) -> bool:
        cid = client.client_id
        th = threading.Thread(target=self._run, args=(client, filename, size, read, release),
                              name=f"mmteleop-download-{cid}", daemon=True)
        with self._lock:
            if cid in self._active or len(self._active) >= self.max_active:
                return False
            self._active[cid] = th
        th.start()
        return True

    def _run(self, client: viser.ClientHandle, filename: str, size: int, read: Reader,
             release: Callable[[], object]) -> None:
        cid = client.client_id
        try:
            self._transfer(client, filename, size, read)
        except Exception as exc:  # a read error, a client gone mid-queue: log, go on
            logger.warning("download of %s to client %d failed: %s", filename, cid,
                           one_line(exc))
        finally:
            release()
            with self._lock:
                self._active.pop(cid, None)

    def _transfer(self, client: viser.ClientHandle, filename: str, size: int,
                  read: Reader) -> None:
        mime = mimetypes.guess_type(filename, strict=False)[0] or "application/octet-stream"
        parts = -(-size // self.part_bytes)
        transfer = uuid.uuid4().hex
        queue_file_start(client, transfer, filename, mime, parts, size)
        for index in range(parts):
            if not self._wait_taken(client, transfer):
                logger.info("download of %s to client %d abandoned at part %d of %d",
                            filename, client.client_id, index, parts)
                return
            offset = index * self.part_bytes
            chunk = read(offset, min(self.part_bytes, size - offset))
            if len(chunk) != min(self.part_bytes, size - offset):
                raise OSError(f"{filename} changed size while it was sent")
            queue_file_part(client, transfer, index, chunk)
        logger.info("sent %s (%d bytes) to client %d", filename, size, client.client_id)

    def _wait_taken(self, client: viser.ClientHandle, transfer: str) -> bool:
        """Wait until viser took the part queued last for sending; False if the client
        left or stalled, or the server stops."""
        deadline = time.monotonic() + self.stall_seconds
        while not self._stop.is_set():
            pending = transfer_pending(client, transfer)
            if pending is None:
                return False
            if not pending:
                return True
            if time.monotonic() > deadline:
                return False
            self._stop.wait(self.poll)
        return False
