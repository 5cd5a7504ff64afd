"""The served phase of ``mmteleop bench``: the app's control loop served by viser,
measured with 0, 1, ... headless viewers (section 6 of :mod:`mmteleop.bench`).

:mod:`mmteleop.bench` imports this module only when it runs the phase, so that the
library never imports viser or the app at import time. The viewers are a separate
process (:func:`mmteleop.bench.viewer_main`), like browsers.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
import warnings
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import viser

from mmteleop.bench.timing import CLOCK, rss_bytes, summarise_ns
from mmteleop.bench.viewers import KINDS, VIEWER_CODE
from mmteleop.runtime import ControlLoop, LoopClient, LoopSpec, LoopStats, RemoteLoop
from mmteleop.runtime.commands import (
    AddGhost,
    ClearGhosts,
    GetStats,
    Reset,
    SetEps,
    SetTarget,
    StartRecording,
    StopRecording,
)
from mmteleop.sim.simulation import Command, Simulation
from mmteleop.state import StepState

from .teleop import TeleopApp


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port that was free on ``host`` a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


@contextlib.contextmanager
def _quiet() -> Iterator[None]:
    """Swallow stdout (viser's banner and shutdown line)."""
    with contextlib.redirect_stdout(io.StringIO()):
        yield


class StampedSimulation(Simulation):
    """A :class:`Simulation` that stamps the start and end of every step [ns, ``CLOCK``]
    in a ring buffer of ``capacity`` steps."""

    def __init__(self, capacity: int = 1 << 16) -> None:
        super().__init__()
        self.starts = np.zeros(capacity, dtype=np.int64)
        self.ends = np.zeros(capacity, dtype=np.int64)
        self.count = 0

    def step(self, dt: float, command: Command) -> StepState:
        """:meth:`Simulation.step`, stamped."""
        i = self.count % self.starts.shape[0]
        self.starts[i] = CLOCK()
        state = super().step(dt, command)
        self.ends[i] = CLOCK()
        self.count += 1
        return state

    def window(self, first: int, last: int) -> tuple[np.ndarray, np.ndarray]:
        """Start and end stamps of steps ``first .. last - 1`` (those still held)."""
        cap = self.starts.shape[0]
        first = max(first, last - cap)
        idx = np.arange(first, last) % cap
        return self.starts[idx], self.ends[idx]


class _Mover:
    """Drags the target around a circle like an operator (30 updates a second, through
    :meth:`ControlLoop.set_target`, as the gizmo's callback does), with ``eps = 0.5`` so
    that the platform and the arm both move and every viewer gets a moving robot."""

    def __init__(self, loop: LoopClient, radius: float = 0.2, period: float = 6.0) -> None:
        self._loop = loop
        self._radius = radius
        self._period = period
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="bench-mover", daemon=True)

    def __enter__(self) -> _Mover:
        self._loop.call(SetEps(0.5))
        self._home = np.array(self._loop.latest.p_world_ee, dtype=float)
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(2.0)

    def _run(self) -> None:
        home = self._home
        t0 = time.monotonic()
        while not self._stop.wait(1.0 / 30.0):
            a = 2.0 * math.pi * (time.monotonic() - t0) / self._period
            offset = self._radius * np.array([math.cos(a) - 1.0, math.sin(a),
                                              0.3 * math.sin(2.0 * a)])
            self._loop.call(SetTarget(home + offset))


def _wait_for(cond: Callable[[], bool], timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.005)
    return True


def _counted(app: TeleopApp) -> int:
    """Viewers counted by viser whose controls the app has built."""
    return min(len(app.server.get_clients()), len(app.views))


