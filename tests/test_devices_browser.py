"""The browser's devices in a real (headless) Chromium (issue 27): a stubbed
``navigator.getGamepads()`` (standard mapping, installed before the page loads) and
synthetic key events drive the target; everything is read back from the loop.

One served page for all the operator's checks: the stick moves the target along the
camera's view on the floor, the trigger sets ε, releasing the dead-man holds the target,
so do a disconnected gamepad and a hidden tab, the keyboard drives too; then a viewer's
gamepad changes nothing and the viewer is told why.
"""

from __future__ import annotations

import statistics
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from _viser_ws import served_app
from test_app_browser import _MAIN_CANVAS_JS, EPS_LABEL, _wait_until, launch  # noqa: F401

from mmteleop.quaternion import matrix_from_quat
from mmteleop.runtime.commands import SetEps

STUB_JS = """
(() => {
  const pad = {id: 'Stub standard gamepad', index: 0, connected: true, mapping: 'standard',
               timestamp: 0, axes: [0, 0, 0, 0],
               buttons: Array.from({length: 17}, () => ({pressed: false, touched: false,
                                                          value: 0}))};
  window.__pad = pad;
  window.__padOn = true;
  window.__setPad = (axes, buttons) => {
    pad.axes = axes;
    pad.buttons = pad.buttons.map((b, i) => {
      const v = buttons[i] || 0;
      return {pressed: v > 0.5, touched: v > 0, value: v};
    });
    pad.timestamp = performance.now();
  };
  Object.defineProperty(Navigator.prototype, 'getGamepads', {
    configurable: true, value: () => window.__padOn ? [pad, null, null, null] : []});
})();
"""
HIDE_JS = """hidden => {
  Object.defineProperty(document, 'hidden', {configurable: true, get: () => hidden});
  Object.defineProperty(document, 'visibilityState', {configurable: true,
                        get: () => hidden ? 'hidden' : 'visible'});
  document.dispatchEvent(new Event('visibilitychange'));
}"""
LT, RT = 6, 7


def _buttons(**held: float) -> list[float]:
    b = [0.0] * 17
    for name, v in held.items():
        b[{"lt": LT, "rt": RT}[name]] = v
    return b


@pytest.fixture()
def app(tmp_path: Path) -> Iterator[Any]:
    with served_app(tmp_path, realtime=False) as app:
        yield app


def _page(launch: Any, app: Any) -> Any:  # noqa: F811
    """A page of its own browser, with the stubbed gamepad installed before it loads."""
    context = launch().new_context(viewport={"width": 1600, "height": 1000})
    context.add_init_script(STUB_JS)
    return _open_in(context.new_page(), app.port)


def _open_in(page: Any, port: int) -> Any:
    page.set_default_timeout(60_000)
    page.goto(f"http://127.0.0.1:{port}/", timeout=120_000)
    page.wait_for_function(_MAIN_CANVAS_JS + " >= 0", timeout=120_000)
    page.get_by_text(EPS_LABEL).first.wait_for(timeout=120_000)
    return page


def _target(app: Any) -> np.ndarray:
    return np.array(app.loop.status().command.p_world_target, dtype=float)


def _messages_after(channel: Any, n: int, timeout: float = 60.0) -> bool:
    """Wait until ``channel`` received ``n`` more messages."""
    start = channel.received
    return _wait_until(lambda: channel.received >= start + n, timeout)


def _steps_after(app: Any, n: int) -> bool:
    start = app.loop.step_count
    return _wait_until(lambda: app.loop.step_count >= start + n)


def _pad(page: Any, axes: list[float], **held: float) -> None:
    page.evaluate(f"() => window.__setPad({axes}, {_buttons(**held)})")


def _along(moved: np.ndarray, floor: np.ndarray) -> bool:
    """True if ``moved`` (3,) is horizontal and within 2 degrees of ``floor`` (2,)."""
    return abs(moved[2]) < 1e-6 and float(moved[:2] @ floor) / float(
        np.linalg.norm(moved[:2])) > np.cos(np.radians(2.0))


def _aim(view: Any, cam_pos: np.ndarray, look_at: np.ndarray) -> None:
    """The operator's camera at ``cam_pos`` looking at ``look_at`` [m], as the browser
    reports it (set again if the page put its first view back meanwhile: a CI run of the
    SpaceMouse test drove "right" along the home camera's right, 28° off)."""
    view_dir = (look_at - cam_pos) / np.linalg.norm(look_at - cam_pos)

    def aimed() -> bool:
        return bool(matrix_from_quat(np.asarray(view.client.camera.wxyz))[:, 2]
                    @ view_dir > 0.99999)

    if not aimed():
        view.client.camera.position, view.client.camera.look_at = cam_pos, look_at
    assert _wait_until(aimed)


def _settled(app: Any, view: Any) -> np.ndarray:
    """The target once no request of the devices is out."""
    assert _wait_until(lambda: not view.requests.busy("target"))
    return _target(app)


