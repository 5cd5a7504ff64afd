"""What a newcomer meets in a real (headless) Chromium: the layout at the window sizes
the page is made for, the camera that follows the robot, the gizmo, the viewers'
read-only inputs and the ε box (issue 16). Helpers and launch flags: test_app_browser.
"""

from __future__ import annotations

import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from _viser_ws import served_app
from test_app_browser import (
    SMALL,
    _free_port,
    _open,
    _require_chromium,
    _row,
    _wait_until,
    launch,  # noqa: F401 - the fixture
)

from mmteleop.runtime.commands import (
    Pause,
    Resume,
    SetEps,
    SetTarget,
    StartRecording,
    StopRecording,
)
from mmteleop_app.camera import BODY, View, framing_points, project

SIZES = (SMALL, (1400, 900))


@pytest.fixture()
def app(tmp_path: Path) -> Iterator[Any]:
    with served_app(tmp_path) as app:
        yield app


@pytest.fixture(scope="module")
def operator_page(browser_pool: Any, tmp_path_factory: pytest.TempPathFactory
                  ) -> Iterator[tuple[Any, Any]]:
    """(app, page): one served app and its operator's page (SMALL), shared by the tests
    that need nothing else (a page load is the most of such a test under SwiftShader)."""
    _require_chromium()
    pytest.importorskip("playwright.sync_api")
    with served_app(tmp_path_factory.mktemp("operator")) as app:
        page = _open(browser_pool.own("test_page_browser"), app.port, SMALL)
        try:
            assert _wait_until(lambda: app.seat.operator is not None)
            yield app, page
        finally:
            page.context.close()


_BOX_JS = """e => { const b = e.getBoundingClientRect();
  return [b.left, b.top, b.right, b.bottom]; }"""


_SCROLL_TO_CHART_JS = """k => { const c = document.querySelectorAll('.uplot')[k];
  c.scrollIntoView({block: 'nearest'}); const b = c.getBoundingClientRect();
  return [b.left, b.top, b.right, b.bottom]; }"""
_CHART_BOXES_JS = """() => [...document.querySelectorAll('.uplot')].map(c => {
  const b = c.getBoundingClientRect(); return [b.left, b.top, b.right, b.bottom]; })"""


def _box(locator: Any) -> tuple[float, float, float, float]:
    return tuple(locator.evaluate(_BOX_JS))


def _inside(box: tuple[float, ...], size: tuple[int, int]) -> bool:
    left, top, right, bottom = box  # (1 px of slack: sub-pixel layout)
    return (left >= -1 and top >= -1 and right <= size[0] + 1 and bottom <= size[1] + 1
            and right > left)


def _main_canvas_box(page: Any) -> tuple[float, float, float, float]:
    return tuple(page.evaluate(
        "() => { const c = [...document.querySelectorAll('canvas')].find("
        "c => c.width > 150 && c.height > 150 && !c.closest('.uplot'));"
        "const b = c.getBoundingClientRect(); return [b.left, b.top, b.right, b.bottom]; }"))


@pytest.mark.parametrize("size", SIZES, ids=lambda s: f"{s[0]}x{s[1]}")
def test_recording_controls_fit_and_every_plot_is_reachable(
    launch: Any, app: Any, size: tuple[int, int]  # noqa: F811
) -> None:
    page = _open(launch(), app.port, size)
    assert _wait_until(lambda: app.seat.operator is not None)
    # What the operator needs while recording, without scrolling.
    for name in ("Start recording", "Stop recording", "Download last recording"):
        button = page.get_by_role("button", name=name)
        assert _inside(_box(button), size), (name, _box(button))
    status = page.get_by_text("Not recording.").first
    assert _inside(_box(status), size)
    assert page.evaluate("() => document.scrollingElement.scrollTop") == 0
    # The 3D canvas is the part of the page no panel covers.
    canvas = _main_canvas_box(page)
    controls = _box(page.get_by_role("button", name="Start recording"))
    plots = _box(page.locator(".uplot").first)
    assert canvas[2] <= controls[0] and canvas[0] >= plots[2], (canvas, controls, plots)
    # Gains and slip are folded away.
    assert not page.get_by_text("K_p [1/s]").first.is_visible()
    # Every chart can be brought into view; the tab title is not cut.
    # (uPlot replaces its elements as data comes: found and measured in one go.)
    assert page.locator(".uplot").count() == 5
    for k in range(5):
        box = page.evaluate(_SCROLL_TO_CHART_JS, k)
        assert _inside(box, size), (k, box)
    tab = page.get_by_role("tab").first
    assert tab.evaluate(
        "t => [...t.querySelectorAll('*')].every(e => e.scrollWidth <= e.clientWidth + 1)")
    if size[1] >= 900:  # all five at once in the larger window
        page.evaluate(_SCROLL_TO_CHART_JS, 0)
        boxes = page.evaluate(_CHART_BOXES_JS)
        assert len(boxes) == 5 and all(_inside(b, size) for b in boxes), boxes


