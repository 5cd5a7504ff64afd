"""The page's small layout points in a real (headless) Chromium at 1280 × 720 and
1024 × 600 (issue 25, item 10), one page load per robot: no target box clips its digits,
the ε label takes at most two lines, a toast leaves the control panel readable, the
charts' legends show no "--" while the cursor is elsewhere; and the *Roll, pitch, yaw*
boxes of Rotate mode set the orientation the loop runs (read from the loop) and show
the one it runs. Helpers and launch flags: test_app_browser."""

from __future__ import annotations

import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from _robots import HAS_ERD
from _viser_ws import served_app
from test_app_browser import (
    SMALL,
    _dismiss_notifications,
    _open,
    _row,
    _target_inputs,
    _wait_until,
    launch,  # noqa: F401 - the fixture
)

from mmteleop.quaternion import matrix_from_quat
from mmteleop.runtime.commands import SetTarget
from mmteleop_app.page import CONTROL_PANEL_PX

SIZES = (SMALL, (1024, 600))
RPY_LABEL = "Roll, pitch, yaw [°]"

WIDEST = {"Target [m]": "-24.999", "Roll, pitch, yaw": "-179.9"}
"""The widest value each row's boxes can show: the target box is limited to ±25 m and
shows 3 decimals; the angles, ±180° to 0.1°."""

_LAYOUT_JS = """widest => {
  const rect = e => { const b = e.getBoundingClientRect();
                      return [b.left, b.top, b.right, b.bottom]; };
  const label = start => [...document.querySelectorAll('label')].find(
      l => l.textContent.startsWith(start));
  const fits = (input, text) => {  // measured, then put back at once (no event)
    const old = input.value; input.value = text;
    const out = [text, input.scrollWidth, input.clientWidth]; input.value = old; return out; };
  const boxes = {};
  for (const [start, wide] of Object.entries(widest)) {
    const l = label(start);
    boxes[start] = !l ? [] : [...l.closest('.mantine-Flex-root').querySelectorAll('input')]
      .filter(i => i.offsetParent !== null)
      .flatMap(i => [[i.value, i.scrollWidth, i.clientWidth], fits(i, wide)]);
  }
  const text = label('ε (').parentElement;
  const start = [...document.querySelectorAll('button')].find(
      b => b.textContent.includes('Start recording'));
  let panel = start;  // the control panel: the widest of the button's parents that is
  while (panel.parentElement  // not the whole page
         && panel.parentElement.getBoundingClientRect().width < window.innerWidth * 0.6)
    panel = panel.parentElement;
  return {
    boxes,
    eps: [text.getBoundingClientRect().height, parseFloat(getComputedStyle(text).lineHeight)],
    legends: [...document.querySelectorAll('.uplot .u-legend')].map(l => l.innerText),
    panel: rect(panel),
    viewport: start.closest('.mantine-ScrollArea-viewport').getBoundingClientRect().width,
    toasts: [...document.querySelectorAll('.mantine-Notification-root')].map(
        n => [n.innerText, ...rect(n), n.getAnimations({subtree: true}).length]),
  };
}"""


def _layout(page: Any) -> dict[str, Any]:
    return dict(page.evaluate(_LAYOUT_JS, WIDEST))


def _layout_faults(m: dict[str, Any], rows: int) -> list[str]:
    """What is wrong with the measured layout ``m`` (empty: nothing); ``rows``: how many
    rows of boxes show (the angles' only in Rotate mode)."""
    faults = []
    shown = [row for row in m["boxes"].values() if row]
    if abs(m["viewport"] - CONTROL_PANEL_PX) > 0.5:  # viser's race, see page.start_server
        faults.append(f"control panel {m['viewport']:.1f} px wide, not {CONTROL_PANEL_PX}")
    if len(shown) != rows or any(len(row) != 6 for row in shown):
        faults.append(f"boxes: {m['boxes']}")
    for row in shown:
        for value, scroll, client in row:
            if scroll > client:  # the digits do not fit the box
                faults.append(f"box {value!r} clipped: {scroll} > {client} px")
    height, line = m["eps"]
    if height > 2 * line + 1:
        faults.append(f"ε label {height:.0f} px high, {height / line:.1f} lines")
    if len(m["legends"]) != 5 or any("--" in t or not t.strip() for t in m["legends"]):
        faults.append(f"legends: {m['legends']}")
    return faults


def _toast_clear_of_panel(m: dict[str, Any], title: str) -> bool:
    """True once a toast titled ``title`` has come to rest, all of it left of the
    control panel, and at least 150 px wide."""
    toasts = [t for t in m["toasts"] if title in t[0]]
    left = m["panel"][0]
    return bool(toasts) and all(
        t[5] == 0 and t[3] <= left + 0.5 and t[3] - t[1] >= 150 for t in toasts)


