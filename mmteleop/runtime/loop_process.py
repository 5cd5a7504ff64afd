"""The control loop (and its recorder) in a process of its own (issue 17).

:func:`loop_main` is the entry point of that process. It builds the loop from a
:class:`~mmteleop.runtime.loop_spec.LoopSpec`, attaches to the page's shared-memory
:class:`~mmteleop.runtime.exchange.Segment` and installs a :class:`LoopHost` as the
loop's :attr:`~mmteleop.runtime.loop.ControlLoop.on_tick`, which after every tick, on
the control thread:

1. checks that the page's process is still its parent; if not, the **dead-man** holds
   (:meth:`LoopHost.hold`): one more state with every velocity zero (η = 0) is
   recorded and published, the loop stops and the recording is finalised;
2. publishes the step just run into the state ring;
3. takes the mailbox's requests (:mod:`~mmteleop.runtime.commands`), in order, each
   once, applies them to the loop and answers each (:meth:`LoopHost.apply`); they take
   effect at the next step;
4. republishes the status (a :class:`~mmteleop.runtime.commands.LoopStatus`, and the
   ghosts) after requests and every
   :data:`STATUS_PERIOD` seconds.

Once built, before its first status, it sends the page what the page draws from
(:func:`robot_info`: the metadata a recording of it starts with, and its state at rest)
over a pipe, or the one line saying why it could not be built (issue 23: the page's
process builds no model of its own).

Nothing in the page's process can delay a step: they share no lock, no GIL and no
thread. The page's side is :class:`~mmteleop.runtime.remote_loop.RemoteLoop`.

SIGINT is ignored here (Ctrl-C reaches the page's process, which stops this one);
SIGTERM stops the loop cleanly, finalising the recording.
"""

from __future__ import annotations

import gc
import logging
import multiprocessing
import os
import signal
import sys
import threading
import time
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

from mmteleop.exceptions import MmteleopError, UsageError, one_line
from mmteleop.runtime.commands import LoopStatus, Request, StopLoop
from mmteleop.runtime.exchange import MALFORMED, Layout, Segment
from mmteleop.runtime.loop import initial_state
from mmteleop.runtime.wire import Malformed, decode, encode

if TYPE_CHECKING:
    from multiprocessing.connection import Connection
    from multiprocessing.process import BaseProcess

    from mmteleop.io.recorded_robot import RecordedRobot
    from mmteleop.runtime.loop import ControlLoop
    from mmteleop.runtime.loop_spec import LoopSpec
    from mmteleop.sim.command import Command
    from mmteleop.state import StepState

logger = logging.getLogger(__name__)

STATUS_PERIOD = 0.05
"""Longest time between two publications of the status (and the ghosts) [s]."""

SWITCH_INTERVAL = 2.5e-4
"""``sys.setswitchinterval`` in the loop's process [s] (Python's default: 5 ms). Its
threads are the control thread and the recorder's writer: when the control thread
wakes while the writer holds the GIL, it waits up to this long for its step."""


def robot_info(loop: ControlLoop) -> dict[str, Any]:
    """What the page draws its robot from, published once at start: ``metadata`` (the
    simulation's, as a recording of it starts with:
    :func:`~mmteleop.io.recorded_robot.published_robot` builds the robot from it) and
    ``initial``, the state shown before the first step."""
    return {"metadata": loop.sim.metadata(),
            "initial": initial_state(loop.sim, loop.inputs.command)}


def _build(spec: LoopSpec, ready: Connection | None) -> ControlLoop:
    """The loop, built; if it cannot be, the page is sent why (one line) and this
    process ends (exit code 1; the traceback only with ``-v``)."""
    try:
        return spec.build()
    except Exception as exc:
        line = one_line(exc) if isinstance(exc, MmteleopError) else (
            f"{type(exc).__name__}: {one_line(exc)}")
        logger.debug("building the control loop failed", exc_info=True)
        if ready is not None:
            ready.send_bytes(encode(("error", line)))
        raise SystemExit(1) from None