def _browser_view(client: Any) -> View | None:
    """The camera as the browser itself reports it."""
    cam = client.camera
    try:
        return View(np.array(cam.position), np.array(cam.look_at), float(cam.fov),
                    cam.image_width / cam.image_height)
    except (AssertionError, ZeroDivisionError):
        return None


def _frames(client: Any, points: np.ndarray) -> bool:
    """True if the browser's camera shows every point well inside the canvas, not as a
    speck (the points span at least a third of the view on one axis)."""
    view = _browser_view(client)
    if view is None:
        return False
    ndc = project(view, points)
    if not np.all(np.abs(ndc) <= 0.95):
        return False
    return bool(np.max(ndc.max(axis=0) - ndc.min(axis=0)) >= 0.66)


def _fill(client: Any, points: np.ndarray) -> float:
    """How much of the browser's view ``points`` fill: half their NDC span on the axis
    they fill most (0 before a report or with a point behind the camera; a framing
    makes it ``1 / MARGIN``, 0.77)."""
    view = _browser_view(client)
    if view is None:
        return 0.0
    ndc = project(view, points)
    if not np.all(np.isfinite(ndc)):
        return 0.0
    return float(np.max(0.5 * (ndc.max(axis=0) - ndc.min(axis=0))))


def _robot_points(app: Any, target: np.ndarray | None = None) -> np.ndarray:
    """What the page frames: the robot's body, tool, target (``target``, or the one
    commanded) and gizmo."""
    s, cmd = app.loop.latest, app.loop.status().command
    return framing_points(s.base, s.p_world_ee,
                          cmd.p_world_target if target is None else target,
                          getattr(app.scene, "body", BODY))[0]


def _settled(app: Any, target: np.ndarray) -> bool:
    """The loop steps towards ``target``, the tool is on it (1 mm) and every input has
    (nearly) stopped."""
    s = app.loop.latest
    return bool(np.allclose(s.p_world_target, target) and np.linalg.norm(s.e_p) < 1e-3
                and np.max(np.abs(s.dq), initial=0.0) < 1e-2
                and abs(s.v_x) < 1e-2 and abs(s.omega) < 1e-2)


