"""The page's side of a control loop that runs in a process of its own (issue 17).

:class:`RemoteLoop` has the methods and properties of
:class:`~mmteleop.runtime.loop.ControlLoop` that the page and the bench use, so the app
takes either. It starts :func:`~mmteleop.runtime.loop_process.loop_main` in a new
process and talks to it only through the shared-memory
:class:`~mmteleop.runtime.exchange.Segment`:

* reads (``latest``, ``history``, :meth:`~RemoteLoop.status`) copy from the state ring
  and the status blob (a :class:`~mmteleop.runtime.commands.LoopStatus`): no call
  reaches the loop;
* :meth:`RemoteLoop.submit` posts a request (:mod:`~mmteleop.runtime.commands`) to the
  mailbox and returns a future at once, which a
  :class:`~mmteleop.runtime.replies.ReplyWatcher` resolves with the answer; it comes
  after the loop's next step (what was applied, or what the loop's own setter raised;
  the status read after it already shows it). The page's event loop uses only this
  (issue 23); :meth:`~mmteleop.runtime.client.Calls.call` waits for it (scripts, tests,
  the bench).

The status blob is rewritten at least every
:data:`~mmteleop.runtime.loop_process.STATUS_PERIOD` seconds: when it has
not changed for :data:`STALL_SECONDS`, the loop is *not responding* (stopped, stuck),
and :attr:`last_error` says so to every viewer.

The page's process builds no model of its own, so it loads neither Pinocchio nor the
kernels (issue 23): it checks the description (:meth:`~mmteleop.runtime.loop_spec.
LoopSpec.describe`); the loop's process sends :attr:`robot` (its metadata, drawn by the
builder replay uses) and the state at rest, or the one line why it could not start.

If the loop's process ends without being asked to (killed, crashed), :attr:`gone` says
so at once (a thread waits on the process), :attr:`last_error` carries it to the page's
status line, and every request raises :class:`LoopGone`; the recording written so far
stays readable (``mmteleop export F --csv`` recovers a file without its footer).
"""

from __future__ import annotations

import logging
import math
import multiprocessing
import multiprocessing.connection
import os
import signal
import threading
import time
from concurrent.futures import Future
from dataclasses import replace
from typing import TYPE_CHECKING, Any

import numpy as np

from mmteleop.exceptions import UsageError
from mmteleop.runtime.client import Calls
from mmteleop.runtime.commands import LoopStatus, Request, StartRecording, StopLoop
from mmteleop.runtime.exchange import Layout, Segment, check_room, sweep_stale
from mmteleop.runtime.ghosts import GhostStatus
from mmteleop.runtime.loop_process import Published, receive_robot, spawn_loop
from mmteleop.runtime.ratelog import RateLimitedLog
from mmteleop.runtime.replies import LoopGone, ReplyWatcher, failed
from mmteleop.runtime.state_ring import history_from_rows, ring_slots_for

if TYPE_CHECKING:
    from mmteleop.io.recorded_robot import RecordedRobot
    from mmteleop.runtime.history import HistorySnapshot
    from mmteleop.runtime.loop_spec import LoopSpec
    from mmteleop.runtime.session import RecordingStatus
    from mmteleop.state import StepState

logger = logging.getLogger(__name__)

START_TIMEOUT = 120.0
"""Longest wait for the loop's process to start (imports, a first compile) [s]."""
STALL_SECONDS = 1.0
"""The status unchanged for this long (20 of its periods): the loop is not responding."""
_MALFORMED = RateLimitedLog(logger)
__all__ = ["LoopGone", "RemoteLoop"]


