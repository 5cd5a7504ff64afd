"""robot.joints: the names and sizes are consistent, and the URDF's."""

from __future__ import annotations

import subprocess
import sys
import xml.etree.ElementTree as ET

from mmteleop.robot import joints, urdf
from mmteleop.robot.params import default_params


def test_sizes_and_slices_agree() -> None:
    assert joints.N_Q == len(joints.BASE_JOINTS) + len(joints.ARM_JOINTS) == 11
    assert joints.N_INPUTS == 10 and joints.N_ARM == len(joints.ARM_JOINTS) == 8
    inputs = list(range(joints.N_INPUTS))
    assert inputs[joints.PLATFORM_INPUTS] + inputs[joints.ARM_INPUTS] == inputs


def test_the_generated_urdf_has_these_joints_in_this_order() -> None:
    root = ET.fromstring(urdf.generate_urdf(default_params()))
    movable = [j.get("name") for j in root.iter("joint") if j.get("type") != "fixed"]
    assert tuple(movable) == joints.BASE_JOINTS + joints.ARM_JOINTS
    assert joints.EE_FRAME in {link.get("name") for link in root.iter("link")}


def test_math_modules_load_neither_pinocchio_nor_numba() -> None:
    code = (
        "import sys, mmteleop.weighting, mmteleop.quaternion, mmteleop.pseudoinverse, "
        "mmteleop.robot.joints; "
        "print(sorted(m for m in sys.modules if m.split('.')[0] in ('pinocchio', 'numba')))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip() == "[]"
