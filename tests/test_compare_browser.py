"""The Compare folder in a real (headless) Chromium: a ghost robot is drawn and the
charts gain its dashed series."""

from __future__ import annotations

import io
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from _viser_ws import served_app
from test_app_browser import (  # noqa: F401 (launch: a fixture)
    _MAIN_CANVAS_JS,
    SMALL,
    _free_port,
    _open,
    _wait_until,
    launch,
)
from test_page_browser import _frames, _robot_points
from test_robot_look_browser import _canvas

from mmteleop.runtime.commands import AddGhost, Reset, SetEps, SetTarget
from mmteleop.sim.scenario import PAPER_TARGET_1


@pytest.fixture()
def app(tmp_path: Path) -> Iterator[Any]:
    with served_app(tmp_path, realtime=False) as app:
        yield app


def _magenta(page: Any, canvas: Any) -> np.ndarray:
    """Which pixels of ``canvas`` have the first ghost's hue (magenta, maybe blended)."""
    from PIL import Image
    from playwright.sync_api import Error as PlaywrightError

    try:
        # A busy machine's longer status lines can push a chart below the fold of the
        # small window, and a screenshot sees only what is in view.
        canvas.scroll_into_view_if_needed(timeout=10_000)
        box = canvas.bounding_box()
        if box is None:
            return np.zeros((1, 1), dtype=bool)
        shot = page.screenshot(clip=box)
    except PlaywrightError:  # uPlot replaced its canvas meanwhile: the caller tries again
        return np.zeros((1, 1), dtype=bool)
    img = np.asarray(Image.open(io.BytesIO(shot)).convert("RGB"), float)
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    return (r - g > 60) & (b - g > 50) & (np.abs(r - b) < 90)


def _ghost_pixels(page: Any) -> int:
    """Pixels of the 3D view in the first ghost's colour."""
    return int(_magenta(page, page.locator("canvas").nth(page.evaluate(_MAIN_CANVAS_JS))).sum())


_CANVAS_PNG_JS = "c => c.toDataURL('image/png')"


def _chart_magenta(page: Any) -> np.ndarray:
    """Which pixels of the position-error chart's canvas have the ghost's hue, read from
    the canvas itself (a 2D canvas: no fold, scrolling or toast can hide it)."""
    import base64

    from PIL import Image
    from playwright.sync_api import Error as PlaywrightError

    chart = page.locator(".uplot", has=page.get_by_text("Position error")).first
    try:
        url = chart.locator("canvas").first.evaluate(_CANVAS_PNG_JS, timeout=10_000)
    except PlaywrightError:  # uPlot replaced its canvas meanwhile: the caller tries again
        return np.zeros((1, 1), dtype=bool)
    png = base64.b64decode(url.split(",", 1)[1])
    img = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), float)
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    return (r - g > 60) & (b - g > 50) & (np.abs(r - b) < 90)


def _dash_gaps(page: Any) -> float:
    """Of the columns the magenta line of the position-error chart spans, the share
    without any magenta pixel: about 0 for a solid line, the gaps' share for a dashed one."""
    mask = _chart_magenta(page)
    cols = np.flatnonzero(mask.any(axis=0))
    if cols.size < 50:
        return 0.0
    return 1.0 - cols.size / (cols[-1] - cols[0] + 1)


_LEGEND_JS = """label => {
  for (const row of document.querySelectorAll('.uplot .u-legend .u-series')) {
    if (row.textContent.includes(label)) {
      const m = row.querySelector('.u-marker');
      return m ? getComputedStyle(m).borderColor : 'no marker';
    }
  }
  return null;
}"""