class _Viewers:
    """``n`` headless viewers in a separate process (:func:`mmteleop.bench.viewer_main`).

    Args:
        app: The served app they connect to.
        n: How many (0: none, every method is a no-op).
        slow: How many of them read slowly (:data:`~mmteleop.bench.viewers.SLOW_READ_S`).
        others: Clients already connected (not counted as these viewers).
    """

    def __init__(self, app: TeleopApp, n: int, slow: int = 0, others: int = 0) -> None:
        self.app = app
        self.seen = 0
        self.slow = slow
        self.others = others
        self.proc: subprocess.Popen[str] | None = None
        if n <= 0:
            return
        self.proc = subprocess.Popen(
            [sys.executable, "-c", VIEWER_CODE, str(app.port), str(n), viser.__version__,
             str(slow)],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
        )
        # Counted by viser, and their controls built by the app (``_on_connect`` runs in
        # viser's thread pool): a phase measures viewers that watch, not the cost of
        # their arrival.
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline and self.proc.poll() is None:
            self.seen = _counted(app) - others  # (others: clients connected before)
            if self.seen >= n:
                break
            time.sleep(0.02)
        time.sleep(0.5)  # past the initial scene replay

    def received(self) -> list[list[int]]:
        """``[[messages, bytes], ...]`` per viewer so far."""
        proc = self.proc
        if proc is None or proc.stdin is None or proc.stdout is None:
            return []
        proc.stdin.write("\n")
        proc.stdin.flush()
        return list(json.loads(proc.stdout.readline()))

    def close(self) -> list[list[int]]:
        """Disconnect them (and wait until viser has let them go: only the clients
        connected before are left); what they received."""
        received: list[list[int]] = []
        if self.proc is None:
            return received
        try:
            out, _ = self.proc.communicate(input="", timeout=15.0)  # EOF: stop
            received = json.loads(out.strip().splitlines()[-1])
        except (subprocess.TimeoutExpired, ValueError, IndexError):
            self.proc.kill()
            self.proc.wait(5.0)
        deadline = time.monotonic() + 10.0
        while (len(self.app.server.get_clients()) > self.others
               and time.monotonic() < deadline):
            time.sleep(0.02)
        return received


class _RingStamps:
    """:class:`StampedSimulation`'s ``count`` and ``window`` for a loop in its own
    process: the stamps of each whole tick, from the exchange
    (:meth:`RemoteLoop.tick_stamps <mmteleop.runtime.RemoteLoop.tick_stamps>`)."""

    def __init__(self, loop: RemoteLoop) -> None:
        self._loop = loop

    @property
    def count(self) -> int:
        """Steps published so far."""
        return self._loop.step_count

    def window(self, first: int, last: int) -> tuple[np.ndarray, np.ndarray]:
        """Start and end stamps of steps ``first .. last - 1`` [ns]."""
        return self._loop.tick_stamps(first, last)


Stamps = StampedSimulation | _RingStamps


def _cpu_seconds(pid: int | None) -> float:
    """User + system CPU time of process ``pid`` so far [s] (0 if unknown)."""
    if pid is None:
        return 0.0
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(") ", 1)[1].split()
    except (OSError, IndexError):
        return 0.0
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _rss_mb(pid: int | None) -> float:
    """Resident memory of process ``pid`` [MiB] (0 if unknown)."""
    if pid is None:
        return 0.0
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return 0.0


@dataclass(frozen=True)
class _Window:
    """What a phase measured between its two reads of the loop.

    Attributes:
        s0, s1: The loop's statistics at the start and the end.
        starts, ends: Stamps of the steps in between [ns].
        steps: Steps in between.
        seconds: Length of the phase [s].
    """

    s0: LoopStats
    s1: LoopStats
    starts: np.ndarray
    ends: np.ndarray
    steps: int
    seconds: float


def _figures(w: _Window, rate: float) -> dict[str, Any]:
    """Rate, deadlines met (the loop's own rule: started within a quarter period, not
    dropped), period error [ms] and step times [us] of one phase."""
    period = 1.0 / rate
    starts, ends = w.starts, w.ends
    err = np.abs(np.diff(starts) / 1e9 - period) * 1e3
    ticks = w.s1.steps - w.s0.steps
    late = w.s1.late_steps - w.s0.late_steps
    dropped = w.s1.dropped_steps - w.s0.dropped_steps
    deadlines = ticks + dropped
    step = summarise_ns(ends - starts)
    return {
        # the loop's whole tick (robot step, recording, ghosts), over the stats window
        "tick_median_us": w.s1.step_median_ms * 1e3,
        "tick_p99_us": w.s1.step_p99_ms * 1e3,
        "rate_target": rate,
        "rate_achieved": (w.steps - 1) / ((starts[-1] - starts[0]) / 1e9)
        if w.steps > 1 else 0.0,
        "on_time_fraction": (ticks - late) / deadlines if deadlines else 0.0,
        "late_steps": late,
        "dropped_steps": dropped,
        "period_error_median_ms": float(np.median(err)) if err.size else 0.0,
        "period_error_p99_ms": float(np.percentile(err, 99)) if err.size else 0.0,
        "step_median_us": step["median_us"],
        "step_p99_us": step["p99_us"],
        "steps": int(w.steps),
    }