class RingHistory:
    """The loop's windowed history, read from the state ring: the same samples as
    :class:`~mmteleop.runtime.history.History` in the loop (every ``decimation``-th
    step since the last reset, the newest ``capacity`` of them)."""

    def __init__(self, loop: RemoteLoop) -> None:
        self._loop = loop

    @property
    def capacity(self) -> int:
        """Samples kept."""
        return self._loop.status().history_capacity

    def _steps(self) -> np.ndarray:
        status = self._loop.status()
        dec, cap = status.decimation, status.history_capacity
        count = self._loop.step_count
        first = max(status.history_from, count - cap * dec, 0)
        start = math.ceil(first / dec) * dec
        return np.arange(start, count, dec, dtype=np.int64)[-cap:]

    def __len__(self) -> int:
        return int(self._steps().shape[0])

    def snapshot(self) -> HistorySnapshot:
        """Copy of the window in time order (steps being rewritten are left out)."""
        segment = self._loop.segment
        n_joints = self._loop.layout.n_joints
        if segment is None:  # stopped
            return history_from_rows(np.zeros((0, self._loop.layout.width)), n_joints)
        rows, ok = segment.ring.read_many(self._steps())
        return history_from_rows(rows[ok], n_joints)


class GhostView:
    """One ghost as the page sees it: its name and latest state."""

    def __init__(self, name: str, latest: StepState) -> None:
        self.name, self.latest = name, latest


class RemoteGhosts:
    """The ghosts of the loop's process (:class:`~mmteleop.runtime.ghosts.GhostSet`'s
    reads), from the ghost blob."""

    def __init__(self, loop: RemoteLoop) -> None:
        self._loop = loop

    def _read(self) -> tuple[GhostStatus, list[tuple[str, StepState, HistorySnapshot]]]:
        segment = self._loop.segment
        value = segment.ghosts.read() if segment is not None else None
        if not (isinstance(value, tuple) and len(value) == 2
                and isinstance(value[0], GhostStatus) and isinstance(value[1], list)):
            return GhostStatus((), 1, self._loop.rate, ()), []
        return value

    @property
    def ghosts(self) -> list[GhostView]:
        """The ghosts now, in the order they were added."""
        return [GhostView(name, latest) for name, latest, _ in self._read()[1]]

    def snapshots(self) -> list[tuple[str, StepState, HistorySnapshot]]:
        """``(name, latest state, history)`` of every ghost."""
        return self._read()[1]

    def status(self) -> GhostStatus:
        """Names, stride, rate and step times of the ghosts."""
        return self._read()[0]