_UPLOTS_JS = """() => {
  const reg = (window.__viserTestpoints || {}).uplots || {};
  return Object.values(reg).map(({chart, createCount}) => ({
    title: chart.root.querySelector('.u-title')?.textContent,
    created: createCount,
    series: chart.series.map(s => [s.label, s.show]),
    data: chart.data.map(a => a ? a.length : null),
    x: [chart.scales.x?.min, chart.scales.x?.max, chart.data[0]?.[0],
        chart.data[0]?.[chart.data[0].length - 1]],
    y: [chart.scales.y?.min, chart.scales.y?.max],
  })).filter(c => (c.title || '').startsWith('Position'));
}"""
"""What viser's own test point (``window.__viserTestpoints.uplots``) says of the
position-error chart: its series, data lengths and scales (for a failure's message)."""


def test_a_ghost_is_drawn_and_the_plots_gain_dashed_series(launch: Any, app: Any) -> None:  # noqa: F811
    page = _open(launch(), app.port, SMALL)
    errors: list[str] = []  # the page's uncaught errors (a chart that throws stops drawing)
    page.on("pageerror", lambda e: errors.append(str(e)))
    assert _wait_until(lambda: app.seat.operator is not None)
    app.loop.call(SetEps(0.0))
    app.loop.call(SetTarget(np.array(PAPER_TARGET_1)))
    before = _ghost_pixels(page)
    assert page.evaluate(_LEGEND_JS, "|e_p| exact-pinv") is None

    page.get_by_text("Compare", exact=True).first.click(force=True)  # open the folder
    add = page.get_by_role("button", name="Add ghost")
    add.wait_for(timeout=60_000)
    assert _wait_until(add.is_enabled, timeout=30.0)
    for _ in range(3):  # a click before the page wired the button never leaves it
        add.click(force=True)
        if _wait_until(lambda: len(app.loop.ghosts.ghosts) == 1, timeout=15.0):
            break
    assert [g.name for g in app.loop.ghosts.ghosts] == ["exact-pinv"]
    assert _wait_until(lambda: app.ghost_scene.drawn == ["exact-pinv"])

    # A second robot is drawn: the 3D view gains the ghost's colour.
    assert _wait_until(lambda: _ghost_pixels(page) > before + 200, timeout=90.0), (
        before, _ghost_pixels(page))
    # The charts gain the ghost's series, in its colour ...
    for label in ("|e_p| exact-pinv", "|e_v| exact-pinv", "v_x exact-pinv", "|q̇| exact-pinv"):
        assert _wait_until(lambda lab=label: page.evaluate(_LEGEND_JS, lab) is not None,
                           timeout=60.0), label
        assert page.evaluate(_LEGEND_JS, label) == "rgb(214, 39, 200)"
    # ... drawn dashed: the line has gaps (uPlot's legend marks every series solid).
    # Once both robots have reached the target their errors lie flat at 0, one over the
    # other, for the chart's whole 20-s window (a slow page can take that long to get
    # here): a new target every few seconds keeps the ghost's line in view.
    targets = [np.array(PAPER_TARGET_1) + [0.6, -0.4, 0.2], np.array(PAPER_TARGET_1)]
    moved = [time.monotonic() - 10.0]

    def dashed() -> bool:
        if time.monotonic() - moved[0] > 6.0:
            app.loop.call(SetTarget(targets[0]))
            targets.reverse()
            moved[0] = time.monotonic()
        return _dash_gaps(page) > 0.15

    # (a loaded CI: 90 s failed once.) What a failure saw: the gaps, the magenta columns,
    # the ghosts' status, each ghost's time, |e_p| and history span, the robot's.
    assert _wait_until(dashed, timeout=180.0), (
        errors[-3:], page.evaluate(_UPLOTS_JS), _dash_gaps(page),
        int(_chart_magenta(page).any(axis=0).sum()), app.loop.ghosts.status(),
        [(n, s.t, np.linalg.norm(s.e_p), h.t[[0, -1]] if len(h) else None)
         for n, s, h in app.loop.ghosts.snapshots()],
        app.loop.latest.t, np.linalg.norm(app.loop.latest.e_p))
    # The x axis spans the data (viser's own test point): an automatic one once froze on
    # a second of past time when the chart's y range changed, every line out of view.
    def follows() -> bool:
        charts = page.evaluate(_UPLOTS_JS)
        if len(charts) != 1:
            return False
        x_min, x_max, first, last = charts[0]["x"]
        return (x_min is not None and x_max is not None and abs(x_max - last) < 0.5
                and abs(x_min - first) < 0.5)

    assert _wait_until(follows, timeout=30.0), page.evaluate(_UPLOTS_JS)
    # the folder says at what rate the ghosts step (every step, or fewer on a busy machine)
    assert _wait_until(page.get_by_text("stepped every").first.is_visible)


