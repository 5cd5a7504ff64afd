"""The real-time control loop: steps the simulation on its own thread at a fixed rate.

The browser (or any other thread) only ever swaps small command values under a short
lock; the control thread reads the latest values at the start of each step, so the
loop never waits for the GUI. Results are published as the latest
:class:`~mmteleop.state.StepState`, a windowed :class:`History` for plots and trails,
and :class:`LoopStats`.

This module must not import viser: the GUI lives in ``app/``.
"""

from __future__ import annotations

import dataclasses
import functools
import logging
import math
import os
import sys
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from mmteleop.sim.simulation import SlipModel, SlipParams
from mmteleop.state import StepState

if TYPE_CHECKING:
    from mmteleop.control.policies import EpsPolicy
    from mmteleop.sim.scenario import Scenario
    from mmteleop.sim.simulation import Command, Simulation

logger = logging.getLogger(__name__)

SPIN_WINDOW = 0.0003
"""The last part of each period [s] is waited for by spinning instead of sleeping."""
MAX_RATE = 2000.0
"""Highest accepted control rate [Hz]."""
REALTIME_PRIORITY = 10
"""``SCHED_FIFO`` priority of a real-time control thread (1-99): above every normally
scheduled thread of the machine, below the kernel's interrupt threads (50)."""
_WAKE_MARGIN = 5e-5
"""How early the control thread may wake before ``SPIN_WINDOW`` [s] (timer jitter)."""
MAX_BUSY = 0.05
"""A real-time control thread that has not slept for this long [s] (steps longer than
the period) sleeps one period, so that it cannot starve its CPU."""


CPU_DMA_LATENCY = Path("/dev/cpu_dma_latency")
"""Linux's PM QoS device: while a process holds it open with a value written, no CPU
enters an idle state whose exit latency exceeds that many microseconds."""


class IdleLatencyRequest:
    """Keep every CPU out of idle states it is slow to wake from, while this is open.

    Writes 0 [us] to :data:`CPU_DMA_LATENCY`, as real-time latency tools (``cyclictest``)
    do: an idle CPU then polls instead of halting, so a sleeping control thread, or one
    waiting for the GIL, is back on a CPU within microseconds. Measured on this project's
    2-core VM (a 0.7-ms sleep under ``SCHED_FIFO``): overshoot median 40 -> 21 us, p99
    145 -> 60 us. The price is power: idle CPUs keep running. It needs root (the device is
    ``0600``); the request ends when :meth:`close` is called or the process exits.

    Attributes:
        why_not: None if the request is in force, else why not (a short phrase).
    """

    def __init__(self, device: Path = CPU_DMA_LATENCY) -> None:
        self._fd: int | None = None
        self.why_not: str | None = None
        try:
            fd = os.open(device, os.O_WRONLY)
        except OSError as exc:
            self.why_not = (f"{device} not present" if isinstance(exc, FileNotFoundError)
                            else f"{device}: {exc.strerror or exc}")
            return
        try:
            os.write(fd, (0).to_bytes(4, sys.byteorder))
        except OSError as exc:
            os.close(fd)
            self.why_not = f"{device}: {exc.strerror or exc}"
            return
        self._fd = fd

    @property
    def active(self) -> bool:
        """True while the request is in force."""
        return self._fd is not None

    def close(self) -> None:
        """End the request (idempotent)."""
        fd, self._fd = self._fd, None
        if fd is not None:
            os.close(fd)


def request_realtime(priority: int = REALTIME_PRIORITY) -> str | None:
    """Give the calling thread real-time scheduling: ``SCHED_FIFO`` at ``priority``.

    A ``SCHED_FIFO`` thread runs as soon as its sleep ends, before any normally
    scheduled thread or process (the display thread, viser, browsers on the same
    machine), and its sleeps end without the kernel's timer slack.

    Returns:
        None if applied, else why not (a short phrase for a log line): not Linux, not
        permitted (needs root or ``CAP_SYS_NICE``; containers often refuse it), ...
    """
    setter = getattr(os, "sched_setscheduler", None)
    policy = getattr(os, "SCHED_FIFO", None)
    if setter is None or policy is None:
        return f"not available on {sys.platform}"
    try:
        setter(0, policy, os.sched_param(int(priority)))  # 0: the calling thread
    except (OSError, ValueError) as exc:
        reason = getattr(exc, "strerror", None) or str(exc)
        if isinstance(exc, PermissionError):
            reason = f"not permitted ({reason}; needs root or CAP_SYS_NICE)"
        return str(reason)
    return None


# --------------------------------------------------------------------------------------
# Values
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class InputLimits:
    """Ranges that operator inputs are clamped to.

    Attributes:
        target_min: Lower corner of the allowed target-position box, world frame [m].
        target_max: Upper corner of the allowed target-position box [m].
        v_y_max: Largest magnitude of the injected lateral slip [m/s].
        gain_max: Largest ``K_p`` / ``K_o`` [1/s].
    """

    target_min: tuple[float, float, float] = (-25.0, -25.0, 0.0)
    target_max: tuple[float, float, float] = (25.0, 25.0, 2.0)
    v_y_max: float = 1.0
    gain_max: float = 20.0


