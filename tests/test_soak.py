"""Soak: the served loop at 1 kHz with a viewer and a recording, for a while.

Short by default (CI: 15 s each); the long run is the same test with an environment
flag::

    MMTELEOP_SOAK_SECONDS=600 MMTELEOP_SOAK_VIEWERS=8 python -m pytest -s tests/test_soak.py

Both ways of serving the loop: in a process of its own (as ``mmteleop serve`` does,
issue 17) and on a thread of the page's process (``--loop-thread``). It checks that
nothing drifts or grows: the loop rate of the last third against the first, the resident
memory of the last third against the first, in each process (history, plots and trails
are windowed, so it must level off), and that the recording holds exactly one message
per step that ran while it recorded.
"""

from __future__ import annotations

import os
import socket
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from _viser_ws import WsClient, wait_until

from mmteleop.bench import rss_bytes
from mmteleop.io.recording import read_recording
from mmteleop.runtime.commands import GetStats, SetEps, SetTarget

SECONDS = float(os.environ.get("MMTELEOP_SOAK_SECONDS", "15"))
RATE = float(os.environ.get("MMTELEOP_SOAK_RATE", "1000"))
VIEWERS = int(os.environ.get("MMTELEOP_SOAK_VIEWERS", "1"))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _rss_of(pid: int) -> int:
    """Resident memory of process ``pid`` [B]."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) * 1024
    return 0


@pytest.mark.parametrize("mode", ["process", "thread"])
def test_soak(tmp_path: Path, mode: str) -> None:  # noqa: PLR0915 - one session, phase by phase
    from mmteleop.runtime import LoopSpec, RemoteLoop
    from mmteleop_app.teleop import TeleopApp, default_loop
    from mmteleop_app.trails import CHUNK_SECONDS

    loop: Any
    if mode == "process":
        loop = RemoteLoop(LoopSpec(rate=RATE))
        loop.start()
    else:
        loop = default_loop(RATE)
    record = tmp_path / "soak.mcap"
    app = TeleopApp(host="127.0.0.1", port=_free_port(), record=record, loop=loop)
    th = threading.Thread(target=app.run_forever, daemon=True)
    th.start()
    viewers = [WsClient(app.port) for _ in range(VIEWERS)]
    loop_pid = loop.process.pid if mode == "process" else None

    def loop_rss() -> int:
        return _rss_of(loop_pid) if loop_pid is not None else 0

    # (wall time, steps, rss, viewer msgs, the loop process's rss)
    samples: list[tuple[float, int, int, int, int]] = []
    try:
        assert wait_until(lambda: len(app.views) == VIEWERS, timeout=30.0)
        loop.call(SetEps(0.5))
        home = loop.latest.p_world_ee.copy()
        t0 = time.perf_counter()
        k = 0
        while (now := time.perf_counter()) - t0 < SECONDS:
            # Keep the robot busy: a new target every 2 s, around home.
            if now - t0 >= 2.0 * k:
                k += 1
                angle = 0.7 * k
                loop.call(SetTarget(home + 0.25 * np.array([np.cos(angle), np.sin(angle), 0.2])))
            samples.append((now, loop.step_count, rss_bytes(), min(v.messages for v in viewers),
                            loop_rss()))
            time.sleep(0.5)
        samples.append((time.perf_counter(), loop.step_count, rss_bytes(),
                        min(v.messages for v in viewers), loop_rss()))
        history_len = len(loop.history)
        trail = app.scene.ee_trail.segment_count
        viewer_msgs = min(v.messages for v in viewers)
        stats = loop.call(GetStats())
    finally:
        for v in viewers:
            v.close()
        app.close()
        th.join(timeout=5)
    steps_run = loop.step_count
    if mode == "process":  # it recorded from the step it was asked to on
        steps_run -= loop.status().recording_from

    t = np.array([s[0] for s in samples]) - samples[0][0]
    steps = np.array([s[1] for s in samples], dtype=float)
    rss = np.array([s[2] for s in samples], dtype=float) / 2**20
    msgs = np.array([s[3] for s in samples])
    loop_mb = np.array([s[4] for s in samples], dtype=float) / 2**20
    third = t[-1] / 3.0
    first = (t <= third)
    last = (t >= 2.0 * third)

    def rate(mask: np.ndarray) -> float:
        i, j = np.nonzero(mask)[0][[0, -1]]
        return float((steps[j] - steps[i]) / (t[j] - t[i]))

    r_first, r_last = rate(first), rate(last)
    rss_first, rss_last = float(np.median(rss[first])), float(np.median(rss[last]))
    loop_first, loop_last = float(np.median(loop_mb[first])), float(np.median(loop_mb[last]))
    rec = read_recording(record)
    print(
        f"\nsoak ({mode}) {t[-1]:.0f} s at {RATE:.0f} Hz, {VIEWERS} viewer(s): rate first third "
        f"{r_first:.0f} Hz, "
        f"last third {r_last:.0f} Hz; RSS first third {rss_first:.0f} MB, "
        f"last third {rss_last:.0f} MB (max {rss.max():.0f} MB); loop process "
        f"{loop_first:.0f} -> {loop_last:.0f} MB (max {loop_mb.max():.0f}); {steps_run} steps, "
        f"{len(rec.states)} recorded; history {history_len} samples, trail {trail} "
        f"segments; each viewer got >= {viewer_msgs} messages; since the start "
        f"{stats.late_steps} late, {stats.dropped_steps} dropped; step p99 over the last "
        f"{stats.window_s:.0f} s {stats.step_p99_ms:.3f} ms"
    )
    assert not rec.truncated, rec.warnings
    assert len(rec.states) == steps_run  # one message per step that ran, none lost
    ts = np.array([s.t for s in rec.states])
    assert np.all(np.diff(ts) > 0)
    # Rates: the loop must neither stall nor slow down steadily (work growing with the
    # session's length). How close it gets to RATE is ``mmteleop bench``'s figure; these
    # bounds leave room for a machine busy with other work, whose load may also change
    # between the first and the last third, so they are wide on purpose.
    assert r_first > 0.3 * RATE and r_last > 0.3 * RATE
    assert r_last > 0.6 * r_first  # no drift of the loop rate
    assert rss_last - rss_first < max(30.0, 0.1 * rss_first)  # levels off
    assert loop_last - loop_first < max(20.0, 0.1 * loop_first)  # ... in both processes
    # The trail's oldest chunk keeps its samples until the whole chunk leaves the window
    # (mmteleop_app.trails._still_shown): at most one chunk more than the history.
    assert history_len <= loop.history.capacity
    assert trail < loop.history.capacity + CHUNK_SECONDS * loop.status().history_rate + 1
    # The viewer was served throughout: updates arrived in the first and in the last third
    # (the display's 30 Hz is a target; a busy machine renders fewer frames).
    assert msgs[first][-1] > msgs[first][0] and msgs[last][-1] > msgs[last][0], msgs
    assert viewer_msgs > 2 * t[-1]