def _check_sizes(page: Any, provoke: Any, title: str, rows: int) -> None:
    """At each of :data:`SIZES`: the layout has no fault, and the toast that ``provoke()``
    raises (titled ``title``) keeps clear of the control panel."""
    for size in SIZES:
        page.set_viewport_size({"width": size[0], "height": size[1]})
        _dismiss_notifications(page)
        page.mouse.move(size[0] // 2, size[1] // 2)  # over the 3D view: no chart hovered
        assert _wait_until(lambda: not _layout_faults(_layout(page), rows)), (
            size, _layout_faults(_layout(page), rows))
        provoke()
        assert _wait_until(lambda: _toast_clear_of_panel(_layout(page), title)), (
            size, _layout(page)["toasts"], _layout(page)["panel"])


def _retype(box: Any, text: str) -> None:
    box.focus()
    box.press("Control+a")
    box.press_sequentially(text)
    box.press("Enter")


def _rotation(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Independent truth: scipy's intrinsic ZYX rotation of the angles [°]."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_euler("ZYX", [yaw, pitch, roll], degrees=True).as_matrix()


def _runs(app: Any, R: np.ndarray) -> bool:
    """True once the loop's latest step ran the target orientation ``R`` (3, 3)."""
    return bool(np.allclose(matrix_from_quat(np.asarray(app.loop.latest.q_world_target)), R,
                            atol=1e-9))


@pytest.fixture()
def app(tmp_path: Path) -> Iterator[Any]:
    with served_app(tmp_path) as app:
        yield app


def test_layout_and_the_roll_pitch_yaw_boxes(launch: Any, app: Any) -> None:  # noqa: F811
    page = _open(launch(), app.port, SMALL)
    assert _wait_until(lambda: app.seat.operator is not None)
    view = app.views[app.seat.operator]
    p0 = np.array(app.loop.status().command.p_world_target, float)

    # Rotate mode shows the boxes, with the orientation the loop runs.
    assert not page.get_by_text(RPY_LABEL).first.is_visible()
    _row(page, "Gizmo").locator("input").first.click()
    page.get_by_role("option", name="Rotate").click()
    rpy = _row(page, RPY_LABEL).locator("input")
    rpy.first.wait_for()
    assert _wait_until(lambda: view.shown.gizmo_mode == "Rotate")

    def shows(R: np.ndarray) -> bool:
        try:
            angles = [float(rpy.nth(k).input_value()) for k in range(3)]
        except ValueError:
            return False
        return bool(np.allclose(_rotation(*angles), R, atol=2e-3))  # boxes: 0.1°

    q0 = np.asarray(app.loop.status().command.q_world_target)
    assert _wait_until(lambda: shows(matrix_from_quat(q0)))

    # Typed angles: the loop runs that orientation, the position untouched.
    for k, text in enumerate(("20", "-30", "45")):
        _retype(rpy.nth(k), text)
    assert _wait_until(lambda: _runs(app, _rotation(20.0, -30.0, 45.0)))
    np.testing.assert_array_equal(app.loop.status().command.p_world_target, p0)

    # An orientation set elsewhere (the gizmo's rings, a hold) shows in the boxes.
    app.loop.call(SetTarget(None, [np.cos(0.4), 0.0, np.sin(0.4), 0.0]))  # pitch 45.8°
    assert _wait_until(lambda: shows(_rotation(0.0, np.degrees(0.8), 0.0)))

    # The layout at both sizes; a pitch beyond ±90° is clamped (the loop runs 90°),
    # told by a toast that keeps clear of the control panel.
    def provoke() -> None:
        _retype(rpy.nth(1), "120")

    _check_sizes(page, provoke, "Orientation kept within range", rows=2)
    assert _wait_until(lambda: _runs(app, _rotation(0.0, 90.0, 0.0)))
    np.testing.assert_array_equal(app.loop.status().command.p_world_target, p0)

    # On a chart, its legend shows the values under the cursor.
    over = page.locator(".uplot .u-over").first
    over.scroll_into_view_if_needed()
    over.hover()
    valued = re.compile(r"e_x\s*-?\d")
    assert _wait_until(lambda: valued.search(_layout(page)["legends"][0]) is not None), (
        _layout(page)["legends"][0])
    page.close()


@pytest.mark.skipif(not HAS_ERD, reason='needs the robots extra: pip install -e ".[robots]"')
def test_tiago_layout(launch: Any, tmp_path: Path) -> None:  # noqa: F811
    with served_app(tmp_path, robot="tiago") as app:
        page = _open(launch(), app.port, SMALL)
        assert _wait_until(lambda: app.seat.operator is not None)
        x_box = _target_inputs(page).nth(0)

        def provoke() -> None:  # a far target: kept within reach, with a toast
            _retype(x_box, "1e9")

        _check_sizes(page, provoke, "Target kept within reach", rows=1)
        page.close()
