"""A SpaceMouse, the page's speed settings, and the target box while a device drives,
in a real (headless) Chromium (issue 27).

``navigator.getGamepads()`` is stubbed before the page loads with a standard gamepad
*and* a SpaceMouse-like pad (non-standard mapping, six axes, two buttons, a 3Dconnexion
id). Everything is read back from the loop; the truth is the camera's known view
direction (on the floor), the documented sign conventions, and, for the speeds, the
loop's target against the server's own times of the device messages integrated.

One served page for all the checks.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from _viser_ws import served_app
from test_app_browser import _row, _type, _wait_until, launch  # noqa: F401
from test_devices_browser import _aim, _along, _open_in, _settled, _target

from mmteleop.quaternion import matrix_from_quat
from mmteleop.runtime.input_map import InputMap
from mmteleop.runtime.master import MasterSettings

SPACE_ID = "3Dconnexion SpaceMouse Compact (Vendor: 256f Product: c635)"
STUB_JS = """
(() => {
  const button = v => ({pressed: v > 0.5, touched: v > 0, value: v});
  const pad = {id: 'Stub standard gamepad', index: 0, connected: true, mapping: 'standard',
               timestamp: 0, axes: [0, 0, 0, 0],
               buttons: Array.from({length: 17}, () => button(0))};
  const space = {id: '%s', index: 1, connected: true, mapping: '', timestamp: 0,
                 axes: [0, 0, 0, 0, 0, 0], buttons: [button(0), button(0)]};
  window.__setPad = (axes, buttons) => {
    pad.axes = axes; pad.buttons = pad.buttons.map((b, i) => button(buttons[i] || 0));
  };
  window.__setSpace = (axes, buttons) => {
    space.axes = axes; space.buttons = buttons.map(button);
  };
  Object.defineProperty(Navigator.prototype, 'getGamepads', {
    configurable: true, value: () => [pad, space, null, null]});
})();
""" % SPACE_ID
LT = 6


@pytest.fixture()
def app(tmp_path: Path) -> Iterator[Any]:
    # max_dt 1 s: no device message is ever cut short on this loaded machine, so the
    # distance over the integrated time is exactly the speed (see _velocity).
    imap = InputMap(settings=MasterSettings(max_dt=1.0))
    with served_app(tmp_path, realtime=False, input_map=imap) as app:
        yield app


def _space(page: Any, axes: list[float], buttons: tuple[float, float] = (0.0, 0.0)) -> None:
    page.evaluate(f"() => window.__setSpace({axes}, {list(buttons)})")


def _pad(page: Any, axes: list[float], lt: float = 0.0) -> None:
    page.evaluate(f"() => window.__setPad({axes}, {[0] * LT + [lt]})")


CAM_POS, LOOK_AT = np.array([-1.5, -2.0, 1.6]), np.array([0.6, 0.1, 0.7])
"""The operator's camera during the test [m]: the device's frame is its view."""


def _released(view: Any) -> np.ndarray:
    """The settled target once the device is released, the camera aimed for the next
    move."""
    assert _wait_until(lambda: not view.devices.integrator.engaged)
    _aim(view, CAM_POS, LOOK_AT)
    return _settled(view.app, view)


def _rotation_vector(q0: Any, q1: Any) -> np.ndarray:
    """The world-frame rotation (3,) [rad] taking orientation q0 to q1."""
    r = matrix_from_quat(np.asarray(q1)) @ matrix_from_quat(np.asarray(q0)).T
    angle = np.arccos(np.clip((np.trace(r) - 1.0) / 2.0, -1.0, 1.0))
    if angle < 1e-9:
        return np.zeros(3)
    axis = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    return axis / (2.0 * np.sin(angle)) * angle


def _each_axis(page: Any, app: Any, view: Any, floor: np.ndarray) -> None:
    right = np.array([floor[1], -floor[0], 0.0])  # the view turned clockwise, from above
    fwd = np.array([floor[0], floor[1], 0.0])
    up = np.array([0.0, 0.0, 1.0])
    moves = [(0, 0.8, right), (1, -0.8, fwd), (2, -0.8, up)]  # right, push away, lift
    for axis, value, direction in moves:
        before = _released(view)
        ax = [0.0] * 6
        ax[axis] = value
        _space(page, ax)
        assert _wait_until(lambda: np.linalg.norm(_target(app) - before) > 0.04)
        assert view.devices.active == "spacemouse"
        assert SPACE_ID[:30] in view.devices.status_md.content
        _space(page, [0.0] * 6)
        moved = _released(view) - before
        assert moved @ direction / np.linalg.norm(moved) > np.cos(np.radians(2.0)), (
            axis, moved, direction)
    # Tilt back = pitch up (about the view's right), tilt right = roll right (about the
    # view), twist counter-clockwise = yaw left (about the vertical).
    turns = [(3, 0.8, right), (4, -0.8, fwd), (5, -0.8, up)]
    for axis, value, direction in turns:
        _released(view)
        q0 = np.array(app.loop.status().command.q_world_target)
        ax = [0.0] * 6
        ax[axis] = value
        _space(page, ax)
        assert _wait_until(lambda: np.linalg.norm(_rotation_vector(
            q0, app.loop.status().command.q_world_target)) > 0.1)
        _space(page, [0.0] * 6)
        _released(view)
        rot = _rotation_vector(q0, app.loop.status().command.q_world_target)
        assert rot @ direction / np.linalg.norm(rot) > np.cos(np.radians(2.0)), (axis, rot)


def _gamepad_too(page: Any, app: Any, view: Any, floor: np.ndarray) -> None:
    """The standard gamepad, plugged with the SpaceMouse, drives as before."""
    before = _released(view)
    _pad(page, [0, -1, 0, 0], lt=1.0)
    assert _wait_until(lambda: np.linalg.norm(_target(app) - before) > 0.04)
    assert view.devices.active == "gamepad"
    _pad(page, [0, 0, 0, 0], lt=0.0)
    assert _along(_released(view) - before, floor)


def _velocity(page: Any, app: Any, view: Any, floor: np.ndarray) -> float:
    """Speed [m/s] of the loop's target for the stick at 0.55 (0.5 past the dead zone):
    its settled displacement over the server's time between the press that seeded the
    integration and the last message that moved it."""
    channel = view.devices
    start = _released(view)
    seen: list[tuple[float, bool, np.ndarray]] = []
    receive = channel.receive

    def spy(text: str, now: float) -> None:
        receive(text, now)
        seen.append((now, channel.integrator.engaged, channel.integrator.pose[0]))

    channel.receive = spy
    try:
        _pad(page, [0, -0.55, 0, 0], lt=1.0)
        assert _wait_until(lambda: np.linalg.norm(_target(app) - start) > 0.06)
        _pad(page, [0, 0, 0, 0], lt=0.0)
        end = _released(view)
    finally:
        del channel.receive
    engaged = [(t, p) for t, on, p in seen if on]
    t_seed = engaged[0][0]
    t_last = next(t for (t, p), (_, prev) in zip(engaged[::-1], engaged[-2::-1])
                  if np.any(p != prev))
    assert _along(end - start, floor)
    return float(np.linalg.norm(end - start)) / (t_last - t_seed)


def _speed_box(page: Any, app: Any, view: Any, floor: np.ndarray) -> None:
    channel = view.devices
    v1 = _velocity(page, app, view, floor)
    assert v1 == pytest.approx(0.25 * 0.5, rel=1e-6)
    _type(_row(page, "Speed [m/s]").locator("input").first, 0.5)
    assert _wait_until(lambda: channel.integrator.settings.speed == 0.5)
    v2 = _velocity(page, app, view, floor)
    assert v2 == pytest.approx(2.0 * v1, rel=1e-6)
    # Out of range: clamped, with a notice; the rotation rate's box is in degrees.
    _type(_row(page, "Speed [m/s]").locator("input").first, 7)
    assert _wait_until(lambda: channel.integrator.settings.speed == 2.0)
    page.get_by_text("Device setting kept within range").first.wait_for(timeout=60_000)
    _type(_row(page, "Rotation rate [°/s]").locator("input").first, 90)
    assert _wait_until(lambda: abs(channel.integrator.settings.rotation_rate
                                   - np.pi / 2) < 1e-9)
    _type(_row(page, "Speed [m/s]").locator("input").first, 0.25)
    assert _wait_until(lambda: channel.integrator.settings.speed == 0.25)


NEAR = 0.05
"""A history sample this close above the typed x [m] ran the typed target."""


def _box_while_driving(page: Any, app: Any, view: Any, floor: np.ndarray) -> None:
    """The target box set while the gamepad drives: the device carries on from the
    typed target, never back on the old track. Judged from the loop's own history of
    targets (one sample every 8 steps), not from polls that a loaded machine may space
    out: from the first sample after the typing that is near the typed target (within
    5 cm: the device moves it on by about 1 cm between two samples, and may do so
    before a sample takes the typed value itself; the old track is 0.3 m away), no
    sample's target jumps forward by more than one device integration can move it
    (speed x ``max_dt`` = 0.25 m), where a jump back to the old track would be >= 0.3 m."""
    start = _released(view)
    _pad(page, [0, -1, 0, 0], lt=1.0)
    assert _wait_until(lambda: np.linalg.norm(_target(app) - start) > 0.03)
    typed_x = round(float(_target(app)[0]) - 0.3, 2)  # back against the motion (+x)
    assert floor[0] > 0.5
    t_typed = float(app.loop.latest.t)  # the samples that count come after this
    _type(_row(page, "Target [m]").locator("input").first, typed_x)

    def since_typed() -> np.ndarray:
        snap = app.loop.history.snapshot()
        return snap.p_world_target[snap.t >= t_typed, 0]

    def ran_typed() -> bool:
        return bool(np.any(since_typed() < typed_x + NEAR))

    assert _wait_until(ran_typed)
    # It carries on from there: forward again, past the typed x.
    assert _wait_until(lambda: float(_target(app)[0]) > typed_x + 0.06)
    _pad(page, [0, 0, 0, 0], lt=0.0)
    _released(view)
    x = since_typed()
    first = int(np.flatnonzero(x < typed_x + NEAR)[0])
    after = x[first:]
    jump = float(np.max(np.diff(after))) if after.size > 1 else 0.0
    assert jump < 0.27, (jump, typed_x)  # no jump back to the old track
    assert after[-1] > typed_x + 0.06


def test_spacemouse_speeds_and_box_while_driving(launch: Any, app: Any) -> None:  # noqa: F811
    context = launch().new_context(viewport={"width": 1600, "height": 1000})
    context.add_init_script(STUB_JS)
    page = _open_in(context.new_page(), app.port)
    assert _wait_until(lambda: app.seat.operator is not None and app.views)
    view = app.views[app.seat.operator]
    view.follow.enabled = False
    view.client.camera.position, view.client.camera.look_at = CAM_POS, LOOK_AT
    _aim(view, CAM_POS, LOOK_AT)
    floor = (LOOK_AT - CAM_POS)[:2] / np.linalg.norm((LOOK_AT - CAM_POS)[:2])
    _each_axis(page, app, view, floor)
    from mmteleop_app.devices import device_metadata

    assert device_metadata(app)["master"]["spacemouse"] == SPACE_ID[:60]
    assert "spacemouse" in device_metadata(app)["master"]["mapping"]
    _gamepad_too(page, app, view, floor)
    _speed_box(page, app, view, floor)
    _box_while_driving(page, app, view, floor)
