"""The page never waits on the control loop (issue 23): the three attacks, one test each.

* the loop's process stopped (SIGSTOP) for 10 s: viewers keep getting status that says
  so, a new browser gets its page, the operator's values are not called invalid, and
  ``serve`` stops soon after SIGTERM;
* 10,000 gizmo updates in 10 s from the operator's socket: other browsers keep getting
  updates, a new browser gets its page, the last pose is applied;
* 10,000 ε updates on one socket: applied in the order sent, the last one applied.

Sent over the websocket as a browser does (tests/_viser_ws.py), on 127.0.0.1 only.
Times are measured and printed (``-s``); each condition is waited on with a deadline,
never raced. The figures of one run are in docs/reliability.md.
"""

from __future__ import annotations

import asyncio
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import msgspec
import numpy as np
import pytest
from _procs import children, segments_of
from _viser_ws import WsClient, connect, decode_frame, served_app, uuid, wait_until

from mmteleop.io.recording import read_recording
from mmteleop.runtime.commands import SetEps, StartRecording, StopRecording

REPO = Path(__file__).resolve().parent.parent
GIZMO = "/target_gizmo"
FLOOD = 10_000
NEW_PAGE_DEADLINE = 5.0
"""A new browser's controls are built within this [s] (issue 23)."""
VIEWER_GAP = 0.5
"""No viewer goes longer than this without an update [s] (issue 23)."""


class Watcher(WsClient):
    """A headless browser that keeps when each frame came and (``texts``) the texts it
    carried; it acknowledges what it is sent as a browser does."""

    def __init__(self, port: int, texts: bool = True) -> None:
        self.arrivals: list[float] = []
        self.texts: list[tuple[float, str]] = []
        self._decode = texts
        self._lock = threading.Lock()
        super().__init__(port, keep_files=True, ack=True)

    def _keep_files(self, frame: bytes) -> None:
        now = time.monotonic()
        texts = [str(m) for m in decode_frame(frame)] if self._decode else []
        with self._lock:
            self.arrivals.append(now)
            self.texts.extend((now, t) for t in texts)

    def seen(self, text: str, since: float = 0.0) -> list[float]:
        """When frames holding ``text`` arrived (after ``since``)."""
        with self._lock:
            return [t for t, s in self.texts if t >= since and text in s]

    def longest_gap(self, start: float, end: float) -> float:
        """The longest time without a frame between ``start`` and ``end`` [s]."""
        with self._lock:
            times = [start, *[t for t in self.arrivals if start < t < end], end]
        return float(np.max(np.diff(times)))


def _new_page_seconds(app: Any) -> float:
    """Open one more browser; seconds until its controls are built (NaN: not in 60 s)."""
    t0 = time.monotonic()
    client, _view = connect(app)
    took = time.monotonic() - t0
    client.close()
    return took


