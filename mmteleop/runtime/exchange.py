"""The shared-memory exchange between the control-loop process and the viser process.

One :class:`multiprocessing.shared_memory.SharedMemory` segment holds (issue 17):

* a **header**: the loop's published step count, its process id, flags;
* a **state ring** (:class:`~mmteleop.runtime.state_ring.StateRing`): every step's
  :class:`~mmteleop.state.StepState` as a fixed-width row of float64, written by the
  loop, read by the page;
* a **status blob** (:class:`Blob`): the loop's slower-changing status (command, gains,
  flags, recording), rewritten after requests and every few steps;
* a **ghost blob**: the ghost robots' latest states and histories (issue 15), likewise;
* the ticks' start and end times (:attr:`Segment.stamps`, for the bench);
* a **command mailbox** (:class:`~mmteleop.runtime.mailbox.Mailbox`): the page's
  requests (a request name and its arguments), read by the loop after each step,
  applied in order exactly once; and a reply ring the page waits on.

Blobs, requests and replies are the JSON of plain types of :mod:`~mmteleop.runtime.wire`,
never a pickle (issue 26, H6): whoever can write the segment cannot run code in either
process, and a malformed record is skipped with one rate-limited line.

Every record is guarded by a *seqlock*: the writer sets the record's sequence word odd,
writes the payload, then sets it to the next even value; a reader copies the payload
between two reads of the word and keeps the copy only if both reads are the same even
value. So a reader never keeps a half-written record, and nobody ever waits on a lock
held by the other process (a dead writer cannot block a reader). This relies on each
side's stores and loads becoming visible in program order: x86-64 (total store order)
guarantees it for these 8-byte aligned words; on every other machine (ARM, POWER) the
steps of each seqlock are separated by full memory fences (:mod:`~mmteleop.runtime.fence`,
issue 23, item 5), so the exchange is correct there too. The loop never waits on the
page: a fence orders the loop's own stores, it does not wait for a reader.

This module must not import viser.
"""

from __future__ import annotations

import errno
import logging
import os
import secrets
import threading
import time
from dataclasses import dataclass
from multiprocessing import resource_tracker, shared_memory
from typing import Any

import numpy as np

from mmteleop.exceptions import UsageError
from mmteleop.lifetime import stale_entries
from mmteleop.runtime.fence import FENCES_NEEDED, load_fence
from mmteleop.runtime.mailbox import Mailbox
from mmteleop.runtime.ratelog import RateLimitedLog
from mmteleop.runtime.state_ring import StateRing, state_width
from mmteleop.runtime.wire import Malformed, decode, encode

logger = logging.getLogger(__name__)
MALFORMED = RateLimitedLog(logger)
"""One line per kind of malformed record per 10 s (issue 26, H6)."""

MAGIC = 0x6D6D74656C656F70  # "mmteleop"
"""First word of a segment: what a reader checks before trusting the layout."""
LAYOUT_VERSION = 1
"""Bumped on any change of the layout below."""

_H_MAGIC, _H_VERSION, _H_HEAD, _H_PID, _H_STOP, _H_HOLD = range(6)
_HEADER_WORDS = 16

@dataclass(frozen=True)
class Layout:
    """Sizes of the parts of a segment.

    Attributes:
        n_joints: Joints of ``q`` and ``dq`` in a state.
        ring_slots: States kept in the ring (the newest ones).
        blob_bytes: Largest encoded status.
        ghost_bytes: Largest encoded ghost snapshot.
        mailbox_slots: Requests that can wait for the loop at once.
        slot_bytes: Largest encoded request or reply.
    """

    n_joints: int = 8
    ring_slots: int = 32768
    blob_bytes: int = 16384
    ghost_bytes: int = 1 << 20
    mailbox_slots: int = 64
    slot_bytes: int = 8192

    @property
    def width(self) -> int:
        """Float64 words of one ring row (the state; its sequence word is separate)."""
        return state_width(self.n_joints)

    def sizes(self) -> list[int]:
        """Bytes of: header, ring sequence words, ring rows, status, ghosts, mailbox,
        replies, tick stamps."""
        slot = 16 + self.slot_bytes
        return [8 * _HEADER_WORDS, 8 * self.ring_slots, 8 * self.ring_slots * self.width,
                16 + self.blob_bytes, 16 + self.ghost_bytes, 8 + self.mailbox_slots * slot,
                self.mailbox_slots * slot, 16 * self.ring_slots]

    @property
    def nbytes(self) -> int:
        """The segment's size [B]."""
        return sum(self.sizes())


