"""The one API of a served control loop: :class:`LoopClient`.

Both loops implement it: :class:`~mmteleop.runtime.loop.ControlLoop` (a thread of this
process: a request is applied at once, under the inputs' short lock) and
:class:`~mmteleop.runtime.remote_loop.RemoteLoop` (a process of its own: a request is
posted to the shared mailbox and answered after the loop's next step). The page talks
to this protocol alone:

* **requests** are values (:mod:`~mmteleop.runtime.commands`): :meth:`LoopClient.submit`
  never blocks and returns a future of what was applied (or what was refused);
  :meth:`LoopClient.call` waits for it (scripts, tests, the bench; never a GUI handler);
* **reads** never reach the loop: :meth:`LoopClient.status` (one
  :class:`~mmteleop.runtime.commands.LoopStatus`), :attr:`LoopClient.latest`, the
  windowed :attr:`LoopClient.history` and the :attr:`LoopClient.ghosts`.

This module must not import viser.
"""

from __future__ import annotations

from concurrent.futures import Future
from concurrent.futures import TimeoutError as FutureTimeout
from typing import TYPE_CHECKING, Any, Protocol

from mmteleop.runtime.replies import LoopGone

if TYPE_CHECKING:
    from collections.abc import Sequence

    from mmteleop.io.recorded_robot import RecordedRobot
    from mmteleop.runtime.commands import LoopStatus, Request
    from mmteleop.runtime.ghosts import GhostStatus
    from mmteleop.runtime.history import HistorySnapshot
    from mmteleop.runtime.session import RecordingStatus
    from mmteleop.state import StepState

REQUEST_TIMEOUT = 10.0
"""Longest :meth:`LoopClient.call` waits for the loop's answer [s] (it comes after one
step; a recording's start opens a file)."""


class HistoryReader(Protocol):
    """The loop's windowed history, as a page reads it."""

    @property
    def capacity(self) -> int:
        """Samples kept."""
        ...

    def __len__(self) -> int: ...  # noqa: D105

    def snapshot(self) -> HistorySnapshot:
        """Copy of the window in time order."""
        ...


class GhostView(Protocol):
    """One ghost as a page reads it."""

    @property
    def name(self) -> str:
        """The controller's name."""
        ...

    @property
    def latest(self) -> StepState:
        """Its newest state."""
        ...


class GhostReader(Protocol):
    """The loop's ghosts, as a page reads them."""

    @property
    def ghosts(self) -> Sequence[GhostView]:
        """The ghosts now, in the order they were added."""
        ...

    def snapshots(self) -> list[tuple[str, StepState, HistorySnapshot]]:
        """``(name, latest state, history)`` of every ghost."""
        ...

    def status(self) -> GhostStatus:
        """Names, stride, rate and step times of the ghosts."""
        ...


class LoopClient(Protocol):
    """A served control loop, either kind (see the module doc).

    Attributes:
        rate: Control rate [Hz].
        dt: Control period [s].
    """

    rate: float
    dt: float

    @property
    def history(self) -> HistoryReader:
        """The windowed history."""
        ...

    @property
    def ghosts(self) -> GhostReader:
        """The ghosts."""
        ...

    def submit(self, request: Request) -> Future[Any]:
        """Hand ``request`` to the loop; never blocks: the future resolves with what
        was applied, or raises what was refused (or :class:`LoopGone`)."""
        ...

    def call(self, request: Request, timeout: float = REQUEST_TIMEOUT) -> Any:
        """:meth:`submit` and wait for the answer (never from a GUI handler)."""
        ...

    def status(self) -> LoopStatus:
        """What the loop published last (the thread loop: now)."""
        ...

    @property
    def robot(self) -> RecordedRobot:
        """The robot as the page draws it (built from the simulation's metadata)."""
        ...

    @property
    def latest(self) -> StepState:
        """The newest step's state (before the first: the robot at rest)."""
        ...

    @property
    def step_count(self) -> int:
        """Steps run so far."""
        ...

    @property
    def running(self) -> bool:
        """True while the loop steps (its thread or process alive)."""
        ...

    @property
    def last_error(self) -> str | None:
        """Why the loop stopped or does not respond, else the last step error."""
        ...

    @property
    def scheduling(self) -> str:
        """How the control thread is scheduled."""
        ...

    def start(self) -> None:
        """Start stepping (no-op if running)."""

    def stop(self, timeout: float = ...) -> RecordingStatus | None:
        """Stop, finalising any recording; returns its final status."""
        ...

    def wait_steps(self, n: int = 1, timeout: float = 5.0) -> bool:
        """Block until ``n`` more steps ran (False on timeout; not for GUI handlers)."""
        ...

    def yield_to_step(self, need: float = 0.0) -> float:
        """Let the control thread's next step go first if it is due soon."""
        ...


class Calls:
    """:meth:`LoopClient.call`, for both loops (each has its ``submit``)."""

    def submit(self, request: Request) -> Future[Any]:  # pragma: no cover - the loops'
        raise NotImplementedError

    def call(self, request: Request, timeout: float = REQUEST_TIMEOUT) -> Any:
        """:meth:`submit` ``request`` and wait for the answer: what was applied.

        Raises:
            Exception: what the loop's setter raised (ValueError: a refused value).
            LoopGone: the loop is gone, or did not answer within ``timeout`` [s].
        """
        fut = self.submit(request)
        try:
            return fut.result(timeout)
        except FutureTimeout:
            gone = getattr(self, "gone", None)
            raise LoopGone(gone or f"the control loop did not answer "
                           f"{type(request).__name__} within {timeout:g} s") from None
