"""A SpaceMouse's state to a sample (issue 27), the ``[spacemouse]`` table, and the
page's speed settings' clamping (no browser: see test_spacemouse_browser.py).

Truth: the documented sign conventions (push away = forward, lift = up, twist
counter-clockwise = yaw left), the camera's view direction on the floor, speed x time.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from mmteleop.exceptions import InputError, UsageError
from mmteleop.runtime.device_state import device_sample, parse_device_state
from mmteleop.runtime.input_map import InputMap, parse_input_map
from mmteleop.runtime.leash import TargetLeash
from mmteleop.runtime.master import MasterIntegrator, MasterSettings
from mmteleop_app.device_settings import FIELDS, clamp_setting

SPACE_ID = "3Dconnexion SpaceMouse Compact (Vendor: 256f Product: c635)"


def _state(ax: list[float], bt: tuple[float, float] = (0.0, 0.0), pad: dict | None = None):
    return parse_device_state(json.dumps(
        {"g": pad, "s": {"id": SPACE_ID, "ax": ax, "bt": list(bt)}, "k": [], "h": 0}))


def _axis(i: int, v: float) -> list[float]:
    ax = [0.0] * 6
    ax[i] = v
    return ax


@pytest.mark.parametrize(("axis", "value", "linear", "angular"), [
    (0, 0.8, (0.8, 0, 0), (0, 0, 0)),     # cap right: right
    (1, -0.8, (0, 0.8, 0), (0, 0, 0)),    # pushed away (HID y towards you): forward
    (2, -0.8, (0, 0, 0.8), (0, 0, 0)),    # lifted (HID z down): up
    (3, 0.8, (0, 0, 0), (0.8, 0, 0)),     # tilted back: pitch up (about the right)
    (4, -0.8, (0, 0, 0), (0, 0.8, 0)),    # tilted right: roll right (about the view)
    (5, -0.8, (0, 0, 0), (0, 0, 0.8)),    # twisted counter-clockwise: yaw left
])
def test_each_axis_maps_to_its_documented_motion(axis, value, linear, angular) -> None:
    device, sample = device_sample(_state(_axis(axis, value)), InputMap())
    assert device == "spacemouse" and sample.deadman
    assert np.allclose(sample.linear, linear) and np.allclose(sample.angular, angular)


def test_dead_man_is_a_deflection_beyond_the_dead_zone_or_an_eps_button() -> None:
    imap = InputMap()
    device, sample = device_sample(_state(_axis(1, -0.09)), imap)  # inside 0.1
    assert device == "spacemouse" and not sample.deadman
    assert device_sample(_state(_axis(1, -0.09)), imap, dead_zone=0.05)[1].deadman
    _, up = device_sample(_state([0.0] * 6, (0.0, 1.0)), imap)
    _, down = device_sample(_state([0.0] * 6, (1.0, 0.0)), imap)
    assert up.deadman and up.eps_rate == 1.0 and down.deadman and down.eps_rate == -1.0


def test_a_standard_gamepads_dead_man_comes_first_and_both_may_be_plugged() -> None:
    bt = [0.0] * 17
    pad = {"id": "Xbox", "ax": [0.0, -1.0, 0.0, 0.0], "bt": bt}
    # The gamepad idle, the SpaceMouse pushed: the SpaceMouse drives.
    assert device_sample(_state(_axis(0, 0.5), pad=pad), InputMap())[0] == "spacemouse"
    bt[6] = 1.0  # LT held: the gamepad drives, forward
    device, sample = device_sample(_state(_axis(0, 0.5), pad=pad), InputMap())
    assert device == "gamepad" and sample.linear == (0.0, 1.0, 0.0)


def test_pushing_away_integrates_along_the_view_on_the_floor() -> None:
    view = np.array([0.6, 0.8, -0.5])
    integ = MasterIntegrator(MasterSettings(speed=0.2, dead_zone=0.0), TargetLeash(radius=9.0))
    home = (np.array([0.5, 0.0, 1.0]), np.array([1.0, 0.0, 0.0, 0.0]))
    _, sample = device_sample(_state(_axis(1, -1.0)), InputMap())
    last = None
    for k in range(51):
        last = integ.step(sample, k / 50, target=home, ee_position=home[0], eps_now=0.0,
                          forward=view) or last
    floor = np.array([0.6, 0.8, 0.0])
    assert np.allclose(last.p - home[0], 0.2 * 1.0 * floor, atol=1e-9)


def test_the_spacemouse_table() -> None:
    imap = parse_input_map({"spacemouse": {"up": "a2", "deadman": "b0", "eps_down": ""}})
    assert imap.spacemouse.bindings["up"] == ((1.0, "a2"),)
    _, free = device_sample(_state(_axis(2, 0.8)), imap)  # a dead-man button now
    assert not free.deadman
    _, held = device_sample(_state(_axis(2, 0.8), (1.0, 0.0)), imap)
    assert held.deadman and held.linear[2] == pytest.approx(0.8)
    assert imap.describe()["spacemouse"]["up"] == "+a2"
    with pytest.raises(UsageError, match=r"spacemouse\.yaw: 'a99'"):
        parse_input_map({"spacemouse": {"yaw": "a99"}}, "m.toml")
    rows = dict(InputMap().spacemouse.help_rows())
    assert rows["forward (the camera's view) / back"] == "cap pushed away / cap pulled"


def test_a_bad_spacemouse_state_is_one_line() -> None:
    with pytest.raises(InputError, match="s must be an object"):
        parse_device_state('{"s": 3}')
    with pytest.raises(InputError, match="finite"):
        parse_device_state('{"s": {"id": "x", "ax": [NaN]}}')


def test_typed_settings_are_clamped_or_kept() -> None:
    speed, rot, dz = FIELDS
    assert clamp_setting("0.5", speed, 0.25) == (0.5, None)
    assert clamp_setting(9.0, speed, 0.25)[0] == 2.0
    assert clamp_setting(-1.0, dz, 0.1)[0] == 0.0
    value, notice = clamp_setting(math.nan, rot, 45.0)
    assert value == 45.0 and "not a number" in (notice or "")
    # The largest rotation rate shown is one MasterSettings accepts.
    MasterSettings(rotation_rate=rot.hi / rot.scale)
