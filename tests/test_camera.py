"""The camera follow mode: framing (against an independent pinhole projection) and who
moved the camera."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from mmteleop_app.camera import (
    ELEVATION_DEG,
    MARGIN,
    FollowCamera,
    View,
    add_follow_toggle,
    frame,
    framing_points,
    in_view,
    project,
    view_direction,
)


def _pinhole(position: np.ndarray, look_at: np.ndarray, fov_y: float, aspect: float,
             points: np.ndarray) -> np.ndarray:
    """NDC of ``points`` by the textbook look-at camera (z up), written independently."""
    forward = (look_at - position) / np.linalg.norm(look_at - position)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    rel = points - position
    z = rel @ forward
    assert np.all(z > 0), "a point is behind the camera"
    half_h = math.tan(fov_y / 2)
    return np.column_stack([(rel @ right) / z / (half_h * aspect), (rel @ up) / z / half_h])


@pytest.mark.parametrize("aspect", [0.6, 1.0, 1.6, 2.4])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_frame_fits_every_point_tightly_and_centred(aspect: float, seed: int) -> None:
    rng = np.random.default_rng(seed)
    points = rng.uniform([-3, -3, 0], [3, 3, 1.5], size=(12, 3))
    azimuth, elevation = rng.uniform(-math.pi, math.pi), rng.uniform(0.2, 1.2)
    direction = np.array([math.cos(elevation) * math.cos(azimuth),
                          math.cos(elevation) * math.sin(azimuth), math.sin(elevation)])
    fov = math.radians(rng.uniform(35, 75))
    position, look_at = frame(points, direction, fov, aspect)
    ndc = _pinhole(position, look_at, fov, aspect, points)
    limit = 1.0 / MARGIN
    assert np.abs(ndc).max() <= limit + 1e-6
    assert np.abs(ndc).max() == pytest.approx(limit, abs=1e-3)  # no closer would fit
    np.testing.assert_allclose(0.5 * (ndc.max(axis=0) + ndc.min(axis=0)), 0.0, atol=0.02)
    # The direction is kept.
    d = (position - look_at) / np.linalg.norm(position - look_at)
    np.testing.assert_allclose(d, direction, atol=1e-9)
    # The module's own projection agrees with the textbook one.
    np.testing.assert_allclose(project(View(position, look_at, fov, aspect), points), ndc,
                               atol=1e-9)


def test_points_behind_the_camera_are_out_of_view() -> None:
    view = View(np.array([0.0, -2.0, 1.0]), np.zeros(3), 1.0, 1.0)
    assert in_view(view, np.zeros((1, 3)))
    assert not in_view(view, np.array([[0.0, -3.0, 1.0]]))


def test_view_direction_keeps_the_azimuth_and_clamps_the_elevation() -> None:
    below = View(np.array([1.0, 1.0, -0.5]), np.zeros(3), 1.0, 1.0)
    d = view_direction(below)
    assert math.degrees(math.asin(d[2])) == pytest.approx(ELEVATION_DEG[0])
    assert math.atan2(d[1], d[0]) == pytest.approx(math.pi / 4)
    above = View(np.array([0.0, 0.0, 5.0]), np.zeros(3), 1.0, 1.0)
    assert math.degrees(math.asin(view_direction(above)[2])) == pytest.approx(ELEVATION_DEG[1])


def test_framing_points_hold_platform_tool_target_and_gizmo_tips() -> None:
    pts, essential = framing_points(np.array([2.0, 1.0, 0.3]), np.array([2.5, 1.0, 0.6]),
                                    np.array([2.7, 1.1, 0.5]))
    assert pts.shape[1] == 3 and essential.shape[1] == 3
    assert any(np.allclose(p, [2.5, 1.0, 0.6]) for p in essential)
    assert any(np.allclose(p, [2.7, 1.1, 0.5]) for p in essential)
    assert all(any(np.allclose(p, e) for p in pts) for e in essential)
    assert pts[:, 0].min() < 2.0 < pts[:, 0].max()  # the footprint surrounds the platform


class _Camera:
    """viser's CameraHandle as far as the follow mode uses it: setting the position moves
    the look-at point along; no property before the browser's first report."""

    def __init__(self) -> None:
        self.reported = False
        self._position = np.array([3.0, 3.0, 3.0])
        self._look_at = np.zeros(3)
        self.fov, self.image_width, self.image_height = 1.0, 600, 800
        self.sent = 0

    def _check(self) -> None:
        if not self.reported:
            raise AssertionError("no camera report yet")

    @property
    def position(self) -> np.ndarray:
        self._check()
        return self._position

    @position.setter
    def position(self, value: np.ndarray) -> None:
        offset = np.asarray(value, float) - self._position
        self._position = np.asarray(value, float)
        self._look_at = self._look_at + offset
        self.sent += 1

    @property
    def look_at(self) -> np.ndarray:
        self._check()
        return self._look_at

    @look_at.setter
    def look_at(self, value: np.ndarray) -> None:
        self._look_at = np.asarray(value, float)
        self.sent += 1

    def user_moves_to(self, position: tuple[float, ...], look_at: tuple[float, ...]) -> None:
        self._position, self._look_at = np.array(position), np.array(look_at)


