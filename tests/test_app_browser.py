"""End-to-end tests of the teleoperation page in a real (headless) Chromium."""

from __future__ import annotations

import io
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

import numpy as np
import pytest
from _viser_ws import served_app

from mmteleop.runtime.commands import SetEps, SetTarget, StartRecording, StopRecording

REPO = Path(__file__).resolve().parent.parent
CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = [
    "--no-sandbox",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--disable-background-networking",
    "--disable-component-update",
    "--no-first-run",
    "--disable-accelerated-2d-canvas",  # (the plots' 2D canvases: in software, at once)
    "--disable-gpu-rasterization",
]
ARTIFACTS = REPO / "test-artifacts"

EPS_LABEL = "ε (0 = "
TYPED_EPS = 0.35
TYPED_TARGET = (1.25, 0.45, 0.65)
SMALL = (1280, 720)  # the smallest window the page is made for


def _require_chromium() -> None:
    if CHROMIUM.exists():
        return
    if os.environ.get("CI") == "true":
        pytest.fail(f"{CHROMIUM} is missing on CI")
    pytest.skip(f"{CHROMIUM} is not installed")


_MAIN_CANVAS_JS = (
    "[...document.querySelectorAll('canvas')].findIndex("
    "c => c.width > 300 && c.height > 300 && !c.closest('.uplot'))"
)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _wait_for_port(port: int, timeout: float = 60.0, proc: subprocess.Popen | None = None) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc is not None and proc.poll() is not None:
            out = proc.stdout.read() if proc.stdout else ""
            raise AssertionError(f"server exited early ({proc.returncode}):\n{out}")
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=0.5):
                return
        except OSError:
            time.sleep(0.2)
    raise AssertionError(f"nothing listens on port {port} after {timeout} s")


@pytest.fixture()
def launch(browser_pool: Any) -> Iterator[Any]:
    """Factory of headless Chromium instances (one per simulated user: separate GPU
    processes, so one page's software rendering does not starve the other's).

    The browsers are the session's (``browser_pool`` of conftest.py: launched once, not
    per test); what a test opened in them is closed when it ends."""
    _require_chromium()
    pytest.importorskip("playwright.sync_api")
    handed: list[int] = []

    def new_browser() -> Any:
        handed.append(len(handed))
        return browser_pool.get(handed[-1])

    try:
        yield new_browser
    finally:
        for k in handed:
            browser_pool.release(k)


def _open(browser: Any, port: int, size: tuple[int, int] = (1600, 1000),
          query: str = "") -> Any:
    """A page of the app at ``port`` (``query``: URL parameters, e.g. ``"fixedDpr=1"``)."""
    # Software WebGL on a shared machine is slow: a second page can take half a minute.
    page = browser.new_page(viewport={"width": size[0], "height": size[1]})
    page.set_default_timeout(60_000)
    page.goto(f"http://127.0.0.1:{port}/" + (f"?{query}" if query else ""), timeout=120_000)
    page.wait_for_function(_MAIN_CANVAS_JS + " >= 0", timeout=120_000)
    page.get_by_text(EPS_LABEL).first.wait_for(timeout=120_000)
    return page


def _row(page: Any, label: str) -> Any:
    """The viser input row whose label starts with ``label``."""
    return page.locator("div.mantine-Flex-root", has=page.get_by_text(label)).first


def _eps_input(page: Any) -> Any:
    # viser's slider is not an <input type=range>; the number box next to it is.
    return _row(page, EPS_LABEL).locator(".mantine-NumberInput-root input").first


def _target_inputs(page: Any) -> Any:
    return _row(page, "Target [m]").locator("input")


def _type(locator: Any, value: float) -> None:
    locator.fill(f"{value:g}")
    locator.press("Enter")


def _type_anyway(locator: Any, value: float) -> None:
    """Type into a box the page has disabled, as a crafted client could.

    React disables the box again whenever it re-renders it (a server update of the same
    widget, e.g. the push-back of a refused value): enable it right before typing, and
    again if a re-render won that race.
    """
    from playwright.sync_api import TimeoutError as PlaywrightTimeout

    for _ in range(5):
        locator.evaluate("e => e.removeAttribute('disabled')")
        try:
            locator.fill(f"{value:g}", timeout=10_000)
            locator.press("Enter", timeout=10_000)
            return
        except PlaywrightTimeout:
            continue
    raise AssertionError(f"could not type {value:g} into a disabled box")


