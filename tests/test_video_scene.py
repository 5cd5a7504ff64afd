"""The video's robot: its links posed at a state where Pinocchio puts them."""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from mmteleop.io.raster import Camera
from mmteleop.io.video_scene import FROZEN_RGB, PLATFORM_RGB, RobotMesh, tint
from mmteleop.robot.joints import ARM_JOINTS, BASE_JOINTS
from mmteleop.robot.params import DEFAULT_URDF_PATH
from mmteleop.state import StepState


def test_links_are_where_pinocchio_puts_them() -> None:
    rng = np.random.default_rng(3)
    names = [*BASE_JOINTS, *ARM_JOINTS]
    mesh = RobotMesh(names)
    model = pin.buildModelFromUrdf(str(DEFAULT_URDF_PATH))
    data = model.createData()
    for _ in range(3):
        state = StepState(base=rng.uniform(-1, 1, 3), q=rng.uniform(-1.5, 1.5, 8))
        cam = Camera(np.array([3.0, -3.0, 2.0]), np.zeros(3), 0.9, 64, 36)
        tris, colours = mesh.triangles(state, (0.5, 0.5), cam, np.array([0.0, 0.0, 1.0]))
        cfg = np.concatenate([state.base, state.q])
        pin.forwardKinematics(model, data, cfg[[names.index(n) for n in model.names[1:]]])
        for k, p in zip(range(2, 9), mesh.joint_points(), strict=True):
            j = model.getJointId(f"joint_{k}")
            np.testing.assert_allclose(p, data.oMi[j].translation, atol=1e-9)
        assert len(tris) == len(colours) > 500  # the faces that face the camera


def test_tint_goes_to_grey_when_frozen() -> None:
    assert tint(PLATFORM_RGB, 1.0) == PLATFORM_RGB
    assert tint(PLATFORM_RGB, 0.0) == FROZEN_RGB
