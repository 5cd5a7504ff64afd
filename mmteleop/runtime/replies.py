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
from mmteleop.runtime.ratelog import RateLimitedLog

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


Answered = Callable[["Future[Any]", bool], None]
"""Called with a request's resolved future and whether it is the newest of its key."""


class LatestOnly:
    """One client's requests to the loop, per key (one per control): at most one in
    flight and one pending, the newest (issue 23).

    A value sent while its key has a request in flight waits, replacing any value that
    was waiting; when the one in flight is answered, the waiting one is submitted. So
    the values of one key are applied in the order sent, the last one always, and a
    flood costs one request per answer, not one per value. ``answered`` runs (on the
    thread that resolved the future, or through ``dispatch``) for every value that was
    submitted, with ``latest`` True only for the newest of its key: only that one may
    show its answer in a widget (an older one would overwrite a newer value).

    Args:
        submit: The loop's :meth:`LoopClient.submit
            <mmteleop.runtime.client.LoopClient.submit>`.
        log: Where a failing ``answered`` is told (one line per 10 s).
        allowed: Checked before each submit: a waiting value whose sender may no
            longer send (the operator left or released the seat) is dropped, so that
            nothing of theirs is applied after the dead-man's hold.
        dispatch: Runs each ``answered`` call (default: at once, where the future
            resolved); the page runs them on viser's event loop, where the controls'
            handlers run, so that no answer is written into a widget between viser's
            storing a browser's value and the handler's reading it. ``latest`` is
            decided there and then: True if no request of its key is in flight.
    """

    def __init__(self, submit: Callable[[Any], Future[Any]],
                 log: logging.Logger | None = None,
                 allowed: Callable[[], bool] | None = None,
                 dispatch: Callable[[Callable[[], None]], None] | None = None) -> None:
        self._submit, self._allowed = submit, allowed
        self._dispatch = dispatch
        self._lock = threading.Lock()
        self._busy: set[str] = set()
        self._waiting: dict[str, tuple[Any, Answered | None]] = {}
        self._log = RateLimitedLog(log or logger)
        self.superseded = 0
        """Values replaced by a newer one of their key before they were submitted."""

    def send(self, key: str, request: Any, answered: Answered | None = None) -> None:
        """Submit ``request`` (:mod:`~mmteleop.runtime.commands`) now, or after the
        request of ``key`` in flight (replacing a value already waiting). Never blocks."""
        item = (request, answered)
        with self._lock:
            if key in self._busy:
                if key in self._waiting:
                    self.superseded += 1
                self._waiting[key] = item
                return
            self._busy.add(key)
        self._start(key, item)

    def busy(self, key: str) -> bool:
        """True while a request of ``key`` is in flight (or waiting)."""
        with self._lock:
            return key in self._busy

    def _start(self, key: str, item: tuple[Any, Answered | None]) -> None:
        request, answered = item
        if self._allowed is not None and not self._allowed():
            with self._lock:  # dropped, and whatever waits behind it
                self._waiting.pop(key, None)
                self._busy.discard(key)
            return
        try:
            fut = self._submit(request)
        except Exception as exc:  # a submit never raises; just in case
            fut = failed(exc)
        fut.add_done_callback(lambda f: self._finished(key, f, answered))

    def _finished(self, key: str, fut: Future[Any], answered: Answered | None) -> None:
        with self._lock:
            nxt = self._waiting.pop(key, None)
            if nxt is None:
                self._busy.discard(key)
        if answered is not None:
            if self._dispatch is None:
                self._answer(key, fut, answered)
            else:
                self._dispatch(lambda: self._answer(key, fut, answered))
        if nxt is not None:
            self._start(key, nxt)

    def _answer(self, key: str, fut: Future[Any], answered: Answered) -> None:
        try:
            answered(fut, not self.busy(key))
        except Exception as exc:  # a client that left, a widget removed
            self._log.warn_line(key, "showing the answer to %s failed: %s: %s",
                                key, type(exc).__name__, exc)
