"""The phone page (``/?phone=1``, issue 27) in a real (headless) Chromium: the phone's
attitude emulated through CDP (``DeviceOrientation.setDeviceOrientationOverride``), its
thumbs as CDP touch points (two at once: the dead-man and a pad); everything is read
back from the loop, in a loop process of its own (as ``serve`` runs it).

One served page for the operator's checks: the pad moves the target along the camera's
view on the floor, the strip up; turning the phone about the vertical turns the target
about the world's vertical by the same angle, and any turn of the phone since the press
is applied to the target (the truth: SciPy's rotation of the emulated alpha, beta,
gamma, intrinsic Z-X'-Y'' as the W3C specifies); the slider sets ε; releasing the
dead-man holds the target while the phone keeps turning. Then a viewer's phone changes
nothing and the viewer is told why.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from _viser_ws import served_app
from test_app_browser import _wait_until, launch  # noqa: F401
from test_devices_browser import _aim, _along, _steps_after

Rotation = pytest.importorskip("scipy.spatial.transform").Rotation


@pytest.fixture()
def app(tmp_path: Path) -> Iterator[Any]:
    with served_app(tmp_path, realtime=False, loop_process=True) as app:
        yield app


class Phone:
    """One phone: a page of its own browser context at ``/?phone=1``, its CDP session, its
    fingers (id -> (x, y) [CSS px])."""

    def __init__(self, browser: Any, port: int) -> None:
        context = browser.new_context(viewport={"width": 412, "height": 860},
                                       has_touch=True)
        self.page = context.new_page()
        self.page.set_default_timeout(60_000)
        # Emulated before the page loads (Chromium warns that orientation sensors made
        # before an override keep the real, here absent, one until a reload).
        self.cdp = context.new_cdp_session(self.page)
        self.tilt(0.0, 0.0, 0.0)
        self.page.goto(f"http://127.0.0.1:{port}/?phone=1", timeout=120_000)
        self.fingers: dict[int, tuple[float, float]] = {}

    def ready(self) -> Phone:
        """Wait until the phone UI is up (returns self)."""
        self.page.locator("#mmteleop-phone-deadman").wait_for(timeout=120_000)
        return self

    def tilt(self, alpha: float, beta: float, gamma: float) -> None:
        self.cdp.send("DeviceOrientation.setDeviceOrientationOverride",
                      {"alpha": alpha, "beta": beta, "gamma": gamma})

    def centre(self, name: str, fx: float = 0.5) -> tuple[float, float]:
        box = self.page.locator(f"#mmteleop-phone-{name}").bounding_box()
        assert box is not None
        return box["x"] + fx * box["width"], box["y"] + 0.5 * box["height"]

    def _send(self, kind: str, fingers: dict[int, tuple[float, float]] | None = None) -> None:
        """CDP's touch event: touchStart and touchMove list the fingers down (new ones
        are pressed), touchEnd the ones lifted."""
        points = [{"x": x, "y": y, "id": i}
                  for i, (x, y) in (fingers or self.fingers).items()]
        self.cdp.send("Input.dispatchTouchEvent", {"type": kind, "touchPoints": points})

    def down(self, finger: int, at: tuple[float, float]) -> None:
        self.fingers[finger] = at
        self._send("touchStart")

    def move(self, finger: int, dx: float, dy: float) -> None:
        x, y = self.fingers[finger]
        for k in (1, 2, 3):  # in steps, as a finger does
            self.fingers[finger] = (x + dx * k / 3, y + dy * k / 3)
            self._send("touchMove")

    def up(self, finger: int) -> None:
        self._send("touchEnd", {finger: self.fingers.pop(finger)})


def _target(app: Any) -> tuple[np.ndarray, np.ndarray]:
    cmd = app.loop.status().command
    return np.array(cmd.p_world_target, dtype=float), np.array(cmd.q_world_target, float)


def _settled(app: Any, view: Any) -> tuple[np.ndarray, np.ndarray]:
    assert _wait_until(lambda: not view.requests.busy("master"))
    return _target(app)


def _lifted(app: Any, view: Any) -> tuple[np.ndarray, np.ndarray]:
    """The target once the server has heard that the pads are let go (and settled)."""
    channel = view.devices
    assert _wait_until(lambda: channel.state is not None and channel.state.phone is not None
                       and channel.state.phone.velocity == (0.0, 0.0, 0.0))
    return _settled(app, view)


def _rot(q: np.ndarray) -> Any:
    return Rotation.from_quat([q[1], q[2], q[3], q[0]])


def _phone_rot(alpha: float, beta: float, gamma: float) -> Any:
    return Rotation.from_euler("ZXY", [alpha, beta, gamma], degrees=True)


def _deg_between(a: Any, b: Any) -> float:
    return float(np.degrees((a * b.inv()).magnitude()))


CAM_POS, LOOK_AT = np.array([-1.5, -2.0, 1.6]), np.array([0.6, 0.1, 0.7])
"""The operator's camera during the test [m]."""


