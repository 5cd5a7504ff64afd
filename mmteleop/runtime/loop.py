"""The real-time control loop: steps the simulation on its own thread at a fixed rate.

The browser (or any other thread) only ever swaps small command values under a short
lock (:class:`~mmteleop.runtime.inputs.Inputs`); the control thread takes the latest
values at the start of each step, so the loop never waits for the GUI. Results are
published as the latest :class:`~mmteleop.state.StepState`, a windowed
:class:`~mmteleop.runtime.history.History` for plots and trails, timing statistics
(:class:`~mmteleop.runtime.stats.LoopStats`) and, while one is in progress, a recording
(:class:`~mmteleop.runtime.session.RecordingSession`).

This module must not import viser: the GUI lives in ``app/``.
"""

from __future__ import annotations

import functools
import logging
import math
import threading
import time
from concurrent.futures import Future
from typing import TYPE_CHECKING

import numpy as np

from mmteleop.runtime.client import Calls
from mmteleop.runtime.commands import LoopStatus, Request
from mmteleop.runtime.ghosts import GhostSet
from mmteleop.runtime.history import History
from mmteleop.runtime.inputs import InputLimits, Inputs, finite_float
from mmteleop.runtime.realtime import REALTIME_PRIORITY, apply_realtime
from mmteleop.runtime.session import RecordingSession, default_recorder_factory
from mmteleop.runtime.stats import TimingStats
from mmteleop.state import StepState

if TYPE_CHECKING:
    from collections.abc import Callable
    from typing import Any

    from mmteleop.io.recorded_robot import RecordedRobot
    from mmteleop.runtime.realtime import IdleLatencyRequest
    from mmteleop.runtime.session import RecorderFactory, RecordingStatus
    from mmteleop.runtime.stats import LoopStats
    from mmteleop.sim.simulation import Command, Simulation

logger = logging.getLogger(__name__)

SPIN_WINDOW = 0.0003
"""The last part of each period [s] is waited for by spinning instead of sleeping."""
MAX_RATE = 2000.0
"""Highest accepted control rate [Hz]."""
_WAKE_MARGIN = 5e-5
"""How early the control thread may wake before ``SPIN_WINDOW`` [s] (timer jitter)."""
MAX_BUSY = 0.05
"""A real-time control thread that has not slept for this long [s] (steps longer than
the period) sleeps one period, so that it cannot starve its CPU."""


def initial_state(sim: Simulation, cmd: Command) -> StepState:
    """The state shown before the first step: ``sim``'s pose at rest, ``cmd``'s target."""
    p, q = sim.ee_pose()
    base, joints = sim.base_and_joints()
    return StepState(
        t=sim.t, eps=float(cmd.eps), p_world_target=cmd.p_world_target.copy(),
        q_world_target=cmd.q_world_target.copy(), p_world_ee=p, q_world_ee=q,
        base=base, q=joints, dq=np.zeros(len(joints)),
    )


