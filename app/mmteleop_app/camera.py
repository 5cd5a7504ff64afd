"""The camera follow mode of both pages: each browser's camera keeps the robot and the
target in view, and waits while the user orbits, pans or zooms.

The canvas is the part of the page no panel covers (both panels are docked, see
:func:`.page.start_server`), so framing the points in the canvas frames them where the
user can see them. The framing keeps the user's own viewing direction (azimuth, and the
elevation within :data:`ELEVATION_DEG`) and only chooses the look-at point and the
distance: the framed points then span ``1 / MARGIN`` (0.77) of the view on the axis
they fill most. It acts on two events, not continuously (an idle camera sends nothing):

* *zoom out*: a kept point leaves :data:`TRIGGER` (0.95) of the view;
* *zoom in* (issue 25: after a far target came back the robot stayed small): the whole
  robot and target have shrunk below :data:`ZOOM_IN` (0.5) of the view on both axes,
  and framing them again makes them at least :data:`ZOOM_GAIN` times larger (not so
  when :data:`MIN_DISTANCE` is what holds the camera back).

Between the two triggers lies a dead band around the framed size (0.5 < 0.77 < 0.95):
content that grows or shrinks a little, back and forth, is never framed again at each
step; the camera moves only after the content has shrunk by a third or left the view.

Who moved the camera: the browser reports its camera after every change, the user's
and ours alike. A report that matches none of the poses this module sent recently is
the user's, unless it lies within :data:`CLICK_SLOP` of where the camera last settled:
a resize or a resend changes nothing, and a click jitters by a pixel at most (a click
without any motion sends no report at all; one pixel of orbit moves the camera by
0.9 % of its distance on a 720-px canvas; a wheel notch zooms by 5 %). Small moves
add up: a slow drag counts once it has gone further than that. After a move of the
user's the follow mode waits :data:`HOLD_SECONDS`, and from then on:

* it only insists on the end effector and the target (the user may have zoomed in on
  them, or out to see the room) until one of them leaves the view: then it frames the
  whole robot again, with the user's direction;
* it never zooms in by itself: the size the user chose is theirs. Shrinking it to
  "the whole robot" or enlarging it to "the robot fills the view" uninvited would undo
  what they just did. The zoom-in acts on the follow mode's own framings only.

*Frame robot* (:meth:`FollowCamera.request_frame`) frames the whole robot and the
target at the next update, with the user's direction, whatever the user did before
and whether or not follow is on; with follow on, both triggers act again from there.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import viser

from ._viser_private import gui_uuid

FOOTPRINT_RADIUS = 0.6
"""Half-width of the square around the platform's centre that is kept in view [m]
(the activation ring's outer radius is 0.58 m)."""
COLUMN_HEIGHT = 0.55
"""Height above the ground of the arm's first joint, kept in view [m] (``h``)."""
GIZMO_REACH = 0.35
"""Length of the target gizmo's arrows [m] (its ``scale``): their tips stay in view."""
MARGIN = 1.3
"""The framed points span at most ``1 / MARGIN`` of the view (half-widths, NDC)."""
TRIGGER = 0.95
"""Frame again when a kept point leaves this fraction of the view (NDC)."""
ZOOM_IN = 0.5
"""Frame again when the framed points shrink below this fraction of the view on both
axes (half-widths, NDC; :func:`extent`): between it and :data:`TRIGGER` lies the
framed size ``1 / MARGIN`` (the dead band that keeps the camera from pumping)."""
ZOOM_GAIN = 1.25
"""... and only if the new framing shows them at least this many times larger."""
MIN_DISTANCE = 0.8
"""Closest the framing puts the camera to its look-at point [m]."""
ELEVATION_DEG = (12.0, 70.0)
"""Range of the camera's elevation above the horizon the framing keeps [deg]."""
HOLD_SECONDS = 2.0
"""How long the follow mode waits after the user's last camera move [s]."""
SAME_POSE = 2e-3
"""Distance below which two camera positions (or look-at points) are the same [m] (the
browser reports them in float32, after its own transforms)."""
CLICK_SLOP = 0.012
"""A reported camera within this fraction of its distance to the look-at point (in
position and look-at) from where it last settled has not been moved by the user: one
pixel of a click's jitter orbits it by 0.83-0.87 % on a 720-px canvas (measured in
Chromium), 1.05 % on a 600-px one; two pixels or a wheel notch (5 %) are moves."""
UP = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class View:
    """A pinhole camera as the browser reports it.

    Attributes:
        position: Camera position (3,), world frame [m].
        look_at: Orbit centre (3,), world frame [m].
        fov_y: Vertical field of view [rad].
        aspect: Canvas width / height.
    """

    position: np.ndarray
    look_at: np.ndarray
    fov_y: float
    aspect: float


BODY = (FOOTPRINT_RADIUS, COLUMN_HEIGHT)
"""The embedded robot's body as framed: ``(footprint half-width, height)`` [m]."""


def framing_points(base: np.ndarray, p_world_ee: np.ndarray,
                   p_world_target: np.ndarray,
                   body: tuple[float, float] = BODY) -> tuple[np.ndarray, np.ndarray]:
    """What the follow mode keeps in view: ``(all, essential)`` points, (N, 3) and
    (M, 3) [m].

    ``all``: the platform's footprint on the ground, the top of the robot's body (the
    embedded robot's column; a described robot's head: issue 25), the end effector,
    the target and the tips of the gizmo's world-aligned arrows.
    ``essential``: the end effector, the target and the arrow tips.

    Args:
        base: Platform pose ``(x, y, phi)`` [m, m, rad].
        p_world_ee: End-effector position (3,) [m].
        p_world_target: Target position (3,) [m].
        body: ``(footprint half-width, height)`` of the robot's body [m]
            (:data:`BODY`; a described robot's: ``DescribedRobotScene.body``).
    """
    x, y = float(base[0]), float(base[1])
    r, h = float(body[0]), float(body[1])
    ground = np.array([[x - r, y - r, 0.0], [x + r, y - r, 0.0], [x - r, y + r, 0.0],
                       [x + r, y + r, 0.0], [x, y, h]])
    t = np.asarray(p_world_target, dtype=float).reshape(3)
    essential = np.vstack([np.asarray(p_world_ee, dtype=float).reshape(1, 3), t,
                           t + GIZMO_REACH * np.eye(3)])
    return np.vstack([ground, essential]), essential


def _basis(direction: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Right, up and backward unit vectors of a camera looking along ``-direction``.

    Plain floats, not ``np.cross``/``np.linalg.norm``: this runs for every browser in
    every sync, on 3-vectors, where numpy's per-call overhead is the whole cost."""
    dx, dy, dz = (float(v) for v in direction)
    n = math.sqrt(dx * dx + dy * dy + dz * dz)
    bx, by, bz = dx / n, dy / n, dz / n
    ux, uy, uz = (float(v) for v in UP)
    rx, ry, rz = uy * bz - uz * by, uz * bx - ux * bz, ux * by - uy * bx
    norm = math.sqrt(rx * rx + ry * ry + rz * rz)
    if norm < 1e-9:
        rx, ry, rz = 1.0, 0.0, 0.0
    else:
        rx, ry, rz = rx / norm, ry / norm, rz / norm
    up = (by * rz - bz * ry, bz * rx - bx * rz, bx * ry - by * rx)
    return np.array((rx, ry, rz)), np.array(up), np.array((bx, by, bz))


def project(view: View, points: np.ndarray) -> np.ndarray:
    """Normalised device coordinates (N, 2) of ``points`` (N, 3): the view spans
    [-1, 1] on both axes; a point behind the camera gets ``inf``."""
    right, up, back = _basis(view.position - view.look_at)
    rel = np.asarray(points, dtype=float) - view.position
    cam = rel @ np.column_stack((right, up, back))  # (N, 3): right, up, back
    depth = -cam[:, 2]
    ty = math.tan(0.5 * view.fov_y)
    tx = ty * view.aspect
    behind = depth <= 1e-6
    safe = np.where(behind, 1.0, depth)
    ndc = cam[:, :2] / (safe[:, None] * np.array((tx, ty)))
    ndc[behind] = np.inf
    return ndc


def _extent_ndc(ndc: np.ndarray) -> float:
    """:func:`extent` of points already projected (N, 2)."""
    if not np.all(np.isfinite(ndc)):
        return math.inf
    return float(np.max(0.5 * (ndc.max(axis=0) - ndc.min(axis=0))))


def in_view(view: View, points: np.ndarray, limit: float = TRIGGER) -> bool:
    """True if every point is in front of the camera and within ``limit`` of the view."""
    return bool(np.all(np.abs(project(view, points)) <= limit))


def extent(view: View, points: np.ndarray) -> float:
    """How much of the view ``points`` (N, 3) fill: half their NDC span on the axis
    they fill most (``1 / MARGIN`` right after :func:`frame`); ``inf`` if a point is
    behind the camera."""
    return _extent_ndc(project(view, points))


def view_direction(view: View) -> np.ndarray:
    """The view's direction from its look-at point to the camera (unit), its
    elevation clamped to :data:`ELEVATION_DEG`."""
    d = view.position - view.look_at
    norm = float(np.linalg.norm(d))
    d = np.array([1.0, 0.0, 1.0]) if norm < 1e-9 else d / norm
    azimuth = math.atan2(d[1], d[0]) if abs(d[0]) + abs(d[1]) > 1e-9 else -math.pi / 2
    lo, hi = (math.radians(v) for v in ELEVATION_DEG)
    elevation = min(hi, max(lo, math.asin(max(-1.0, min(1.0, float(d[2]))))))
    return np.array([math.cos(elevation) * math.cos(azimuth),
                     math.cos(elevation) * math.sin(azimuth), math.sin(elevation)])


def _fit_distance(rel: np.ndarray, right: np.ndarray, up: np.ndarray, back: np.ndarray,
                  tx: float, ty: float) -> float:
    """The least camera distance (>= :data:`MIN_DISTANCE`) that shows points at ``rel``
    from the look-at point within the half-widths ``tx``, ``ty`` (tangents)."""
    along = rel @ back
    return max(MIN_DISTANCE, float(np.max(along + np.abs(rel @ right) / tx)),
               float(np.max(along + np.abs(rel @ up) / ty)))


def frame(points: np.ndarray, direction: np.ndarray, fov_y: float, aspect: float,
          margin: float = MARGIN) -> tuple[np.ndarray, np.ndarray]:
    """A camera ``(position, look_at)`` [m] looking along ``-direction`` that shows
    all ``points`` (N, 3) within ``1 / margin`` of the view, centred.

    The distance is the least that fits every point (a point at ``rel = p - look_at``
    needs ``D >= rel·b + |rel·r| / t_x`` and the same with ``u``, ``t_y``: the pinhole
    constraint, ``b`` pointing back to the camera), then the look-at point moves to
    the middle of the projected extent; three rounds of both settle it.
    """
    pts = np.asarray(points, dtype=float)
    right, up, back = _basis(np.asarray(direction, dtype=float))
    ty = math.tan(0.5 * fov_y) / margin
    tx = ty * aspect
    look_at = 0.5 * (pts.min(axis=0) + pts.max(axis=0))
    for _ in range(3):
        rel = pts - look_at
        distance = _fit_distance(rel, right, up, back, tx, ty)
        depth = distance - rel @ back
        x, y = (rel @ right) / depth, (rel @ up) / depth
        look_at = (look_at + right * 0.5 * (x.max() + x.min()) * distance
                   + up * 0.5 * (y.max() + y.min()) * distance)
    distance = _fit_distance(pts - look_at, right, up, back, tx, ty)
    return look_at + distance * back, look_at


SENT_KEPT = 128
"""Camera poses sent that :class:`FollowCamera` still recognises as echoes (two per
framing)."""


def _unmoved(settled: tuple[np.ndarray, np.ndarray], pose: tuple[np.ndarray, np.ndarray]) -> bool:
    """True if ``pose`` is within :data:`CLICK_SLOP` of the ``settled`` one."""
    slop = max(SAME_POSE, CLICK_SLOP * float(np.linalg.norm(settled[0] - settled[1])))
    return bool(np.linalg.norm(pose[0] - settled[0]) < slop
                and np.linalg.norm(pose[1] - settled[1]) < slop)


def _same_position(a: tuple[np.ndarray, np.ndarray], b: tuple[np.ndarray, np.ndarray]) -> bool:
    return bool(np.max(np.abs(a[0] - b[0])) < SAME_POSE)


class FollowCamera:
    """The follow mode of one browser's camera (``client.camera``).

    Args:
        camera: The browser's camera handle (viser's ``CameraHandle``): read for its
            pose, field of view and canvas size, written to frame.
        home: Direction from the look-at point to the camera (3,) used until the user
            moves the camera (the page's first view; the browser's first report may
            still be its own default); from then on the user's.
        clock: Monotonic time [s] (tests pass their own).
        hold: Seconds to wait after the user's last camera move.
        initial: The page's first camera ``(position, look_at)`` [m] (viser's
            ``initial_camera``), or None. A report at its position is the browser
            putting it back (its camera controls remounted, or *Reset View*), never
            the user's move; the follow mode frames again from there.
    """

    def __init__(self, camera: Any, home: Any = (-0.6, -2.1, 0.73), *,
                 clock: Callable[[], float] = time.monotonic,
                 hold: float = HOLD_SECONDS, initial: Any = None) -> None:
        self.camera = camera
        self.home = np.asarray(home, dtype=float) / np.linalg.norm(home)
        self._initial = None if initial is None else (
            np.asarray(initial[0], dtype=float), np.asarray(initial[1], dtype=float))
        self.enabled = True
        """False: the camera is the user's alone."""
        self._clock = clock
        self._hold = float(hold)
        self._lock = threading.Lock()
        # Every pose sent while its echo may still be on its way: a slow browser can be
        # many framings behind, and an echo older than the ones kept here would count
        # as the user's own move (follow would pause).
        self._sent: deque[tuple[np.ndarray, np.ndarray]] = deque(maxlen=SENT_KEPT)
        self._settled: tuple[np.ndarray, np.ndarray] | None = None  # see on_camera
        self._user_until = -math.inf
        self._user_chose = False  # the user moved the camera since our last framing
        self._user_ever = False  # ... at all: then the framing keeps their direction
        self._framed = False
        self._requested = False  # Frame robot was pressed
        self.user_moves = 0
        """How many of the browser's reports were taken for the user's camera moves."""

    def restart(self) -> None:
        """Frame at the next :meth:`update` (the follow mode was just turned on)."""
        with self._lock:
            self._framed = False
            self._user_chose = False
            self._user_until = -math.inf

    def request_frame(self) -> None:
        """Frame the whole robot and the target at the next :meth:`update`, even if the
        user moved the camera or follow is off (*Frame robot*; never blocks)."""
        with self._lock:
            self._requested = True

    def on_camera(self, camera: Any) -> None:
        """The browser reported its camera (viser's ``camera.on_update``)."""
        pose = (np.array(camera.position, dtype=float), np.array(camera.look_at, dtype=float))
        with self._lock:
            settled = self._settled
            if self._initial is not None and _same_position(self._initial, pose):
                # the page's first view: the browser (re)applied it (a remount of its
                # camera controls, or its Reset View), not the user's orbit: frame again
                self._settled, self._framed = pose, False
                return
            if settled is None or any(_same_position(sent, pose) for sent in self._sent):
                # the first report (the initial camera), or the echo of our own move: at
                # a position we sent. Its look-at may be neither of the two we expect:
                # viser moves the look-at along with the position, from wherever the
                # browser's camera was when it arrived
                self._settled = pose
                return
            if _unmoved(settled, pose):
                return  # a resize, a resend, a click's jitter (compared with where the
                # camera settled, not with the previous report: a slow drag adds up)
            self._settled = pose
            self._user_until = self._clock() + self._hold
            self._user_chose = self._user_ever = True
            self.user_moves += 1

    @property
    def user_moved(self) -> bool:
        """True once the user has moved the camera (the framing keeps their direction)."""
        return self._user_ever

    def user_moving(self) -> bool:
        """True while the user moves the camera (and for ``hold`` seconds after)."""
        return self._clock() < self._user_until

    def view(self) -> View | None:
        """The browser's camera now, or None before it has reported one."""
        cam = self.camera
        try:
            position, look_at = np.array(cam.position, float), np.array(cam.look_at, float)
            fov, width, height = float(cam.fov), int(cam.image_width), int(cam.image_height)
        except AssertionError:  # viser: no camera report yet
            return None
        if width <= 0 or height <= 0 or not 0.0 < fov < math.pi:
            return None
        return View(position, look_at, fov, width / height)

    def update(self, points: np.ndarray, essential: np.ndarray, *, busy: bool = False) -> bool:
        """Frame ``points`` (N, 3) if due (see the module docstring); True if it did.

        Kept in view are all ``points`` until the user moves the camera, from then on
        the ``essential`` ones (M, 3). Nothing happens while follow is off, while
        ``busy`` (the user drags the gizmo) or while the user moves the camera, except
        for a :meth:`request_frame`.
        """
        with self._lock:
            requested = self._requested
        if not requested and (not self.enabled or busy or self.user_moving()):
            return False
        view = self.view()
        if view is None:
            return False
        with self._lock:
            due = self._due(view, points, essential)
            if due is None:
                return False
            direction = view_direction(view) if self._user_ever else self.home
            position, look_at = frame(points, direction, view.fov_y, view.aspect)
            if due == "in" and (extent(View(position, look_at, view.fov_y, view.aspect),
                                       points) < ZOOM_GAIN * extent(view, points)):
                return False  # no closer than MIN_DISTANCE: already as large as it gets
            # viser's position setter moves the look-at point along (sent first).
            self._sent.append((position, view.look_at + (position - view.position)))
            self._sent.append((position, look_at))
            self._framed, self._user_chose, self._requested = True, False, False
        self._send(position, look_at)
        return True

    def _due(self, view: View, points: np.ndarray, essential: np.ndarray) -> str | None:
        """Why to frame now: ``"now"`` (first, restarted or requested), ``"out"`` (a kept
        point left the view), ``"in"`` (the content shrank), or None."""
        if self._requested or not self._framed:
            return "now"
        ndc = project(view, essential if self._user_chose else points)  # once for both
        if not bool(np.all(np.abs(ndc) <= TRIGGER)):  # in_view
            return "out"
        if not self._user_chose and _extent_ndc(ndc) < ZOOM_IN:
            return "in"
        return None

    def _send(self, position: np.ndarray, look_at: np.ndarray) -> None:
        cam = self.camera
        cam.position = position
        cam.look_at = look_at


def add_follow_toggle(client: Any, order: float, home: Any,
                      initial: Any = None) -> FollowCamera:
    """The *Follow robot* checkbox (on) and the *Frame robot* button of one browser,
    wired to a :class:`FollowCamera` of its camera (``home``: its first viewing
    direction; ``initial``: the page's first camera ``(position, look_at)``, see
    there)."""
    follow = FollowCamera(client.camera, home, initial=initial)
    box = client.gui.add_checkbox(
        "Follow robot", True, order=order,
        hint="Keep the robot and the target in view, zooming out and back in as they "
        "move. Orbit, pan or zoom at will: the camera waits while you do, and then keeps "
        "what you look at in view.",
    )
    button = client.gui.add_button(
        "Frame robot", icon=viser.Icon.FOCUS_CENTERED, order=order + 0.01,
        hint="Show the whole robot and the target now, from your viewing direction "
        "(also with Follow robot off).",
    )

    client.gui.add_html(_same_row_css(gui_uuid(button)), order=1e9)

    @box.on_update
    def _(event: Any) -> None:
        follow.enabled = bool(box.value)
        if follow.enabled:
            follow.restart()

    @button.on_click
    def _(event: Any) -> None:  # only marks the request: the next update frames
        follow.request_frame()

    @client.camera.on_update
    async def _(camera: Any) -> None:  # on the event loop, in order
        follow.on_camera(camera)

    return follow


def _same_row_css(button_id: str) -> str:
    """The *Frame robot* button beside the *Follow robot* checkbox, in one row: the
    checkbox's row floats left, the button's box takes the rest, no taller than that
    row (a row of its own pushed the recording controls out of a 1280 x 720 window by
    31 px: test_page_browser). The style element sits at the end of the panel
    (``order``), where it takes no room that matters."""
    b = f'[id="{button_id}"]'
    return ("<style>"
            f"div:has(+ div > {b}){{float:left;width:52%}}"
            f"div:has(> {b}){{margin-left:52% !important;padding-bottom:0.3em !important}}"
            f"div:has(> {b}) + *{{clear:both}}"
            "</style>")