def test_camera_follows_the_robot_for_the_operator_and_a_late_viewer(
    launch: Any, app: Any  # noqa: F811
) -> None:
    page = _open(launch(), app.port, SMALL)
    assert _wait_until(lambda: app.seat.operator is not None)
    op = app.server.get_clients()[app.seat.operator]
    assert _wait_until(lambda: _frames(op, _robot_points(app))), _camera_story(
        app, _robot_points(app))
    # The platform drives away (at eps = 0 it does all the work) until the robot has
    # settled. (Stopped with the arm still moving fast, a late echo of the follow
    # camera once counted as the user's move: see the issue-17 closing note.)
    app.loop.call(SetEps(0.0))
    far = app.loop.latest.p_world_ee + np.array([1.2, 0.6, 0.0])
    app.loop.call(SetTarget(far))
    assert _wait_until(lambda: _settled(app, far), timeout=120.0)
    base = app.loop.latest.base
    assert np.hypot(base[0], base[1]) > 0.5  # the platform drove away from home
    # The operator sees robot, target and gizmo after the scenario ...
    assert _wait_until(lambda: _frames(op, _robot_points(app)), timeout=30.0)
    view = app.views[op.client_id]
    # (That the echoes of its own moves are not the user's is test_camera's: here, an
    # echo taken for a move once in about five runs, cause not found, would only
    # pause the follow mode for HOLD_SECONDS, which the waits below allow for.)
    # Issue 25, item 3: a far target (1.4 m from the tool, within the leash) zooms the
    # camera out, the robot shrinks; once the target is back, the camera zooms in again
    # (it stayed small for good). (After the scenario: the page has long settled, no
    # late resize reframes it.)
    app.loop.call(Pause())  # the robot stays where it is
    held = app.loop.status().command.p_world_target.copy()
    robot = _robot_points(app)
    assert _wait_until(lambda: _fill(op, robot) >= 0.5)  # (in the dead band, maybe)
    app.loop.call(SetTarget(app.loop.latest.p_world_ee + [0.9, -0.9, 0.5]))
    assert _wait_until(lambda: _frames(op, _robot_points(app)) and _fill(op, robot) < 0.5)
    app.loop.call(SetTarget(held))
    assert _wait_until(lambda: _fill(op, robot) >= 0.7 and _frames(op, robot))
    app.loop.call(Resume())
    # ... and so does a viewer who joins now.
    viewer = _open(launch(), app.port, SMALL)
    assert _wait_until(lambda: len(app.views) == 2)
    (vid,) = (cid for cid in app.views if cid != op.client_id)
    assert _wait_until(lambda: _frames(app.server.get_clients()[vid], _robot_points(app)))
    # The user orbits (a drag on empty ground): the follow mode notices and waits.
    moves = view.follow.user_moves
    x0, y0, x1, y1 = _main_canvas_box(page)
    page.mouse.move(x1 - 40, y1 - 40)
    page.mouse.down()
    page.mouse.move(x1 - 140, y1 - 70, steps=8)
    page.mouse.up()
    assert _wait_until(lambda: view.follow.user_moves > moves, timeout=30.0)
    assert view.follow.user_moved
    viewer.close()
    # The user zooms out (the wheel): the follow mode keeps that size ...
    for _ in range(15):
        page.mouse.wheel(0, 100)
    assert _wait_until(lambda: _fill(op, _robot_points(app)) < 0.5, timeout=30.0)
    # ... until they press Frame robot.
    page.get_by_role("button", name="Frame robot").click()
    assert _wait_until(lambda: _fill(op, _robot_points(app)) >= 0.7
                       and _frames(op, _robot_points(app)), timeout=30.0)
    page.close()


def _newest_client(server: Any) -> Any:
    clients = server.get_clients()
    return clients[max(clients)] if clients else None


def _frames_newest(app: Any, points: np.ndarray) -> bool:
    client = _newest_client(app.server)
    return client is not None and _frames(client, points)


def _camera_story(app: Any, points: np.ndarray) -> str:
    """What a failed framing check saw: the clients, the camera, the follow modes."""
    lines = [f"clients: {sorted(app.server.get_clients())}"]
    client = _newest_client(app.server)
    view = None if client is None else _browser_view(client)
    if view is not None:
        lines.append(f"camera {view.position.round(3)} -> {view.look_at.round(3)}, "
                     f"aspect {view.aspect:.3f}; points' NDC {project(view, points).round(2)}")
    follows = (dict(app._follows) if hasattr(app, "_follows")
               else {cid: v.follow for cid, v in list(app.views.items())})
    for cid, f in follows.items():
        lines.append(f"follow {cid}: enabled {f.enabled}, user moved {f.user_moved}, "
                     f"moving {f.user_moving()}, framed {f._framed}")
    return "\n".join(lines)