class ControlLoop(Calls):
    """Runs :meth:`Simulation.step` on a dedicated thread at a fixed rate.

    Scheduling uses absolute deadlines on :func:`time.perf_counter`: each period the
    thread sleeps until ``SPIN_WINDOW`` before the deadline, then spins. A step that
    starts more than a quarter period late counts as *late*; when the loop falls a
    whole period behind, the missed deadlines are *dropped* (not caught up in a burst)
    and simulated time advances by one fixed ``dt`` per step actually run.

    It is a :class:`~mmteleop.runtime.client.LoopClient`: requests
    (:mod:`~mmteleop.runtime.commands`) go to :meth:`submit` (or :meth:`call`) and are
    applied at once, in the calling thread, to :attr:`inputs`
    (:class:`~mmteleop.runtime.inputs.Inputs`: thread-safe and validating; nothing they
    accept can raise in the control thread) or to :attr:`session`
    (:class:`.session.RecordingSession`); :meth:`status` reads them back.

    Args:
        sim: The simulation; defaults to the embedded robot at home.
        rate: Control rate [Hz], up to :data:`MAX_RATE`.
        history_seconds: Length of the windowed history [s].
        history_rate: Sampling rate of the history (decimated from ``rate``) [Hz].
        stats_window: Window of the timing statistics [s].
        stats_log_period: Period of the statistics log line [s].
        limits: Input ranges.
        recorder_factory: Builds a recorder for :meth:`start_recording`; defaults to
            :func:`mmteleop.io.open_recorder` with its writer paced by
            :meth:`yield_to_step` (it encodes and writes between steps).
        eps: Initial weighting variable.
        realtime: Ask for ``SCHED_FIFO`` for the control thread (:mod:`.realtime`; where
            refused, a log line says so). A real-time thread whose steps overrun still
            sleeps one period every :data:`MAX_BUSY` seconds.
        realtime_priority: Its ``SCHED_FIFO`` priority.
        keep_cpus_awake: With ``realtime``, CPUs kept out of deep idle states (PM QoS).
    """

    def __init__(
        self,
        sim: Simulation | None = None,
        *,
        rate: float = 200.0,
        history_seconds: float = 20.0,
        history_rate: float = 25.0,
        stats_window: float = 5.0,
        stats_log_period: float = 60.0,
        limits: InputLimits | None = None,
        recorder_factory: RecorderFactory | None = None,
        eps: float = 0.0,
        realtime: bool = False,
        realtime_priority: int = REALTIME_PRIORITY,
        keep_cpus_awake: bool = False,
    ) -> None:
        rate = finite_float(rate, "rate")
        if not 1.0 <= rate <= MAX_RATE:
            raise ValueError(f"rate must be in [1, {MAX_RATE:g}] Hz, got {rate}")
        if sim is None:
            from mmteleop.sim.simulation import Simulation

            sim = Simulation()
        self.sim = sim
        self.rate = rate
        self.dt = 1.0 / rate
        self.limits = limits or InputLimits()
        self.inputs = Inputs(sim, self.limits, eps, self._apply_if_idle,
                             lambda: self._latest.p_world_ee)  # (the leash's origin)
        # The default recorder's writer thread keeps clear of the control steps; the
        # Foxglove channels' robot (its frames, joints and scenes) is built once per loop.
        if recorder_factory is None:
            from mmteleop.io.foxglove_robot import foxglove_robot

            recorder_factory = functools.partial(
                default_recorder_factory, pace=self.yield_to_step, robot=foxglove_robot(sim))
        self.session = RecordingSession(recorder_factory)
        self._timing = TimingStats(rate, stats_window)
        self._stats_log_period = float(stats_log_period)

        self._decimation = max(1, round(rate / max(history_rate, 1e-6)))
        self.history_rate = rate / self._decimation
        self.history = History(max(2, math.ceil(history_seconds * self.history_rate)),
                               sim.n_joints)
        self.ghosts = GhostSet(self.dt, self.history_rate, self.history.capacity)

        self._latest: StepState = initial_state(self.sim, self.inputs.command)
        self._step_count = 0
        self.history_from = 0  # the step count at the last reset (the history's start)
        self.recording_from = 0  # the step count when the last recording started
        self._step_cond = threading.Condition()
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._last_error: str | None = None
        self._error_count = 0
        self.realtime = bool(realtime)
        self.realtime_priority = int(realtime_priority)
        self.keep_cpus_awake = bool(keep_cpus_awake)
        self._scheduling = "not started"
        self._next_deadline = 0.0  # perf_counter time of the next step (control thread)
        self._step_estimate = 1e-4  # a running mean of the step duration [s]
        self.last_tick = (0.0, 0.0)  # perf_counter [s] at the last tick's start and end
        # after each tick (paused ones too), outside its timing: runtime.loop_process
        self.on_tick: Callable[[], None] | None = None

    # ---------------------------------------------------------------- lifecycle

    def start(self) -> None:
        """Start the control thread (no-op if running)."""
        if self._thread is not None and self._thread.is_alive():
            return
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="mmteleop-control", daemon=True)
        self._thread.start()

    def stop(self, timeout: float = 5.0) -> RecordingStatus | None:
        """Stop the thread, join it and finalise any recording.

        Returns:
            The final status of the recording that was active, if any.
        """
        self._stop.set()
        thread = self._thread
        if thread is not None:
            thread.join(timeout)
            if thread.is_alive():  # pragma: no cover - a hung step
                logger.error("control thread did not stop within %.1f s", timeout)
        self._thread = None
        return self.session.stop()

    @property
    def running(self) -> bool:
        """True while the control thread is alive."""
        return self._thread is not None and self._thread.is_alive()

    @property
    def scheduling(self) -> str:
        """How the control thread is scheduled: ``"SCHED_FIFO 10"``, ``"normal"``, or
        ``"normal (real-time refused: why)"`` when real-time was asked for and refused;
        with ``", CPUs kept awake"`` when the idle-latency request of real-time mode is
        in force (see :func:`~mmteleop.runtime.realtime.apply_realtime`)."""
        return self._scheduling

    def __enter__(self) -> ControlLoop:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def yield_to_step(self, need: float = 0.0) -> float:
        """Let the control thread's next step go first if it is due soon.

        For other threads (the display) just before a piece of work that holds the GIL
        for about ``need`` seconds: if the control thread would wake up
        (``SPIN_WINDOW`` before its next deadline) before that work is done, this sleeps
        until that step should be over. A thread that sleeps holds no GIL, so the
        control thread finds it free instead of waiting for the holder to let go (the
        switch interval, or longer while other threads keep passing the GIL around).

        Returns:
            The time slept [s] (0 when the loop is not running or no step is near).
        """
        if self._thread is None:
            return 0.0
        now = time.perf_counter()
        deadline = self._next_deadline
        wake = deadline - SPIN_WINDOW - _WAKE_MARGIN
        done = deadline + min(0.5 * self.dt, 3.0 * self._step_estimate + _WAKE_MARGIN)
        if now + need < wake or now >= done:
            return 0.0
        time.sleep(done - now)
        return done - now

    # ---------------------------------------------------------------- requests, status

    def submit(self, request: Request) -> Future[Any]:
        """Apply ``request`` now (the setters take a short lock) and return its future,
        already resolved with what was applied, or with what was refused."""
        fut: Future[Any] = Future()
        try:
            if not isinstance(request, Request):
                raise TypeError(f"not a request of the control loop: {request!r:.60}")
            fut.set_result(request.apply(self))
        except Exception as exc:
            fut.set_exception(exc)
        return fut

    def status(self) -> LoopStatus:
        """The loop's inputs, recording and settings now (one value)."""
        return LoopStatus.of(self)

    @functools.cached_property
    def robot(self) -> RecordedRobot:
        """The robot as the page draws it: from the simulation's metadata, through the
        builder replay uses (:func:`~mmteleop.io.recorded_robot.published_robot`), as a
        loop in its own process publishes it."""
        from mmteleop.io.recorded_robot import published_robot

        return published_robot(self.sim.metadata())

    @property
    def decimation(self) -> int:
        """Steps per history sample."""
        return self._decimation

    # ---------------------------------------------------------------- outputs

    @property
    def latest(self) -> StepState:
        """The most recent step state."""
        return self._latest

    @property
    def step_count(self) -> int:
        """Number of simulation steps run (paused ticks excluded)."""
        return self._step_count

    @property
    def last_error(self) -> str | None:
        """The last exception raised by a simulation step, if any."""
        return self._last_error

    def wait_steps(self, n: int = 1, timeout: float = 5.0) -> bool:
        """Block until ``n`` more simulation steps ran. Returns False on timeout."""
        with self._step_cond:
            target = self._step_count + n
            return self._step_cond.wait_for(lambda: self._step_count >= target, timeout)

    def stats(self) -> LoopStats:
        """Timing statistics over the last ``stats_window`` seconds."""
        return self._timing.snapshot()

    # ---------------------------------------------------------------- control thread

    def step_once(self) -> StepState:
        """Run one tick synchronously (only when the thread is not running; for tests).

        Raises:
            RuntimeError: the control thread is running.
        """
        if self.running:
            raise RuntimeError("step_once() while the control thread runs")
        self._tick()
        return self._latest

    def _apply_if_idle(self) -> None:
        # Requests that must take effect even when nobody steps: apply them now when
        # the control thread is not running (tests, before start()).
        if not self.running:
            self._take_requests()

    def _take_requests(self) -> tuple[Command, bool]:
        """Consume pending requests (control thread). Returns (command, paused)."""
        taken = self.inputs.take(float(self._latest.eps))
        if taken.reset_state is not None:
            self._latest = taken.reset_state
            self.history_from = self._step_count
            self.history.clear()
            self.ghosts.reset()
        return taken.command, taken.paused

    def _tick(self) -> None:
        try:
            cmd, paused = self._take_requests()
            if paused:
                return
            state = self.sim.step(self.dt, cmd)
        except Exception as exc:  # never let the control thread die
            self._error_count += 1
            self._last_error = f"{type(exc).__name__}: {exc}"
            if self._error_count <= 5 or self._error_count % 1000 == 0:
                logger.exception("control step failed (%d so far)", self._error_count)
            try:
                self.inputs.hold_after_error()
            except Exception:  # pragma: no cover - the model itself is broken
                pass
            return
        self._latest = state
        if self._step_count % self._decimation == 0:
            self.history.push(state)
        self.session.write(state)
        with self._step_cond:
            self._step_count += 1
            self._step_cond.notify_all()
        # after the robot's step is published: the ghosts never delay it
        self.ghosts.step(state, cmd, self.sim)

    def _run(self) -> None:
        idle: IdleLatencyRequest | None = None
        if self.realtime:
            self._scheduling, idle = apply_realtime(self.realtime_priority, self.keep_cpus_awake)
        else:
            self._scheduling = "normal"
        try:
            _keep_schedule(self)
        finally:
            if idle is not None:
                idle.close()


