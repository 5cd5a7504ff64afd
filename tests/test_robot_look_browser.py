"""A mesh robot as a newcomer sees it in a real (headless) Chromium at 1280 × 720
(issue 25, item 4): lit (its materials show, not black) and framed whole, head included.
Helpers and launch flags: test_app_browser."""

from __future__ import annotations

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


def _head_points(app: Any) -> np.ndarray:
    """Independent truth: the head links' positions at the robot's home configuration
    (yourdfpy's forward kinematics of the URDF), world frame [m]."""
    from mmteleop.io.urdf_meshes import load_robot_urdf
    from mmteleop_app.robot_scene import joint_map

    desc = app.loop.sim.description
    urdf = load_robot_urdf(desc)
    cfg, _, _ = joint_map(urdf.actuated_joint_names, desc)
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
    page.close()
