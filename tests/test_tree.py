"""Tests of :mod:`mmteleop.robot.tree`: the URDF's links, joints and shapes."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from mmteleop.model import MobileManipulator
from mmteleop.robot.params import DEFAULT_URDF_PATH
from mmteleop.robot.tree import RobotTree


def test_every_link_pose_matches_pinocchio() -> None:
    """Composing the tree's joints gives Pinocchio's placement of every link."""
    tree, mm = RobotTree(), MobileManipulator()
    rng = np.random.default_rng(3)
    links = {j.child for j in tree.joints}
    for _ in range(20):
        q = np.concatenate([rng.uniform(-2, 2, 2), rng.uniform(-np.pi, np.pi, 1),
                            rng.uniform(mm.joint_lower, mm.joint_upper)])
        values = dict(zip(mm.joint_names, q.tolist(), strict=True))
        pin.framesForwardKinematics(mm.model, mm.data, q)
        for link in links:
            expected = mm.data.oMf[mm.model.getFrameId(link)].homogeneous
            assert np.abs(tree.pose_in_root(link, values) - expected).max() < 1e-12, link


def test_the_shapes_are_the_urdf_visuals() -> None:
    tree = RobotTree()
    text = DEFAULT_URDF_PATH.read_text(encoding="utf-8")
    assert tree.root == "world"
    assert len(tree.shapes) == text.count("<visual")
    assert {s.kind for s in tree.shapes} == {"box", "cylinder"}
    body = next(s for s in tree.shapes if s.link == "base_link")
    assert body.size == (0.7, 0.5, 0.2) and body.rgba == (0.22, 0.23, 0.25, 1.0)
    assert np.allclose(body.T_link_shape[:3, 3], (-0.2, 0.0, 0.25))


def test_meshes_spheres_and_materials(tmp_path: Path) -> None:
    path = tmp_path / "r.urdf"
    path.write_text("""<robot name="r"><material name="red"><color rgba="1 0 0 1"/></material>
      <link name="a"><visual><origin xyz="0 0 1" rpy="0 0 1.5707963267948966"/>
        <geometry><mesh filename="m.stl" scale="2 2 2"/></geometry>
        <material name="red"/></visual></link>
      <link name="b"><visual><geometry><sphere radius="0.5"/></geometry></visual></link>
      <joint name="j" type="prismatic"><parent link="a"/><child link="b"/>
        <axis xyz="0 0 2"/></joint></robot>""", encoding="utf-8")
    tree = RobotTree(path)
    mesh, sphere = tree.shapes
    assert (mesh.kind, mesh.mesh, mesh.size, mesh.rgba) == ("mesh", "m.stl", (2, 2, 2),
                                                            (1, 0, 0, 1))
    assert np.allclose(mesh.T_link_shape[:3, :3], [[0, -1, 0], [1, 0, 0], [0, 0, 1]])
    assert sphere.kind == "sphere" and sphere.size == (1.0, 1.0, 1.0)
    assert np.allclose(tree.pose_in_root("b", {"j": 0.3})[:3, 3], (0, 0, 0.3))  # unit axis


def test_a_file_that_is_no_urdf_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "bad.urdf"
    path.write_text("<robot", encoding="utf-8")
    with pytest.raises(ValueError, match="not a URDF"):
        RobotTree(path)
