"""What the page asks of the control loop outside the controls, never waiting for it
(issue 23), and the way onto viser's event loop.

The display thread asks for the loop's statistics and whether a recording failed; a
browser that leaves releases the seat. Each is a request of a
:class:`~mmteleop.runtime.LatestOnly` (at most one out per kind): a stalled loop
leaves the last figures on the page, and the page goes on.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import threading
import time
from collections.abc import Callable, Iterator
from concurrent.futures import Future
from typing import Any

import viser

from mmteleop.runtime import LatestOnly, LoopClient, LoopStats, RecordingStatus
from mmteleop.runtime.commands import GetStats, ReapFailedRecording, ReleaseOperator

logger = logging.getLogger(__name__)

NO_STATS = LoopStats(0.0, 0.0, 0.0, 0.0, 0, 0, 0, 0.0)
"""Shown until the loop has answered the first request for its statistics."""
STATS_PERIOD = 0.25
"""Shortest time between two requests for the statistics [s]."""


class PageAsks:
    """The page's own requests to ``loop`` and viser's event loop (module doc).

    Args:
        loop: The served loop.
        failed: Called (on the thread that got the answer) with the status of a
            recording the loop stopped because it failed.
    """

    def __init__(self, loop: LoopClient, failed: Callable[[RecordingStatus], None]) -> None:
        self.requests = LatestOnly(loop.submit, logger)
        self._failed = failed
        self._stats: tuple[float, LoopStats] | None = None
        self.event_loop: asyncio.AbstractEventLoop | None = None
        """viser's event loop (known from the first connection on)."""
        self._batch: list[Callable[[], None]] | None = None

    def stats(self) -> LoopStats:
        """The loop's last statistics, asked for again at most every
        :data:`STATS_PERIOD` seconds (percentiles over the whole window: not once per
        browser); the last figures stay until the loop answers."""
        cached = self._stats
        if ((cached is None or time.monotonic() - cached[0] > STATS_PERIOD)
                and not self.requests.busy("stats")):
            self.requests.send("stats", GetStats(), answered=self._got_stats)
            cached = self._stats
        return cached[1] if cached is not None else NO_STATS

    def _got_stats(self, fut: Future[Any], latest: bool) -> None:
        if fut.exception() is None:  # gone: the page says so (TeleopApp._check_status)
            self._stats = (time.monotonic(), fut.result())

    def reap_failed_recording(self) -> None:
        """Ask whether the recording failed (then ``failed`` is called with it)."""
        if not self.requests.busy("reap"):
            self.requests.send("reap", ReapFailedRecording(), answered=self._reaped)

    def _reaped(self, fut: Future[Any], latest: bool) -> None:
        status = fut.result() if fut.exception() is None else None
        if status is not None:
            self._failed(status)

    def release_operator(self) -> None:
        """Dead-man: hold the current pose, velocities zero from the next step (after
        whatever the operator's requests already out)."""
        self.requests.send("release", ReleaseOperator())

    async def learn_event_loop(self, client: viser.ClientHandle) -> None:
        """A connect handler: async, so awaited on viser's event loop before the
        client's first message."""
        self.event_loop = asyncio.get_running_loop()

    def on_loop(self, fn: Callable[[], None]) -> None:
        """Run ``fn`` on viser's event loop (at once if called there): what writes the
        value of an input the operator sends never runs between viser's storing a
        browser's value and the input's handler reading it (issue 23)."""
        loop = self.event_loop
        if loop is None or getattr(loop, "_thread_id", None) == threading.get_ident():
            fn()
            return
        if self._batch is not None:  # in :meth:`batched`, on the thread that opened it
            self._batch.append(fn)
            return
        try:
            loop.call_soon_threadsafe(fn)
        except RuntimeError:  # the server stopped
            pass

    @contextlib.contextmanager
    def batched(self) -> Iterator[None]:
        """While the block runs (on the display thread), :meth:`on_loop` collects its
        functions; at the end they run on viser's event loop in order, in one call:
        one wake-up of the loop per display frame, not one per browser (issue 24)."""
        batch: list[Callable[[], None]] = []
        self._batch = batch
        try:
            yield
        finally:
            self._batch = None
            if batch and (loop := self.event_loop) is not None:
                try:
                    loop.call_soon_threadsafe(_run_all, batch)
                except RuntimeError:  # the server stopped
                    pass


def _run_all(fns: list[Callable[[], None]]) -> None:
    """Run each of ``fns`` (one failing does not stop the rest)."""
    for fn in fns:
        try:
            fn()
        except Exception:  # as a lone call_soon_threadsafe callback: logged
            logger.exception("a display update on the event loop failed")
