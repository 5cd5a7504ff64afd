"""The gizmo's modes (controls/target.py): Move applies only the position, along world
axes; Rotate only the orientation."""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

from mmteleop.runtime import ControlLoop, LatestOnly
from mmteleop_app.controls import Shown
from mmteleop_app.controls.target import (
    GIZMO_MODES,
    IDENTITY,
    _apply_gizmo_pose,
    gizmo_wxyz,
    set_gizmo_mode,
)


class _View:
    """What the gizmo's callbacks use of a browser's view."""

    def __init__(self, loop: ControlLoop) -> None:
        self.app = SimpleNamespace(loop=loop)
        self.shown = Shown(loop)
        self.requests = LatestOnly(loop.submit)  # the thread loop answers at once
        self.gizmo = SimpleNamespace(position=self.shown.p.copy(), wxyz=IDENTITY.copy(),
                                     disable_rotations=True, disable_axes=False,
                                     disable_sliders=False)
        self.target = SimpleNamespace(value=(0.0, 0.0, 0.0))
        self.rpy = SimpleNamespace(value=(0.0, 0.0, 0.0), visible=False)
        self.forced: list[tuple[np.ndarray, np.ndarray]] = []

    def force_gizmo_pose(self, p: np.ndarray, q: np.ndarray) -> None:
        self.forced.append((np.array(p), np.array(q)))
        self.gizmo.position = np.array(p)
        self.gizmo.wxyz = gizmo_wxyz(self.shown.gizmo_mode, q)

    def rejected(self, what: str, exc: Exception) -> None:
        raise AssertionError(f"{what}: {exc}")


@pytest.fixture()
def view() -> Any:
    loop = ControlLoop(rate=100.0)
    yield _View(loop)
    loop.stop()


def test_move_applies_the_position_and_keeps_the_orientation(view: Any) -> None:
    loop = view.app.loop
    q0 = loop.status().command.q_world_target.copy()
    assert not np.allclose(q0, IDENTITY)  # else "kept" could not be told from "identity"
    p = loop.status().command.p_world_target + np.array([0.2, 0.0, 0.0])
    view.gizmo.position = p  # the red arrow dragged: x only
    _apply_gizmo_pose(view)
    np.testing.assert_allclose(loop.status().command.p_world_target, p)
    np.testing.assert_allclose(loop.status().command.q_world_target, q0)
    assert view.target.value == pytest.approx(tuple(p))
    assert view.forced == []  # nothing to correct: the gizmo shows what was applied


def test_rotate_applies_the_orientation_and_keeps_the_position(view: Any) -> None:
    loop = view.app.loop
    set_gizmo_mode(view, "Rotate")
    assert view.gizmo.disable_axes and view.gizmo.disable_sliders
    assert not view.gizmo.disable_rotations
    assert view.rpy.visible  # the numeric entry of Rotate mode
    np.testing.assert_allclose(view.gizmo.wxyz, loop.status().command.q_world_target)  # tool frame
    p0 = loop.status().command.p_world_target.copy()
    q = np.array([np.cos(0.3), 0.1, -0.2, np.sin(0.3)])
    q /= np.linalg.norm(q)
    view.gizmo.wxyz = q
    view.gizmo.position = p0 + 1.0  # a crafted client: ignored in Rotate
    _apply_gizmo_pose(view)
    np.testing.assert_allclose(loop.status().command.q_world_target, q)
    np.testing.assert_allclose(loop.status().command.p_world_target, p0)
    np.testing.assert_allclose(view.gizmo.position, p0)  # pushed back
    # The roll/pitch/yaw boxes follow the gizmo: scipy's ZYX angles of q, in degrees.
    from scipy.spatial.transform import Rotation

    yaw, pitch, roll = Rotation.from_quat([*q[1:], q[0]]).as_euler("ZYX", degrees=True)
    assert view.rpy.value == pytest.approx((roll, pitch, yaw), abs=0.051)
    set_gizmo_mode(view, "Move")
    assert not view.rpy.visible


def test_unknown_modes_fall_back_to_move(view: Any) -> None:
    set_gizmo_mode(view, "Scale")
    assert view.shown.gizmo_mode == "Move" == GIZMO_MODES[0]
    assert view.gizmo.disable_rotations and not view.gizmo.disable_axes
    np.testing.assert_allclose(view.gizmo.wxyz, IDENTITY)  # world-aligned arrows