def _bytes_per_viewer_per_s(received: list[list[int]], received0: list[list[int]],
                            seconds: float, column: int = 1) -> float:
    """Mean over viewers of what they received during the phase [B/s]: all bytes
    (``column`` 1) or one of :data:`~mmteleop.bench.viewers.KINDS` (2, 3, 4)."""
    if not (received and received0):
        return 0.0
    return float(np.mean([c[column] - c0[column] for c, c0 in zip(received, received0)])
                 / seconds)


def _bytes_by_kind(received: list[list[int]], received0: list[list[int]],
                   seconds: float) -> dict[str, float]:
    """:func:`_bytes_per_viewer_per_s` split into scene, plots and other [B/s]."""
    return {kind: _bytes_per_viewer_per_s(received, received0, seconds, 2 + k)
            for k, kind in enumerate(KINDS)}


def _updates(received: list[list[int]], received0: list[list[int]], seconds: float,
             skip: int) -> list[float]:
    """Scene updates per second each viewer got during the phase, leaving out the first
    ``skip`` (the slow ones)."""
    col = 2 + len(KINDS)
    return [(c[col] - c0[col]) / seconds
            for c, c0 in list(zip(received, received0, strict=False))[skip:]]


def _processes(app: TeleopApp, viewers: _Viewers) -> dict[str, int | None]:
    """Process ids of the page, the loop (None: the page's own thread) and the viewers."""
    proc = getattr(app.loop, "process", None)
    return {"page": os.getpid(), "loop": None if proc is None else proc.pid,
            "viewers": None if viewers.proc is None else viewers.proc.pid}


def _phase(app: TeleopApp, stamps: Stamps, rate: float, n: int,
           recording: Path | None, seconds: float, fill_history: bool,
           ghosts: Sequence[str] = (), slow: int = 0) -> dict[str, Any]:
    """One phase: ``n`` viewers connected (the first ``slow`` of them reading slowly),
    optionally ``recording`` to that file, with ``ghosts`` (controller names) running
    beside the robot."""
    loop = app.loop
    for name in ghosts:
        loop.call(AddGhost(name))
    if recording is not None:
        loop.call(StartRecording(recording))
    rss_before = rss_bytes()
    viewers = _Viewers(app, n, slow)
    if fill_history:
        full = loop.history.capacity
        _wait_for(lambda: len(loop.history) >= full, 60.0)
    pids = _processes(app, viewers)
    received0 = viewers.received()  # what the viewers have received before the phase
    cpu0 = {k: _cpu_seconds(pid) for k, pid in pids.items()}
    s0, c0, f0 = loop.call(GetStats()), stamps.count, app.frames
    time.sleep(seconds)
    c1, s1, f1 = stamps.count, loop.call(GetStats()), app.frames
    cpu = {f"cpu_{k}": (_cpu_seconds(pid) - cpu0[k]) / seconds for k, pid in pids.items()}
    loop_rss = _rss_mb(pids["loop"])
    ghost_status = loop.ghosts.status()
    loop.call(ClearGhosts())
    seen_end = _counted(app)
    rss_after = rss_bytes()
    if recording is not None:
        loop.call(StopRecording())
    received = viewers.close()
    updates = _updates(received, received0, seconds, slow) if n > slow else []
    starts, ends = stamps.window(c0, c1)
    return {
        "viewers": n,
        "slow_viewers": slow,
        "loop_process": pids["loop"] is not None,
        "recording": recording is not None,
        "ghosts": list(ghost_status.names),
        "ghost_stride": ghost_status.stride,
        "ghost_rate": ghost_status.rate if ghosts else 0.0,
        "ghost_step_us": list(ghost_status.step_us),
        "viewers_counted": min(viewers.seen, seen_end) if n else 0,
        **_figures(_Window(s0, s1, starts, ends, c1 - c0, seconds), rate),
        **cpu,
        "rss_before_mb": rss_before / 2**20,
        "rss_after_mb": rss_after / 2**20,
        "loop_rss_mb": loop_rss,
        "bytes_received_per_viewer_per_s": _bytes_per_viewer_per_s(received, received0,
                                                                   seconds),
        "bytes_per_viewer_per_s_by_kind": _bytes_by_kind(received, received0, seconds),
        "updates_per_s_min": min(updates) if updates else 0.0,
        "updates_per_s_median": float(np.median(updates)) if updates else 0.0,
        "display_frames_per_s": (f1 - f0) / seconds,
    }