def _dismiss_notifications(page: Any, wait: float = 0.0) -> None:
    """Close the toasts (e.g. viser's "Software WebGL rendering detected")."""
    buttons = page.locator(".mantine-Notification-closeButton")
    if wait > 0.0:
        try:
            buttons.first.wait_for(timeout=wait * 1000.0)
        except Exception:
            return
    for btn in buttons.all():
        try:
            btn.click(timeout=1000, force=True)
        except Exception:
            pass


def _canvas_is_not_blank(page: Any) -> float:
    from PIL import Image

    index = page.evaluate(_MAIN_CANVAS_JS)
    # A screenshot of the page clipped to the canvas: an element screenshot first waits
    # for the element to be "stable" over animation frames, which a page rendering in
    # software on a busy machine may not reach within any timeout.
    box = page.locator("canvas").nth(index).bounding_box()
    if box is None:
        return 0.0
    png = page.screenshot(clip=box)
    img = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=float)
    return float(img.reshape(-1, 3).std(axis=0).max())


def _reads(box: Any, value: float, tol: float = 1e-9) -> bool:
    """True if the number ``box`` shows ``value`` within ``tol``."""
    try:
        return abs(float(box.input_value()) - value) < tol
    except ValueError:  # empty or half-typed
        return False


def _wait_until(cond: Any, timeout: float = 60.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.1)
    return bool(cond())


def _typed(states: Any) -> np.ndarray:
    """Which recorded states carry the typed ε and target."""
    eps = np.array([s.eps for s in states])
    targets = np.array([s.p_world_target for s in states]).reshape(-1, 3)
    return (np.abs(eps - TYPED_EPS) < 1e-9) & np.all(np.abs(targets - TYPED_TARGET) < 1e-9,
                                                       axis=1)


def _typed_steps(record: Path) -> int:
    """Steps with the typed values in the part of the recording flushed so far."""
    from mmteleop.io.recording import read_recording

    try:
        return int(_typed(read_recording(record).states).sum())
    except Exception:  # not created yet, or caught between two writes of its header
        return 0


# --------------------------------------------------------------------------------------


