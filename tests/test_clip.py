"""Clips of a recording: frame times and states, the cap, the camera, atomic output."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mmteleop.exceptions import UsageError
from mmteleop.io.clip import Clip, frame_camera, hud_text, session_time
from mmteleop.state import StepState
from mmteleop.weighting import section_activation


def _states(n: int, dt: float, t0: float = 0.0) -> list[StepState]:
    return [StepState(t=t0 + k * dt, eps=k / max(n - 1, 1),
                      base=np.array([0.01 * k, 0.0, 0.0]),
                      p_world_ee=np.array([0.01 * k, 0.0, 0.8])) for k in range(n)]


def test_session_time_is_relative_and_monotonic() -> None:
    t = np.array([0.0, 0.01, 0.02, 0.0, 0.01, 5.0, 5.01])
    np.testing.assert_allclose(session_time(t, dt=0.01),
                               [0.0, 0.01, 0.02, 0.03, 0.04, 0.05, 0.06])
    np.testing.assert_allclose(session_time(np.array([7.0, 7.5, 8.0])), [0.0, 0.5, 1.0])


@pytest.mark.parametrize("t0", [0.0, 123.4])
def test_frames_show_the_last_state_at_or_before_their_time(t0: float) -> None:
    states = _states(1001, 0.001, t0)  # 1 s at 1 kHz, starting at t0
    clip = Clip.of(states, fps=30.0)
    assert clip.n_frames == 31 and clip.fps == 30.0
    np.testing.assert_allclose(clip.frame_times, np.arange(31) / 30.0)
    # state k is at k ms: frame j (at j/30 s) shows state floor(j * 1000 / 30)
    np.testing.assert_array_equal(clip.indices, [j * 1000 // 30 for j in range(31)])


def test_start_end_cut_and_the_cap_lowers_the_rate() -> None:
    states = _states(2001, 0.01)  # 20 s
    clip = Clip.of(states, fps=30.0, start=5.0, end=7.0)
    assert (clip.start, clip.end, clip.n_frames) == (5.0, 7.0, 61)
    assert states[clip.indices[0]].t == pytest.approx(5.0)
    capped = Clip.of(states, fps=30.0, max_frames=101)
    assert capped.n_frames == 101 and capped.fps == pytest.approx(5.0)
    assert capped.frame_times[-1] == pytest.approx(20.0)


@pytest.mark.parametrize(("start", "end", "words"), [
    (3.0, 1.0, "not before"), (3.0, 3.0, "not before"), (50.0, None, "past the recording"),
    (-1.0, None, ">= 0"),
])
def test_bad_clips_are_one_line_errors(start: float, end: float | None, words: str) -> None:
    with pytest.raises(UsageError, match=words):
        Clip.of(_states(101, 0.1), start=start, end=end)
    with pytest.raises(UsageError, match="no states"):
        Clip.of([])


def test_camera_sees_every_point() -> None:
    states = _states(300, 0.01)
    view = frame_camera(states, aspect=16 / 9)
    forward = (view.look_at - view.position) / np.linalg.norm(view.look_at - view.position)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    tan_v = math.tan(view.fov / 2)
    for s in states:
        for p in (s.p_world_ee, np.array([s.base[0], s.base[1], 0.0])):
            d = p - view.position
            z = float(d @ forward)
            assert abs(float(d @ up)) / z < tan_v  # inside the vertical field of view
            assert abs(float(d @ right)) / z < tan_v * 16 / 9  # and the horizontal one
    # and it is not absurdly far: the scene fills a good part of the view
    d = states[-1].p_world_ee - view.position
    assert abs(float(d @ right)) / float(d @ forward) > 0.2 * tan_v * 16 / 9


def test_hud_text_gives_time_eps_shares_and_activations() -> None:
    """One vocabulary (issue 25): shares of the motion in percent, summing to 100, then
    the activations, named so and without a percent sign."""
    state = StepState(eps=0.25)
    platform, arm = section_activation(0.25)
    p = round(100 * platform / (platform + arm))
    text = hud_text(12.34, state)
    assert text == (f"t =  12.3 s   ε = 0.25   platform {p:3d} %   arm {100 - p:3d} %   "
                    f"(activations {platform:.2f} / {arm:.2f})")


