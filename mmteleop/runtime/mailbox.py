"""The command mailbox of the exchange (:mod:`~mmteleop.runtime.exchange`): the page's
requests to the loop, in order and each once, and the loop's replies.

This module must not import viser.
"""

from __future__ import annotations

import threading
import time
from typing import Any

import numpy as np

from mmteleop.exceptions import UsageError
from mmteleop.runtime.fence import FENCES_NEEDED, load_fence
from mmteleop.runtime.wire import Malformed, decode, encode


class MailboxFull(UsageError):
    """The loop has not taken the requests sent before (it is stuck or gone)."""


class Mailbox:
    """Requests from the page's process to the loop, and the loop's replies.

    Requests are numbered from 1 in the order :meth:`post` took them (one lock per
    process orders its threads). Request ``k`` lives in slot ``k % slots`` until the
    loop has taken it; the loop takes requests strictly in number order, each once
    (:meth:`take`), and writes reply ``k`` into the reply slot ``k % slots``.

    Layout of the request part: the count of requests taken (by the loop), then the
    slots; each slot (and reply slot): its sequence word (the request number once
    written, 0 or an older number before), its length, its bytes: the exchange's JSON
    (:mod:`~mmteleop.runtime.wire`, never a pickle: issue 26, H6).
    """

    def __init__(self, requests: memoryview, replies: memoryview, slots: int,
                 slot_bytes: int, fences: bool = FENCES_NEEDED) -> None:
        self.slots, self.slot_bytes = int(slots), int(slot_bytes)
        self._fence = load_fence() if fences else None  # (:mod:`~mmteleop.runtime.fence`)
        self._taken = np.frombuffer(requests[:8], dtype=np.int64)
        stride = 16 + self.slot_bytes
        self._req = [self._slot(requests[8 + k * stride:8 + (k + 1) * stride])
                     for k in range(self.slots)]
        self._rep = [self._slot(replies[k * stride:(k + 1) * stride])
                     for k in range(self.slots)]
        self._lock = threading.Lock()
        self._posted = 0  # the page's process: the last request number posted
        self._unread: set[int] = set()  # ... and the replies it still waits for

    @staticmethod
    def _slot(buf: memoryview) -> tuple[np.ndarray, memoryview]:
        return np.frombuffer(buf[:16], dtype=np.int64), buf[16:]

    @property
    def taken(self) -> int:
        """How many requests the loop has taken so far."""
        return int(self._taken[0])

    def post(self, request: Any, timeout: float = 2.0, *, reply: bool = True) -> int:
        """Queue ``request`` (encoded by :func:`~mmteleop.runtime.wire.encode`) for the
        loop. Returns its number.

        With ``reply`` the caller will read its answer (:meth:`poll_reply`,
        :meth:`wait_reply`): request ``k + slots``, whose answer goes to the same reply
        slot, waits until it has been read. ``timeout`` 0: never wait.

        Raises:
            UsageError: the request does not fit a slot, or cannot be encoded.
            MailboxFull: all slots still hold requests the loop has not taken after
                ``timeout`` [s].
        """
        data = encode(request)
        if len(data) > self.slot_bytes:
            raise UsageError(f"request of {len(data)} B is larger than the exchange's "
                             f"{self.slot_bytes} B slots")
        with self._lock:
            k = self._posted + 1
            deadline = time.monotonic() + timeout
            while k - self.taken > self.slots or k - self.slots in self._unread:
                if time.monotonic() >= deadline:
                    raise MailboxFull("the control loop does not take requests "
                                      f"({self.slots} waiting)")
                time.sleep(0.0002)
            words, body = self._req[k % self.slots]
            # The loop's reads of the slot's last request come first.
            if self._fence is not None:
                self._fence()
            body[:len(data)] = data
            words[1] = len(data)
            if self._fence is not None:
                self._fence()
            words[0] = k  # published: the loop may take it from now on
            self._posted = k
            if reply:
                self._unread.add(k)
        return k

    def take(self) -> list[tuple[int, Any]]:
        """The loop's side: every request posted since the last call, in order; one that
        cannot be decoded (or whose length is junk) comes as its :class:`Malformed`."""
        out = []
        k = self.taken + 1
        while True:
            words, body = self._req[k % self.slots]
            if int(words[0]) != k:
                break
            if self._fence is not None:
                self._fence()
            n = int(words[1])
            item: Any
            if not 0 < n <= self.slot_bytes:
                item = Malformed(f"request {k} has a length of {n} B")
            else:
                try:
                    item = decode(bytes(body[:n]))
                except Malformed as exc:  # skipped (and answered) by the loop: one line
                    item = exc
            out.append((k, item))
            # The slot is read before the page may reuse it.
            if self._fence is not None:
                self._fence()
            self._taken[0] = k
            k += 1
        return out

    def reply(self, k: int, value: Any) -> None:
        """The loop's side: the answer to request ``k`` (encoded; a value too large or
        that cannot be encoded is answered by an error instead)."""
        try:
            data = encode(value)
        except Exception as exc:
            data = encode(("error", UsageError(f"reply cannot be encoded: {exc}")))
        if len(data) > self.slot_bytes:
            data = encode(("error", UsageError(
                f"reply of {len(data)} B is larger than the exchange's slots")))
        words, body = self._rep[k % self.slots]
        words[0] = -k  # being written
        if self._fence is not None:
            self._fence()
        body[:len(data)] = data
        words[1] = len(data)
        if self._fence is not None:
            self._fence()
        words[0] = k

    def poll_reply(self, k: int) -> tuple[bool, Any]:
        """The page's side, without waiting: ``(True, reply)`` once reply ``k`` is there
        (its slot may then be reused), else ``(False, None)``. A reply that cannot be
        decoded arrives as ``("error", Malformed(...))``."""
        words, body = self._rep[k % self.slots]
        if int(words[0]) != k:
            return False, None
        if self._fence is not None:
            self._fence()
        n = int(words[1])
        data = bytes(body[:n]) if 0 < n <= self.slot_bytes else b""
        if self._fence is not None:
            self._fence()
        if int(words[0]) != k:  # being rewritten (by a reply k + slots: k was given up)
            return False, None
        self._unread.discard(k)
        try:
            reply = decode(data)
        except Malformed as exc:
            return True, ("error", exc)
        if not (isinstance(reply, tuple) and len(reply) == 2 and reply[0] in ("ok", "error")
                and (reply[0] == "ok" or isinstance(reply[1], Exception))):
            return True, ("error", Malformed(f"reply {k} is not an answer"))
        return True, reply

    def forget(self, k: int) -> None:
        """The page's side: reply ``k`` will not be read (its slot may be reused)."""
        self._unread.discard(k)

    def wait_reply(self, k: int, timeout: float, alive: Any = None) -> Any:
        """The page's side: block until reply ``k`` arrives (polling; the loop answers
        within a step). ``alive``: a callable, False once the loop is gone.

        Raises:
            TimeoutError: no reply within ``timeout`` [s], or the loop is gone.
        """
        deadline = time.monotonic() + timeout
        pause = 0.00005
        try:
            while True:
                done, reply = self.poll_reply(k)
                if done:
                    return reply
                if time.monotonic() > deadline or (alive is not None and not alive()):
                    raise TimeoutError(f"no reply from the control loop to request {k}")
                time.sleep(pause)
                pause = min(2 * pause, 0.001)
        finally:
            self.forget(k)  # read, or given up: its slot may be reused

    def close(self) -> None:
        """Drop the views (before the segment closes)."""
        self._req = self._rep = []
        self._taken = np.zeros(1, dtype=np.int64)
