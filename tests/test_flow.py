"""What each viewer costs and how a browser that falls behind is paced
(app/mmteleop_app/flow.py, plots.py, trails.py), with headless websocket viewers that
speak viser's protocol and acknowledge like a browser (tests/_viser_ws.py)."""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from _viser_ws import WsClient, served_app, wait_until

from mmteleop.runtime.commands import Pause
from mmteleop_app.plots import PLOTS
from mmteleop_app.served_bench import _Mover
from mmteleop_app.teleop import TeleopApp, default_loop

BUDGET = 100e3
"""Issue 17.1: bytes per viewer per second at default settings."""
MARGIN = 0.8
"""The test's bound is this fraction of :data:`BUDGET`."""


@pytest.fixture()
def app(tmp_path: Path) -> Iterator[TeleopApp]:
    with served_app(tmp_path, loop=default_loop(200.0, realtime=False)) as application:
        yield application


def _id(app: TeleopApp, before: set[int]) -> int:
    assert wait_until(lambda: set(app.views) - before, timeout=60.0)
    (cid,) = set(app.views) - before
    return cid


def _join(app: TeleopApp, **kw: Any) -> tuple[WsClient, int]:
    before = set(app.views)
    client = WsClient(app.port, **kw)
    return client, _id(app, before)


def test_a_viewer_costs_less_than_100_kb_per_second(app: TeleopApp) -> None:
    """A viewer of a moving robot with full charts: bytes over a window, split by kind,
    under the budget with margin; the charts still span their whole window."""
    viewer, cid = _join(app, ack=True)
    try:
        with _Mover(app.loop):
            full = app.loop.history.capacity
            assert wait_until(lambda: len(app.loop.history) >= full, timeout=90.0)
            assert wait_until(lambda: bool(app.flow.delays(cid)), timeout=30.0)
            b0, k0, t0 = viewer.bytes, dict(viewer.by_kind), time.monotonic()
            assert wait_until(lambda: time.monotonic() - t0 >= 6.0, timeout=30.0)
            b1, k1, t1 = viewer.bytes, dict(viewer.by_kind), time.monotonic()
        rate = (b1 - b0) / (t1 - t0)
        split = {k: (k1[k] - k0[k]) / (t1 - t0) for k in k1}
        print(f"\nper viewer: {rate / 1e3:.1f} kB/s "
              + ", ".join(f"{k} {v / 1e3:.1f}" for k, v in split.items()))
        assert rate <= MARGIN * BUDGET
        assert split["scene"] > 1e3 and split["plots"] > 1e3  # both still stream
        assert sum(split.values()) == pytest.approx(rate, rel=0.05)
        snap = app.loop.history.snapshot()
        for handle in app.plots.handles:
            sent = handle._impl.props.data
            assert all(a.dtype == np.float32 for a in sent)  # half the bytes of float64
            x = np.asarray(sent[0], dtype=float)
            assert x.size <= 2 * 42  # 40 buckets of 0.5 s (+ the partial ones)
            assert x[-1] - x[0] >= app.plots.window - 1.0  # the whole window is drawn
            assert x[-1] == 0.0  # the time before the newest sample: it ends now
            assert -x[0] == pytest.approx(float(snap.t[-1] - snap.t[0]), abs=1.0)
        assert len(app.plots.handles) == len(PLOTS)
    finally:
        viewer.close()


def test_a_browser_that_stops_answering_is_held_back_and_catches_up(app: TeleopApp) -> None:
    slow, slow_id = _join(app, ack=True)
    fast, fast_id = _join(app, ack=True)
    mute, mute_id = _join(app)  # never acknowledges: never held
    try:
        with _Mover(app.loop):
            assert wait_until(lambda: bool(app.flow.delays(slow_id))
                              and bool(app.flow.delays(fast_id)), timeout=30.0)
            slow.answering = False
            assert wait_until(lambda: app.flow.lagging(slow_id), timeout=30.0)
            held0 = app.flow.held(slow_id)
            s0, f0, m0 = slow.messages, fast.messages, mute.messages
            assert wait_until(lambda: fast.messages - f0 >= 60, timeout=60.0)
            # A message or two already on their way; nothing after that.
            assert slow.messages - s0 <= 3
            assert mute.messages - m0 >= 30
            assert app.flow.held(slow_id) >= held0
            assert not app.flow.lagging(fast_id) or app.flow.delays(fast_id)
            assert not app.flow.lagging(mute_id)
            slow.resume()
            s1 = slow.messages
            assert wait_until(lambda: slow.messages - s1 >= 30, timeout=60.0)
            assert wait_until(lambda: not app.flow.lagging(slow_id), timeout=30.0)
    finally:
        for c in (slow, fast, mute):
            c.close()


def test_flow_control_off_measures_but_never_holds(tmp_path: Path) -> None:
    with served_app(tmp_path, flow_control=False,
                    loop=default_loop(200.0, realtime=False)) as application:
        viewer, cid = _join(application, ack=True)
        assert wait_until(lambda: bool(application.flow.delays(cid)), timeout=30.0)
        viewer.answering = False
        m0 = viewer.messages
        assert wait_until(lambda: viewer.messages - m0 >= 60, timeout=60.0)
        assert not application.flow.lagging(cid)
        viewer.close()


def test_a_paused_robot_costs_next_to_nothing(app: TeleopApp) -> None:
    """Paused, nothing moves: no chart, trail or pose is sent again."""
    viewer, cid = _join(app, ack=True)
    try:
        assert wait_until(lambda: bool(app.flow.delays(cid)), timeout=30.0)
        app.loop.call(Pause())
        f0 = app.frames
        assert wait_until(lambda: app.frames - f0 >= 20, timeout=60.0)  # settled
        k0, f1 = dict(viewer.by_kind), app.frames
        assert wait_until(lambda: app.frames - f1 >= 60, timeout=60.0)  # 2 s of frames
        k1 = dict(viewer.by_kind)
        assert k1["plots"] == k0["plots"]
        assert k1["scene"] - k0["scene"] < 2_000  # the tint's once-a-second refresh
    finally:
        viewer.close()