_ATTACH_LOCK = threading.Lock()
NAME_PREFIX = "mmteleop_"
"""Segments are named ``mmteleop_<creator's pid>_<random>`` (:func:`sweep_stale`)."""
SHM_DIR = "/dev/shm"


def _reserve(fd: int, size: int) -> None:
    """Allocate every page of the file behind ``fd`` now (issue 26, H10): a merely
    truncated segment is sparse, and a write to a page that a full ``/dev/shm`` cannot
    supply kills the writer with SIGBUS. Without ``posix_fallocate`` (not Linux), the
    owner touches every page once it is mapped instead.

    Raises:
        OSError: no space (``ENOSPC``), or the file system refused.
    """
    if hasattr(os, "posix_fallocate"):
        os.posix_fallocate(fd, 0, size)
    # Elsewhere (macOS: POSIX shared memory is not a file one can write, and is backed
    # by virtual memory, not a size-limited tmpfs): the pages are touched once mapped
    # (Segment._map).


def _create(size: int) -> shared_memory.SharedMemory:
    """A new segment of ``size`` bytes, every page reserved (:func:`_reserve`).

    Raises:
        UsageError: no room in shared memory, in one line.
    """
    # 8 random hex digits keep the name within macOS's 31 characters (PSHMNAMLEN).
    name = f"{NAME_PREFIX}{os.getpid()}_{secrets.token_hex(4)}"
    shm = shared_memory.SharedMemory(name=name, create=True, size=size)
    try:
        _reserve(shm._fd, size)  # type: ignore[attr-defined]  # (the segment's own file)
    except OSError as exc:
        shm.close()
        shm.unlink()
        why = "no space left" if exc.errno == errno.ENOSPC else exc.strerror or str(exc)
        raise _no_room(size, why) from None
    return shm


def _no_room(size: int, why: str) -> UsageError:
    return UsageError(f"shared memory ({SHM_DIR}) has no room for the control loop's "
                      f"exchange of {size / 1e6:.0f} MB ({why}); free space in {SHM_DIR} "
                      f"or serve with --loop-thread")


def check_room(size: int, folder: str = SHM_DIR) -> None:
    """Fail at once, in one line, if ``folder`` has less than ``size`` bytes free: the
    check ``mmteleop serve`` makes before the slow part of its start (loading the
    kernel), so that a full ``/dev/shm`` is told first. Leftovers of killed runs are
    swept (:func:`sweep_stale`) before giving up. Creating the segment
    (:func:`_create`) still reserves every page: this is only the early warning.

    Raises:
        UsageError: not enough room.
    """
    def free() -> int:
        try:
            st = os.statvfs(folder)
        except OSError:  # no such folder (not Linux): the creation will tell
            return size
        return st.f_bavail * st.f_frsize

    if free() >= size:
        return
    sweep_stale(folder)
    if free() < size:
        raise _no_room(size, "no space left")


def sweep_stale(folder: str = SHM_DIR) -> list[str]:
    """Unlink this user's exchanges whose creating process is gone (issue 26, H2).

    A segment's name is unlinked as soon as the loop's process has attached
    (:meth:`Segment.unlink_name`), so one outlives its processes only if both were killed
    in the second between creation and attach; this removes such leftovers at start.

    Returns:
        The names removed.
    """
    removed: list[str] = []
    for entry in stale_entries(folder, NAME_PREFIX, "_"):
        try:
            os.unlink(entry.path)
        except OSError:
            continue
        removed.append(entry.name)
    return removed