class RemoteLoop(Calls):
    """A :class:`~mmteleop.runtime.loop.ControlLoop` in its own process (module doc).

    Args:
        spec: What the loop is built from (in its process).
        history_seconds: Length of the windowed history [s] (sizes the ring).
        layout: The exchange's sizes (default: from ``spec``).
    """

    def __init__(self, spec: LoopSpec, *, history_seconds: float = 20.0,
                 layout: Layout | None = None) -> None:
        self.spec = spec
        desc = spec.describe()  # quick: what is wrong is told before the loop's process
        self.layout = layout or Layout(n_joints=len(desc.joints),
                                       ring_slots=ring_slots_for(spec.rate, history_seconds))
        check_room(self.layout.nbytes)
        self.published: Published | None = None  # sent at start: the robot, at rest
        self.rate, self.dt = float(spec.rate), 1.0 / float(spec.rate)
        self.realtime = bool(spec.realtime)
        self.segment: Segment | None = None
        self.process: multiprocessing.process.BaseProcess | None = None
        self.history = RingHistory(self)
        self.ghosts = RemoteGhosts(self)
        self.gone: str | None = None
        """Why the loop's process ended without being asked to (None while it runs or
        after :meth:`stop`)."""
        self._stopping = False
        self._final: LoopStatus | None = None
        self._latest: tuple[int, StepState] | None = None
        self._replies: ReplyWatcher | None = None
        self._good: LoopStatus | None = None  # the last well-formed status
        self._seen = (0, time.monotonic())  # status version, when it was first seen

    # ---------------------------------------------------------------- lifecycle

    def start(self, timeout: float = START_TIMEOUT) -> None:
        """Start the loop's process and wait for its first status (no-op if running).

        Raises:
            UsageError: the process ended or did not start within ``timeout`` [s].
        """
        if self.process is not None:
            return
        if stale := sweep_stale():
            logger.info("removed %d shared-memory segment(s) left by killed runs: %s",
                        len(stale), ", ".join(stale))
        segment = Segment(self.layout)
        process, recv = spawn_loop(self.spec, segment.name, self.layout)
        self.segment, self.process = segment, process
        deadline = time.monotonic() + timeout
        try:
            self.published = receive_robot(recv, process, deadline)
            while self._read_status() is None:  # its first (well-formed) status
                if not process.is_alive() or time.monotonic() > deadline:
                    raise UsageError(f"the control loop process did not start (exit code "
                                     f"{process.exitcode}); see the lines above")
                time.sleep(0.01)
        except BaseException:
            process.kill()
            process.join(5.0)
            self.segment, self.process = None, None
            segment.close()
            raise
        # Both processes have it mapped: the name can go, so the memory is freed with the
        # last of them however they end, a kill of the whole group included (issue 26, H2).
        segment.unlink_name()
        self._replies = ReplyWatcher(segment.mailbox, lambda: self.gone)
        threading.Thread(target=self._watch, name="mmteleop-loop-watch", daemon=True).start()
        logger.info("control loop in process %d", process.pid)

    @property
    def robot(self) -> RecordedRobot:
        """The robot as the page draws it (:attr:`published`)."""
        return self._published().robot

    def _published(self) -> Published:
        if self.published is None:
            raise UsageError("the control loop process is not started")
        return self.published

    def _watch(self) -> None:
        process = self.process
        if process is None:  # pragma: no cover - stopped at once
            return
        multiprocessing.connection.wait([process.sentinel])
        if self._stopping:
            return
        process.join(1.0)  # its exit code (the sentinel may close a moment before)
        status = self._read_status()
        rec = status.recording_status if status is not None else None
        where = (f"; the recording so far is in {rec.path} (read it with mmteleop "
                 f"export)" if rec is not None and rec.active else "")
        self.gone = (f"the control loop process ended (exit code {process.exitcode})"
                     f"{where}")
        logger.error("%s", self.gone)

    def stop(self, timeout: float = 10.0) -> RecordingStatus | None:
        """Stop the loop's process (it finalises any recording) and release the exchange.

        Returns:
            The final status of the recording that was active, if any.
        """
        process, segment = self.process, self.segment
        if process is None or segment is None:
            return None
        self._stopping = True
        final: RecordingStatus | None = None
        if self._replies is not None:
            self._replies.close()
            self._replies = None
        if process.is_alive():
            segment.request_stop()
            if process.pid is not None:  # a stopped loop (SIGSTOP) finalises too
                try:
                    os.kill(process.pid, signal.SIGCONT)
                except OSError:  # pragma: no cover - it just ended
                    pass
            try:
                k = segment.mailbox.post(StopLoop(), timeout=1.0)
                kind, value = segment.mailbox.wait_reply(k, timeout, alive=process.is_alive)
                final = value if kind == "ok" else None
            except (TimeoutError, UsageError):
                logger.error("the control loop process did not answer the stop request")
        process.join(timeout)
        if process.is_alive():  # pragma: no cover - a hung loop
            logger.error("the control loop process did not stop: terminating it")
            process.terminate()
            process.join(timeout)
        self._final = self._read_status()
        self.segment, self.process = None, None
        self._latest = None
        segment.close()
        return final

    @property
    def running(self) -> bool:
        """True while the loop's process is alive."""
        return self.process is not None and self.process.is_alive()

    def __enter__(self) -> RemoteLoop:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def yield_to_step(self, need: float = 0.0) -> float:
        """No-op: the loop runs in another process, so the page never delays it."""
        return 0.0

    def step_once(self) -> StepState:
        """Not available: the loop's process steps on its own clock.

        Raises:
            RuntimeError: always.
        """
        raise RuntimeError("step_once() on a loop that runs in its own process")

    # ---------------------------------------------------------------- exchange

    def _read_status(self) -> LoopStatus | None:
        segment = self.segment
        if segment is None:
            return self._final
        value = segment.status.read()
        if isinstance(value, LoopStatus):
            self._good = value
        elif value is not None and value is not self._good:
            _MALFORMED.warn_line("status", "skipped a status of the exchange that is not "
                                 "a LoopStatus (%s)", type(value).__name__)
        return self._good

    def status(self) -> LoopStatus:
        """What the loop's process published last (after every request and at least
        every :data:`~mmteleop.runtime.loop_process.STATUS_PERIOD`; after :meth:`stop`,
        its last).

        Raises:
            UsageError: the loop's process is not started.
        """
        status = self._read_status()
        if status is None:
            raise UsageError("the control loop process is not started")
        return status

    def not_responding(self) -> float | None:
        """Seconds since the loop last rewrote its status, once that is longer than
        :data:`STALL_SECONDS` while its process lives (stopped, stuck); else None."""
        segment = self.segment
        if segment is None or self.gone is not None:
            return None
        version, now = segment.status.version, time.monotonic()
        if version != self._seen[0]:
            self._seen = (version, now)
            return None
        quiet = now - self._seen[1]
        return quiet if quiet > STALL_SECONDS else None

    def _alive(self) -> bool:
        return self.running

    def submit(self, request: Request) -> Future[Any]:
        """Post ``request`` to the loop's process and return at once: the future
        resolves with what it applied or raised, after its next step. Never blocks; a
        full mailbox or a loop that is gone fail the future."""
        if self.gone is not None:
            return failed(LoopGone(self.gone))
        replies = self._replies
        if replies is None or self.segment is None or self.process is None:
            return failed(LoopGone("the control loop process is not running"))
        if not isinstance(request, Request) or isinstance(request, StopLoop):
            return failed(TypeError(f"not a request of the control loop: {request!r:.60}"))
        if isinstance(request, StartRecording):  # the recording says where its loop ran
            request = replace(request, metadata={**dict(request.metadata or {}),
                                                 "loop_process": True})
        return replies.submit(request)

    # ---------------------------------------------------------------- outputs

    def tick_stamps(self, first: int, last: int) -> tuple[np.ndarray, np.ndarray]:
        """Start and end [ns, ``time.perf_counter_ns``'s clock] of the ticks of steps
        ``first .. last - 1`` still in the ring (for the bench's period errors)."""
        segment = self.segment
        if segment is None:
            return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
        slots = segment.layout.ring_slots
        idx = np.arange(max(first, last - slots + 1), last) % slots
        rows = segment.stamps[idx]
        return rows[:, 0].copy(), rows[:, 1].copy()

    @property
    def step_count(self) -> int:
        """Steps published by the loop so far."""
        segment = self.segment
        if segment is None:
            return self._final.published if self._final is not None else 0
        return segment.ring.count

    @property
    def latest(self) -> StepState:
        """The newest step's state (before the first: the robot at rest)."""
        segment = self.segment
        if segment is None:
            if self._latest is not None:  # pragma: no cover - stopped
                return self._latest[1]
            return self._published().at_rest(self._command())
        n = segment.ring.count
        cached = self._latest
        if cached is not None and cached[0] == n:
            return cached[1]
        for k in (n - 1, n - 2):
            state = segment.ring.read(k)
            if state is not None:
                self._latest = (n, state)
                return state
        return self._published().at_rest(self._command())

    def _command(self) -> Any:
        status = self._read_status()
        return None if status is None else status.command

    def wait_steps(self, n: int = 1, timeout: float = 5.0) -> bool:
        """Block until ``n`` more steps are published. Returns False on timeout."""
        target = self.step_count + n
        deadline = time.monotonic() + timeout
        while self.step_count < target:
            if time.monotonic() > deadline or not self.running:
                return self.step_count >= target
            time.sleep(0.0005)
        return True

    @property
    def last_error(self) -> str | None:
        """Why the loop's process ended, else that it is not responding, else the last
        step error, if any."""
        if self.gone is not None:
            return self.gone
        quiet = self.not_responding()
        if quiet is not None:
            return f"control loop not responding (no news for {quiet:.0f} s)"
        status = self._read_status()
        return None if status is None else status.last_error

    @property
    def scheduling(self) -> str:
        """How the loop's thread is scheduled, and in which process."""
        status = self._read_status()
        if status is None:
            return "not started"
        return f"{status.scheduling}, process {status.pid}"
