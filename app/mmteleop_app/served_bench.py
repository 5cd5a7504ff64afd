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
from mmteleop.runtime import ControlLoop, LoopStats, ServedLoop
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

    def __init__(self, loop: ServedLoop, radius: float = 0.2, period: float = 6.0) -> None:
        self._loop = loop
        self._radius = radius
        self._period = period
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="bench-mover", daemon=True)

    def __enter__(self) -> _Mover:
        self._loop.set_eps(0.5)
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
            self._loop.set_target(home + offset)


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
    """

    def __init__(self, app: TeleopApp, n: int) -> None:
        self.app = app
        self.seen = 0
        self.proc: subprocess.Popen[str] | None = None
        if n <= 0:
            return
        self.proc = subprocess.Popen(
            [sys.executable, "-c", VIEWER_CODE, str(app.port), str(n), viser.__version__],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
        )
        # Counted by viser, and their controls built by the app (``_on_connect`` runs in
        # viser's thread pool): a phase measures viewers that watch, not the cost of
        # their arrival.
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline and self.proc.poll() is None:
            self.seen = _counted(app)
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
        """Disconnect them (and wait until viser has let them go); what they received."""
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
        while len(self.app.server.get_clients()) and time.monotonic() < deadline:
            time.sleep(0.02)
        return received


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


def _phase(app: TeleopApp, sim: StampedSimulation, rate: float, n: int,
           recording: Path | None, seconds: float, fill_history: bool,
           ghosts: Sequence[str] = ()) -> dict[str, Any]:
    """One phase: ``n`` viewers connected, optionally ``recording`` to that file, with
    ``ghosts`` (controller names) running beside the robot."""
    loop = app.loop
    for name in ghosts:
        loop.add_ghost(name)
    if recording is not None:
        loop.start_recording(recording)
    rss_before = rss_bytes()
    viewers = _Viewers(app, n)
    if fill_history:
        full = loop.history.capacity
        _wait_for(lambda: len(loop.history) >= full, 60.0)
    received0 = viewers.received()  # what the viewers have received before the phase
    s0, c0, f0 = loop.stats(), sim.count, app.frames
    time.sleep(seconds)
    c1, s1, f1 = sim.count, loop.stats(), app.frames
    ghost_status = loop.ghost_status()
    loop.clear_ghosts()
    seen_end = _counted(app)
    rss_after = rss_bytes()
    if recording is not None:
        loop.stop_recording()
    received = viewers.close()
    starts, ends = sim.window(c0, c1)
    return {
        "viewers": n,
        "recording": recording is not None,
        "ghosts": list(ghost_status.names),
        "ghost_stride": ghost_status.stride,
        "ghost_rate": ghost_status.rate if ghosts else 0.0,
        "ghost_step_us": list(ghost_status.step_us),
        "viewers_counted": min(viewers.seen, seen_end) if n else 0,
        **_figures(_Window(s0, s1, starts, ends, c1 - c0, seconds), rate),
        "rss_before_mb": rss_before / 2**20,
        "rss_after_mb": rss_after / 2**20,
        "bytes_received_per_viewer_per_s": _bytes_per_viewer_per_s(received, received0,
                                                                   seconds),
        "bytes_per_viewer_per_s_by_kind": _bytes_by_kind(received, received0, seconds),
        "display_frames_per_s": (f1 - f0) / seconds,
    }


def served_loop(rate: float, viewer_counts: Sequence[int], seconds: float,
                recording_phase: bool = False, fill_history: bool = True,
                ghost_sets: Sequence[Sequence[str]] = (),
                ) -> list[dict[str, Any]]:
    """The app's control loop served by viser, measured with 0, 1, ... headless viewers.

    One :class:`~mmteleop_app.teleop.TeleopApp` (its display thread running, the control thread
    scheduled as ``mmteleop serve`` does it) on a free loopback port, the target dragged
    around all the time (:class:`_Mover`); for each viewer count the robot is reset to
    its home configuration (the arm drifts in its null space while the target circles,
    and a step near a joint limit takes the slower general path: every phase sees the
    same motion), a separate process connects the viewers, the phase starts once
    ``server.get_clients()`` counts them all and (``fill_history``) the plots' history
    window has filled again (every chart then carries its full width, as in a long
    session), and lasts ``seconds``. With ``recording_phase`` a last phase repeats the
    largest viewer count with the session recorded (to a temporary folder). Then one
    phase with one viewer per entry of ``ghost_sets``: those ghost robots
    (:mod:`mmteleop.runtime.ghosts`) running beside the robot.

    Returns:
        One dict per phase: achieved rate, fraction of deadlines met (the loop's own
        rule: started within a quarter period, not dropped), period error percentiles,
        step times (the robot's ``Simulation.step``) and tick times (the whole tick,
        ghosts included), RSS before/after, viewers counted and bytes they received,
        whether it recorded, the ghosts and the rate they stepped at.
    """
    sim = StampedSimulation()
    # As `mmteleop serve` runs it (mmteleop_app.teleop.default_loop): real-time where permitted.
    loop = ControlLoop(sim, rate=rate, history_rate=20.0, stats_window=max(1.0, seconds),
                       realtime=True)
    with _quiet():
        app = TeleopApp(host="127.0.0.1", port=free_port(), rate=rate, loop=loop)
    display = threading.Thread(target=app.run_forever, name="bench-display", daemon=True)
    display.start()
    plan: list[tuple[int, bool, Sequence[str]]] = [(n, False, ()) for n in viewer_counts]
    if recording_phase and viewer_counts:
        plan.append((max(viewer_counts), True, ()))
    plan += [(1, False, tuple(names)) for names in ghost_sets]
    phases: list[dict[str, Any]] = []
    scratch = tempfile.TemporaryDirectory(prefix="mmteleop-bench-")
    try:
        with warnings.catch_warnings():
            # The display thread may sync a viewer that just left: viser warns, harmlessly.
            warnings.filterwarnings("ignore", message="Queued a .* on a closed connection")
            time.sleep(0.3)  # let the loop settle
            for n, recording, ghosts in plan:
                loop.reset()
                if not _wait_for(lambda: loop.latest.t < 0.1, 5.0):
                    raise RuntimeError("the served loop did not reset")
                with _Mover(loop):
                    path = Path(scratch.name) / "served.mcap" if recording else None
                    phases.append(_phase(app, sim, rate, n, path, seconds, fill_history,
                                         ghosts))
    finally:
        with _quiet():
            app.close()
        display.join(2.0)
        scratch.cleanup()
    return phases