@pytest.fixture()
def served(tmp_path: Path) -> Iterator[tuple[int, Path, subprocess.Popen]]:
    """``serve()`` in a subprocess (so Ctrl-C is real), recording to ``tmp_path``."""
    port = _free_port()
    record = tmp_path / "session.mcap"
    code = (
        "from pathlib import Path; from mmteleop_app.serving import serve; "
        f"serve(host='127.0.0.1', port={port}, rate=200.0, record=Path({str(record)!r}))"
    )
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.Popen(
        [sys.executable, "-c", code],
        cwd=tmp_path,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        _wait_for_port(port, proc=proc)
        yield port, record, proc
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                proc.kill()


def test_page_renders_and_typed_inputs_reach_the_recording(
    launch: Any, served: tuple[int, Path, subprocess.Popen]
) -> None:
    from mmteleop.io.recording import read_recording

    port, record, proc = served
    page = _open(launch(), port)

    # The 3D view renders and the live plots exist.
    page.wait_for_function("document.querySelectorAll('.uplot').length >= 2", timeout=120_000)
    assert page.locator(".uplot").count() >= 2
    assert _wait_until(lambda: _canvas_is_not_blank(page) > 5.0, timeout=120.0)

    # Type ε and the numeric target.
    eps_box = _eps_input(page)
    _type(eps_box, TYPED_EPS)
    boxes = _target_inputs(page)
    assert boxes.count() == 3
    for k, v in enumerate(TYPED_TARGET):
        _type(boxes.nth(k), v)
    assert _wait_until(lambda: abs(float(eps_box.input_value()) - TYPED_EPS) < 1e-9)

    # Let the robot move for 6 s of steps with the typed values (as the recording in
    # progress shows), then take the newcomer's first-impression screenshot.
    _dismiss_notifications(page, wait=5.0)
    assert _wait_until(lambda: _typed_steps(record) >= 1200, timeout=120.0)
    _dismiss_notifications(page)
    ARTIFACTS.mkdir(exist_ok=True)
    page.screenshot(path=str(ARTIFACTS / "app.png"))
    page.close()

    # Ctrl-C: clean shutdown, recording finalised, port released.
    proc.send_signal(signal.SIGINT)
    out, _ = proc.communicate(timeout=30)
    assert proc.returncode == 0, out
    assert "stopped" in out
    with socket.socket() as s:  # nobody listens any more (TIME_WAIT is fine)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.bind(("127.0.0.1", port))

    rec = read_recording(record)
    assert not rec.truncated, rec.warnings
    states = rec.states
    assert len(states) > 200
    eps = np.array([s.eps for s in states])
    targets = np.array([s.p_world_target for s in states])
    hit = np.nonzero(
        (np.abs(eps - TYPED_EPS) < 1e-9) & np.all(np.abs(targets - TYPED_TARGET) < 1e-9, axis=1)
    )[0]
    assert hit.size > 0, f"typed eps/target not recorded; last: {eps[-1]}, {targets[-1]}"
    # From the change on the typed values hold until the page closes; then the
    # dead-man holds the end effector where it is (velocities zero).
    typed = (np.abs(eps - TYPED_EPS) < 1e-9) & np.all(
        np.abs(targets - TYPED_TARGET) < 1e-9, axis=1
    )
    first = int(hit[0])
    run_end = first + int(np.argmin(typed[first:])) if not typed[first:].all() else len(states)
    assert run_end - first > 200, "typed values held for less than a second"
    for s in states[run_end:]:
        assert s.v_x == 0.0 and s.omega == 0.0 and not np.any(s.dq)
    # The robot moved towards the typed target.
    err = np.array([np.linalg.norm(s.e_p) for s in states[first:run_end]])
    assert err[-1] < err[0]


# --------------------------------------------------------------------------------------


@pytest.fixture()
def app_in_process(tmp_path: Path) -> Iterator[Any]:
    with served_app(tmp_path) as app:
        yield app


def test_non_operator_inputs_are_ignored(launch: Any, app_in_process: Any) -> None:
    app = app_in_process
    port = app.port
    op_page = _open(launch(), port, SMALL)
    assert _wait_until(lambda: app.seat.operator is not None)
    operator_id = app.seat.operator
    watcher = _open(launch(), port, SMALL)
    assert _wait_until(lambda: len(app.views) == 2)
    assert app.seat.operator == operator_id  # the first client stays operator

    # The watcher's inputs are disabled ...
    w_eps = _eps_input(watcher)
    w_thumb = _row(watcher, EPS_LABEL).locator("[role=slider]").first
    assert _wait_until(lambda: w_thumb.get_attribute("aria-disabled") == "true")
    assert _wait_until(lambda: _target_inputs(watcher).nth(0).is_disabled())
    assert watcher.get_by_text("Watching").first.is_visible()
    eps_before = app.loop.status().command.eps
    p_before = app.loop.status().command.p_world_target.copy()

    # ... and even when typed anyway (viser leaves a disabled slider's number box
    # editable; a crafted client could send anything), the server ignores them.
    watcher.evaluate(
        "() => document.querySelectorAll('input[disabled]').forEach(e => e.removeAttribute("
        "'disabled'))"
    )
    # The server answers each typed value by pushing the loop's value back into the box:
    # wait for that answer (proof the server has handled the input). A value typed before
    # the page has wired the box never leaves the browser (seen on a loaded machine): type
    # another one then, up to three times.
    boxes = _target_inputs(watcher)
    # (The target box shows the target rounded to a few digits.)
    for box, typed, shown, tol in ((w_eps, (0.9, 0.85, 0.8), eps_before, 1e-9),
                                   (boxes.nth(0), (0.1, 0.15, 0.2), p_before[0], 2e-3)):
        for value in typed:
            _type_anyway(box, value)
            if _wait_until(lambda b=box, v=shown, e=tol: _reads(b, v, e), timeout=20.0):
                break
        assert _reads(box, shown, tol), (box.input_value(), shown)
    assert app.loop.status().command.eps == eps_before
    np.testing.assert_allclose(app.loop.status().command.p_world_target, p_before)

    # The operator's inputs work.
    _type(_eps_input(op_page), 0.6)
    assert _wait_until(lambda: app.loop.status().command.eps == pytest.approx(0.6))

    # Operator leaves: dead-man hold, seat free, the watcher may take control.
    app.loop.call(SetTarget(app.loop.latest.p_world_ee + np.array([0.4, 0.2, 0.0])))
    op_page.close()
    assert _wait_until(lambda: app.seat.free, timeout=15.0)
    assert app.loop.wait_steps(3)
    s = app.loop.latest
    assert s.v_x == 0.0 and s.omega == 0.0
    np.testing.assert_allclose(s.dq, 0.0, atol=1e-12)

    take = watcher.get_by_role("button", name="Take control")
    assert _wait_until(take.is_enabled, timeout=30.0)
    take.click(force=True)  # software WebGL keeps the page too busy for "stable"
    assert _wait_until(lambda: app.seat.operator is not None)
    assert app.seat.operator != operator_id
    w_thumb = _row(watcher, EPS_LABEL).locator("[role=slider]").first
    assert _wait_until(lambda: w_thumb.get_attribute("aria-disabled") != "true")
    _type(_eps_input(watcher), 0.8)
    assert _wait_until(lambda: app.loop.status().command.eps == pytest.approx(0.8))


def test_invalid_browser_values_are_rejected_or_clamped(launch: Any, app_in_process: Any) -> None:
    app = app_in_process
    page = _open(launch(), app.port, SMALL)
    assert _wait_until(lambda: app.seat.operator is not None)
    boxes = _target_inputs(page)
    _type(boxes.nth(2), 7.5)  # above the 2 m ceiling of the target box
    assert _wait_until(lambda: app.loop.status().command.p_world_target[2] == pytest.approx(2.0))
    assert _wait_until(lambda: float(boxes.nth(2).input_value()) == pytest.approx(2.0))
    # A NaN never reaches the loop (ValueError in the setter; the widget keeps its value).
    view = next(iter(app.views.values()))
    with pytest.raises(ValueError):
        app.loop.call(SetEps(float("nan")))
    assert view is not None and np.isfinite(app.loop.status().command.eps)


# --------------------------------------------------------------------------------------
# Replay


def test_session_time_is_monotonic_across_resets() -> None:
    from mmteleop_app.replay import session_time

    t = np.array([0.0, 0.01, 0.02, 0.0, 0.01, 5.0, 5.01])
    st = session_time(t, dt=0.01)
    np.testing.assert_allclose(st, [0.0, 0.01, 0.02, 0.03, 0.04, 0.05, 0.06])


@pytest.fixture()
def recorded(tmp_path: Path) -> Path:
    from mmteleop.runtime import ControlLoop

    loop = ControlLoop(rate=100.0)
    path = loop.call(StartRecording(tmp_path / "replay.mcap"))
    loop.call(SetEps(0.5))
    loop.call(SetTarget(loop.latest.p_world_ee + np.array([0.4, 0.2, 0.0])))
    for _ in range(300):  # 3 s of simulated time
        loop.step_once()
    loop.call(StopRecording())
    return path


def test_replay_page_plays_and_scrubs(launch: Any, recorded: Path) -> None:
    from mmteleop.io.recording import read_recording
    from mmteleop_app.replay import ReplayApp

    rec = read_recording(recorded)
    app = ReplayApp(rec, host="127.0.0.1", port=_free_port(), label=recorded.name)
    th = threading.Thread(target=app.run_forever, daemon=True)
    th.start()
    try:
        assert app.duration == pytest.approx(2.99, abs=0.011)
        assert app.state_at(1.0) is rec.states[100]
        page = launch().new_page(viewport={"width": 1400, "height": 900})
        page.set_default_timeout(60_000)
        page.goto(f"http://127.0.0.1:{app.port}/", timeout=120_000)
        page.get_by_text("Time [s]").first.wait_for(timeout=120_000)
        page.wait_for_function("document.querySelectorAll('.uplot').length >= 2")

        time_box = _row(page, "Time [s]").locator(".mantine-NumberInput-root input").first
        # The first keystrokes may land before the page has wired the input (seen in CI
        # on a loaded machine): type again, up to three times, until the server seeks.
        for _ in range(3):
            _type(time_box, 1.5)
            if _wait_until(lambda: app.time == pytest.approx(1.5), timeout=7.0):
                break
        assert app.time == pytest.approx(1.5)
        page.get_by_role("button", name="Play").click(force=True)
        assert _wait_until(lambda: app.time > 1.8 or not app.playing)
        assert _wait_until(lambda: app.time == pytest.approx(app.duration), timeout=30.0)
        assert not app.playing  # stops at the end
        assert app.seek(float("nan")) == pytest.approx(app.duration)  # NaN ignored
        assert app.seek(-5.0) == 0.0  # clamped
        _dismiss_notifications(page, wait=2.0)
        ARTIFACTS.mkdir(exist_ok=True)
        page.screenshot(path=str(ARTIFACTS / "replay.png"))
    finally:
        app.close()
        th.join(timeout=5)