TINT_KEPT = 0.8
"""Issue 25, item 5: of the pixels the robot's activation tints cover, at least this
share must look as without the ghost when the ghost sits in the robot's pose (after
*Reset robot*) ..."""
TINT_DOMINANCE = 4.0
"""... and the tints' pixels must outnumber the pixels in the ghost's colour in the
robot's projected region this many times. Measured at 1280 x 720 (the embedded robot,
3753 tint pixels): 0 magenta pixels with the ghost drawn behind the robot; 19 570 (15.5 %
of the region, the robot's whole body tinted) with viser's default material (front
faces, 40 % opaque), where the tints themselves still showed (99.6 % kept)."""


def _still_canvas(page: Any) -> np.ndarray:
    """The main canvas once two shots in a row are alike (the scene has settled)."""
    shots = [_canvas(page)]

    def still() -> bool:
        shots.append(_canvas(page))
        return int((np.abs(shots[-1] - shots[-2]).max(axis=2) > 12.0).sum()) < 50

    assert _wait_until(still, timeout=120.0)
    return shots[-1]


def _robot_region(app: Any, client: Any, shape: tuple[int, ...]) -> np.ndarray:
    """Independent truth: the pixels (boolean mask of ``shape``) of the robot's box (its
    footprint half-width, or its activation ring's radius, around the base, from the
    ground to its height or 0.1 m above its end effector, and 0.1 m around the end
    effector) projected with the browser's camera: a rectangle around the robot."""
    from mmteleop_app.camera import View, project

    cam = client.camera
    view = View(np.array(cam.position), np.array(cam.look_at), float(cam.fov),
                cam.image_width / cam.image_height)
    s, (r, h) = app.loop.latest, app.scene.body
    r = max(r, 0.52)  # the platform's activation ring (robot_scene: outer radius 0.52 m)
    ee = np.asarray(s.p_world_ee, dtype=float)
    top = max(h, float(ee[2]) + 0.1)
    corners = np.array([[*(c + sx * d), z] for c, d in ((s.base[:2], r), (ee[:2], 0.1))
                        for sx in (np.array([1, 1]), np.array([1, -1]), np.array([-1, 1]),
                                   np.array([-1, -1]))
                        for z in (0.0, top)])
    ndc = project(view, corners)
    assert np.all(np.isfinite(ndc))
    rows, cols = shape[:2]
    u = np.clip((0.5 * (ndc[:, 0] + 1.0) * cols).astype(int), 0, cols)
    v = np.clip((0.5 * (1.0 - ndc[:, 1]) * rows).astype(int), 0, rows)
    mask = np.zeros(shape[:2], dtype=bool)
    mask[v.min():v.max(), u.min():u.max()] = True
    return mask


def _magenta_mask(img: np.ndarray) -> np.ndarray:
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    return (r - g > 60) & (b - g > 50) & (np.abs(r - b) < 90)


def _changed(a: np.ndarray, b: np.ndarray, level: float = 24.0) -> np.ndarray:
    """Which pixels differ between two shots by more than ``level`` in some channel."""
    return np.abs(a - b).max(axis=2) > level