def serve_loop(loop: LoopClient, rate: float) -> tuple[TeleopApp, threading.Thread]:
    """A :class:`TeleopApp` serving ``loop`` on a free loopback port, its display thread
    running (the loop is stopped if the app cannot start)."""
    try:
        with _quiet():
            app = TeleopApp(host="127.0.0.1", port=free_port(), rate=rate, loop=loop)
    except BaseException:
        loop.stop()
        raise
    display = threading.Thread(target=app.run_forever, name="bench-display", daemon=True)
    display.start()
    return app, display


def served_loop(rate: float, viewer_counts: Sequence[int], seconds: float,
                recording_phase: bool = False, fill_history: bool = True,
                ghost_sets: Sequence[Sequence[str]] = (), *, process: bool = True,
                recording_counts: Sequence[int] | None = None, slow_phase: bool = False,
                ) -> list[dict[str, Any]]:
    """The app's control loop served by viser, measured with 0, 1, ... headless viewers.

    One :class:`~mmteleop_app.teleop.TeleopApp` (its display thread running, the loop
    as ``mmteleop serve`` runs it: with ``process`` in a process of its own, else on a
    thread of this one; real-time where permitted) on a free loopback port, the target
    dragged around all the time (:class:`_Mover`); for each viewer count the robot is
    reset to its home configuration (the arm drifts in its null space while the target
    circles, and a step near a joint limit takes the slower general path: every phase
    sees the same motion), a separate process connects the viewers, the phase starts
    once ``server.get_clients()`` counts them all and (``fill_history``) the plots'
    history window has filled again (every chart then carries its full width, as in a
    long session), and lasts ``seconds``. With ``recording_phase`` more phases repeat
    ``recording_counts`` viewers (default: the largest count) with the session recorded
    (to a temporary folder); with ``slow_phase`` one phase has 8 viewers of which one
    reads slowly (issue 17, item 4). Then one phase with one viewer per entry of
    ``ghost_sets``: those ghost robots (:mod:`mmteleop.runtime.ghosts`) beside the robot.

    Returns:
        One dict per phase: achieved rate, fraction of deadlines met (the loop's own
        rule: started within a quarter period, not dropped), period error percentiles,
        step times (the robot's ``Simulation.step``; with ``process`` the whole tick)
        and tick times (the whole tick, ghosts included), CPU of each process, RSS,
        viewers counted, bytes they received and scene updates per second, whether it
        recorded, the ghosts and the rate they stepped at.
    """
    stamps: Stamps
    loop: LoopClient
    if process:
        remote = RemoteLoop(LoopSpec(rate=rate, realtime=True, stats_window=max(1.0, seconds)))
        remote.start()
        stamps, loop = _RingStamps(remote), remote
    else:
        stamps = StampedSimulation()
        loop = ControlLoop(stamps, rate=rate, history_rate=20.0,
                           stats_window=max(1.0, seconds), realtime=True)
    app, display = serve_loop(loop, rate)
    plan = _plan(viewer_counts, recording_phase, recording_counts, slow_phase, ghost_sets)
    phases: list[dict[str, Any]] = []
    scratch = tempfile.TemporaryDirectory(prefix="mmteleop-bench-")
    try:
        with warnings.catch_warnings():
            # The display thread may sync a viewer that just left: viser warns, harmlessly.
            warnings.filterwarnings("ignore", message="Queued a .* on a closed connection")
            time.sleep(0.3)  # let the loop settle
            for n, recording, ghosts, slow in plan:
                loop.call(Reset())
                if not _wait_for(lambda: loop.latest.t < 0.1, 5.0):
                    raise RuntimeError("the served loop did not reset")
                with _Mover(loop):
                    path = Path(scratch.name) / "served.mcap" if recording else None
                    phases.append(_phase(app, stamps, rate, n, path, seconds, fill_history,
                                         ghosts, slow))
    finally:
        with _quiet():
            app.close()
        display.join(2.0)
        scratch.cleanup()
    return phases


def _plan(viewer_counts: Sequence[int], recording_phase: bool,
          recording_counts: Sequence[int] | None, slow_phase: bool,
          ghost_sets: Sequence[Sequence[str]]) -> list[tuple[int, bool, tuple[str, ...], int]]:
    """The phases of :func:`served_loop`: ``(viewers, recording, ghosts, slow viewers)``."""
    plan: list[tuple[int, bool, tuple[str, ...], int]] = [
        (n, False, (), 0) for n in viewer_counts]
    if recording_phase and viewer_counts:
        counts = recording_counts or (max(viewer_counts),)
        plan += [(n, True, (), 0) for n in counts]
    if slow_phase:
        plan.append((8, False, (), 1))
    plan += [(1, False, tuple(names), 0) for names in ghost_sets]
    return plan