def _keep_schedule(loop: ControlLoop) -> None:
    """The control thread's clock (see :class:`ControlLoop`): sleep, spin, tick, count
    late and dropped deadlines, until ``loop._stop`` is set."""
    realtime = loop._scheduling.startswith("SCHED_FIFO")
    period = loop.dt
    late_tolerance = 0.25 * period
    clock = time.perf_counter
    deadline = clock()
    last_log = deadline
    last_sleep = deadline
    logger.info("control loop started at %.0f Hz", loop.rate)
    while not loop._stop.is_set():
        loop._next_deadline = deadline
        remaining = deadline - clock()
        if remaining > SPIN_WINDOW:
            time.sleep(remaining - SPIN_WINDOW)
            last_sleep = deadline
        elif realtime and deadline - last_sleep > MAX_BUSY:
            time.sleep(period)  # overloaded: never hold the CPU for good
            last_sleep = deadline
        while clock() < deadline:
            pass
        start = clock()
        if start - deadline > late_tolerance:
            loop._timing.count_late()
        loop._tick()
        end = clock()
        loop._timing.record(start, end - start)
        loop.last_tick = (start, end)
        if loop.on_tick is not None:
            loop.on_tick()
        loop._step_estimate += 0.05 * (end - start - loop._step_estimate)
        deadline += period
        behind = end - deadline
        if behind >= period:
            missed = int(behind // period)
            loop._timing.count_dropped(missed)
            deadline += missed * period
        if end - last_log >= loop._stats_log_period:
            last_log = end
            logger.info("control loop: %s", loop.stats().summary())
    logger.info("control loop stopped: %s", loop.stats().summary())
