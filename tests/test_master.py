"""Velocity-mode teleoperation (issue 27): the integrator, the mapping, the device state,
and a Python device driving a real loop.

Truth is computed independently: the camera's view direction projected on the floor,
speed x time, the leash's radius, the rotation angle of a quaternion.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from mmteleop.exceptions import InputError, UsageError
from mmteleop.runtime.device_state import device_sample, new_presses, parse_device_state
from mmteleop.runtime.input_map import (
    DEFAULT_GAMEPAD,
    DEFAULT_KEYBOARD,
    EPISODE_BUTTONS,
    EPISODE_HOLD,
    EPISODE_KEYS,
    InputMap,
    load_input_map,
    parse_input_map,
)
from mmteleop.runtime.leash import TargetLeash
from mmteleop.runtime.master import (
    MasterIntegrator,
    MasterSample,
    MasterSettings,
    dead_zoned,
    view_axes,
)
from mmteleop.runtime.master_feed import MasterFeed, load_master

HOME = (np.array([0.5, 0.0, 1.0]), np.array([1.0, 0.0, 0.0, 0.0]))


def drive(integ: MasterIntegrator, sample: MasterSample, seconds: float, rate: float = 50.0,
          ee=None, forward=None, t0: float = 0.0):
    """Feed ``sample`` for ``seconds`` at ``rate``; the target follows, ee stays put."""
    ee = HOME[0] if ee is None else ee
    n = round(seconds * rate)
    last = None
    for k in range(n + 1):
        step = integ.step(sample, t0 + k / rate, target=HOME, ee_position=ee, eps_now=0.3,
                          forward=forward)
        last = step or last
    return last


def test_stick_forward_moves_along_the_cameras_view_on_the_floor() -> None:
    cam_pos, look_at = np.array([0.35, -1.85, 1.15]), np.array([0.95, 0.25, 0.42])
    view = look_at - cam_pos
    s = MasterSettings(speed=0.2, dead_zone=0.0)
    integ = MasterIntegrator(s, TargetLeash(radius=10.0))
    step = drive(integ, MasterSample(linear=(0.0, 1.0, 0.0), deadman=True), 1.0, forward=view)
    moved = step.p - HOME[0]
    floor = np.array([view[0], view[1], 0.0]) / np.linalg.norm(view[:2])
    assert np.allclose(moved, 0.2 * 1.0 * floor, atol=1e-9)  # speed x time, along the view
    # right is the view turned clockwise (seen from above): z component of view x right < 0
    integ2 = MasterIntegrator(s, TargetLeash(radius=10.0))
    step2 = drive(integ2, MasterSample(linear=(1.0, 0.0, 0.0), deadman=True), 0.5, forward=view)
    right = step2.p - HOME[0]
    assert abs(right @ floor) < 1e-9 and np.cross(floor, right)[2] < 0 and abs(right[2]) < 1e-12


def test_looking_straight_down_uses_the_screens_up() -> None:
    axes = view_axes((0.0, 0.0, -1.0), screen_up=(1.0, 0.0, 0.0))
    assert np.allclose(axes[:, 1], (1.0, 0.0, 0.0)) and np.allclose(axes[:, 2], (0, 0, 1))


def test_dead_zone_and_rescale() -> None:
    out = dead_zoned([0.05, -0.1, 0.55, 1.0, -2.0, float("nan")], 0.1)
    assert np.allclose(out, [0.0, 0.0, 0.5, 1.0, -1.0, 0.0])


def test_dead_man_released_holds_and_a_new_press_starts_from_the_loop() -> None:
    integ = MasterIntegrator(MasterSettings(dead_zone=0.0), TargetLeash(radius=10.0))
    push = MasterSample(linear=(0.0, 1.0, 0.0), deadman=True)
    drive(integ, push, 0.5)
    assert integ.step(MasterSample(linear=(0.0, 1.0, 0.0), deadman=False), 1.0, target=HOME,
                      ee_position=HOME[0], eps_now=0.0) is None
    assert not integ.engaged
    elsewhere = (np.array([0.0, 1.0, 0.8]), HOME[1])
    assert integ.step(push, 2.0, target=elsewhere, ee_position=HOME[0], eps_now=0.0) is None
    step = integ.step(push, 2.1, target=HOME, ee_position=HOME[0], eps_now=0.0)
    assert np.allclose(step.p, elsewhere[0] + (0.0, 0.25 * 0.1, 0.0))  # from the new seed


def test_leash_holds_the_target_within_reach_without_wind_up() -> None:
    leash = TargetLeash(radius=0.3)
    integ = MasterIntegrator(MasterSettings(speed=1.0, dead_zone=0.0), leash)
    far = drive(integ, MasterSample(linear=(0.0, 1.0, 0.0), deadman=True, frame="world"), 3.0)
    assert far.leashed and math.isclose(np.linalg.norm(far.p - HOME[0]), 0.3, rel_tol=1e-9)
    back = integ.step(MasterSample(linear=(0.0, -1.0, 0.0), deadman=True, frame="world"),
                      3.0 + 0.1, target=HOME, ee_position=HOME[0], eps_now=0.0)
    assert math.isclose(back.p[1], HOME[0][1] + 0.3 - 0.1, rel_tol=1e-9)  # at once


def test_rate_cap_and_a_stall_do_not_change_the_speed() -> None:
    s = MasterSettings(speed=0.5, dead_zone=0.0, max_rate=60.0, max_dt=0.1)
    integ = MasterIntegrator(s, TargetLeash(radius=10.0))
    fast = drive(integ, MasterSample(linear=(1.0, 0.0, 0.0), deadman=True, frame="world"),
                 1.0, rate=1000.0)
    # 1 s at 0.5 m/s, integrated at most 60 times: up to the last integration (< 1/60 s
    # before the last sample) nothing is lost
    assert 0.5 * (1.0 - 1.0 / 60.0) - 1e-9 <= fast.p[0] - HOME[0][0] <= 0.5 + 1e-9
    stalled = integ.step(MasterSample(linear=(1.0, 0.0, 0.0), deadman=True, frame="world"),
                         1.0 + 5.0, target=HOME, ee_position=HOME[0], eps_now=0.0)
    assert math.isclose(stalled.p[0] - fast.p[0], 0.5 * 0.1, abs_tol=1e-9)  # max_dt only


def test_yaw_turns_about_the_vertical_at_the_rotation_rate() -> None:
    integ = MasterIntegrator(MasterSettings(rotation_rate=0.8, dead_zone=0.0))
    step = drive(integ, MasterSample(angular=(0.0, 0.0, 1.0), deadman=True), 1.0)
    w, x, y, z = step.q
    assert abs(x) < 1e-12 and abs(y) < 1e-12
    assert math.isclose(2.0 * math.atan2(z, w), 0.8, rel_tol=1e-9)
    assert not step.p.any() or np.allclose(step.p, HOME[0])


def test_eps_absolute_and_as_a_rate() -> None:
    integ = MasterIntegrator(MasterSettings(eps_rate=0.5, dead_zone=0.0))
    first = integ.step(MasterSample(eps=0.8, deadman=True), 0.0, target=HOME,
                       ee_position=HOME[0], eps_now=0.3)
    assert first is not None and first.eps == 0.8
    integ2 = MasterIntegrator(MasterSettings(eps_rate=0.5, dead_zone=0.0))
    step = drive(integ2, MasterSample(eps_rate=1.0, deadman=True), 1.0)
    assert math.isclose(step.eps, 0.3 + 0.5, rel_tol=1e-9)  # from the loop's 0.3
    sent = [integ2.step(MasterSample(eps_rate=1.0, deadman=True), 1.0 + k / 50, target=HOME,
                        ee_position=HOME[0], eps_now=0.0) for k in range(1, 100)]
    eps = [s.eps for s in sent if s is not None and s.eps is not None]
    assert eps[-1] == 1.0 and len(eps) < 99  # clipped at 1, then nothing more to send


def test_settings_are_validated() -> None:
    for bad in ({"speed": 0.0}, {"speed": float("nan")}, {"dead_zone": 0.95},
                {"max_rate": 1e4}):
        with pytest.raises(InputError):
            MasterSettings(**bad)


def test_input_map_file_and_its_one_line_errors(tmp_path: Path) -> None:
    f = tmp_path / "map.toml"
    f.write_text('[settings]\nspeed = 0.4\n[gamepad]\ndeadman = "b4"\neps_up = "b7"\n'
                 'eps_down = "b6"\n[keyboard]\nup = "Space - ShiftLeft"\n')
    m = load_input_map(f)
    assert m.settings.speed == 0.4 and m.source == str(f)
    s = m.gamepad.sample({"b4": 1.0, "b7": 1.0, "a1": -1.0})
    assert s.deadman and s.eps is None and s.eps_rate == 1.0 and s.linear[1] == 1.0
    assert m.keyboard.sample({"Space": 1.0}).linear[2] == 1.0
    assert m.describe()["gamepad"]["deadman"] == "+b4"
    for text, words in [('[gamepad]\nright = "a99"', "gamepad.right"),
                        ('[gamepad]\nspin = "a0"', "unknown key 'spin'"),
                        ('[mouse]\n', "unknown table 'mouse'"),
                        ('[settings]\nspeed = -1', "speed must be"),
                        ('[keyboard]\nup = "KeyW KeyS"', "cannot read"),
                        ('[gamepad]\neps = "b7"\neps_up = "b5"', "not both"),
                        ("not toml [", "cannot read input map")]:
        f.write_text(text)
        with pytest.raises(UsageError, match=words) as err:
            load_input_map(f)
        assert "\n" not in str(err.value)
    with pytest.raises(UsageError, match="not found"):
        load_input_map(tmp_path / "none.toml")


def test_default_gamepad_mapping_standard_layout() -> None:
    m = InputMap()
    buttons = [0.0] * 17
    buttons[6], buttons[7], buttons[5] = 1.0, 0.6, 1.0  # LT held, RT at 0.6, RB
    state = parse_device_state(json.dumps(
        {"g": {"id": "pad", "ax": [0.5, -1.0, 0.25, -0.5], "bt": buttons}, "k": [], "h": 0}))
    device, s = device_sample(state, m)
    assert device == "gamepad" and s.deadman and s.eps == 0.6
    assert s.linear == (0.5, 1.0, 0.5) and s.angular == (0.0, 1.0, -0.25)
    buttons[6] = 0.2  # LT below half-way: released
    state = parse_device_state(json.dumps({"g": {"ax": [0, -1, 0, 0], "bt": buttons}}))
    assert not device_sample(state, m)[1].deadman


def test_device_state_is_checked_and_a_hidden_tab_releases() -> None:
    for bad in ["x" * 3000, "[1]", "{", '{"g": {"ax": [1e999]}}', '{"g": {"ax": "abc"}}',
                '{"k": ["' + "K" * 40 + '"]}', '{"g": 3}']:
        with pytest.raises(InputError):
            parse_device_state(bad)
    held = {"g": None, "k": ["KeyW"], "h": 0}
    device, s = device_sample(parse_device_state(json.dumps(held)), InputMap())
    assert device == "keyboard" and s.deadman and s.linear[1] == 1.0
    held["h"] = 1
    assert not device_sample(parse_device_state(json.dumps(held)), InputMap())[1].deadman


def test_episode_presses_are_checked_and_counted_once() -> None:
    for bad in ['{"e": [1, 2, 3, 4, 5]}', '{"e": [-1]}', '{"e": [1.5]}', '{"e": [true]}',
                '{"e": "1"}', '{"e": [1e12]}']:
        with pytest.raises(InputError, match="press counts"):
            parse_device_state(bad)
    assert parse_device_state('{"k": []}').presses == ()
    assert parse_device_state('{"e": [2, 0, 1, 0]}').presses == (2, 0, 1, 0)
    assert new_presses((), (1, 0, 0, 0)) == ["start"]  # the page's first message
    assert new_presses((1, 0, 0, 0), (1, 0, 0, 0)) == []  # the same press sent again
    assert new_presses((1, 0, 0, 0), (2, 3, 0, 1)) == ["start", "success", "discarded"]
    assert new_presses((5, 5, 5, 5), (0, 0, 0, 0)) == []  # a reloaded page counts anew


def test_episode_keys_and_buttons_are_apart_from_driving() -> None:
    driving = {src for d in (DEFAULT_GAMEPAD, DEFAULT_KEYBOARD) for src in d.sources()}
    assert not driving & {*EPISODE_KEYS, *EPISODE_BUTTONS, EPISODE_HOLD}
    held = {"g": {"id": "pad", "ax": [0, 0, 0, 0], "bt": [1.0] * 3 + [0.0] * 5 + [1.0] * 2},
            "k": [], "e": [0, 0, 0, 0]}  # Back + A, B, X, Start held: no dead-man, no motion
    s = device_sample(parse_device_state(json.dumps(held)), InputMap())[1]
    assert not s.deadman and s.linear == (0.0, 0.0, 0.0) and s.angular == (0.0, 0.0, 0.0)
    for table, words in [({"keyboard": {"up": "KeyN - KeyF"}}, "keyboard.up: 'KeyN'"),
                         ({"keyboard": {"eps_up": "Backspace"}}, "'Backspace' is kept"),
                         ({"gamepad": {"deadman": "b8"}}, "gamepad.deadman: 'b8'"),
                         ({"gamepad": {"roll": "b5 - b0"}}, "'b0' is kept")]:
        with pytest.raises(UsageError, match=words) as err:
            parse_input_map(table, "m.toml")
        assert "\n" not in str(err.value) and "m.toml" in str(err.value)


def test_a_python_device_drives_a_real_loop_and_holds_on_release() -> None:
    from mmteleop.runtime.loop import ControlLoop

    class Pushing:
        name, rate = "test pusher", 50.0
        held = True

        def read(self) -> MasterSample:
            return MasterSample(linear=(1.0, 0.0, 0.0), deadman=self.held, frame="world")

    loop = ControlLoop(rate=200.0)  # not started: submit answers at once, we step it
    device = Pushing()
    feed = MasterFeed(loop, device, MasterSettings(speed=0.2, dead_zone=0.0))
    p0, ee0 = loop.status().command.p_world_target.copy(), loop.latest.p_world_ee.copy()
    for k in range(51):  # 1 s at 50 Hz
        feed.poll(k / 50.0)
        loop.step_once()
    moved = loop.status().command.p_world_target - p0
    assert np.allclose(moved, (0.2, 0.0, 0.0), atol=1e-9)
    assert loop.latest.p_world_ee[0] > ee0[0] + 0.01  # the robot follows
    device.held = False
    for k in range(51, 80):
        feed.poll(k / 50.0)
        loop.step_once()
    assert np.allclose(loop.status().command.p_world_target - p0, (0.2, 0.0, 0.0), atol=1e-9)
    assert len(feed.latencies) > 0


def test_load_master_errors_are_one_line(tmp_path: Path) -> None:
    assert load_master(Path(__file__).parents[1] / "examples" / "circle_master.py").rate == 50.0
    for text, words in [("x = 1\n", "no make_master"), ("raise ValueError('boom')\n", "boom"),
                        ("def make_master():\n    return 3\n", "must return")]:
        f = tmp_path / "dev.py"
        f.write_text(text)
        with pytest.raises(UsageError, match=words):
            load_master(f)
    with pytest.raises(UsageError, match="not found"):
        load_master(tmp_path / "none.py")


def test_serve_refuses_a_bad_input_map_or_master_in_one_line(tmp_path: Path) -> None:
    from test_cli import assert_one_line_error, run_cli

    bad = tmp_path / "bad.toml"
    bad.write_text('[gamepad]\ndeadman = "b99"\n')
    assert_one_line_error(run_cli("serve", "--input-map", str(bad)), "gamepad.deadman")
    script = tmp_path / "dev.py"
    script.write_text("x = 1\n")
    assert_one_line_error(run_cli("serve", "--master", str(script)), "no make_master")