def _stick_and_trigger(page: Any, app: Any, view: Any, floor: np.ndarray) -> None:
    channel = view.devices
    # Hold LT (dead-man), left stick fully forward: the target moves along the view.
    start = _target(app)
    _pad(page, [0, -1, 0, 0], lt=1.0, rt=0.5)
    assert _wait_until(lambda: np.linalg.norm(_target(app) - start) > 0.08)
    assert _along(_target(app) - start, floor), (_target(app) - start, floor)
    assert channel.active == "gamepad"
    assert "Stub standard gamepad" in channel.status_md.content
    # RT sets ε (absolute); the robot's steps use it, and the work split follows.
    _pad(page, [0, 0, 0, 0], lt=1.0, rt=0.9)
    assert _wait_until(lambda: abs(app.loop.latest.eps - 0.9) < 1e-9)
    arm_heavy = app._sections.sections(app.loop.latest.eps)
    _pad(page, [0, 0, 0, 0], lt=1.0, rt=0.1)
    assert _wait_until(lambda: abs(app.loop.latest.eps - 0.1) < 1e-9)
    platform_heavy = app._sections.sections(app.loop.latest.eps)
    assert arm_heavy[-1] > arm_heavy[0] and platform_heavy[0] > platform_heavy[-1]


def _dead_man_and_hidden_tab(page: Any, app: Any, view: Any) -> None:
    channel = view.devices
    # Release the dead-man, stick still forward: the target holds.
    _pad(page, [0, -1, 0, 0], lt=0.0, rt=0.1)
    assert _wait_until(lambda: not channel.integrator.engaged)
    held = _settled(app, view)
    assert _messages_after(channel, 5)  # the stick keeps sending
    assert _steps_after(app, 100)
    assert np.array_equal(_target(app), held)
    # Dead-man again, then the gamepad disconnects: the dead-man fires, the target holds.
    _pad(page, [0, -1, 0, 0], lt=1.0, rt=0.1)
    assert _wait_until(lambda: np.linalg.norm(_target(app) - held) > 0.02)
    page.evaluate("() => { window.__padOn = false; }")
    assert _wait_until(lambda: channel.state.gamepad_id is None
                       and not channel.integrator.engaged)
    gone_at = _settled(app, view)
    assert _steps_after(app, 100)
    assert np.array_equal(_target(app), gone_at)
    # Back, the dead-man held, then the tab is hidden: the dead-man fires, the target holds.
    page.evaluate("() => { window.__padOn = true; }")
    assert _wait_until(lambda: np.linalg.norm(_target(app) - gone_at) > 0.02)
    page.evaluate(HIDE_JS, True)
    assert _wait_until(lambda: channel.state is not None and channel.state.hidden
                       and not channel.integrator.engaged)
    hidden_at = _settled(app, view)
    assert _steps_after(app, 200)
    assert np.array_equal(_target(app), hidden_at)
    assert "tab hidden" in channel.status_md.content


def _keyboard(page: Any, app: Any, view: Any, floor: np.ndarray) -> None:
    channel = view.devices
    _pad(page, [0, 0, 0, 0])
    page.evaluate(HIDE_JS, False)
    assert _wait_until(lambda: not channel.state.hidden and not channel.integrator.engaged)
    page.evaluate("() => document.activeElement && document.activeElement.blur()")
    before = _settled(app, view)
    page.keyboard.down("w")
    assert _wait_until(lambda: np.linalg.norm(_target(app) - before) > 0.05)
    page.keyboard.up("w")
    assert _wait_until(lambda: not channel.integrator.engaged)
    assert _along(_settled(app, view) - before, floor)
    assert channel.active == "keyboard"


def _viewer(launch: Any, app: Any) -> None:  # noqa: F811
    viewer = _page(launch, app)
    assert _wait_until(lambda: len(app.views) == 2)
    other = next(v for cid, v in app.views.items() if cid != app.seat.operator)
    still = _target(app)
    _pad(viewer, [1, -1, 0, 0], lt=1.0, rt=1.0)
    assert _messages_after(other.devices, 5)
    viewer.get_by_text("Your device is ignored").first.wait_for(timeout=60_000)
    assert other.devices.ignored >= 5
    assert _steps_after(app, 100)
    assert np.array_equal(_target(app), still) and abs(app.loop.status().command.eps - 0.1) < 1e-9


def test_gamepad_and_keyboard_drive_the_target_only_for_the_operator(
        launch: Any, app: Any) -> None:  # noqa: F811
    page = _page(launch, app)
    assert _wait_until(lambda: app.seat.operator is not None and app.views)
    view = app.views[app.seat.operator]
    # A known camera: follow mode off, then looking from (-1.5, -2, 1.6) at (0.6, 0.1, 0.7).
    view.follow.enabled = False
    cam_pos, look_at = np.array([-1.5, -2.0, 1.6]), np.array([0.6, 0.1, 0.7])
    view.client.camera.position, view.client.camera.look_at = cam_pos, look_at
    view_dir = (look_at - cam_pos) / np.linalg.norm(look_at - cam_pos)

    def reported() -> bool:  # the browser's own camera (its wxyz: OpenCV's, z the view)
        cam = view.client.camera
        return bool(np.allclose(cam.look_at, look_at, atol=1e-3)
                    and matrix_from_quat(np.asarray(cam.wxyz))[:, 2] @ view_dir > 0.99999)

    assert _wait_until(reported)
    floor = (look_at - cam_pos)[:2] / np.linalg.norm((look_at - cam_pos)[:2])
    app.loop.call(SetEps(0.5))
    _stick_and_trigger(page, app, view, floor)
    _dead_man_and_hidden_tab(page, app, view)
    _keyboard(page, app, view, floor)
    lat = sorted(view.devices.latencies)
    assert len(lat) > 10
    p50, p99 = statistics.median(lat), lat[min(len(lat) - 1, int(0.99 * len(lat)))]
    print(f"\ndevice-to-loop latency: n={len(lat)} p50={p50:.1f} ms p99={p99:.1f} ms")
    _viewer(launch, app)