def _drive(phone: Phone, app: Any, view: Any, floor: np.ndarray) -> None:
    channel = view.devices
    _aim(view, CAM_POS, LOOK_AT)
    phone.tilt(40.0, 10.0, 0.0)
    phone.down(1, phone.centre("deadman"))
    assert _wait_until(lambda: channel.integrator.engaged and channel.active == "phone")
    p0, q0 = _settled(app, view)
    # The pad, a thumb pushed up by a third of the pad (full speed): along the view.
    pad = phone.page.locator("#mmteleop-phone-pad").bounding_box()
    phone.down(2, phone.centre("pad"))
    phone.move(2, 0.0, -min(pad["width"], pad["height"]) / 3)
    assert _wait_until(lambda: np.linalg.norm(_target(app)[0] - p0) > 0.08)
    phone.up(2)
    p1, _ = _lifted(app, view)
    assert _along(p1 - p0, floor), (p1 - p0, floor)
    # The strip: up.
    phone.down(3, phone.centre("strip"))
    phone.move(3, 0.0, -100.0)
    assert _wait_until(lambda: _target(app)[0][2] > p1[2] + 0.03)
    phone.up(3)
    p2, _ = _lifted(app, view)
    assert np.linalg.norm((p2 - p1)[:2]) < 1e-6
    # Turned 30 degrees about the vertical: the target turns 30 degrees about world z.
    phone.tilt(70.0, 10.0, 0.0)
    yaw30 = Rotation.from_rotvec([0.0, 0.0, np.radians(30.0)]) * _rot(q0)
    assert _wait_until(lambda: _deg_between(_rot(_target(app)[1]), yaw30) < 0.2)
    # Any turn: the phone's rotation since the press, about the view's axes. The angle
    # is frame-independent; the axis maps the phone's heading onto the view direction.
    phone.tilt(70.0, 35.0, 15.0)
    delta = _phone_rot(70.0, 35.0, 15.0) * _phone_rot(40.0, 10.0, 0.0).inv()
    top = _phone_rot(40.0, 10.0, 0.0).as_matrix()[:, 1]
    yaw = np.arctan2(floor[1], floor[0]) - np.arctan2(top[1], top[0])
    m = Rotation.from_rotvec([0.0, 0.0, yaw])
    expected = m * delta * m.inv() * _rot(q0)
    assert _wait_until(lambda: _deg_between(_rot(_target(app)[1]), expected) < 0.2)
    assert abs(_deg_between(_rot(_target(app)[1]), _rot(q0)) - np.degrees(
        delta.magnitude())) < 0.2
    # The slider, three quarters along: ε = 0.75 (absolute).
    phone.down(4, phone.centre("eps", 0.75))
    assert _wait_until(lambda: abs(app.loop.latest.eps - 0.75) < 0.005)
    phone.up(4)
    # Released: the target holds, however the phone turns.
    phone.up(1)
    assert _wait_until(lambda: not channel.integrator.engaged)
    held = _settled(app, view)
    phone.tilt(120.0, -20.0, 30.0)
    assert _steps_after(app, 100)
    now = _target(app)
    assert np.array_equal(now[0], held[0]) and np.array_equal(now[1], held[1])
    # Pressed again, the phone turned meanwhile: a clutch, the target does not jump.
    phone.down(1, phone.centre("deadman"))
    assert _wait_until(lambda: channel.integrator.engaged)
    phone.tilt(120.0, -20.0, 40.0)  # and a turn from there: 10 degrees
    turned = _phone_rot(120.0, -20.0, 40.0) * _phone_rot(120.0, -20.0, 30.0).inv()
    assert _wait_until(lambda: abs(_deg_between(_rot(_target(app)[1]), _rot(held[1]))
                                   - np.degrees(turned.magnitude())) < 0.2)
    phone.up(1)
    assert _wait_until(lambda: not channel.integrator.engaged)


def test_a_phone_drives_the_target_only_for_the_operator(launch: Any, app: Any) -> None:  # noqa: F811
    phone = Phone(launch(), app.port).ready()
    assert _wait_until(lambda: app.seat.operator is not None and app.views)
    view = app.views[app.seat.operator]
    assert phone.page.evaluate("window.isSecureContext")  # 127.0.0.1 is one
    view.follow.enabled = False
    view.client.camera.position, view.client.camera.look_at = CAM_POS, LOOK_AT
    _aim(view, CAM_POS, LOOK_AT)
    view_dir = (LOOK_AT - CAM_POS) / np.linalg.norm(LOOK_AT - CAM_POS)
    floor = view_dir[:2] / np.linalg.norm(view_dir[:2])
    _drive(phone, app, view, floor)
    # A viewer's phone: ignored, told why.
    viewer = Phone(launch(), app.port).ready()  # a browser of its own (GPU process)
    assert _wait_until(lambda: len(app.views) == 2)
    other = next(v for cid, v in app.views.items() if cid != app.seat.operator)
    still = _target(app)
    viewer.tilt(10.0, 10.0, 10.0)
    viewer.down(1, viewer.centre("deadman"))
    viewer.down(2, viewer.centre("pad"))
    viewer.move(2, 80.0, -80.0)
    viewer.tilt(80.0, 40.0, -20.0)
    viewer.page.get_by_text("Your device is ignored").first.wait_for(timeout=60_000)
    assert _wait_until(lambda: other.devices.ignored >= 5)
    assert _steps_after(app, 100)
    now = _target(app)
    assert np.array_equal(now[0], still[0]) and np.array_equal(now[1], still[1])
    assert abs(app.loop.status().command.eps - 0.75) < 0.005
