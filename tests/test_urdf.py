"""The generated URDF: committed copy up to date, loadable, every link visible, helpers exact."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np
import pinocchio as pin
import pytest
import yourdfpy

from mmteleop.robot.dh import dh_table
from mmteleop.robot.joints import ARM_JOINTS, BASE_JOINTS, EE_FRAME
from mmteleop.robot.params import DEFAULT_URDF_PATH, default_params
from mmteleop.robot.urdf import generate_urdf

INVISIBLE_LINKS = {"world", "base_x_link", "base_y_link"}
"""Virtual links of the planar base joints: they carry no geometry."""


@pytest.fixture(scope="module")
def urdf_text() -> str:
    return generate_urdf(default_params())


@pytest.fixture(scope="module")
def robot() -> yourdfpy.URDF:
    return yourdfpy.URDF.load(str(DEFAULT_URDF_PATH), load_meshes=False)


def test_committed_urdf_is_up_to_date(urdf_text: str) -> None:
    committed = DEFAULT_URDF_PATH.read_text(encoding="utf-8")
    assert committed == urdf_text, (
        f"{DEFAULT_URDF_PATH} differs from generate_urdf(default_params()): "
        "run `mmteleop urdf` to regenerate it and commit the result"
    )


def test_loads_in_pinocchio() -> None:
    model = pin.buildModelFromUrdf(str(DEFAULT_URDF_PATH))
    assert model.nq == 11
    assert model.nv == 11
    assert list(model.names)[1:] == [*BASE_JOINTS, *ARM_JOINTS]
    assert list(BASE_JOINTS) == ["base_x", "base_y", "base_yaw"]
    assert list(ARM_JOINTS) == [f"joint_{k}" for k in range(1, 9)]
    assert model.existFrame(EE_FRAME)
    assert EE_FRAME == "ee"


def test_loads_in_yourdfpy(robot: yourdfpy.URDF) -> None:
    assert robot.actuated_joint_names == [*BASE_JOINTS, *ARM_JOINTS]
    assert EE_FRAME in robot.link_map
    robot.update_cfg(np.zeros(len(robot.actuated_joint_names)))
    assert np.all(np.isfinite(robot.get_transform(EE_FRAME, "world")))


def _dimensions(geometry: yourdfpy.Geometry) -> list[float]:
    if geometry.box is not None:
        return list(geometry.box.size)
    if geometry.cylinder is not None:
        return [geometry.cylinder.radius, geometry.cylinder.length]
    if geometry.sphere is not None:
        return [geometry.sphere.radius]
    raise AssertionError(f"visual geometry is not a URDF primitive: {geometry}")


def test_every_link_has_positive_visuals(robot: yourdfpy.URDF) -> None:
    assert INVISIBLE_LINKS <= set(robot.link_map)
    for name, link in robot.link_map.items():
        if name in INVISIBLE_LINKS:
            continue
        assert link.visuals, f"link {name!r} has no <visual>"
        for visual in link.visuals:
            assert visual.geometry is not None, f"a visual of {name!r} has no geometry"
            dims = _dimensions(visual.geometry)
            assert all(d > 0.0 for d in dims), f"visual {visual.name!r} of {name!r}: {dims}"


def test_visuals_use_defined_materials(urdf_text: str) -> None:
    root = ET.fromstring(urdf_text)
    defined = {m.get("name") for m in root.findall("material")}
    visuals = root.findall("link/visual")
    assert visuals
    for visual in visuals:
        material = visual.find("material")
        assert material is not None and material.get("name") in defined, visual.get("name")
        assert len(visual.find("geometry")) == 1, visual.get("name")


def test_wheels_are_centred_on_the_axle_centre(robot: yourdfpy.URDF) -> None:
    params = default_params()
    wheels = [v for v in robot.link_map["base_link"].visuals if v.name.startswith("wheel_")]
    assert len(wheels) == 4
    centres = np.array([v.origin[:3, 3] for v in wheels])
    np.testing.assert_allclose(centres[:, :2].mean(axis=0), [-params.a, 0.0], atol=1e-12)
    for v in wheels:  # cylinder axis (local z) along the platform's y
        np.testing.assert_allclose(abs(v.origin[1, 2]), 1.0, atol=1e-12)


def _tube_ends(visual: yourdfpy.Visual) -> tuple[np.ndarray, np.ndarray]:
    half = visual.origin[:3, 2] * visual.geometry.cylinder.length / 2
    centre = visual.origin[:3, 3]
    return centre - half, centre + half


@pytest.mark.parametrize("k", range(1, 11))
def test_arm_tubes_reach_the_next_joint(robot: yourdfpy.URDF, k: int) -> None:
    """The last tube of ``link_k`` ends at the origin of the next joint (DH row ``k``)."""
    row = dh_table(default_params())[k - 1]
    child_joint = f"joint_{k + 1}" if k < 10 else "ee_joint"
    target = robot.joint_map[child_joint].origin[:3, 3]
    tubes = [v for v in robot.link_map[f"link_{k}"].visuals
             if v.name.startswith(f"tube_{k}_")]
    if row.d == 0.0 and row.a == 0.0:
        assert not tubes
        np.testing.assert_allclose(target, 0.0, atol=1e-12)
        return
    assert tubes, f"link_{k} has length but no tube"
    ends = [_tube_ends(v)[1] for v in tubes]
    gap = min(float(np.linalg.norm(e - target)) for e in ends)
    assert gap < 1e-9, f"link_{k}: tubes end {gap:.3g} m from {child_joint}"


def test_joint_housings_lie_on_the_joint_axes(robot: yourdfpy.URDF) -> None:
    for k in range(1, 9):
        housings = [v for v in robot.link_map[f"link_{k}"].visuals if v.name == f"housing_{k}"]
        assert len(housings) == 1, f"link_{k} needs one joint housing"
        T = housings[0].origin
        np.testing.assert_allclose(T[:3, 2], [0.0, 0.0, 1.0], atol=1e-12)
        np.testing.assert_allclose(T[:2, 3], 0.0, atol=1e-12)
