"""Requests that never wait: post to the mailbox, and a thread resolves the answers.

:class:`ReplyWatcher` is how the page's process asks the loop's process
(:class:`~mmteleop.runtime.remote_loop.RemoteLoop`) without blocking (issue 23): its
:meth:`~ReplyWatcher.submit` posts a request and returns a
:class:`concurrent.futures.Future` at once; one thread polls the reply slots of the
requests still open and resolves each future with what the loop returned or raised.
A stalled loop leaves the futures open (nothing is called invalid); a loop that is gone
fails them with :class:`LoopGone`.

This module must not import viser.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future
from typing import Any

from mmteleop.exceptions import UsageError
from mmteleop.runtime.mailbox import Mailbox, MailboxFull

logger = logging.getLogger(__name__)

POLL = 0.001
"""Pause between two looks at the open replies [s] (the loop answers after a step)."""


class LoopGone(UsageError, ValueError):
    """The control loop's process has ended: nothing more can be asked of it (a
    ``ValueError`` too, so that a control that shows a refused value shows this)."""


def failed(exc: BaseException) -> Future[Any]:
    """A future that has already raised ``exc``."""
    fut: Future[Any] = Future()
    fut.set_exception(exc)
    return fut


def done(value: Any) -> Future[Any]:
    """A future that has already returned ``value``."""
    fut: Future[Any] = Future()
    fut.set_result(value)
    return fut


class ReplyWatcher:
    """Posts requests to ``mailbox`` and resolves their futures from one thread.

    Args:
        mailbox: The page's side of the exchange's mailbox.
        gone: Why the loop is gone (None while it runs): open futures then fail.
    """

    def __init__(self, mailbox: Mailbox, gone: Callable[[], str | None]) -> None:
        self.mailbox, self._gone = mailbox, gone
        self._open: dict[int, Future[Any]] = {}
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._closed: str | None = None
        self._thread = threading.Thread(target=self._run, name="mmteleop-replies",
                                        daemon=True)
        self._thread.start()

    @property
    def open(self) -> int:
        """Requests posted whose answer has not arrived."""
        return len(self._open)

    def submit(self, record: Any) -> Future[Any]:
        """Post ``record`` and return at once: the future gets the loop's answer.

        Never raises: a full mailbox (the loop does not take requests), a record that
        cannot be encoded or a loop that is gone fail the future instead.
        """
        why = self._closed or self._gone()
        if why is not None:
            return failed(LoopGone(why))
        fut: Future[Any] = Future()
        with self._lock:  # posted and registered together: the watcher sees it open
            try:
                k = self.mailbox.post(record, timeout=0.0)
            except (MailboxFull, UsageError) as exc:
                return failed(exc)
            self._open[k] = fut
        self._wake.set()
        return fut

    def _run(self) -> None:
        while self._closed is None:
            if not self._open:
                self._wake.wait(0.1)
                self._wake.clear()
                continue
            why = self._gone()
            if why is not None:
                self._fail_all(why)
                continue
            with self._lock:
                items = list(self._open.items())
            for k, fut in items:
                try:
                    answered, reply = self.mailbox.poll_reply(k)
                except Exception:  # the segment closed under us (stop)
                    answered = False
                if not answered:
                    continue
                with self._lock:
                    self._open.pop(k, None)
                kind, value = reply
                if kind == "ok":
                    fut.set_result(value)
                else:
                    fut.set_exception(value)
            time.sleep(POLL)

    def _fail_all(self, why: str) -> None:
        with self._lock:
            items, self._open = list(self._open.items()), {}
        for k, fut in items:
            self.mailbox.forget(k)
            if not fut.done():
                fut.set_exception(LoopGone(why))

    def close(self, why: str = "the control loop process has stopped") -> None:
        """Stop the thread; the open futures fail with :class:`LoopGone` (``why``)."""
        self._closed = why
        self._wake.set()
        self._thread.join(2.0)
        self._fail_all(why)
