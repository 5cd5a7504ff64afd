"""A browser that cannot keep up (a headless Chromium slowed 6x through the DevTools
protocol) shows the present, not a backlog (issue 16.9; app/mmteleop_app/flow.py).

The page carries the server's clock in every frame (``TeleopApp(display_clock=True)``);
the test reads it back from the DOM and compares it with the server's clock. What the
page shows can be no fresher than the last frame the browser drew, so the bound is set
against the browser's own frame intervals (stamped in the page): on a loaded machine
with software WebGL they reach seconds.
"""

from __future__ import annotations

import os
import threading
from pathlib import Path
from typing import Any

import numpy as np
import pytest

CHROMIUM = Path("/usr/bin/chromium")  # as tests/test_app_browser.py
SECONDS = 20.0
"""How long the throttled page is watched [s] (>= 20 s: a backlog would grow)."""
THROTTLE = 6.0


def _require_chromium() -> None:
    if CHROMIUM.exists():
        return
    if os.environ.get("CI") == "true":
        pytest.fail(f"{CHROMIUM} is missing on CI")
    pytest.skip(f"{CHROMIUM} is not installed")


def test_a_throttled_browser_stays_within_its_own_pace_of_the_server(browser_pool: Any) -> None:
    _require_chromium()
    pytest.importorskip("playwright.sync_api")
    # page_delays runs a Playwright of its own: one per thread, so the session's browsers
    # (conftest.py) are closed first (the next browser test launches them again).
    browser_pool.close()
    from mmteleop_app.browser_bench import page_delays
    from mmteleop_app.served_bench import _Mover, free_port
    from mmteleop_app.teleop import TeleopApp, default_loop

    app = TeleopApp(host="127.0.0.1", port=free_port(), display_clock=True,
                    loop=default_loop(200.0, realtime=False))
    display = threading.Thread(target=app.run_forever, daemon=True)
    display.start()
    raw: dict[str, Any]
    try:
        with _Mover(app.loop):
            raw = page_delays(app.port, SECONDS, THROTTLE, size=(1280, 720),
                              settle=3.0, settle_timeout=180.0)
        held = app.flow.held_total
    finally:
        app.close()
        display.join(5.0)
    delays = np.asarray(raw["delays_s"])
    frames = np.asarray(raw["frame_intervals_s"])
    print(f"\nsettled after {raw['settle_s']:.1f} s; {delays.size} readings over {SECONDS:g} s: "
          f"delay median {np.median(delays):.2f} s, max {delays.max():.2f} s; "
          f"{frames.size + 1} frames, interval median "
          f"{np.median(frames) if frames.size else float('nan'):.2f} s, max "
          f"{frames.max() if frames.size else float('nan'):.2f} s; {held} windows held")
    assert raw["settle_s"] < 180.0, "the page never showed a state less than 3 s old"
    assert delays.size >= 5
    # What it shows is at most two of its own frames (plus 2 s) old, from the first
    # reading to the last: no backlog builds up.
    pace = float(frames.max()) if frames.size else SECONDS
    assert delays.max() <= 2.0 + 2.0 * pace
    half = delays.size // 2
    assert np.median(delays[half:]) <= np.median(delays[:half]) + 1.0 + pace