def _attach(name: str) -> shared_memory.SharedMemory:
    """Attach to segment ``name`` without registering it with this process's resource
    tracker: before Python 3.13 an attaching process registers the segment as its own
    and its tracker may unlink it under the owner. The owner unlinks it."""
    with _ATTACH_LOCK:
        register = resource_tracker.register
        resource_tracker.register = lambda *args, **kwargs: None  # type: ignore[assignment]
        try:
            return shared_memory.SharedMemory(name=name)
        finally:
            resource_tracker.register = register  # type: ignore[assignment]


def _aligned(n: int) -> int:
    return (n + 7) // 8 * 8


class Segment:
    """One shared-memory segment laid out as :class:`Layout` says.

    Args:
        layout: The sizes; the creator's, passed to whoever attaches.
        name: Attach to this existing segment; None: create a new one (the owner, who
            unlinks it in :meth:`close`).
    """

    def __init__(self, layout: Layout, name: str | None = None, *,
                 fences: bool = FENCES_NEEDED) -> None:
        self.fences = bool(fences)
        """Whether this side fences its seqlocks (:mod:`~mmteleop.runtime.fence`)."""
        self.layout = layout
        self.owner = name is None
        self._linked = True
        if name is None:
            self.shm = _create(layout.nbytes)
        else:
            self.shm = _attach(name)
        try:
            self._map(layout)
        except BaseException:
            self._drop_views()
            self.shm.close()
            self.unlink_name()
            raise
        if self.owner:
            self.header[:] = 0
            self.header[_H_VERSION] = LAYOUT_VERSION
            self.header[_H_MAGIC] = MAGIC
        elif self.header[_H_MAGIC] != MAGIC or self.header[_H_VERSION] != LAYOUT_VERSION:
            self.close()
            raise UsageError(f"shared memory {name!r} is not an mmteleop exchange "
                             f"of layout {LAYOUT_VERSION}")

    def _map(self, layout: Layout) -> None:
        buf = self.shm.buf
        assert buf is not None  # (None only once closed)
        if len(buf) < layout.nbytes:
            raise UsageError(f"shared memory {self.shm.name!r} has {len(buf)} B, the layout "
                             f"needs {layout.nbytes} B")
        if self.owner and not hasattr(os, "posix_fallocate"):  # pragma: no cover - not Linux
            np.frombuffer(buf, dtype=np.uint8)[::4096] = 0  # every page backed now
        offsets = np.cumsum([0, *map(_aligned, layout.sizes())])
        part = [buf[int(offsets[k]):int(offsets[k + 1])] for k in range(8)]
        self.header = np.frombuffer(part[0], dtype=np.int64)
        self.ring = StateRing(np.frombuffer(part[1], dtype=np.int64),
                              np.frombuffer(part[2], dtype=np.float64).reshape(
                                  layout.ring_slots, layout.width), layout.n_joints,
                              fences=self.fences)
        self.ring.head = self.header[_H_HEAD:_H_HEAD + 1]
        self.status = Blob(part[3], fences=self.fences)
        self.ghosts = Blob(part[4], fences=self.fences)
        self.mailbox = Mailbox(part[5], part[6], layout.mailbox_slots, layout.slot_bytes,
                               fences=self.fences)
        self.stamps = np.frombuffer(part[7], dtype=np.int64).reshape(layout.ring_slots, 2)
        """Start and end of step ``n``'s tick [ns, ``CLOCK_MONOTONIC``, as
        ``time.perf_counter_ns`` on Linux] in row ``n % ring_slots`` (for the bench)."""

    @property
    def name(self) -> str:
        """The segment's name (to attach from another process)."""
        return self.shm.name

    @property
    def loop_pid(self) -> int:
        """Process id of the loop that attached (0 before)."""
        return int(self.header[_H_PID])

    @loop_pid.setter
    def loop_pid(self, pid: int) -> None:
        self.header[_H_PID] = pid

    @property
    def stop_requested(self) -> bool:
        """Set by the page's process to ask the loop to stop (also a mailbox request:
        this flag also reaches a loop whose mailbox is full)."""
        return bool(self.header[_H_STOP])

    def request_stop(self) -> None:
        """See :attr:`stop_requested`."""
        self.header[_H_STOP] = 1

    @property
    def held(self) -> int:
        """The step count at which the loop's dead-man hold engaged (0: never)."""
        return int(self.header[_H_HOLD])

    @held.setter
    def held(self, step: int) -> None:
        self.header[_H_HOLD] = step

    def _drop_views(self) -> None:
        """Let go of every array and view into the segment (before it closes)."""
        empty = np.zeros(1, dtype=np.int64)
        self.header = empty
        self.stamps = np.zeros((1, 2), dtype=np.int64)
        for name in ("status", "ghosts", "mailbox"):
            part = self.__dict__.pop(name, None)
            if part is not None:
                part.close()
        ring = self.__dict__.pop("ring", None)
        if ring is not None:
            ring.seq = ring.head = empty
            ring.rows = np.zeros((1, 1))

    def unlink_name(self) -> None:
        """Remove the segment's name (owner only; idempotent). The memory stays while a
        process has it mapped and is freed with the last one, however they end (a
        process-group kill included: issue 26, H2); nobody can attach after this."""
        if not self.owner or not self._linked:
            return
        self._linked = False
        try:
            self.shm.unlink()  # (also tells multiprocessing's tracker it is handled)
        except FileNotFoundError:  # pragma: no cover - removed by someone else
            pass

    def close(self) -> None:
        """Detach (and unlink, for the owner). The arrays above must not be used after."""
        self._drop_views()
        try:
            self.shm.close()
        except BufferError:  # pragma: no cover - a view still exported somewhere
            pass
        self.unlink_name()


