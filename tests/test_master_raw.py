"""The raw device axes in the recording (issue 27 item 3): the ``/master/raw`` channel.

The channel on its own with the real Recorder, then a gamepad driven over viser's
websocket (as tests/test_devices.py, no browser) while the page records, in both loop
modes: every sent sample is in the file, at the step from which it drove.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pytest
from _viser_ws import connect, served_app, uuid, wait_until

from mmteleop.io import Recorder, read_recording
from mmteleop.io.master_raw import (
    MASTER_RAW_TOPIC,
    MasterRawChannel,
    MasterRawSample,
    read_master_raw,
)
from mmteleop.io.mcap_reader import scan_mcap
from mmteleop.runtime.commands import StopRecording
from mmteleop.state import StepState

LT, RT = 6, 7


def _sample(k: int) -> MasterRawSample:
    return MasterRawSample(0.0, "gamepad", "pad", (0.1 * k, -0.5), (0.0, 1.0), ("KeyW",))


def test_a_sample_gets_the_time_of_the_next_state(tmp_path: Path) -> None:
    channel = MasterRawChannel()
    path = tmp_path / "raw.mcap"
    with Recorder(path, {}, dt=0.01, channels=[channel]) as rec:
        for k in range(600):  # several batches
            if k in (0, 3, 257, 599):
                channel.note(k, _sample(k))
            rec.write(StepState(t=5.0 + k * 0.01, eps=0.5))
        channel.note(600, _sample(600))  # after the last state: never written
    got = read_master_raw(path)
    assert [s.axes[0] for s in got] == [0.1 * k for k in (0, 3, 257, 599)]
    assert [s.t for s in got] == pytest.approx([k * 0.01 for k in (0, 3, 257, 599)],
                                               abs=1e-12)
    assert got[0].gamepad_id == "pad" and got[0].keys == ("KeyW",)
    assert got[0].buttons == (0.0, 1.0)
    recording = read_recording(path)
    assert len(recording.states) == 600 and not recording.warnings  # not "other topics"


def test_no_sample_no_channel(tmp_path: Path) -> None:
    path = tmp_path / "plain.mcap"
    with Recorder(path, {}, dt=0.01, channels=[MasterRawChannel()]) as rec:
        for k in range(10):
            rec.write(StepState(t=k * 0.01))
    raw = scan_mcap(path, "mmteleop")
    assert MASTER_RAW_TOPIC not in {c.topic for c in raw.channels.values()}
    assert read_master_raw(path) == []


def _pad(axes: list[float], rt: float) -> str:
    buttons = [0.0] * 17
    buttons[LT], buttons[RT] = 1.0, rt  # LT: the dead-man; RT: ε (absolute)
    return json.dumps({"g": {"id": "ws pad", "ax": axes, "bt": buttons}, "k": ["KeyW"],
                       "h": 0, "t": time.time() * 1000.0})


@pytest.mark.parametrize("loop_process", [False, True], ids=["thread", "process"])
def test_the_sent_axes_are_recorded_at_their_step(tmp_path: Path, loop_process: bool) -> None:
    path = tmp_path / "driven.mcap"
    sent: list[tuple[list[float], float]] = [
        ([0.05 * k, 0.0, 0.0, 0.0], round(0.13 + 0.17 * k, 6)) for k in range(1, 6)]
    with served_app(tmp_path, realtime=False, record=path, loop_process=loop_process) as app:
        op, view = connect(app)
        try:
            assert wait_until(lambda: app.seat.operator == view.id)
            assert wait_until(lambda: app.loop.status().recording)
            for axes, rt in sent:
                # sent (as a browser does, again while held) until ε follows the trigger
                deadline = time.monotonic() + 60.0
                while (abs(app.loop.status().command.eps - rt) > 1e-9
                       and time.monotonic() < deadline):
                    seen = view.devices.received
                    op.gui_update(uuid(view.devices.channel), _pad(axes, rt))
                    assert wait_until(lambda: view.devices.received > seen)
                    assert wait_until(lambda: not view.requests.busy("master raw"))
                    assert wait_until(lambda: not view.requests.busy("master eps"))
                assert abs(app.loop.status().command.eps - rt) < 1e-9
                # a step with it has run, and two more: the next sample comes after it
                assert wait_until(lambda: abs(app.loop.latest.eps - rt) < 1e-9)
                steps = app.loop.step_count
                assert wait_until(lambda: app.loop.step_count > steps + 2)
            app.loop.call(StopRecording())
        finally:
            op.close()
    raw = read_master_raw(path)
    states = read_recording(path).states
    t = np.array([s.t for s in states])
    eps = np.array([s.eps for s in states])
    firsts: list[float] = []
    for axes, rt in sent:
        mine = [r for r in raw if list(r.axes) == axes]
        assert mine, f"axes {axes} not recorded"
        r = mine[0]
        assert r.device == "gamepad" and r.gamepad_id == "ws pad" and r.keys == ("KeyW",)
        assert r.buttons[LT] == 1.0 and r.buttons[RT] == rt
        changed = np.flatnonzero(np.abs(eps - rt) < 1e-9)
        assert changed.size, f"eps {rt} not in the recording"
        firsts.append(r.t)
        # the sample was taken before its ε reached the loop, so it is stamped at or
        # before the first state with that ε, and no earlier state had it
        assert r.t <= t[changed[0]] + 1e-12
        assert not np.any(np.abs(eps[t < r.t - 1e-12] - rt) < 1e-9)
    # each was taken after the previous one had driven (the test waited for it)
    assert firsts == sorted(firsts) and len(set(firsts)) == len(firsts)
    for (_, rt_prev), t_next in zip(sent[:-1], firsts[1:], strict=True):
        first_prev = t[np.flatnonzero(np.abs(eps - rt_prev) < 1e-9)[0]]
        assert first_prev <= t_next + 1e-12


def test_the_raw_axes_are_those_of_the_pad_that_drives() -> None:
    from mmteleop.runtime.device_state import device_sample, parse_device_state
    from mmteleop.runtime.input_map import InputMap
    from mmteleop_app.devices import _raw_pad

    space = "3Dconnexion SpaceMouse Compact (Vendor: 256f Product: c635)"
    pad = {"id": "Xbox", "ax": [0.0, 0.0, 0.0, 0.0], "bt": [0.0] * 17}
    state = parse_device_state(json.dumps(
        {"g": pad, "s": {"id": space, "ax": [0.0, -0.8, 0.0, 0.0, 0.0, 0.3], "bt": [0, 0]},
         "k": [], "h": 0}))
    device, _ = device_sample(state, InputMap())
    assert device == "spacemouse"  # deflected: it drives (the gamepad's LT is released)
    assert _raw_pad(state, device) == (space, (0.0, -0.8, 0.0, 0.0, 0.0, 0.3), (0.0, 0.0))
    assert _raw_pad(state, "gamepad") == ("Xbox", (0.0,) * 4, (0.0,) * 17)
    phone = parse_device_state(json.dumps(
        {"g": None, "k": [], "h": 0, "p": {"d": 1, "o": [30.0, 45.0, -5.0], "v": [0.2, 0.9, 0.0],
                                           "e": 0.4}}))
    device, _ = device_sample(phone, InputMap())
    assert device == "phone"
    assert _raw_pad(phone, device) == ("phone", (0.2, 0.9, 0.0, 30.0, 45.0, -5.0), (1.0,))