def test_replay_frames_the_robot(launch: Any, tmp_path: Path) -> None:  # noqa: F811
    from mmteleop.io.recording import read_recording
    from mmteleop.runtime import ControlLoop
    from mmteleop_app.replay import ReplayApp

    loop = ControlLoop(rate=100.0)
    path = loop.call(StartRecording(tmp_path / "far.mcap"))
    loop.call(SetEps(0.0))  # the platform does the work: it drives 2 m away
    loop.call(SetTarget(loop.latest.p_world_ee + np.array([2.0, 1.0, 0.0])))
    for _ in range(1200):  # 12 s: times of five and more digits
        loop.step_once()
    loop.call(StopRecording())
    rec = read_recording(path)
    app = ReplayApp(rec, host="127.0.0.1", port=_free_port(), label=path.name)
    th = threading.Thread(target=app.run_forever, daemon=True)
    th.start()
    try:
        app.seek(app.duration)
        page = launch().new_page(viewport={"width": SMALL[0], "height": SMALL[1]})
        page.set_default_timeout(60_000)
        page.goto(f"http://127.0.0.1:{app.port}/", timeout=120_000)
        page.get_by_text("Time [s]").first.wait_for(timeout=120_000)
        s = app.state_at(app.duration)
        points = framing_points(s.base, s.p_world_ee, s.p_world_target)[0]
        assert np.hypot(s.base[0], s.base[1]) > 1.0
        # The newest client each time: a browser that reconnected (a slow machine's
        # websocket ping) is a new client, and the old handle's camera no longer moves.
        assert _wait_until(lambda: _frames_newest(app, points)), _camera_story(app, points)
        # The time box shows its value whole (issue 16: "17.87…" was clipped).
        box = _row(page, "Time [s]").locator(".mantine-NumberInput-root input").first
        app.seek(11.873)
        assert _wait_until(lambda: box.input_value() == "11.873")
        assert box.evaluate("e => e.scrollWidth <= e.clientWidth + 1")
        page.close()
    finally:
        app.close()
        th.join(timeout=5)


def _to_pixels(page: Any, view: View, points: np.ndarray) -> np.ndarray:
    """Page coordinates (N, 2) [px] of ``points`` seen by ``view`` on the main canvas."""
    x0, y0, x1, y1 = _main_canvas_box(page)
    ndc = project(view, points)
    return np.column_stack([x0 + 0.5 * (ndc[:, 0] + 1.0) * (x1 - x0),
                            y0 + 0.5 * (1.0 - ndc[:, 1]) * (y1 - y0)])


def test_the_gizmo_moves_the_target_along_world_axes(operator_page: tuple[Any, Any]) -> None:
    drag_the_gizmo(*operator_page)


def drag_the_gizmo(app: Any, page: Any) -> None:
    """Pull the gizmo's world-x arrow on ``page`` (the operator's, of ``app``): the target
    moves along world x only (also test_served_process.py's, with the loop's process)."""
    from test_app_browser import _dismiss_notifications

    client = app.server.get_clients()[app.seat.operator]
    assert _wait_until(lambda: _frames(client, _robot_points(app))), _camera_story(
        app, _robot_points(app))
    _dismiss_notifications(page, wait=5.0)  # a toast may cover the canvas
    p0 = app.loop.status().command.p_world_target.copy()
    q0 = app.loop.status().command.q_world_target.copy()
    # The label is off the handles (below the target), not on its centre.
    label = np.asarray(app.scene.target_label.position)
    assert label[2] < p0[2] - 0.05
    view = _browser_view(client)
    assert view is not None
    # Grab the red (world x) arrow halfway along and pull it further out.
    grab, out = _to_pixels(page, view, np.array([p0 + [0.2, 0.0, 0.0], p0 + [0.3, 0.0, 0.0]]))
    pull = grab + 80.0 * (out - grab) / np.linalg.norm(out - grab)
    page.mouse.move(*grab)
    page.mouse.down()
    page.mouse.move(*pull, steps=10)
    page.mouse.up()
    assert _wait_until(lambda: app.loop.status().command.p_world_target[0] > p0[0] + 0.02,
                       timeout=30.0)
    p1 = app.loop.status().command.p_world_target
    assert p1[1] == pytest.approx(p0[1], abs=1e-9) and p1[2] == pytest.approx(p0[2], abs=1e-9)
    np.testing.assert_allclose(app.loop.status().command.q_world_target, q0)  # Move keeps it


