"""The bench's drag phases: viser's event loop while the operator drags the gizmo at
60 Hz over the websocket, as a browser does (issue 23, item 2).

Every GUI handler runs on viser's event loop; one that waited on the control loop would
hold every browser's websocket while it waits. This measures what a drag costs there:
an asyncio task on viser's event loop sleeps :data:`PROBE_S` again and again and keeps
how much later than asked it woke up (the event loop's *lag*), while the operator (a
separate process, :func:`mmteleop.bench.viewers.dragger_main`) drags and ``n`` headless
viewers watch. The baseline phase moves the target along the same circle from a thread
of the page (the loop's API, no websocket, no GUI handler), so that the viewers get a
moving scene in both and their updates compare like with like. The loop runs in a
process of its own, as ``mmteleop serve`` runs it.
"""

from __future__ import annotations

import asyncio
import json
import subprocess
import sys
import threading
import time
import warnings
from collections.abc import Sequence
from typing import Any

import numpy as np
import viser

from mmteleop.bench.viewers import DRAGGER_CODE
from mmteleop.runtime import GetStats, LoopSpec, RemoteLoop

from .served_bench import _Mover, _quiet, _updates, _Viewers, _wait_for, serve_loop
from .teleop import TeleopApp

PROBE_S = 0.005
"""How long the lag probe asks to sleep each time [s]."""
DRAG_HZ = 60.0
"""The operator's pose updates per second (a browser's drag at 60 frames a second)."""


class _LagProbe:
    """An asyncio task on ``event_loop`` that measures how late its sleeps end."""

    def __init__(self, event_loop: asyncio.AbstractEventLoop) -> None:
        self.lags: list[float] = []
        self._stop = threading.Event()
        self._done = asyncio.run_coroutine_threadsafe(self._run(), event_loop)

    async def _run(self) -> None:
        while not self._stop.is_set():
            t0 = time.perf_counter()
            await asyncio.sleep(PROBE_S)
            self.lags.append(time.perf_counter() - t0 - PROBE_S)

    def stop(self) -> dict[str, float]:
        """End it; p50, p99 and max of the lag [ms] and the probes taken."""
        self._stop.set()
        self._done.result(10.0)
        lag = np.maximum(np.asarray(self.lags), 0.0) * 1e3
        if not lag.size:
            return {"lag_p50_ms": 0.0, "lag_p99_ms": 0.0, "lag_max_ms": 0.0, "probes": 0}
        return {"lag_p50_ms": float(np.median(lag)),
                "lag_p99_ms": float(np.percentile(lag, 99)),
                "lag_max_ms": float(lag.max()), "probes": int(lag.size)}


class _Dragger:
    """The operator's process (:func:`mmteleop.bench.viewers.dragger_main`): connected
    before any viewer, so that it holds the seat (loopback, no token: the first page in
    operates)."""

    def __init__(self, app: TeleopApp) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-c", DRAGGER_CODE, str(app.port), viser.__version__,
             str(DRAG_HZ)], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        assert self.proc.stdout is not None
        json.loads(self.proc.stdout.readline())  # connected
        if not _wait_for(lambda: app.seat.operator is not None, 30.0):
            raise RuntimeError("the dragging operator did not get the seat")
        self.owner = str(app.seat.operator)

    def drag(self, seconds: float, center: np.ndarray, radius: float) -> None:
        """Start a drag of ``seconds`` (returns at once)."""
        assert self.proc.stdin is not None
        x, y, z = map(float, center)
        self.proc.stdin.write(f"drag {seconds} {self.owner} {x} {y} {z} {radius}\n")
        self.proc.stdin.flush()

    def result(self) -> dict[str, Any]:
        """What the drag just started sent (waits for its end)."""
        assert self.proc.stdout is not None
        return dict(json.loads(self.proc.stdout.readline()))

    def close(self) -> None:
        """Disconnect it."""
        try:
            self.proc.communicate(input="", timeout=15.0)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(5.0)


def _phase(app: TeleopApp, viewers: _Viewers, dragger: _Dragger | None,
           seconds: float) -> dict[str, Any]:
    loop = app.loop
    event_loop = app.asks.event_loop
    assert event_loop is not None  # learnt from the first client
    received0 = viewers.received()
    s0 = loop.call(GetStats())
    cmd0 = loop.status().command.p_world_target.copy()
    probe = _LagProbe(event_loop)
    if dragger is not None:
        dragger.drag(seconds, cmd0, 0.05)
        sent = dragger.result()
    else:  # the same circle, set from a thread of the page: the viewers' baseline
        with _Mover(loop, radius=0.05, period=4.0):
            time.sleep(seconds)
        sent = {"sent": 0, "late_max_s": 0.0}
    lag = probe.stop()
    s1 = loop.call(GetStats())
    steps = max(1, s1.steps - s0.steps)
    missed = s1.late_steps - s0.late_steps + s1.dropped_steps - s0.dropped_steps
    updates = _updates(viewers.received(), received0, seconds, 0)
    return {"viewers": viewers.seen, "drag": dragger is not None, **lag,
            "drag_updates_sent": int(sent["sent"]),
            "drag_late_max_ms": 1e3 * float(sent["late_max_s"]),
            "target_moved": bool(not np.array_equal(loop.status().command.p_world_target, cmd0)),
            "updates_per_s_min": min(updates) if updates else 0.0,
            "updates_per_s_median": float(np.median(updates)) if updates else 0.0,
            "on_time_fraction": 1.0 - missed / steps, "loop_steps": steps}


def drag_lag(rate: float = 1000.0, viewer_counts: Sequence[int] = (8, 50),
             seconds: float = 10.0) -> list[dict[str, Any]]:
    """For each viewer count: a phase with the target moved from the page's own thread,
    then one with the operator's 60-Hz drag over the websocket; viser's event-loop lag
    and the viewers' scene updates in each.

    Returns:
        One dict per phase: ``viewers``, ``drag``, ``lag_p50_ms`` / ``lag_p99_ms`` /
        ``lag_max_ms`` (how late a 5-ms sleep on viser's event loop ended),
        ``updates_per_s_min`` / ``_median`` (scene updates each viewer got), the drag's
        updates sent and whether the target moved, the loop's on-time fraction.
    """
    loop = RemoteLoop(LoopSpec(rate=rate, realtime=True, stats_window=max(1.0, seconds)))
    loop.start()
    app, display = serve_loop(loop, rate)
    phases: list[dict[str, Any]] = []
    try:
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message="Queued a .* on a closed connection")
            dragger = _Dragger(app)
            try:
                for n in viewer_counts:
                    viewers = _Viewers(app, n, others=1)  # besides the dragger
                    try:
                        for drag in (False, True):
                            phases.append(_phase(app, viewers, dragger if drag else None,
                                                 seconds))
                    finally:
                        viewers.close()
            finally:
                dragger.close()
    finally:
        with _quiet():
            app.close()
        display.join(2.0)
    return phases
