"""Ctrl-C and SIGTERM both stop a served app cleanly."""

from __future__ import annotations

import logging
import signal
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any, Protocol

logger = logging.getLogger(__name__)


_STOP = threading.Event()
"""Set by a SIGINT or SIGTERM while :func:`stop_on_signals` is active."""
_ON_STOP: list[Callable[[], object]] = []
"""Called (in the handler) on a stop: the served app's ``request_stop``."""


def _raise_interrupt(signum: int, frame: Any) -> None:
    """Remember the stop, tell the app, then interrupt the main thread.

    The ``KeyboardInterrupt`` alone is not enough: raised where Python ignores
    exceptions (a weakref callback, a ``__del__``), it is printed and lost, and a serve
    stopped while it starts then never stopped (seen under load in
    ``test_robots_served``). The event and the app's own stop flag cannot be lost.
    """
    _STOP.set()
    for hook in tuple(_ON_STOP):
        hook()
    if _POLLED:  # the block running polls the flag instead (stops_polled)
        return
    raise KeyboardInterrupt


_POLLED: list[bool] = []
"""Non-empty while a :func:`stops_polled` block runs."""


@contextmanager
def stops_polled() -> Iterator[Callable[[], bool]]:
    """While the block runs, a stop (SIGINT, SIGTERM under :func:`stop_on_signals`)
    raises nothing: it sets the flag the block polls (the callable given) and acts on
    where it is safe. An interrupt raised anywhere could land in a call into viser or
    multiprocessing and leave it half done (a lock held: a stop that then hangs)."""
    _POLLED.append(True)
    try:
        yield _STOP.is_set
    finally:
        _POLLED.pop()


@contextmanager
def stop_on_signals() -> Iterator[None]:
    """Turn SIGINT and SIGTERM into ``KeyboardInterrupt`` while the block runs.

    SIGINT is installed explicitly because a background job of a non-interactive shell
    starts with it ignored, and then Ctrl-C (or ``kill -INT``) would do nothing. Only the
    main thread can install handlers; elsewhere this does nothing.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    _STOP.clear()
    previous = {sig: signal.signal(sig, _raise_interrupt)
                for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        _ON_STOP.clear()
        _STOP.clear()  # a stop of this block is no stop of the next (stops_polled)


class Stoppable:
    """An app whose ``run_forever`` loops until its ``_stop`` event is set."""

    _stop: threading.Event

    def request_stop(self) -> None:
        """Make ``run_forever`` return (safe in a signal handler: it only sets a flag)."""
        self._stop.set()


class _Served(Protocol):
    @property
    def port(self) -> int: ...

    def run_forever(self) -> None: ...

    def request_stop(self) -> None: ...

    def close(self) -> None: ...


def serve_until_stopped(
    make_app: Callable[[], _Served], banner: Callable[[_Served], list[str]], prog: str
) -> None:
    """Build an app, print its banner, serve until Ctrl-C or SIGTERM, close it cleanly.

    The signal handlers are installed before ``make_app`` runs, so an app that opens a
    recording while it starts is closed properly even if stopped that early.

    Args:
        make_app: Builds the app (e.g. ``TeleopApp(...)``).
        banner: Lines to print once the app is built (``serve`` prints its address
            and token earlier, as soon as the page is served: :mod:`.starting`).
        prog: Prefix of the printed lines (``"mmteleop"``, ``"mmteleop replay"``).
    """
    with stop_on_signals():
        try:
            app = make_app()
        except KeyboardInterrupt:
            print(f"{prog}: stopped", flush=True)
            return
        except Exception:
            # The interrupt landed in a library that turns any exception into its own
            # (trimesh's cache catches BaseException and raises ValueError): still a stop.
            if not _STOP.is_set():
                raise
            print(f"{prog}: stopped", flush=True)
            return
        try:  # from here on a stop closes the app (and finalises its recording)
            _ON_STOP.append(app.request_stop)
            if _STOP.is_set():  # stopped while it started, the interrupt lost
                raise KeyboardInterrupt
            for line in banner(app):
                print(f"{prog}: {line}", flush=True)
            app.run_forever()
        except KeyboardInterrupt:
            logger.info("interrupted: shutting down")
        finally:
            app.close()
            print(f"{prog}: stopped", flush=True)