class Blob:
    """One seqlocked value (:mod:`~mmteleop.runtime.wire`): single writer, any number
    of readers.

    Layout: sequence word, length word, then the bytes.
    """

    def __init__(self, buf: memoryview, fences: bool = FENCES_NEEDED) -> None:
        self._fence = load_fence() if fences else None
        self._words = np.frombuffer(buf[:16], dtype=np.int64)
        self._data = buf[16:]
        self.capacity = len(self._data)
        self._seen: tuple[int, Any] = (0, None)

    def write(self, value: Any) -> None:
        """Publish ``value`` (encoded by :func:`~mmteleop.runtime.wire.encode`).

        Raises:
            UsageError: it does not fit, or cannot be encoded.
        """
        data = encode(value)
        if len(data) > self.capacity:
            raise UsageError(f"status of {len(data)} B does not fit the exchange's "
                             f"{self.capacity} B")
        seq = int(self._words[0])  # even: this is the only writer
        self._words[0] = seq + 1
        if self._fence is not None:
            self._fence()
        self._data[:len(data)] = data
        self._words[1] = len(data)
        if self._fence is not None:
            self._fence()
        self._words[0] = seq + 2

    @property
    def version(self) -> int:
        """The sequence word: grows by 2 per :meth:`write` (0: never written)."""
        return int(self._words[0])

    def read(self, retries: int = 1000) -> Any:
        """The last value written (None before the first); decoded once per version. A
        malformed version (junk bytes or length) is skipped with one rate-limited line:
        the last good value stays."""
        for _ in range(retries):
            seq = int(self._words[0])
            if seq == self._seen[0]:
                return self._seen[1]
            if seq % 2:
                time.sleep(0)
                continue
            if self._fence is not None:
                self._fence()
            n = int(self._words[1])
            data = bytes(self._data[:n]) if 0 < n <= self.capacity else b""
            if self._fence is not None:
                self._fence()
            if int(self._words[0]) != seq:
                continue
            try:
                value = decode(data)
            except Malformed as exc:
                MALFORMED.warn_line("blob", "skipped a malformed record of the exchange "
                                    "(%d B): %s", n, exc)
                value = self._seen[1]
            self._seen = (seq, value)
            return value
        return self._seen[1]

    def close(self) -> None:
        """Drop the views (before the segment closes)."""
        self._words = np.zeros(2, dtype=np.int64)
        self._data = memoryview(b"")
