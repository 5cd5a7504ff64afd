"""The page served at once, while the controller is made ready (issue 25, item 8).

``serve`` binds its port and prints the address first; then the kernel is compiled
into numba's cache if it is cold (in a process of its own,
:class:`~mmteleop.runtime.warmup.KernelWarmup`), and only then is the loop built and
started (:class:`~mmteleop_app.teleop.TeleopApp`, on the same server). Meanwhile every
browser sees :class:`StartingPage`: what is going on with the elapsed time, and the
operator's button disabled with the reason; the terminal says the same, with a line of
progress every :data:`PROGRESS_PERIOD` seconds. When the loop runs, the live page
replaces it in every connected browser (no reload). A failure is one line on the page
and on the terminal; a stop (Ctrl-C, SIGTERM) ends the compile at once.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import TypeVar

import viser

from mmteleop.exceptions import MmteleopError, UsageError
from mmteleop.runtime.warmup import KernelWarmup

from .signals import stops_polled

COMPILING = "compiling the controller (first start only) …"
"""What the page and the terminal say while the kernel compiles (a cold cache)."""
LOADING = "loading the controller …"
"""What the page says while the loop starts (the kernel loaded from the cache)."""
READY = "ready: the page shows the live robot"
"""What the terminal says when the loop runs."""
PROGRESS_PERIOD = 10.0
"""Seconds between two lines of progress on the terminal during a compile."""
POLL_PERIOD = 0.1
"""Seconds between two looks at the compile and at a stop [s]."""


class StartingPage:
    """What every browser sees until the live page replaces it (module doc).

    Args:
        server: The page's server (serving already).
        what: :data:`COMPILING` or :data:`LOADING`.
    """

    def __init__(self, server: viser.ViserServer, what: str) -> None:
        self.what = what
        gui = server.gui
        self.md = gui.add_markdown(self._text(0.0), order=0)
        self.button = gui.add_button(
            "Take control", icon=viser.Icon.HAND_STOP, color="green", disabled=True,
            hint=f"Not yet: {what} The controls come when the robot is live.", order=1)

    def _text(self, elapsed: float) -> str:
        return (f"**mmteleop** — {self.what} ({elapsed:.0f} s)\n\nThe robot and its "
                f"controls appear here when the controller is ready; no need to reload.")

    def show(self, what: str, elapsed: float) -> None:
        """Say ``what`` is going on, ``elapsed`` [s] since the start."""
        self.what = what
        self.md.content = self._text(elapsed)

    def fail(self, message: str) -> None:
        """Say why the page will not go live (one line)."""
        self.md.content = f"**mmteleop** — error: {message}"
        self.button.hint = f"Not available: {message}"

    def remove(self) -> None:
        """Leave the page to the live one."""
        self.md.remove()
        self.button.remove()


def make_ready(server: viser.ViserServer, prog: str = "mmteleop",
               warmup: KernelWarmup | None = None) -> StartingPage:
    """Show :class:`StartingPage` on ``server`` and compile the kernel if its cache is
    cold, saying so on the page and the terminal; returns once it is ready to load
    (the page then says :data:`LOADING` until the caller removes it).

    Args:
        server: The page's server, serving already.
        prog: Prefix of the printed lines.
        warmup: The compile, started (default: :class:`KernelWarmup`'s).

    Raises:
        UsageError: the compile failed (one line, on the page too).
        KeyboardInterrupt: stopped (the compile ended first).
    """
    with stops_polled() as stopped:
        warmup = warmup or KernelWarmup()
        try:
            page = StartingPage(server, COMPILING if warmup.cold else LOADING)
            told = False  # (whether it compiles: known at once, or once the child says)
            next_line, shown = PROGRESS_PERIOD, 0
            while True:
                if warmup.cold and not told:
                    told = True
                    print(f"{prog}: {COMPILING} (some 30 s; the page says so meanwhile)",
                          flush=True)
                if stopped() or warmup.wait(POLL_PERIOD):
                    break
                if not warmup.cold:
                    continue
                if int(warmup.elapsed) != shown:  # the page's count, once a second
                    shown = int(warmup.elapsed)
                    page.show(COMPILING, warmup.elapsed)
                if warmup.elapsed >= next_line:
                    print(f"{prog}: still {COMPILING.rstrip(' …')} "
                          f"({warmup.elapsed:.0f} s)", flush=True)
                    next_line += PROGRESS_PERIOD
        finally:
            warmup.stop()
        if stopped():
            raise KeyboardInterrupt
    if warmup.error is not None:
        message = f"the controller did not compile: {warmup.error}"
        page.fail(message)
        raise UsageError(message)
    if warmup.cold:
        print(f"{prog}: compiled the controller in {warmup.elapsed:.1f} s (cached for "
              f"later starts)", flush=True)
    page.show(LOADING, warmup.elapsed)
    return page


App = TypeVar("App")


def go_live(server: viser.ViserServer, host: str, first_lines: Sequence[str],
            build: Callable[[], App], prog: str = "mmteleop", scheme: str = "http") -> App:
    """Print the page's address (after ``first_lines``), make the kernel ready
    (:func:`make_ready`), then ``build()`` the live app on ``server``, which replaces the
    starting page. On a failure the page and the terminal say why and ``server`` stops.

    Args:
        server: The page's server, serving already.
        host: The address to print.
        first_lines: Lines printed before the address (the operator token).
        build: Builds the live app on ``server`` (its loop started).
        prog: Prefix of the printed lines.
        scheme: ``"http"``, or ``"https"`` (``serve --tls-cert``).
    """
    url = f"{scheme}://{host}:{server.get_port()}"
    for line in [*first_lines, f"open {url}  (Ctrl-C or SIGTERM to stop; a phone: "
                 f"{url}/?phone=1)"]:
        print(f"{prog}: {line}", flush=True)
    try:
        starting = make_ready(server, prog)
        try:
            app = build()
        except MmteleopError as exc:
            starting.fail(str(exc))
            raise
    except BaseException:
        server.stop()
        raise
    starting.remove()
    return app