@pytest.fixture(params=["process", "thread"])
def app(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[Any]:
    with served_app(tmp_path, loop_process=request.param == "process") as app:
        yield app


# ------------------------------------------------------------ (a) the loop stopped


def test_a_stopped_loop_never_stops_the_page(tmp_path: Path) -> None:
    """``kill -STOP`` of the loop's process for 10 s (the process loop only: a thread
    cannot be stopped alone)."""
    with served_app(tmp_path, loop_process=True) as app:
        loop = app.loop
        operator = Watcher(app.port)
        assert wait_until(lambda: len(app.views) == 1 and app.seat.operator is not None)
        (op_view,) = app.views.values()
        viewer = Watcher(app.port)
        assert wait_until(lambda: len(app.views) == 2)
        op_eps = uuid(op_view.eps)
        operator.gui_update(op_eps, 0.3)
        assert wait_until(lambda: loop.status().command.eps == pytest.approx(0.3))
        pid = loop.process.pid
        os.kill(pid, signal.SIGSTOP)
        stopped = time.monotonic()
        try:
            for value in np.linspace(0.35, 0.8, 30):  # the operator slides on
                operator.gui_update(op_eps, float(value))
                time.sleep(0.05)
            new_page = _new_page_seconds(app)
            told = wait_until(lambda: len(viewer.seen("not responding", stopped)) >= 3,
                              timeout=30.0)
            time.sleep(max(0.0, 10.0 - (time.monotonic() - stopped)))
            during = viewer.seen("not responding", stopped)
            gap = viewer.longest_gap(stopped + 2.0, time.monotonic())
        finally:
            os.kill(pid, signal.SIGCONT)
        print(f"\n(a) loop stopped 10 s: new page in {new_page:.2f} s, {len(during)} frames "
              f"saying 'not responding', longest gap of a viewer {gap:.2f} s")
        assert told and new_page < NEW_PAGE_DEADLINE
        assert gap < 1.5  # the text changes each second it lasts
        # Continued: the newest value is applied, nothing was called invalid.
        assert wait_until(lambda: loop.status().command.eps == pytest.approx(0.8), timeout=30.0)
        assert wait_until(lambda: op_view.eps.value == pytest.approx(0.8))
        assert not operator.seen("Invalid")
        assert wait_until(lambda: loop.last_error is None, timeout=10.0)
        operator.close()
        viewer.close()


def test_a_serve_stops_soon_after_sigterm_while_its_loop_is_stopped(tmp_path: Path) -> None:
    """``mmteleop serve --record F``; SIGSTOP its loop's process, then SIGTERM ``serve``:
    it stops (and the recording is finalised: the stopped loop is continued to do it)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    rec = tmp_path / "r.mcap"
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [str(REPO), str(REPO / "app"), os.environ.get("PYTHONPATH", "")]))
    proc = subprocess.Popen([sys.executable, "-m", "mmteleop", "serve", "--port", str(port),
                             "--record", str(rec), "--no-realtime"], cwd=tmp_path, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        assert proc.stdout is not None
        for line in proc.stdout:  # the page serves at once; the loop runs from "ready"
            if "mmteleop: ready" in line:
                break
        client = WsClient(port)
        (loop_pid,) = [pid for pid in children(proc.pid) if segments_of(pid)]
        time.sleep(1.0)
        os.kill(loop_pid, signal.SIGSTOP)
        time.sleep(3.0)  # the display thread keeps asking: nothing may block on it
        t0 = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=60)
        took = time.monotonic() - t0
        client.close(abort=True)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
    print(f"\n(a) serve stopped {took:.2f} s after SIGTERM, its loop stopped")
    assert proc.returncode == 0, out
    assert "Traceback" not in out, out
    assert took < 3.0, out
    assert not read_recording(rec).truncated


# ------------------------------------------------------------ (b) a flood of gizmo updates


def _flood(client: WsClient, view: Any, poses: np.ndarray, seconds: float) -> float:
    """Drag the gizmo through ``poses`` over about ``seconds`` (sent from the client's
    own event loop, as a browser's tab sends); when the last was sent."""
    owner, rest = str(view.id), (1.0, 0.0, 0.0, 0.0)

    async def drag() -> float:
        ws = client._ws
        await ws.send(msgspec.msgpack.encode({
            "type": "TransformControlsDragStartMessage", "name": GIZMO, "owner": owner}))
        t0 = time.monotonic()
        per = seconds / len(poses)
        for i, p in enumerate(poses):
            await ws.send(msgspec.msgpack.encode({
                "type": "TransformControlsUpdateMessage", "name": GIZMO, "wxyz": rest,
                "position": tuple(float(v) for v in p), "owner": owner}))
            ahead = t0 + (i + 1) * per - time.monotonic()
            if ahead > 0:
                await asyncio.sleep(ahead)
        return time.monotonic()

    return asyncio.run_coroutine_threadsafe(drag(), client._loop).result(300.0)


def test_b_a_gizmo_flood_never_stops_the_others(app: Any) -> None:
    operator, op_view = connect(app)
    assert wait_until(lambda: app.seat.is_operator(op_view.id))
    viewer = Watcher(app.port, texts=False)
    assert wait_until(lambda: len(app.views) == 2)
    k = np.arange(FLOOD)
    poses = np.stack([1.0 + 0.5 * np.sin(k / 300), 0.3 * np.cos(k / 200),
                      0.6 + 0.2 * np.sin(k / 500)], axis=1)
    poses[-1] = (1.234, -0.321, 0.777)
    new_page: list[float] = []
    opener = threading.Timer(3.0, lambda: new_page.append(_new_page_seconds(app)))
    start = time.monotonic()
    opener.start()
    sent = _flood(operator, op_view, poses, 10.0)
    opener.join(60.0)
    last = poses[-1]
    applied = wait_until(lambda: np.allclose(app.loop.status().command.p_world_target, last),
                         timeout=30.0, period=0.002)
    lag = time.monotonic() - sent
    gap = viewer.longest_gap(start, sent)
    print(f"\n(b) {FLOOD} gizmo updates in {sent - start:.1f} s: new page in "
          f"{new_page[0] if new_page else float('nan'):.2f} s, longest gap of a viewer "
          f"{gap:.3f} s, last pose applied {lag * 1e3:.0f} ms after the last update, "
          f"{getattr(getattr(op_view, 'requests', None), 'superseded', '?')} values "
          "superseded")
    assert applied, app.loop.status().command.p_world_target
    assert new_page and new_page[0] < NEW_PAGE_DEADLINE
    assert gap < VIEWER_GAP
    assert wait_until(lambda: np.allclose(op_view.target.value, last, atol=1e-9))
    operator.close()
    viewer.close()


# ------------------------------------------------------------ (c) a flood of ε


def test_c_eps_values_are_applied_in_order_and_the_last_one_is(app: Any,
                                                               tmp_path: Path) -> None:
    client, view = connect(app)
    assert wait_until(lambda: app.seat.is_operator(view.id))
    other, other_view = connect(app)
    loop = app.loop
    loop.call(SetEps(0.0))
    path = loop.call(StartRecording(tmp_path / "eps.mcap"))
    values = np.linspace(0.77 / FLOOD, 0.77, FLOOD)  # increasing: an order shows
    t0 = time.monotonic()
    for v in values:
        client.gui_update(uuid(view.eps), float(v))
    sent = time.monotonic()
    assert wait_until(lambda: loop.status().command.eps == 0.77, timeout=60.0)
    assert loop.wait_steps(5, timeout=30.0)
    loop.call(StopRecording())
    took = time.monotonic() - sent
    eps = np.array([s.eps for s in read_recording(path).states])
    seen = eps[np.r_[True, np.diff(eps) != 0]]  # each value applied, in step order
    seen = seen[seen > 0.0]  # (the value before the flood)
    print(f"\n(c) {FLOOD} ε values sent in {sent - t0:.1f} s: {len(seen)} applied, in order; "
          f"the last applied {took * 1e3:.0f} ms after it was sent")
    back = np.flatnonzero(np.diff(seen) <= 0)
    assert back.size == 0, [seen[max(0, i - 2):i + 3] for i in back]  # in the order sent
    assert np.isin(seen, values).all()
    assert seen[-1] == 0.77 and eps[-1] == 0.77  # the last one, and it stays
    assert wait_until(lambda: view.eps.value == 0.77 and other_view.eps.value == 0.77)
    client.close()
    other.close()