@dataclass(frozen=True)
class Published:
    """What the loop's process sends the page at start (:func:`robot_info`), as the page
    keeps it.

    Attributes:
        robot: The robot, built from the metadata by the builder replay uses
            (:func:`~mmteleop.io.recorded_robot.published_robot`).
        initial: The state before the first step (the robot at rest).
    """

    robot: RecordedRobot
    initial: StepState

    def at_rest(self, command: Command | None) -> StepState:
        """The state at rest with ``command``'s target and ε (None: as sent)."""
        if command is None:
            return self.initial
        return replace(self.initial, eps=float(command.eps),
                       p_world_target=command.p_world_target.copy(),
                       q_world_target=command.q_world_target.copy())


def spawn_loop(spec: LoopSpec, segment_name: str, layout: Layout
               ) -> tuple[BaseProcess, Connection]:
    """Start :func:`loop_main` in a new process (*spawn*: the page's process has
    threads, so no fork); returns it and the end of the pipe it sends the robot on."""
    ctx = multiprocessing.get_context("spawn")
    recv, send = ctx.Pipe(duplex=False)
    process = ctx.Process(target=loop_main, name="mmteleop-loop", daemon=True,
                          args=(spec, segment_name, layout, os.getpid(),
                                logging.getLogger().getEffectiveLevel(), send))
    process.start()
    send.close()
    return process, recv


def receive_robot(conn: Connection, process: BaseProcess, deadline: float) -> Published:
    """On the page's side: wait for the loop's process to send :func:`robot_info` and
    return it as :class:`Published` (``conn`` is closed).

    Raises:
        UsageError: the one line the loop's process sent instead, or it ended, sent
            something else or nothing before ``deadline`` (``time.monotonic``).
    """
    from mmteleop.io.recorded_robot import published_robot
    from mmteleop.state import StepState

    try:
        while not conn.poll(0.05):
            if not process.is_alive() and not conn.poll(0.05):
                process.join(1.0)
                raise UsageError(f"the control loop process did not start (exit code "
                                 f"{process.exitcode}); see the lines above")
            if time.monotonic() > deadline:
                raise UsageError("the control loop process did not start in time")
        kind, value = decode(conn.recv_bytes())
    except (EOFError, OSError, Malformed, TypeError, ValueError):
        raise UsageError("the control loop process sent no robot") from None
    finally:
        conn.close()
    if kind == "error":
        raise UsageError(str(value))
    if not (kind == "ready" and isinstance(value, dict) and isinstance(value.get("metadata"),
                                                                      dict)
            and isinstance(value.get("initial"), StepState)):
        raise UsageError("the control loop process sent a malformed robot")
    return Published(published_robot(value["metadata"]), value["initial"])


