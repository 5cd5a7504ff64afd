"""mmteleop_app.signals: a stop at any moment after the app exists closes it."""

from __future__ import annotations

import os
import signal
import threading
import time

import pytest

from mmteleop_app.signals import serve_until_stopped


class _App:
    port = 0

    def __init__(self) -> None:
        self.closed = 0
        self.served = False

    def run_forever(self) -> None:
        self.served = True
        raise KeyboardInterrupt  # Ctrl-C while serving

    def request_stop(self) -> None:
        self.stop_requested = True

    def close(self) -> None:
        self.closed += 1


def test_a_stop_while_serving_closes_the_app(capsys: pytest.CaptureFixture[str]) -> None:
    app = _App()
    serve_until_stopped(lambda: app, lambda a: ["serving"], "prog")
    assert app.served and app.closed == 1
    assert capsys.readouterr().out.splitlines() == ["prog: serving", "prog: stopped"]


def test_a_stop_while_the_banner_prints_still_closes_the_app() -> None:
    app = _App()

    def banner(a: object) -> list[str]:
        raise KeyboardInterrupt  # the signal lands between start-up and serving

    serve_until_stopped(lambda: app, banner, "prog")
    assert app.closed == 1 and not app.served


class _Stoppable(_App):
    """Serves until ``request_stop`` (at most 10 s: a lost stop fails, it does not hang)."""

    def run_forever(self) -> None:
        self.served = True
        deadline = time.monotonic() + 10.0
        while not getattr(self, "stop_requested", False) and time.monotonic() < deadline:
            time.sleep(0.01)


def test_a_sigterm_swallowed_during_start_up_still_stops() -> None:
    """A SIGTERM whose KeyboardInterrupt is lost while the app starts (raised inside a
    weakref callback, say, where Python prints and drops it) still stops: the handler
    also sets a flag that ``serve_until_stopped`` reads before serving."""
    app = _Stoppable()

    def make_app() -> _Stoppable:
        try:
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(1.0)  # the handler runs here, in the main thread
        except KeyboardInterrupt:
            pass  # lost, as in a weakref callback
        return app

    serve_until_stopped(make_app, lambda a: ["serving"], "prog")
    assert app.closed == 1 and not app.served


def test_a_sigterm_a_library_turns_into_its_own_error_during_start_up_still_stops(
        capsys: pytest.CaptureFixture[str]) -> None:
    """trimesh's cache catches BaseException and raises ValueError: a SIGTERM while the
    page's robot is built (seen in test_cli under load) is a stop, not a traceback; the
    same error without a stop still propagates."""

    def make_app() -> _Stoppable:
        try:
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(1.0)  # the handler raises KeyboardInterrupt here
        except BaseException:
            raise ValueError("unhashable `radius:<class 'float'>`") from None
        raise AssertionError("the signal did not come")

    serve_until_stopped(make_app, lambda a: ["serving"], "prog")
    assert capsys.readouterr().out.strip().endswith("prog: stopped")

    def broken() -> _Stoppable:
        raise ValueError("a real bug")

    with pytest.raises(ValueError, match="a real bug"):
        serve_until_stopped(broken, lambda a: ["serving"], "prog")


def test_a_sigterm_while_serving_makes_run_forever_return() -> None:
    app = _Stoppable()

    def banner(a: object) -> list[str]:
        threading.Timer(0.2, os.kill, (os.getpid(), signal.SIGTERM)).start()
        return ["serving"]

    started = time.monotonic()
    serve_until_stopped(lambda: app, banner, "prog")
    assert app.served and app.closed == 1 and getattr(app, "stop_requested", False)
    assert time.monotonic() - started < 9.0  # by the stop, not by the test's deadline