@dataclass(frozen=True)
class LoopStats:
    """Timing statistics of the control loop.

    Attributes:
        rate_target: Requested rate [Hz].
        rate_achieved: Steps per second over the statistics window [Hz].
        step_median_ms: Median duration of one step (controller + bookkeeping) [ms].
        step_p99_ms: 99th percentile of the step duration [ms].
        late_steps: Steps that began more than a quarter period after their deadline.
        dropped_steps: Deadlines skipped because the loop fell a whole period behind.
        steps: Steps run since start (paused ticks included).
        window_s: Length of the window the rate and percentiles are taken over [s].
    """

    rate_target: float
    rate_achieved: float
    step_median_ms: float
    step_p99_ms: float
    late_steps: int
    dropped_steps: int
    steps: int
    window_s: float

    def summary(self) -> str:
        """One line for logs and the status panel."""
        return (
            f"{self.rate_achieved:.1f}/{self.rate_target:.0f} Hz, step median "
            f"{self.step_median_ms:.3f} ms, p99 {self.step_p99_ms:.3f} ms, "
            f"late {self.late_steps}, dropped {self.dropped_steps}"
        )


@dataclass(frozen=True)
class RecordingStatus:
    """State of the current (or last) recording.

    Attributes:
        path: File being written.
        active: True while states are still being written.
        n_written: States written so far.
        bytes_written: Size of the file so far [bytes].
        elapsed: Simulated time recorded so far [s] (a reset does not count backwards).
        error: Why the recording failed (the session goes on), else None.
    """

    path: Path
    active: bool
    n_written: int
    bytes_written: int
    elapsed: float
    error: str | None


class RecorderLike(Protocol):
    """What the loop needs of :class:`mmteleop.io.recording.Recorder`."""

    def write(self, state: StepState) -> None: ...  # noqa: D102
    def close(self) -> None: ...  # noqa: D102

    @property
    def path(self) -> Path: ...  # noqa: D102
    @property
    def n_written(self) -> int: ...  # noqa: D102
    @property
    def bytes_written(self) -> int: ...  # noqa: D102
    @property
    def elapsed(self) -> float: ...  # noqa: D102
    @property
    def error(self) -> str | None: ...  # noqa: D102


RecorderFactory = Callable[[Path, Mapping[str, Any]], RecorderLike]


def _default_recorder_factory(
    path: Path, metadata: Mapping[str, Any], pace: Callable[[float], object] | None = None
) -> RecorderLike:
    from mmteleop.io.recording import Recorder

    return Recorder(path, metadata, pace=pace)


# --------------------------------------------------------------------------------------
# History ring buffer
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class HistorySnapshot:
    """A copy of the windowed history, oldest sample first (``n`` samples).

    Attributes:
        t: Simulated time [s], (n,).
        eps: Weighting variable, (n,).
        e_p: Position errors, (n, 3).
        e_o: Orientation errors ``e_v``, (n, 3).
        v_x: Platform forward velocity, (n,).
        omega: Platform yaw rate, (n,).
        v_y: Injected slip, (n,).
        dq: Arm joint velocities, (n, 8).
        base: Platform pose ``(x, y, phi)``, (n, 3).
        p_ee: Operating-end position, (n, 3).
        p_target: Target position, (n, 3).
    """

    t: np.ndarray
    eps: np.ndarray
    e_p: np.ndarray
    e_o: np.ndarray
    v_x: np.ndarray
    omega: np.ndarray
    v_y: np.ndarray
    dq: np.ndarray
    base: np.ndarray
    p_ee: np.ndarray
    p_target: np.ndarray

    def __len__(self) -> int:
        return int(self.t.shape[0])

    @classmethod
    def from_states(cls, states: list[StepState]) -> HistorySnapshot:
        """Build a snapshot from a list of states (e.g. a recording)."""
        buf = History(max(1, len(states)))
        for s in states:
            buf.push(s)
        return buf.snapshot()


