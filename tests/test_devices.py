"""The page's device channel through viser's websocket protocol (no browser), on every
shipped robot: the operator's gamepad state drives the target along its camera's view,
a viewer's and a malformed one change nothing, and a new press starts from a target the
gizmo or box moved. The browser's own script is tested in test_devices_browser.py."""

from __future__ import annotations

import json
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from _robots import HAS_ERD
from _viser_ws import CAMERA_MESSAGE, connect, served_app, uuid, wait_until

from mmteleop.quaternion import quat_from_matrix
from mmteleop.runtime.commands import SetTarget, StopRecording

LT, RT = 6, 7


def _state(axes: list[float], lt: float = 0.0, rt: float = 0.0) -> Any:
    buttons = [0.0] * 17
    buttons[LT], buttons[RT] = lt, rt
    return lambda: json.dumps({"g": {"id": "ws pad", "ax": axes, "bt": buttons}, "k": [],
                               "h": 0, "t": time.time() * 1000.0})


def _send(client: Any, view: Any, state: Any) -> None:
    """Send one device state (``state()``: each message is new, as the browser's, whose
    ``t`` changes) and wait until the server has taken it."""
    channel = view.devices
    seen = channel.received
    client.gui_update(uuid(channel.channel), state())
    assert wait_until(lambda: channel.received > seen)


def _drive_until(client: Any, view: Any, state: Any, cond: Any, timeout: float = 60.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        _send(client, view, state)
        if cond():
            return True
    return bool(cond())


def _look(client: Any, view: Any, position: Any, look_at: Any) -> np.ndarray:
    """Send a camera at ``position`` looking at ``look_at`` (OpenCV's frame, as a
    browser's: x right, y down, z the view); its view direction on the floor (2,)."""
    pos, at = np.asarray(position, float), np.asarray(look_at, float)
    f = (at - pos) / np.linalg.norm(at - pos)
    right = np.cross(f, (0.0, 0.0, 1.0))
    right /= np.linalg.norm(right)
    wxyz = quat_from_matrix(np.column_stack([right, np.cross(f, right), f]))
    client.send({**CAMERA_MESSAGE, "wxyz": [float(x) for x in wxyz],
                 "position": pos.tolist(), "look_at": at.tolist()})
    assert wait_until(lambda: np.allclose(view.client.camera.position, pos))
    return f[:2] / np.linalg.norm(f[:2])


@pytest.fixture(params=["embedded", "tiago"])
def app(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[Any]:
    if request.param == "tiago" and not HAS_ERD:
        pytest.skip('needs the robots extra: pip install -e ".[robots]"')
    with served_app(tmp_path, realtime=False, robot=request.param) as app:
        yield app


def test_the_operators_pad_drives_a_viewers_and_junk_do_not(app: Any) -> None:
    op, view = connect(app)
    watcher, other = connect(app)
    try:
        assert wait_until(lambda: app.seat.operator == view.id)
        view.follow.enabled = False  # the camera stays where this client puts it
        floor = _look(op, view, position=(-1.2, 0.4, 1.5), look_at=(0.7, -0.5, 0.6))
        start = np.array(app.loop.status().command.p_world_target, float)
        push = _state([0.0, -1.0, 0.0, 0.0], lt=1.0, rt=0.4)

        def moved() -> np.ndarray:
            return np.array(app.loop.status().command.p_world_target, float) - start

        assert _drive_until(op, view, push, lambda: np.linalg.norm(moved()) > 0.05)
        d = moved()
        assert abs(d[2]) < 1e-6 and d[:2] @ floor / np.linalg.norm(d[:2]) > np.cos(0.035)
        assert wait_until(lambda: abs(app.loop.status().command.eps - 0.4) < 1e-9)
        # the dead-man released: holds
        _send(op, view, _state([0.0, -1.0, 0.0, 0.0], lt=0.0, rt=0.4))
        assert wait_until(lambda: not view.requests.busy("target"))
        held = np.array(app.loop.status().command.p_world_target, float)
        # a viewer's pad and junk change nothing
        for _ in range(5):
            _send(watcher, other, _state([1.0, -1.0, 0.0, 0.0], lt=1.0, rt=1.0))
        assert other.devices.ignored >= 5
        for junk in ("not json", '{"g": {"ax": [1e999]}}', "[" * 5000):
            op.gui_update(uuid(view.devices.channel), junk)
        start_steps = app.loop.step_count
        assert wait_until(lambda: app.loop.step_count > start_steps + 50)
        assert np.array_equal(np.array(app.loop.status().command.p_world_target, float), held)
        assert abs(app.loop.status().command.eps - 0.4) < 1e-9
        # the box moves the target: the next press starts from there
        typed = held + np.array([0.0, 0.0, -0.1])
        app.loop.call(SetTarget(typed))
        assert wait_until(lambda: np.allclose(app.loop.status().command.p_world_target, typed))
        assert _drive_until(op, view, push, lambda: np.linalg.norm(
            np.array(app.loop.status().command.p_world_target) - typed) > 0.02)
        assert abs(app.loop.status().command.p_world_target[2] - typed[2]) < 1e-6
    finally:
        op.close()
        watcher.close()


def test_recordings_name_the_device_and_the_mapping(tmp_path: Path) -> None:
    from mmteleop.io.recording import read_recording
    from mmteleop.runtime.input_map import parse_input_map
    from mmteleop_app.controls.record import start_recording, stop_recording

    imap = parse_input_map({"gamepad": {"deadman": "b4"}, "settings": {"speed": 0.3}}, "m.toml")
    with served_app(tmp_path, realtime=False, record=tmp_path / "start.mcap",
                    input_map=imap) as app:
        op, view = connect(app)
        try:
            assert wait_until(lambda: app.seat.operator == view.id)
            _send(op, view, _state([0.0, 0.0, 0.0, 0.0]))
            assert wait_until(lambda: view.devices.active == "gamepad")
            app.loop.call(StopRecording())
            view.file_name.value = "page.mcap"
            app.on_loop(lambda: start_recording(view))
            assert wait_until(lambda: app.loop.status().recording)
            app.on_loop(lambda: stop_recording(view))
            assert wait_until(lambda: not app.loop.status().recording)
        finally:
            op.close()
    first = read_recording(tmp_path / "start.mcap").metadata["master"]
    assert first["mapping"]["source"] == "m.toml"
    assert first["mapping"]["gamepad"]["deadman"] == "+b4"
    assert first["mapping"]["settings"]["speed"] == 0.3
    page = read_recording(tmp_path / "page.mcap").metadata["master"]
    assert page["browser_device"] == "gamepad" and page["gamepad"] == "ws pad"
    assert page["mapping"]["source"] == "m.toml"
