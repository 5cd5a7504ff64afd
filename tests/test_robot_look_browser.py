"""A mesh robot as a newcomer sees it in a real (headless) Chromium at 1280 × 720
(issue 25, item 4): lit (its materials show, not black) and framed whole, head included.
Helpers and launch flags: test_app_browser."""

from __future__ import annotations

import dataclasses
import io
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from _robots import HAS_ERD
from _viser_ws import served_app
from test_app_browser import (
    _MAIN_CANVAS_JS,
    SMALL,
    _open,
    _wait_until,
    launch,  # noqa: F401 - the fixture
)

from mmteleop.runtime.commands import SetEps, SetTarget
from mmteleop_app.camera import View, project

pytestmark = pytest.mark.skipif(
    not HAS_ERD, reason='needs the robots extra: pip install -e ".[robots]"')

BRIGHTNESS_BOUND = 90.0
"""Mean grey level (0-255) of the robot's pixels must exceed this. Measured at 1280 ×
720 on this branch: 179 lit (matte materials, the page's lights); 47 with the meshes'
materials exported as they come (fully metallic without an environment map: what a
newcomer saw as "almost black"). The bound sits between, well clear of both."""


@pytest.fixture()
def tiago_app(tmp_path: Path) -> Iterator[Any]:
    with served_app(tmp_path, robot="tiago") as app:
        yield app


def _canvas(page: Any) -> np.ndarray:
    """The main 3D canvas as RGB floats (a page screenshot clipped to it)."""
    from PIL import Image

    box = page.locator("canvas").nth(page.evaluate(_MAIN_CANVAS_JS)).bounding_box()
    png = page.screenshot(clip=box)
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=float)


def _head_points(app: Any, moved: dict[str, float] | None = None) -> np.ndarray:
    """Independent truth: the head links' positions at the robot's home configuration
    with the joints of ``moved`` at their values (yourdfpy's forward kinematics of the
    URDF), world frame [m]; the base at the origin."""
    from mmteleop.io.urdf_meshes import load_robot_urdf
    from mmteleop_app.robot_scene import joint_map

    desc = app.loop.sim.description
    urdf = load_robot_urdf(desc)
    names = list(urdf.actuated_joint_names)
    cfg, _, _ = joint_map(names, desc)
    for name, q in (moved or {}).items():
        cfg[names.index(name)] = q
    urdf.update_cfg(dict(zip(urdf.actuated_joint_names, cfg)))
    heads = [name for name in urdf.link_map if "head" in name]
    assert heads
    return np.array([urdf.get_transform(name)[:3, 3] for name in heads])


def _shows(client: Any, points: np.ndarray) -> bool:
    cam = client.camera
    try:
        view = View(np.array(cam.position), np.array(cam.look_at), float(cam.fov),
                    cam.image_width / cam.image_height)
    except (AssertionError, ZeroDivisionError):
        return False
    return bool(np.all(np.abs(project(view, points)) <= 0.95))


def test_tiago_is_lit_and_framed_head_included(launch: Any, tiago_app: Any) -> None:  # noqa: F811
    app = tiago_app
    page = _open(launch(), app.port, SMALL)
    assert _wait_until(lambda: app.seat.operator is not None)
    client = app.server.get_clients()[app.seat.operator]
    heads = _head_points(app)
    assert heads[:, 2].max() > 1.0  # TIAGo's head is above a metre
    assert _wait_until(lambda: _shows(client, heads), timeout=120.0)
    # The robot's pixels: what changes when its meshes are hidden (from a still view:
    # two shots in a row alike, so that the camera's own motion is not counted).
    shots = [_canvas(page)]

    def still() -> bool:
        shots.append(_canvas(page))
        return int((np.abs(shots[-1] - shots[-2]).max(axis=2) > 12.0).sum()) < 200

    assert _wait_until(still, timeout=120.0)
    lit = shots[-1]
    app.scene.urdf.show_visual = False
    mask = np.zeros(lit.shape[:2], bool)

    def hidden() -> bool:
        nonlocal mask
        mask = np.abs(_canvas(page) - lit).max(axis=2) > 12.0
        return int(mask.sum()) > 2000

    try:
        assert _wait_until(hidden, timeout=120.0)
    finally:
        app.scene.urdf.show_visual = True
    assert mask.mean() < 0.5  # the robot, not the whole view
    brightness = float(lit.mean(axis=2)[mask].mean())
    print(f"\nTIAGo: {int(mask.sum())} robot pixels, mean brightness {brightness:.0f}")
    assert brightness > BRIGHTNESS_BOUND
    # The torso lifts the head 0.2 m (eps = 0.5: the torso's share; a target above the
    # tool): the head stays in view (the framed body rises with it).
    k = list(app.loop.sim.description.joints).index("torso_lift_joint")
    app.loop.call(SetEps(0.5))
    app.loop.call(SetTarget(app.loop.latest.p_world_ee + np.array([0.0, 0.0, 0.2])))
    assert _wait_until(lambda: app.loop.latest.q[k] > 0.3, timeout=120.0), app.loop.latest.q[k]
    assert np.hypot(*app.loop.latest.base[:2]) < 0.05  # (the base stayed home)
    lifted = _head_points(app, {"torso_lift_joint": float(app.loop.latest.q[k])})
    assert lifted[:, 2].max() > heads[:, 2].max() + 0.14
    assert _wait_until(lambda: _shows(client, lifted), timeout=120.0)
    page.close()


def _top(desc: Any, cfg_of: dict[str, float]) -> float:
    """Independent truth: the highest point of the robot's visual meshes [m] with the
    joints of ``cfg_of`` moved from home (yourdfpy's forward kinematics of the URDF)."""
    from mmteleop.io.urdf_meshes import load_robot_urdf
    from mmteleop_app.robot_scene import joint_map

    urdf = load_robot_urdf(desc)
    names = list(urdf.actuated_joint_names)
    cfg, _, _ = joint_map(names, desc)
    for name, q in cfg_of.items():
        cfg[names.index(name)] = q
    urdf.update_cfg(dict(zip(names, cfg)))
    return float(urdf.scene.bounds[1][2])


@pytest.mark.parametrize("robot", ["pr2", "tiago"])
def test_the_framed_body_rises_with_the_torso(robot: str, tmp_path: Path) -> None:
    """Issue 25, item 4: at the end of the paper scenario PR2's torso is 0.16 m above
    home and its head left the view: the camera framed the body's height at home. The
    framed height follows the torso lift (no browser: what the follow camera keeps in
    view, :func:`~mmteleop_app.camera.framing_points`)."""
    import viser

    from mmteleop.robot.shipped import robot_description
    from mmteleop.sim.simulation import Simulation
    from mmteleop_app.camera import framing_points
    from mmteleop_app.robot_scene import DescribedRobotScene

    desc = robot_description(robot)
    lift = "torso_lift_joint"
    k = list(desc.joints).index(lift)
    state = Simulation.for_robot(desc).reset()
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        scene = DescribedRobotScene(server, desc)
        for q in (0.0, float(desc.home_map[lift]), 0.31):  # PR2's limit, within TIAGo's
            cfg = state.q.copy()
            cfg[k] = q
            moved = dataclasses.replace(state, q=cfg)
            scene.update(moved, [0.5] * len(desc.section_sizes))
            top = _top(desc, {lift: q})
            assert abs(scene.body[1] - top) < 1e-6, (q, scene.body, top)
            points = framing_points(moved.base, moved.p_world_ee, moved.p_world_target,
                                    scene.body)[0]
            assert points[:, 2].max() >= top - 1e-6
    finally:
        server.stop()