class History:
    """Preallocated ring buffer of step states, readable from other threads.

    Args:
        capacity: Number of samples kept (older ones are overwritten).
    """

    _SHAPES: dict[str, tuple[int, ...]] = {
        "t": (),
        "eps": (),
        "e_p": (3,),
        "e_o": (3,),
        "v_x": (),
        "omega": (),
        "v_y": (),
        "dq": (8,),
        "base": (3,),
        "p_ee": (3,),
        "p_target": (3,),
    }

    def __init__(self, capacity: int) -> None:
        if capacity < 1:
            raise ValueError("history capacity must be >= 1")
        self.capacity = int(capacity)
        self._arrays = {k: np.zeros((self.capacity, *s)) for k, s in self._SHAPES.items()}
        self._head = 0  # next write index
        self._count = 0
        self._lock = threading.Lock()

    def push(self, s: StepState) -> None:
        """Append one state (overwrites the oldest when full)."""
        with self._lock:
            i = self._head
            a = self._arrays
            a["t"][i] = s.t
            a["eps"][i] = s.eps
            a["e_p"][i] = s.e_p
            a["e_o"][i] = s.e_o
            a["v_x"][i] = s.v_x
            a["omega"][i] = s.omega
            a["v_y"][i] = s.v_y
            a["dq"][i] = s.dq
            a["base"][i] = s.base
            a["p_ee"][i] = s.p_world_ee
            a["p_target"][i] = s.p_world_target
            self._head = (i + 1) % self.capacity
            self._count = min(self._count + 1, self.capacity)

    def clear(self) -> None:
        """Forget all samples."""
        with self._lock:
            self._head = 0
            self._count = 0

    def __len__(self) -> int:
        return self._count

    def snapshot(self) -> HistorySnapshot:
        """Copy of the buffer in time order."""
        with self._lock:
            n, head = self._count, self._head
            start = (head - n) % self.capacity
            idx = (start + np.arange(n)) % self.capacity
            return HistorySnapshot(**{k: v[idx] for k, v in self._arrays.items()})


@dataclass(frozen=True)
class ReachCheck:
    """Whether the target looks out of reach (see :func:`reach_check`).

    Attributes:
        out_of_reach: The criterion holds.
        error: ``|e_p|`` at the newest sample [m].
        progress: How much ``|e_p|`` shrank over the window [m] (negative: it grew).
        window: Simulated time the criterion looked back [s].
    """

    out_of_reach: bool
    error: float
    progress: float
    window: float


def reach_check(
    snap: HistorySnapshot,
    *,
    window: float = 2.0,
    min_error: float = 0.02,
    min_progress: float = 0.005,
) -> ReachCheck:
    """Is the target out of reach? A deliberately simple, observable criterion.

    The target counts as *out of reach* when, over the last ``window`` seconds of
    simulated time, (1) the target did not move, (2) the position error is still at
    least ``min_error`` and (3) it shrank by less than ``min_progress``. That is: the
    controller has stopped making progress towards a target it has not reached —
    beyond the arm's reach (stretched arm, singularity damping), at a joint limit, or
    unreachable with the current ``eps`` (e.g. a height change with the platform alone).
    It needs no model of the workspace, so it also holds for targets the controller
    merely approaches very slowly; it cannot see targets inside the robot's own body
    (the controller does not model collisions and reaches them).

    Args:
        snap: The windowed history (oldest first).
        window: Look-back [s].
        min_error: Smallest error that counts as "not reached" [m].
        min_progress: Smallest decrease of the error over the window that counts as
            progress [m].
    """
    n = len(snap)
    if n < 2 or not float(snap.t[-1]) - float(snap.t[0]) >= window:
        err = float(np.linalg.norm(snap.e_p[-1])) if n else 0.0
        return ReachCheck(False, err, 0.0, window)
    first = int(np.searchsorted(snap.t, float(snap.t[-1]) - window, side="left"))
    errs = np.linalg.norm(snap.e_p[first:], axis=1)
    targets = snap.p_target[first:]
    still = bool(np.all(np.abs(targets - targets[-1]) < 1e-9))
    err = float(errs[-1])
    progress = float(errs[0] - errs[-1])
    out = still and err >= min_error and progress < min_progress and bool(np.all(np.isfinite(errs)))
    return ReachCheck(out, err, progress, window)


# --------------------------------------------------------------------------------------
# Operator arbitration
# --------------------------------------------------------------------------------------


class OperatorSeat:
    """Who may command the robot: exactly one operator among many viewers.

    The first client to connect becomes the operator (unless ``auto_assign`` is False,
    e.g. when taking control needs a token); when the operator leaves or releases, the
    seat is free and any client may :meth:`take_control`. Thread-safe.

    Args:
        auto_assign: Give the free seat to a client as soon as it connects.
    """

    def __init__(self, auto_assign: bool = True) -> None:
        self._operator: int | None = None
        self._lock = threading.Lock()
        self.auto_assign = bool(auto_assign)

    @property
    def operator(self) -> int | None:
        """Client id of the operator, or None when the seat is free."""
        return self._operator

    @property
    def free(self) -> bool:
        """True when nobody is operating."""
        return self._operator is None

    def connect(self, client_id: int) -> bool:
        """A client arrived; it becomes operator if the seat is free (and
        ``auto_assign``). Returns True if so."""
        if not self.auto_assign:
            return False
        return self.take_control(client_id)

    def take_control(self, client_id: int) -> bool:
        """Become operator if the seat is free (or already held by this client)."""
        with self._lock:
            if self._operator is None or self._operator == client_id:
                self._operator = client_id
                return True
            return False

    def release(self, client_id: int) -> bool:
        """Give up the seat. Returns True if ``client_id`` was the operator."""
        with self._lock:
            if self._operator == client_id:
                self._operator = None
                return True
            return False

    def disconnect(self, client_id: int) -> bool:
        """A client left; same as :meth:`release`."""
        return self.release(client_id)

    def is_operator(self, client_id: int | None) -> bool:
        """True if ``client_id`` currently holds the seat."""
        return client_id is not None and self._operator == client_id