def _box_state(box: Any) -> Any:
    """What a number box holds and what the page's box script knows of it (for a
    failure's message)."""
    return box.evaluate("e => [e.value, {...e.dataset}, document.activeElement === e, "
                        "!!window.mmteleopBoxes]")


def test_eps_box_clamps_a_negative_and_reverts_garbage(operator_page: tuple[Any, Any]) -> None:
    from test_app_browser import _eps_input, _reads, _type

    app, page = operator_page
    box = _eps_input(page)
    _type(box, 0.6)
    assert _wait_until(lambda: app.loop.status().command.eps == pytest.approx(0.6))
    # The page's controls are settled on 0.6 (the server records what it shows there
    # and sends only changes): an echo arriving while "-0.2" is typed would rewrite the
    # text under the keys (a guess: two CI runs timed out on the clamp below).
    view = app.views[app.seat.operator]
    assert _wait_until(lambda: view.shown.eps == pytest.approx(0.6) and _reads(box, 0.6))
    # "-0.2": out of range, clamps to 0 (viser's box alone dropped the minus: 0.2).
    box.focus()  # (a click may land elsewhere while the page shifts under load)
    box.press("Control+a")
    box.press_sequentially("-0.2", delay=60)
    box.press("Enter")
    assert _wait_until(lambda: app.loop.status().command.eps == 0.0), (
        app.loop.status().command.eps, view.shown.eps, _box_state(box))
    assert _wait_until(lambda: _reads(box, 0.0))
    _type(box, 0.45)
    assert _wait_until(lambda: app.loop.status().command.eps == pytest.approx(0.45))
    assert _wait_until(lambda: view.shown.eps == pytest.approx(0.45)
                       and _reads(box, 0.45))  # (settled, as above)
    # "abc": no number; the box shows the current value again (it was left empty).
    box.focus()  # (a click may land elsewhere while the page shifts under load)
    box.press("Control+a")
    box.press_sequentially("abc", delay=60)
    box.press("Enter")
    assert _wait_until(lambda: _reads(box, 0.45))
    box.press("Tab")
    assert _reads(box, 0.45) and app.loop.status().command.eps == pytest.approx(0.45)


def test_viewer_number_boxes_are_read_only_and_say_who_operates(
    launch: Any, app: Any  # noqa: F811
) -> None:
    from test_app_browser import EPS_LABEL, _eps_input

    op_page = _open(launch(), app.port, SMALL)
    assert _wait_until(lambda: app.seat.operator is not None)
    watcher = _open(launch(), app.port, SMALL)
    assert _wait_until(lambda: len(app.views) == 2)
    thumb = _row(watcher, EPS_LABEL).locator("[role=slider]").first
    assert _wait_until(lambda: thumb.get_attribute("aria-disabled") == "true")
    box = _eps_input(watcher)
    box.wait_for(timeout=120_000)
    style = box.evaluate("e => { const s = getComputedStyle(e);"
                         "return [s.pointerEvents, parseFloat(s.opacity)]; }")
    assert style[0] == "none" and style[1] < 1.0, style
    # A click there does not reach the box.
    hit = box.evaluate("e => { const b = e.getBoundingClientRect();"
                       "return document.elementFromPoint(b.x + b.width / 2, b.y + b.height / 2)"
                       " === e; }")
    assert not hit
    # Typed anyway (keyboard focus): ignored, and the message says who operates.
    box.evaluate("e => e.focus()")
    box.press("Control+a")
    box.press_sequentially("0.9", delay=60)
    box.press("Enter")
    note = watcher.get_by_text("Another browser is operating").first
    note.wait_for(timeout=60_000)
    assert app.loop.status().command.eps == 0.0
    op_page.close()
    watcher.close()