class _Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def _scene(x: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    return framing_points(np.array([x, 0.0, 0.0]), np.array([x + 0.5, 0.0, 0.6]),
                          np.array([x + 0.7, 0.1, 0.5]))


def _view(cam: _Camera) -> View:
    return View(cam.position, cam.look_at, cam.fov, cam.image_width / cam.image_height)


def test_follow_frames_once_then_only_when_something_leaves_the_view() -> None:
    cam, clock = _Camera(), _Clock()
    follow = FollowCamera(cam, (-1.0, -2.0, 1.0), clock=clock)
    assert not follow.update(*_scene())  # no camera report yet
    cam.reported = True
    follow.on_camera(cam)  # the browser's first report: its default camera
    assert follow.update(*_scene())
    pts, _ = _scene()
    assert in_view(_view(cam), pts, 1.0 / MARGIN + 1e-6)
    d = (cam.position - cam.look_at) / np.linalg.norm(cam.position - cam.look_at)
    np.testing.assert_allclose(d, np.array([-1.0, -2.0, 1.0]) / math.sqrt(6.0))  # home
    follow.on_camera(cam)  # the echo of our own move is not the user's
    assert not follow.user_moving()
    assert not follow.update(*_scene(0.05))  # still in view: nothing sent
    assert follow.update(*_scene(4.0))  # the robot drove away: framed again
    assert in_view(_view(cam), _scene(4.0)[0], 1.0 / MARGIN + 1e-6)


def test_follow_waits_while_the_user_moves_and_then_keeps_their_choice() -> None:
    cam, clock = _Camera(), _Clock()
    cam.reported = True
    follow = FollowCamera(cam, (-1.0, -2.0, 1.0), clock=clock, hold=2.0)
    follow.on_camera(cam)
    assert follow.update(*_scene())
    follow.on_camera(cam)
    # The user zooms in on the tool (the platform's footprint leaves the view).
    tool = np.array([0.75, 0.2, 0.6])
    cam.user_moves_to(tuple(tool + 1.6 * np.array([0.3, -0.5, 0.3])), tuple(tool))
    follow.on_camera(cam)
    assert follow.user_moving()
    sent = cam.sent
    assert not follow.update(*_scene(3.0))  # even with the robot gone: wait
    clock.t += 2.5
    pts, essential = _scene()
    assert not in_view(_view(cam), pts) and in_view(_view(cam), essential)
    assert not follow.update(pts, essential)  # the user's zoom is kept
    assert cam.sent == sent
    assert follow.update(*_scene(3.0))  # the tool left the view: framed again
    # ... keeping the user's viewing direction.
    d = (cam.position - cam.look_at) / np.linalg.norm(cam.position - cam.look_at)
    np.testing.assert_allclose(d, np.array([0.3, -0.5, 0.3]) / math.sqrt(0.43), atol=1e-9)


def test_a_resize_is_not_a_camera_move_and_off_or_busy_sends_nothing() -> None:
    cam, clock = _Camera(), _Clock()
    cam.reported = True
    follow = FollowCamera(cam, (-1.0, -2.0, 1.0), clock=clock)
    follow.on_camera(cam)
    cam.image_width = 900  # same pose, another canvas size
    follow.on_camera(cam)
    assert not follow.user_moving()
    assert not follow.update(*_scene(), busy=True)  # the user drags the gizmo
    follow.enabled = False
    assert not follow.update(*_scene())
    assert cam.sent == 0
    follow.enabled = True
    follow.restart()
    assert follow.update(*_scene())


def test_an_echo_at_our_position_with_another_look_at_is_not_the_users_move() -> None:
    """viser moves the look-at point along with the position from wherever the browser's
    camera is when the message lands: an echo can carry our position with a look-at that
    is neither of the two we sent (seen as a follow paused for good after the paper
    scenario, test_page_browser). A move to another position is the user's."""
    cam, clock = _Camera(), _Clock()
    cam.reported = True
    follow = FollowCamera(cam, (-1.0, -2.0, 1.0), clock=clock)
    follow.on_camera(cam)
    assert follow.update(*_scene())
    sent_position = cam.position.copy()
    cam.user_moves_to(tuple(sent_position), tuple(cam.look_at + [0.3, -0.2, 0.1]))
    follow.on_camera(cam)
    assert not follow.user_moved and not follow.user_moving()
    cam.user_moves_to(tuple(sent_position + [0.0, 0.0, 0.5]), tuple(cam.look_at))
    follow.on_camera(cam)
    assert follow.user_moved and follow.user_moving()


def _fill(cam: _Camera, points: np.ndarray) -> float:
    """How much of the fake browser's view ``points`` fill: half their NDC span on the
    axis they fill most (by the independent pinhole)."""
    ndc = _pinhole(cam.position, cam.look_at, cam.fov, cam.image_width / cam.image_height,
                   points)
    return float(np.max(0.5 * (ndc.max(axis=0) - ndc.min(axis=0))))


def _reach(target: tuple[float, float, float]) -> tuple[np.ndarray, np.ndarray]:
    """The robot at home with its tool at (0.5, 0, 0.6) and the target at ``target``."""
    return framing_points(np.zeros(3), np.array([0.5, 0.0, 0.6]), np.array(target))


def _framed_follow() -> tuple[_Camera, _Clock, FollowCamera]:
    cam, clock = _Camera(), _Clock()
    cam.reported = True
    follow = FollowCamera(cam, (-1.0, -2.0, 1.0), clock=clock)
    follow.on_camera(cam)
    assert follow.update(*_reach((0.7, 0.1, 0.5)))
    follow.on_camera(cam)  # the echo
    return cam, clock, follow


def test_follow_zooms_back_in_when_a_far_target_comes_back() -> None:
    """Issue 25, item 3: after a far target the robot stayed small for good."""
    cam, clock, follow = _framed_follow()
    far = _reach((1.4, -0.9, 1.1))  # 1.37 m from the tool: within the leash
    assert follow.update(*far)  # the target left the view: zoomed out
    follow.on_camera(cam)
    assert _fill(cam, far[0]) == pytest.approx(1.0 / MARGIN, abs=0.01)
    near = _reach((0.7, 0.1, 0.5))
    assert _fill(cam, near[0]) < 0.45  # back: the robot fills less than half the view
    assert follow.update(*near)  # ... so the camera zooms back in
    follow.on_camera(cam)
    assert _fill(cam, near[0]) == pytest.approx(1.0 / MARGIN, abs=0.01)
    assert not follow.user_moved
    assert not follow.update(*near)  # and stays


def test_follow_does_not_pump_around_either_trigger() -> None:
    """Content that grows and shrinks a little at each step, around the zoom-in or the
    zoom-out trigger, is framed once, not at every step."""
    cam, clock, follow = _framed_follow()
    pts, essential = _reach((0.7, 0.1, 0.5))
    centre = cam.look_at.copy()
    assert _fill(cam, pts) == pytest.approx(1.0 / MARGIN, abs=0.01)
    for scales in ((0.6, 0.66), (1.3, 1.2)):  # around 0.5 of the view, around 0.95
        framed = 0
        for k in range(20):
            s = scales[k % 2]
            framed += follow.update(centre + s * (pts - centre),
                                    centre + s * (essential - centre))
            follow.on_camera(cam)
        assert framed == 1, scales
        assert not follow.user_moved


def test_follow_never_zooms_in_on_the_users_own_zoom() -> None:
    cam, clock, follow = _framed_follow()
    pts, essential = _reach((0.7, 0.1, 0.5))
    # The user zooms out to see the room: the robot is small, but what they chose.
    cam.user_moves_to(tuple(3.0 * (cam.position - cam.look_at) + cam.look_at),
                      tuple(cam.look_at))
    follow.on_camera(cam)
    clock.t += 2.5
    assert _fill(cam, pts) < 0.3
    sent = cam.sent
    assert not follow.update(pts, essential)
    assert cam.sent == sent


def _orbit(cam: _Camera, angle: float) -> None:
    """The user orbits the fake browser's camera about its look-at point (z axis)."""
    c, s = math.cos(angle), math.sin(angle)
    rel = cam.position - cam.look_at
    rel = np.array([c * rel[0] - s * rel[1], s * rel[0] + c * rel[1], rel[2]])
    cam.user_moves_to(tuple(cam.look_at + rel), tuple(cam.look_at))


def test_a_click_is_not_the_users_camera_move_but_a_drag_or_a_wheel_notch_is() -> None:
    """Measured in Chromium (viser 1.1.1): a click without motion sends no report; one
    with a pixel of jitter orbits the camera by 2 pi / 720 rad on a 720-px canvas."""
    cam, clock, follow = _framed_follow()
    # The browser reports the same pose again, in float32 ...
    cam.user_moves_to(tuple(cam.position.astype(np.float32)),
                      tuple(cam.look_at.astype(np.float32)))
    follow.on_camera(cam)
    # ... and a click with a pixel of jitter, either way.
    for angle in (2 * math.pi / 720, -2 * math.pi / 720, 2 * math.pi / 600):
        _orbit(cam, angle)
        follow.on_camera(cam)
        assert not follow.user_moved and not follow.user_moving(), angle
    # Back where it was: a slow drag, a pixel per report, adds up to a move.
    _orbit(cam, -2 * math.pi / 600)
    follow.on_camera(cam)
    for _ in range(3):
        _orbit(cam, 2 * math.pi / 720)
        follow.on_camera(cam)
    assert follow.user_moved and follow.user_moving()
    # A wheel notch (5 % of the distance) is a move on its own.
    cam2, clock2, follow2 = _framed_follow()
    cam2.user_moves_to(tuple(cam2.look_at + 0.95 * (cam2.position - cam2.look_at)),
                       tuple(cam2.look_at))
    follow2.on_camera(cam2)
    assert follow2.user_moved


def test_frame_robot_frames_everything_now_even_after_the_users_move_or_with_follow_off(
) -> None:
    cam, clock, follow = _framed_follow()
    pts, essential = _reach((0.7, 0.1, 0.5))
    tool = np.array([0.5, 0.0, 0.6])
    cam.user_moves_to(tuple(tool + 1.2 * np.array([0.3, -0.5, 0.3])), tuple(tool))
    follow.on_camera(cam)  # the user zoomed in on the tool, and is still at it
    assert follow.user_moving()
    assert not follow.update(pts, essential)
    follow.request_frame()
    assert follow.update(pts, essential)  # at once
    follow.on_camera(cam)
    assert _fill(cam, pts) == pytest.approx(1.0 / MARGIN, abs=0.01)
    d = (cam.position - cam.look_at) / np.linalg.norm(cam.position - cam.look_at)
    np.testing.assert_allclose(d, np.array([0.3, -0.5, 0.3]) / math.sqrt(0.43), atol=1e-9)
    assert not follow.update(pts, essential)  # once
    # With follow off: one framing, and nothing more after it.
    follow.enabled = False
    clock.t += 2.5
    cam.user_moves_to(tuple(cam.position + [0.0, -2.0, 1.0]), tuple(cam.look_at))
    follow.on_camera(cam)
    follow.request_frame()
    assert follow.update(pts, essential)
    assert not follow.update(*_reach((0.7, 3.0, 0.5)))


class _Handle:
    def __init__(self) -> None:
        self.value = True
        self.callbacks: list[Any] = []
        self._impl = type("Impl", (), {"uuid": "uuid-of-a-handle"})()

    def on_update(self, fn: Any) -> Any:
        self.callbacks.append(fn)
        return fn

    on_click = on_update


class _Gui:
    def __init__(self) -> None:
        self.added: dict[str, _Handle] = {}

    def add_checkbox(self, label: str, *args: Any, **kw: Any) -> _Handle:
        return self.added.setdefault(label, _Handle())

    add_button = add_checkbox

    def add_html(self, content: str, **kw: Any) -> _Handle:
        return self.added.setdefault("html", _Handle())


class _Client:
    def __init__(self, camera: _Camera) -> None:
        self.camera, self.gui = camera, _Gui()
        camera.on_update = lambda fn: fn  # type: ignore[attr-defined]


def test_the_frame_robot_button_only_marks_a_request_that_the_next_update_honours() -> None:
    cam = _Camera()
    cam.reported = True
    client = _Client(cam)
    follow = add_follow_toggle(client, order=0.5, home=(-1.0, -2.0, 1.0))
    follow.on_camera(cam)
    assert follow.update(*_reach((0.7, 0.1, 0.5)))
    follow.on_camera(cam)
    client.gui.added["Follow robot"].value = False
    for fn in client.gui.added["Follow robot"].callbacks:
        fn(None)
    sent = cam.sent
    for fn in client.gui.added["Frame robot"].callbacks:
        fn(None)  # on viser's event loop: sends nothing itself
    assert cam.sent == sent
    assert follow.update(*_reach((0.7, 2.0, 0.5)))
    assert cam.sent > sent


def test_the_browser_putting_its_first_view_back_is_no_user_move_and_frames_again() -> None:
    """viser's client puts the page's initial camera back when its camera controls
    remount (and on *Reset View*): after our framing, a report at that pose is not the
    user's orbit (follow would then keep only the tool in view), and framing resumes."""
    cam, clock = _Camera(), _Clock()
    cam.reported = True
    initial = (cam.position.copy(), cam.look_at.copy())
    follow = FollowCamera(cam, (-1.0, -2.0, 1.0), clock=clock, initial=initial)
    follow.on_camera(cam)  # the first report: the initial camera
    assert follow.update(*_scene())
    follow.on_camera(cam)  # the echo of our framing
    framed = (cam.position.copy(), cam.look_at.copy())
    cam.user_moves_to(tuple(initial[0]), tuple(initial[1]))  # the browser's reset
    follow.on_camera(cam)
    assert not follow.user_moved and not follow.user_moving() and follow.user_moves == 0
    assert follow.update(*_scene())  # framed again, at once
    np.testing.assert_allclose(cam.position, framed[0], atol=1e-9)
    # Without the initial pose known, the same report is taken for the user's move.
    cam2, clock2 = _Camera(), _Clock()
    cam2.reported = True
    other = FollowCamera(cam2, (-1.0, -2.0, 1.0), clock=clock2)
    other.on_camera(cam2)
    assert other.update(*_scene())
    other.on_camera(cam2)
    cam2.user_moves_to(tuple(initial[0]), tuple(initial[1]))
    other.on_camera(cam2)
    assert other.user_moved and other.user_moves == 1