# --------------------------------------------------------------------------------------
# Validation helpers (run in the caller's thread, never in the control thread)
# --------------------------------------------------------------------------------------


def _finite_float(value: Any, name: str) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(x):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return x


def _finite_vector(value: Any, n: int, name: str) -> np.ndarray:
    try:
        arr = np.array(value, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be {n} numbers, got {value!r}") from None
    if arr.shape != (n,):
        raise ValueError(f"{name} must be {n} numbers, got {arr.shape[0]}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {arr.tolist()}")
    return arr


def validate_quaternion(value: Any) -> np.ndarray:
    """A finite wxyz quaternion normalised to unit length.

    Raises:
        ValueError: not 4 finite numbers, or (almost) zero length.
    """
    q = _finite_vector(value, 4, "target orientation")
    norm = float(np.linalg.norm(q))
    if norm < 1e-9:
        raise ValueError("target orientation quaternion has zero length")
    return q / norm


# --------------------------------------------------------------------------------------
# The loop
# --------------------------------------------------------------------------------------


@dataclass
class _Requests:
    """One-shot requests from other threads, consumed by the control thread."""

    reset: bool = False
    hold: bool = False
    gains: tuple[float, float] | None = None
    scenario: Scenario | None = None
    stop_scenario: bool = False
    eps_source: str | None = None
    slip_sigma: float | None = None


EPS_SOURCES = ("manual", "reach", "manipulability")
"""Where ``eps`` may come from: the operator, or an automatic policy of
:mod:`mmteleop.control.policies` (distance to the target, or the arm's manipulability)."""


def make_eps_policy(name: str) -> EpsPolicy | None:
    """The policy behind an entry of :data:`EPS_SOURCES` (None for ``"manual"``)."""
    from mmteleop.control.policies import ManipulabilityEps, ReachEps

    if name == "manual":
        return None
    if name == "reach":
        return ReachEps()
    if name == "manipulability":
        return ManipulabilityEps()
    raise ValueError(f"unknown eps source {name!r}; choose one of {', '.join(EPS_SOURCES)}")


class ControlLoop:
    """Runs :meth:`Simulation.step` on a dedicated thread at a fixed rate.

    Scheduling uses absolute deadlines on :func:`time.perf_counter`: each period the
    thread sleeps until ``SPIN_WINDOW`` before the deadline, then spins. A step that
    starts more than a quarter period late counts as *late*; when the loop falls a
    whole period behind, the missed deadlines are *dropped* (not caught up in a burst)
    and simulated time advances by one fixed ``dt`` per step actually run.

    All setters are thread-safe, validate their arguments in the calling thread
    (raising :class:`ValueError` for non-finite values, clamping out-of-range ones) and
    return what was applied. Nothing an input setter accepts can raise in the control
    thread.

    Args:
        sim: The simulation; defaults to the embedded robot at home.
        rate: Control rate [Hz], up to :data:`MAX_RATE`.
        history_seconds: Length of the windowed history [s].
        history_rate: Sampling rate of the history (decimated from ``rate``) [Hz].
        stats_window: Window of the timing statistics [s].
        stats_log_period: Period of the statistics log line [s].
        limits: Input ranges.
        recorder_factory: Builds a recorder for :meth:`start_recording`; defaults to
            :class:`mmteleop.io.recording.Recorder` with its writer thread paced by
            :meth:`yield_to_step` (it encodes and writes between steps).
        eps: Initial weighting variable.
        realtime: Ask for real-time scheduling of the control thread
            (:func:`request_realtime`) and, while the loop runs, for CPUs that wake
            at once (:class:`IdleLatencyRequest`). Where either is not permitted or not
            Linux the loop says so in a log line and goes on without it. A real-time
            thread whose steps take longer than the period still sleeps one period
            every :data:`MAX_BUSY` seconds.
        realtime_priority: Its ``SCHED_FIFO`` priority.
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
    ) -> None:
        rate = _finite_float(rate, "rate")
        if not 1.0 <= rate <= MAX_RATE:
            raise ValueError(f"rate must be in [1, {MAX_RATE:g}] Hz, got {rate}")
        if sim is None:
            from mmteleop.sim.simulation import Simulation

            sim = Simulation()
        self.sim = sim
        self.rate = rate
        self.dt = 1.0 / rate
        self.limits = limits or InputLimits()
        # The default recorder's writer thread keeps clear of the control steps.
        self._recorder_factory = recorder_factory or functools.partial(
            _default_recorder_factory, pace=self.yield_to_step)
        self._stats_log_period = float(stats_log_period)

        self._decimation = max(1, round(rate / max(history_rate, 1e-6)))
        self.history_rate = rate / self._decimation
        self.history = History(max(2, math.ceil(history_seconds * self.history_rate)))

        n_stats = max(16, math.ceil(stats_window * rate))
        self._stats_window = float(stats_window)
        self._tick_start = np.zeros(n_stats)
        self._tick_duration = np.zeros(n_stats)
        self._stats_head = 0
        self._stats_count = 0
        self._stats_lock = threading.Lock()
        self._late = 0
        self._dropped = 0
        self._ticks = 0

        self._lock = threading.Lock()  # guards _command, _requests, _paused
        self._command: Command = sim.hold_command(min(1.0, max(0.0, float(eps))))
        self._command_revision = 0
        self._requests = _Requests()
        self._paused = False
        self._scenario: Scenario | None = None
        self._scenario_t0 = 0.0
        self._eps_source = "manual"
        self._slip_sigma = 0.0

        self._rec_lock = threading.Lock()
        self._recorder: RecorderLike | None = None
        self._last_recording: RecordingStatus | None = None

        self._latest: StepState = self._initial_state()
        self._step_count = 0
        self._step_cond = threading.Condition()
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._last_error: str | None = None
        self._error_count = 0
        self.realtime = bool(realtime)
        self.realtime_priority = int(realtime_priority)
        self._scheduling = "not started"
        self._next_deadline = 0.0  # perf_counter time of the next step (control thread)
        self._step_estimate = 1e-4  # a running mean of the step duration [s]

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
        return self.stop_recording()

    @property
    def running(self) -> bool:
        """True while the control thread is alive."""
        return self._thread is not None and self._thread.is_alive()

    @property
    def scheduling(self) -> str:
        """How the control thread is scheduled: ``"SCHED_FIFO 10"``, ``"normal"``, or
        ``"normal (real-time ...: why)"`` when real-time was asked for and refused; with
        ``", CPUs kept awake"`` when the :class:`IdleLatencyRequest` of real-time mode is
        in force."""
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

    # ---------------------------------------------------------------- inputs

    def set_target(
        self, p_world: Any, q_world: Any | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Set the desired operating-end pose from the next step on.

        Args:
            p_world: Position, 3 numbers [m]; clamped to the target box of
                :class:`InputLimits`.
            q_world: Orientation wxyz (normalised here); None keeps the current one.

        Returns:
            The position and orientation actually applied. During scenario playback
            the operator's target is ignored and the scenario's current one returned.

        Raises:
            ValueError: non-finite numbers, wrong length, or a zero quaternion.
        """
        p = _finite_vector(p_world, 3, "target position")
        p = np.clip(p, self.limits.target_min, self.limits.target_max)
        q = None if q_world is None else validate_quaternion(q_world)
        with self._lock:
            if self._scenario is None and self._requests.scenario is None:
                self._command = dataclasses.replace(
                    self._command,
                    p_world_target=p,
                    q_world_target=self._command.q_world_target if q is None else q,
                )
            cmd = self._command
        return cmd.p_world_target.copy(), cmd.q_world_target.copy()

    def set_eps(self, eps: Any) -> float:
        """Set the weighting variable (clamped to [0, 1]); returns the applied value.

        Raises:
            ValueError: ``eps`` is not a finite number.
        """
        value = min(1.0, max(0.0, _finite_float(eps, "eps")))
        with self._lock:
            if self._scenario is None and self._requests.scenario is None:
                self._command = dataclasses.replace(self._command, eps=value)
            return float(self._command.eps)

    def set_eps_source(self, name: Any) -> str:
        """Choose where ``eps`` comes from (one of :data:`EPS_SOURCES`) from the next step.

        An automatic source starts from the current ``eps`` and changes it at a limited
        rate; switching back to ``"manual"`` keeps the current value (no jump).

        Raises:
            ValueError: ``name`` is not one of :data:`EPS_SOURCES`.
        """
        if not isinstance(name, str) or name not in EPS_SOURCES:
            raise ValueError(f"unknown eps source {name!r}; choose one of {', '.join(EPS_SOURCES)}")
        with self._lock:
            self._requests.eps_source = name
            self._eps_source = name
        self._apply_if_idle()
        return name

    @property
    def eps_source(self) -> str:
        """The selected source of ``eps`` (see :data:`EPS_SOURCES`)."""
        return self._eps_source

    def set_slip_noise(self, sigma: Any) -> float:
        """Add a random walk to the slip (:class:`~mmteleop.sim.simulation.SlipModel`).

        ``sigma`` [m/s per sqrt(s)] is clamped to ``[0, v_y_max]``; 0 switches the random
        part off. The dead-man (operator gone) and a reset switch it off too.

        Returns:
            The applied ``sigma``.

        Raises:
            ValueError: not a finite number.
        """
        value = min(self.limits.v_y_max, max(0.0, _finite_float(sigma, "slip noise")))
        with self._lock:
            self._requests.slip_sigma = value
            self._slip_sigma = value
        self._apply_if_idle()
        return value

    @property
    def slip_noise(self) -> float:
        """Intensity of the random-walk slip [m/s per sqrt(s)] (0: none)."""
        return self._slip_sigma

    def set_v_y(self, v_y: Any) -> float:
        """Set the injected lateral slip [m/s] (clamped); returns the applied value.

        Raises:
            ValueError: not a finite number.
        """
        vmax = self.limits.v_y_max
        value = min(vmax, max(-vmax, _finite_float(v_y, "v_y")))
        with self._lock:
            if self._scenario is None and self._requests.scenario is None:
                self._command = dataclasses.replace(self._command, v_y=value)
            return float(self._command.v_y)

    def set_gains(self, kp: Any | None = None, ko: Any | None = None) -> tuple[float, float]:
        """Change ``K_p`` and/or ``K_o`` (clamped to ``[0, gain_max]``) from the next step.

        Returns:
            The gains ``(kp, ko)`` that will apply.

        Raises:
            ValueError: a given gain is not a finite number.
        """
        gmax = self.limits.gain_max
        with self._lock:
            cur = self._requests.gains or (self.gains.kp, self.gains.ko)
            new_kp = cur[0] if kp is None else min(gmax, max(0.0, _finite_float(kp, "K_p")))
            new_ko = cur[1] if ko is None else min(gmax, max(0.0, _finite_float(ko, "K_o")))
            self._requests.gains = (new_kp, new_ko)
        return new_kp, new_ko

    @property
    def gains(self) -> Any:
        """The controller's current :class:`~mmteleop.control.controller.Gains`."""
        return self.sim.controller.gains

    def pause(self) -> None:
        """Stop stepping the simulation (the thread keeps its schedule)."""
        with self._lock:
            self._paused = True

    def resume(self) -> None:
        """Continue stepping after :meth:`pause`."""
        with self._lock:
            self._paused = False

    @property
    def paused(self) -> bool:
        """True while paused."""
        return self._paused

    def reset(self) -> None:
        """Back to the home configuration at ``t = 0``, holding the home pose.

        Clears the history and cancels scenario playback. Applied at the next step
        (immediately when the thread is not running).
        """
        with self._lock:
            self._requests.reset = True
            self._requests.scenario = None
        self._apply_if_idle()

    def release_operator(self) -> None:
        """Dead-man: target := current operating-end pose and zero slip, from the next step.

        With zero errors the controller outputs ``eta = 0``, so all velocities are zero
        within one control step. Also cancels scenario playback.
        """
        with self._lock:
            self._requests.hold = True
            self._requests.scenario = None
        self._apply_if_idle()

    hold = release_operator

    def play_scenario(self, scenario: Scenario | None = None) -> None:
        """Drive target and ``eps`` from ``scenario`` (default: the paper's) from now on.

        When the scenario ends, control returns to the operator, holding the last
        target and ``eps`` with zero slip.
        """
        if scenario is None:
            from mmteleop.sim.scenario import paper_scenario

            scenario = paper_scenario()
        with self._lock:
            self._requests.scenario = scenario
            self._requests.stop_scenario = False

    def stop_scenario(self) -> None:
        """End playback now; the scenario's current target is held."""
        with self._lock:
            self._requests.scenario = None
            self._requests.stop_scenario = True

    @property
    def scenario_active(self) -> bool:
        """True while a scenario drives the robot (or is about to)."""
        return self._scenario is not None or self._requests.scenario is not None

    def scenario_progress(self) -> tuple[str, float, float] | None:
        """``(name, elapsed, duration)`` of the playing scenario, else None."""
        sc = self._scenario
        if sc is None:
            return None
        return sc.name, max(0.0, self._latest.t - self._scenario_t0), float(sc.duration)

    # ---------------------------------------------------------------- outputs

    @property
    def command(self) -> Command:
        """The command the next step will use."""
        return self._command

    @property
    def command_revision(self) -> int:
        """Incremented whenever the loop itself changes the command (hold, reset,
        scenario), so a GUI knows when to re-sync its widgets."""
        return self._command_revision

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
        with self._stats_lock:
            n, head = self._stats_count, self._stats_head
            cap = self._tick_start.shape[0]
            idx = (head - n + np.arange(n)) % cap
            starts = self._tick_start[idx]
            durs = self._tick_duration[idx]
            late, dropped, ticks = self._late, self._dropped, self._ticks
        if n >= 2 and starts[-1] > starts[0]:
            achieved = (n - 1) / (starts[-1] - starts[0])
        else:
            achieved = 0.0
        med = float(np.median(durs)) * 1e3 if n else 0.0
        p99 = float(np.percentile(durs, 99)) * 1e3 if n else 0.0
        return LoopStats(
            rate_target=self.rate,
            rate_achieved=float(achieved),
            step_median_ms=med,
            step_p99_ms=p99,
            late_steps=late,
            dropped_steps=dropped,
            steps=ticks,
            window_s=self._stats_window,
        )

    # ---------------------------------------------------------------- recording

    def start_recording(self, path: str | Path, metadata: Mapping[str, Any] | None = None) -> Path:
        """Start recording every step to ``path`` (an MCAP file).

        An existing file is never overwritten: ``name-1.mcap``, ``name-2.mcap`` ... are
        tried instead.

        Returns:
            The path actually written.

        Raises:
            RuntimeError: a recording is already in progress (stop it first).
            Exception: whatever the recorder raises when it cannot open the file.
        """
        path = _unique_path(Path(path))
        meta: dict[str, Any] = dict(self.sim.metadata())
        meta["loop"] = {"rate": self.rate, "dt": self.dt}
        meta["started_unix"] = time.time()
        if metadata:
            meta.update(metadata)
        with self._rec_lock:
            if self._recorder is not None:
                raise RuntimeError(f"already recording to {self._recorder.path}")
            path.parent.mkdir(parents=True, exist_ok=True)
            self._recorder = self._recorder_factory(path, meta)
            self._last_recording = None
        logger.info("recording to %s", path)
        return path

    def stop_recording(self) -> RecordingStatus | None:
        """Finalise the recording in progress. Returns its final status (None if none)."""
        with self._rec_lock:
            rec, self._recorder = self._recorder, None
            if rec is not None:  # closing takes a while: never report "no recording" meanwhile
                self._last_recording = _status_of(rec, active=False)
        if rec is None:
            return None
        try:
            rec.close()
        except Exception as exc:  # the file is as complete as it gets; report it
            logger.exception("closing recording %s failed", rec.path)
            status = _status_of(rec, active=False, error=f"close failed: {exc}")
        else:
            status = _status_of(rec, active=False)
        self._last_recording = status
        logger.info(
            "recording finished: %s (%d states, %d bytes)",
            status.path, status.n_written, status.bytes_written,
        )
        return status

    def recording_status(self) -> RecordingStatus | None:
        """Status of the recording in progress, else of the last finished one."""
        rec = self._recorder
        if rec is not None:
            return _status_of(rec, active=True)
        return self._last_recording

    @property
    def recording(self) -> bool:
        """True while a recording is in progress."""
        return self._recorder is not None

    def reap_failed_recording(self) -> RecordingStatus | None:
        """Finalise the recording in progress if it failed; returns its status if so.

        A recorder that hit a write error (disk full, ...) has stopped writing and says
        why in ``.error``. A file that disappeared (its folder removed: writes to the
        unlinked file would still succeed and be lost) counts as failed too. Call this
        now and then from a non-control thread (the page does it twice a second); the
        session goes on either way and the part already flushed stays readable.
        """
        rec = self._recorder
        if rec is None:
            return None
        try:
            error = rec.error
            gone = error is None and not rec.path.exists()
        except Exception as exc:  # pragma: no cover - defensive
            error, gone = f"recording status unavailable: {exc}", False
        if error is None and not gone:
            return None
        with self._rec_lock:
            if self._recorder is not rec:  # stopped meanwhile
                return None
            self._recorder = None
            if gone:
                error = (f"recording to {rec.path} stopped: the file disappeared "
                         "(folder removed?)")
            # closing takes a while: never report "no recording" meanwhile
            self._last_recording = _status_of(rec, active=False, error=error)
        try:
            rec.close()
        except Exception:  # pragma: no cover - close never raises; be safe anyway
            logger.exception("closing failed recording %s", rec.path)
        status = _status_of(rec, active=False, error=error)
        self._last_recording = status
        logger.error("%s (%d states written)", status.error, status.n_written)
        return status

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

    def _initial_state(self) -> StepState:
        p, q = self.sim.ee_pose()
        cmd = self._command
        return StepState(
            t=self.sim.t, eps=float(cmd.eps), p_world_target=cmd.p_world_target.copy(),
            q_world_target=cmd.q_world_target.copy(), p_world_ee=p, q_world_ee=q,
            base=np.array(self.sim.q[:3], dtype=float), q=np.array(self.sim.q[3:], dtype=float),
        )

    def _take_requests(self) -> tuple[Command, bool]:
        """Consume pending requests (control thread). Returns (command, paused)."""
        with self._lock:
            req, self._requests = self._requests, _Requests()
            paused = self._paused
            cmd = self._command
        sim = self.sim
        if req.gains is not None:
            sim.set_gains(kp=req.gains[0], ko=req.gains[1])
        revised = False
        if req.slip_sigma is not None:
            sim.slip = SlipModel(SlipParams(sigma=req.slip_sigma)) if req.slip_sigma > 0 else None
        if req.reset or req.hold:  # nothing may keep pushing a held or reset robot
            sim.slip = None
            with self._lock:
                self._slip_sigma = 0.0
        if req.eps_source is not None:
            current = float(self._latest.eps)
            sim.set_eps_policy(make_eps_policy(req.eps_source), eps0=current)
            if req.eps_source == "manual":  # carry on from the automatic value: no jump
                cmd = dataclasses.replace(cmd, eps=current)
                revised = True
        if req.reset:
            self._latest = sim.reset()
            self.history.clear()
            self._scenario = None
            cmd = sim.hold_command(cmd.eps)
            revised = True
        if req.hold:
            self._scenario = None
            cmd = sim.hold_command(cmd.eps)
            revised = True
        if req.stop_scenario and self._scenario is not None:
            self._scenario = None
            cmd = dataclasses.replace(cmd, v_y=0.0)
            revised = True
        if req.scenario is not None:
            self._scenario = req.scenario
            self._scenario_t0 = sim.t
            if sim.eps_policy is not None:  # the scenario's timeline sets eps
                sim.set_eps_policy(None)
                with self._lock:
                    self._eps_source = "manual"
            if sim.slip is not None:  # and its own slip: play the scenario as written
                sim.slip = None
                with self._lock:
                    self._slip_sigma = 0.0
        if self._scenario is not None:
            sc = self._scenario
            elapsed = sim.t - self._scenario_t0
            if elapsed >= sc.duration:
                last = sc.command_at(sc.duration)
                cmd = dataclasses.replace(last, v_y=0.0)
                self._scenario = None
                logger.info("scenario %r finished; control back to the operator", sc.name)
            else:
                cmd = sc.command_at(elapsed)
            revised = True
        if revised:
            with self._lock:
                # An operator input that arrived meanwhile loses against the loop's own
                # change of command (hold / reset / scenario): that is the point.
                self._command = cmd
                self._command_revision += 1
        return cmd, paused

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
                with self._lock:
                    self._command = self.sim.hold_command(self._command.eps)
                    self._command_revision += 1
                    self._scenario = None
            except Exception:  # pragma: no cover - the model itself is broken
                pass
            return
        self._latest = state
        if self._step_count % self._decimation == 0:
            self.history.push(state)
        with self._rec_lock:
            rec = self._recorder
            if rec is not None:
                try:
                    rec.write(state)
                except Exception as exc:  # the recorder reports via .error; keep going
                    if self._error_count < 5:
                        logger.warning("recording write failed: %s", exc)
                    self._error_count += 1
        with self._step_cond:
            self._step_count += 1
            self._step_cond.notify_all()

    def _record_timing(self, start: float, duration: float) -> None:
        with self._stats_lock:
            i = self._stats_head
            self._tick_start[i] = start
            self._tick_duration[i] = duration
            cap = self._tick_start.shape[0]
            self._stats_head = (i + 1) % cap
            self._stats_count = min(self._stats_count + 1, cap)
            self._ticks += 1

    def _set_scheduling(self) -> IdleLatencyRequest | None:
        """Apply the scheduling option to the calling (control) thread; one log line each
        for the priority and the CPU idle latency. Returns the idle-latency request to
        close when the loop ends (None if not asked for)."""
        if not self.realtime:
            self._scheduling = "normal"
            return None
        why = request_realtime(self.realtime_priority)
        if why is None:
            self._scheduling = f"SCHED_FIFO {self.realtime_priority}"
            logger.info("control thread: real-time scheduling (SCHED_FIFO, priority %d)",
                        self.realtime_priority)
        else:
            self._scheduling = f"normal (real-time refused: {why})"
            logger.warning("control thread: real-time scheduling unavailable (%s); running "
                           "at normal priority, expect late steps at high rates", why)
        idle = IdleLatencyRequest()
        if idle.active:
            self._scheduling += ", CPUs kept awake"
            logger.info("control loop: CPUs kept out of deep idle states while it runs "
                        "(PM QoS, %s = 0 us)", CPU_DMA_LATENCY)
        else:
            logger.info("control loop: CPU idle latency left to the system (%s)", idle.why_not)
        return idle

    def _run(self) -> None:
        idle = self._set_scheduling()
        try:
            self._loop()
        finally:
            if idle is not None:
                idle.close()

    def _loop(self) -> None:
        realtime = self._scheduling.startswith("SCHED_FIFO")
        period = self.dt
        late_tolerance = 0.25 * period
        clock = time.perf_counter
        deadline = clock()
        last_log = deadline
        last_sleep = deadline
        logger.info("control loop started at %.0f Hz", self.rate)
        while not self._stop.is_set():
            self._next_deadline = deadline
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
                self._late += 1
            self._tick()
            end = clock()
            self._record_timing(start, end - start)
            self._step_estimate += 0.05 * (end - start - self._step_estimate)
            deadline += period
            behind = end - deadline
            if behind >= period:
                missed = int(behind // period)
                self._dropped += missed
                deadline += missed * period
            if end - last_log >= self._stats_log_period:
                last_log = end
                logger.info("control loop: %s", self.stats().summary())
        logger.info("control loop stopped: %s", self.stats().summary())


def _status_of(rec: RecorderLike, *, active: bool, error: str | None = None) -> RecordingStatus:
    def safe(name: str, default: Any) -> Any:
        try:
            return getattr(rec, name)
        except Exception:  # pragma: no cover - defensive: status must never raise
            return default

    return RecordingStatus(
        path=Path(safe("path", Path("?"))),
        active=active,
        n_written=int(safe("n_written", 0)),
        bytes_written=int(safe("bytes_written", 0)),
        elapsed=float(safe("elapsed", 0.0)),
        error=error or safe("error", None),
    )


def _unique_path(path: Path) -> Path:
    if not path.exists():
        return path
    stem, suffix = path.stem, path.suffix
    for k in range(1, 10000):
        cand = path.with_name(f"{stem}-{k}{suffix}")
        if not cand.exists():
            return cand
    raise FileExistsError(f"no free file name next to {path}")