def test_a_ghost_in_the_robots_pose_leaves_the_robot_and_its_tints_readable(
        launch: Any, app: Any) -> None:  # noqa: F811
    """Issue 25, item 5: after *Reset robot* a ghost sits in the robot's pose; it is
    drawn behind the robot, so the robot's activation tints look as without it. The
    Compare folder says what the chosen controller is."""
    from mmteleop.control.controllers import CONTROLLERS

    # One pixel ratio: viser lowers the canvas's resolution when frames come slowly
    # (its AdaptiveDpr), and a shot before and one after that differ all over the grid,
    # which once read as tints outside the robot (71 % inside, at load average ~7).
    page = _open(launch(), app.port, SMALL, query="fixedDpr=1")
    assert _wait_until(lambda: app.seat.operator is not None)
    client = app.server.get_clients()[app.seat.operator]
    # The Compare folder: the chosen controller's own one-line description, and the
    # next one's once chosen.
    page.get_by_text("Compare", exact=True).first.click(force=True)
    for name in ("exact-pinv", "literal"):
        if name != "exact-pinv":
            page.get_by_role("combobox", name="Ghost controller").click()
            page.locator(f'[role=option][value="{name}"]').click()
        assert _wait_until(page.get_by_text(CONTROLLERS[name].description).first.is_visible)
    page.get_by_text("Compare", exact=True).first.click(force=True)  # fold it again
    # One still camera from here on: every shot sees the robot from one viewpoint.
    assert _wait_until(lambda: _frames(client, _robot_points(app)))
    app.views[client.client_id].follow.enabled = False
    app.loop.call(Reset())

    def home() -> bool:  # the robot (and the ghost, if any) at home, holding its pose
        s, ghosts = app.loop.latest, app.loop.ghosts.ghosts
        return bool(np.allclose(s.p_world_ee, s.p_world_target, atol=1e-4) and all(
            np.allclose(s.q, g.latest.q, atol=1e-6)
            and np.allclose(s.base, g.latest.base, atol=1e-6) for g in ghosts))

    assert _wait_until(home)
    # Without a ghost: the robot, then without its tints (independent truth of where
    # they are drawn).
    alone = _still_canvas(page)
    region = _robot_region(app, client, alone.shape)
    for _, marker in app.scene.markers:
        marker.visible = False
    try:
        assert _wait_until(lambda: int(_changed(_canvas(page), alone).sum()) > 300)
        tints = _changed(_still_canvas(page), alone)
    finally:
        for _, marker in app.scene.markers:
            marker.visible = True
    assert int(tints.sum()) > 300 and float(tints[region].sum()) / tints.sum() > 0.99
    # A ghost, then Reset robot: the ghost in the robot's pose. It is drawn (with the
    # robot hidden its colour shows) ...
    app.loop.call(AddGhost("exact-pinv"))
    assert _wait_until(lambda: app.ghost_scene.drawn == ["exact-pinv"])
    app.loop.call(Reset())
    assert _wait_until(home)
    app.scene.urdf.show_visual = False
    try:
        assert _wait_until(lambda: int(_magenta_mask(_canvas(page))[region].sum()) > 200)
    finally:
        app.scene.urdf.show_visual = True
    # ... and with the robot shown, the tints outnumber the ghost's colour in the
    # robot's region, and look as without the ghost.
    shots = [_canvas(page)]

    def ghost_pixels() -> int:
        return int(_magenta_mask(shots[-1])[region].sum())

    def tints_dominate() -> bool:
        shots.append(_canvas(page))
        return TINT_DOMINANCE * ghost_pixels() <= tints.sum()

    assert _wait_until(tints_dominate), (ghost_pixels(), int(tints.sum()))
    kept = float((~_changed(shots[-1], alone, 30.0))[tints].mean())
    print(f"\ntints {int(tints.sum())} px, kept {kept:.3f}; region {int(region.sum())} px, "
          f"ghost-coloured {ghost_pixels()} px")
    assert kept >= TINT_KEPT, kept
    page.close()
