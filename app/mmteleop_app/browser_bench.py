"""The throttled-browser phase of ``mmteleop bench``: how old what a slow browser shows
is (issue 16.9), with and without display flow control (:mod:`mmteleop_app.flow`).

The app runs with its display clock (:func:`~mmteleop_app.flow.add_display_clock`); a
headless Chromium opens the page, its CPU slowed down by the DevTools protocol
(``Emulation.setCPUThrottlingRate``), and reads the clock back from the page a few
times a second: the server's clock minus the clock the page shows is the delay between
a state on the server and its display. The page also stamps every frame it draws
(``requestAnimationFrame``), so the delay can be set against the browser's own pace.
Needs Playwright (``pip install -e ".[dev]"``) and a Chromium; without them the phase
says why it was skipped.
"""

from __future__ import annotations

import contextlib
import shutil
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from .flow import CLOCK_ID

CHROMIUM_ARGS = (
    "--no-sandbox",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--disable-background-networking",
    "--disable-component-update",
    "--no-first-run",
)
"""Chromium's flags (software WebGL, as on a machine without a GPU; as the browser
tests launch it)."""

_FRAMES_JS = ("() => { window.__mmFrames = []; const f = (t) => { window.__mmFrames.push(t);"
              " requestAnimationFrame(f); }; requestAnimationFrame(f); }")
_READ_JS = (f"async () => {{ await new Promise(r => setTimeout(r, 200)); const el = "
            f"document.getElementById('{CLOCK_ID}'); return el ? Number(el.dataset.t) : null; }}")


def chromium_path() -> Path | None:
    """A Chromium to drive: the system's (``/usr/bin/chromium``) or None (Playwright's
    own, if it has one)."""
    found = shutil.which("chromium") or shutil.which("chromium-browser")
    return Path(found) if found else None


def page_delays(port: int, seconds: float, throttle: float = 6.0,
                size: tuple[int, int] = (1400, 900), settle: float = 3.0,
                settle_timeout: float = 120.0) -> dict[str, Any]:
    """Open the page on ``127.0.0.1:port`` in a headless Chromium slowed ``throttle``
    times and read its display clock for ``seconds`` [s], once the page has settled
    (loading the robot's meshes and compiling shaders, slowed down too, takes tens of
    seconds): from the first reading below ``settle`` [s], or after
    ``settle_timeout`` [s] if none comes (then the readings show the backlog).

    Returns:
        ``{"delays_s": [...], "sample_t_s": [...], "frame_intervals_s": [...],
        "settle_s": ...}``: the delay of each reading [s], when it was taken [s since
        the first], the intervals between the frames the page drew meanwhile [s], how
        long the page took to settle [s].

    Raises:
        ImportError: Playwright is not installed.
    """
    from playwright.sync_api import sync_playwright

    exe = chromium_path()
    with sync_playwright() as pw:
        browser = pw.chromium.launch(
            executable_path=None if exe is None else str(exe), headless=True,
            args=list(CHROMIUM_ARGS))
        try:
            page = browser.new_page(viewport={"width": size[0], "height": size[1]})
            page.goto(f"http://127.0.0.1:{port}/", timeout=180_000)
            page.wait_for_function(f"document.getElementById('{CLOCK_ID}') !== null",
                                   timeout=180_000)
            cdp = page.context.new_cdp_session(page)
            cdp.send("Emulation.setCPUThrottlingRate", {"rate": float(throttle)})
            t_settle = time.monotonic()
            while time.monotonic() - t_settle < settle_timeout:
                shown = page.evaluate(_READ_JS)
                if shown is not None and time.monotonic() - float(shown) < settle:
                    break
            settled = time.monotonic() - t_settle
            page.evaluate(_FRAMES_JS)
            delays, when = [], []
            t0 = time.monotonic()
            while (now := time.monotonic()) - t0 < seconds:
                shown = page.evaluate(_READ_JS)
                now = time.monotonic()
                if shown is not None:
                    delays.append(now - float(shown))
                    when.append(now - t0)
            stamps = np.asarray(page.evaluate("() => window.__mmFrames"), dtype=float)
        finally:
            browser.close()
    return {"delays_s": delays, "sample_t_s": when, "settle_s": settled,
            "frame_intervals_s": (np.diff(stamps) / 1e3).tolist()}


def _summary(raw: dict[str, Any]) -> dict[str, Any]:
    d = np.asarray(raw["delays_s"], dtype=float)
    f = np.asarray(raw["frame_intervals_s"], dtype=float)
    half = d.size // 2
    return {
        "settle_s": float(raw["settle_s"]),
        "samples": int(d.size),
        "delay_median_s": float(np.median(d)) if d.size else None,
        "delay_p95_s": float(np.percentile(d, 95)) if d.size else None,
        "delay_max_s": float(np.max(d)) if d.size else None,
        "delay_median_first_half_s": float(np.median(d[:half])) if half else None,
        "delay_median_second_half_s": float(np.median(d[half:])) if half else None,
        "frames": int(f.size + 1) if f.size else 0,
        "frame_interval_median_s": float(np.median(f)) if f.size else None,
        "frame_interval_max_s": float(np.max(f)) if f.size else None,
    }


def throttled_browser(seconds: float = 30.0, throttle: float = 6.0,
                      flow_control: bool = True, rate: float = 1000.0) -> dict[str, Any]:
    """The served app (target circling, as in the served phases) watched by one
    throttled browser for ``seconds``; its display delay and frame pace.

    Returns:
        ``{"available": False, "note": ...}`` without Playwright or a Chromium, else
        :func:`page_delays` summarised (median, p95, max delay [s]; medians of the
        first and second half, to show a backlog growing; frame intervals [s]) with
        ``flow_control``, ``throttle``, ``seconds`` and ``held_windows``.
    """
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        return {"available": False, "flow_control": flow_control,
                "note": 'needs Playwright: pip install -e ".[dev]"'}
    from .served_bench import _Mover, _quiet, free_port
    from .teleop import TeleopApp, default_loop

    with _quiet():
        app = TeleopApp(host="127.0.0.1", port=free_port(), loop=default_loop(rate),
                        flow_control=flow_control, display_clock=True)
    display = threading.Thread(target=app.run_forever, name="bench-display", daemon=True)
    display.start()
    try:
        with _Mover(app.loop):
            raw = page_delays(app.port, seconds, throttle)
        held = app.flow.held_total
    except Exception as exc:  # no browser binary, a page that never loads
        return {"available": False, "flow_control": flow_control,
                "note": f"{type(exc).__name__}: {str(exc).splitlines()[0][:120]}"}
    finally:
        with _quiet(), contextlib.suppress(Exception):
            app.close()
        display.join(2.0)
    return {"available": True, "flow_control": flow_control, "throttle": throttle,
            "seconds": seconds, "held_windows": held, **_summary(raw)}