class LoopHost:
    """The loop's side of the exchange (see the module doc).

    Args:
        loop: The loop (not yet started).
        segment: The exchange, attached.
        parent_pid: Process id of the page's process (the dead-man watches it).
        stop: Set to end the process (by a request, SIGTERM or the dead-man).
    """

    def __init__(self, loop: ControlLoop, segment: Segment, parent_pid: int,
                 stop: threading.Event) -> None:
        self.loop, self.segment, self.parent_pid, self.stop = loop, segment, parent_pid, stop
        self.published = 0  # steps in the ring
        self.held: str | None = None
        self.stop_request: int | None = None  # the number of the stop request, if any
        self._last_status = -1.0
        self._had_ghosts = False
        loop.on_tick = self.on_tick

    def on_tick(self) -> None:
        """After each tick, on the control thread (see the module doc)."""
        loop = self.loop
        if self.held is not None:
            return
        if os.getppid() != self.parent_pid:
            self.hold("the page's process is gone")
            return
        if loop.step_count > self.published:
            start, end = loop.last_tick
            self.segment.stamps[self.published % self.segment.layout.ring_slots] = (
                int(start * 1e9), int(end * 1e9))
            self.segment.ring.write(self.published, loop.latest)
            self.published += 1
        requests = self.segment.mailbox.take()
        replies = [(k, self.apply(k, request)) for k, request in requests]
        now = time.monotonic()
        if requests or now - self._last_status >= STATUS_PERIOD:
            self.publish(now)
        for k, reply in replies:
            if reply is not None:
                self.segment.mailbox.reply(k, reply)

    def apply(self, k: int, request: Any) -> tuple[str, Any] | None:
        """Run request ``k`` (a :class:`~mmteleop.runtime.commands.Request`) on the
        loop: ``("ok", value)`` or ``("error", exception)``; None for
        :class:`~mmteleop.runtime.commands.StopLoop` (answered once stopped). A record
        that is not a request is not run: one rate-limited line, and an error answer."""
        if not isinstance(request, Request):
            why = request if isinstance(request, Malformed) else (
                f"not a request ({type(request).__name__})")
            MALFORMED.warn_line("request", "skipped malformed request %d of the "
                                "exchange: %s", k, why)
            return ("error", UsageError(f"the control loop could not read request {k}"))
        if isinstance(request, StopLoop):
            self.stop_request = k
            self.stop.set()
            return None
        try:
            return ("ok", request.apply(self.loop))
        except Exception as exc:
            return ("error", exc)

    def publish(self, now: float | None = None) -> None:
        """Rewrite the status blob (and the ghost blob while there are ghosts)."""
        self._last_status = time.monotonic() if now is None else now
        try:
            self.segment.status.write(LoopStatus.of(self.loop, published=self.published,
                                                    held=self.held))
            ghosts = self.loop.ghosts
            if ghosts.ghosts or self._had_ghosts:
                self._had_ghosts = bool(ghosts.ghosts)
                self.segment.ghosts.write((ghosts.status(), ghosts.snapshots()))
        except Exception:  # never let the exchange stop the loop
            logger.exception("publishing the loop's status failed")

    def hold(self, why: str) -> None:
        """Dead-man: record and publish one state at the current pose with every velocity
        zero (η = 0), then stop stepping; the process then finalises the recording."""
        loop = self.loop
        state = initial_state(loop.sim, loop.inputs.command)
        loop.session.write(state)
        self.segment.ring.write(self.published, state)
        self.published += 1
        self.held = why
        self.segment.held = self.published
        loop._stop.set()  # no further step
        self.stop.set()
        logger.warning("%s: holding (eta = 0) at t = %.3f s after %d steps; finalising "
                       "the recording", why, state.t, self.published)


def loop_main(spec: LoopSpec, segment_name: str, layout: Layout, parent_pid: int,
              log_level: int = logging.INFO, ready: Connection | None = None) -> None:
    """Entry point of the control-loop process (see the module doc); ``ready`` is the
    pipe the robot (:func:`robot_info`) or the error is sent on."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    if not logging.getLogger().handlers:  # the page's process's format (mmteleop.cli)
        logging.basicConfig(level=log_level, datefmt="%H:%M:%S", format=(
            "%(asctime)s %(levelname)s %(name)s: %(message)s" if log_level <= logging.INFO
            else "mmteleop: %(message)s"))
    segment = Segment(layout, segment_name)
    try:
        loop = _build(spec, ready)
        host = LoopHost(loop, segment, parent_pid, stop)
        # No GIL pauses: what was built is exempt from the cyclic collector (a full
        # collection of the models held the GIL for tens of ms), and a short switch
        # interval bounds the control thread's wait for the recorder's writer.
        gc.collect()
        gc.freeze()
        sys.setswitchinterval(min(sys.getswitchinterval(), SWITCH_INTERVAL))
        segment.loop_pid = os.getpid()
        if ready is not None:
            ready.send_bytes(encode(("ready", robot_info(loop))))
            ready.close()
        host.publish()  # the page waits for this first status
        loop.start()
        while not stop.wait(0.1):
            # (the page's process gone: the control thread holds at its next tick)
            if segment.stop_requested or not loop.running:
                break
        loop._stop.set()
        final = loop.stop()
        host.publish()
        if host.stop_request is not None:
            segment.mailbox.reply(host.stop_request, ("ok", final))
        if host.held is None and os.getppid() != parent_pid:  # gone between two ticks
            logger.warning("the page's process is gone: the loop stopped")
        if final is not None:
            logger.info("recording finalised: %s (%d steps)", final.path, final.n_written)
    finally:
        segment.close()
