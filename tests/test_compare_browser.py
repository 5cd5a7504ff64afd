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


def test_a_ghost_is_drawn_and_the_plots_gain_dashed_series(launch: Any, app: Any) -> None:  # noqa: F811
    page = _open(launch(), app.port, SMALL)
    assert _wait_until(lambda: app.seat.operator is not None)
    app.loop.set_eps(0.0)
    app.loop.set_target(np.array(PAPER_TARGET_1))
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
            app.loop.set_target(targets[0])
            targets.reverse()
            moved[0] = time.monotonic()
        return _dash_gaps(page) > 0.15

    # (a loaded CI: 90 s failed once.) What a failure saw: the gaps, the magenta columns,
    # the ghosts' status, each ghost's time, |e_p| and history span, the robot's.
    assert _wait_until(dashed, timeout=180.0), (
        _dash_gaps(page), int(_chart_magenta(page).any(axis=0).sum()), app.loop.ghosts.status(),
        [(n, s.t, np.linalg.norm(s.e_p), h.t[[0, -1]] if len(h) else None)
         for n, s, h in app.loop.ghosts.snapshots()],
        app.loop.latest.t, np.linalg.norm(app.loop.latest.e_p))
    # the folder says at what rate the ghosts step (every step, or fewer on a busy machine)
    assert _wait_until(page.get_by_text("stepped every").first.is_visible)
