"""The names and sizes of mmteleop.robot.joints: consistent, and the URDF's."""

from __future__ import annotations

import subprocess
import sys

from mmteleop.robot import joints, urdf


def test_sizes_and_slices_agree() -> None:
    assert joints.N_Q == len(joints.BASE_JOINTS) + len(joints.ARM_JOINTS) == 11
    assert joints.N_INPUTS == 10 and joints.N_ARM == len(joints.ARM_JOINTS) == 8
    inputs = list(range(joints.N_INPUTS))
    assert inputs[joints.PLATFORM_INPUTS] + inputs[joints.ARM_INPUTS] == inputs


def test_the_urdf_uses_the_same_names() -> None:
    assert urdf.BASE_JOINTS == joints.BASE_JOINTS
    assert urdf.ARM_JOINTS == joints.ARM_JOINTS
    assert urdf.EE_FRAME == joints.EE_FRAME


def test_math_modules_load_neither_pinocchio_nor_numba() -> None:
    code = (
        "import sys, mmteleop.weighting, mmteleop.quaternion, mmteleop.pseudoinverse, "
        "mmteleop.robot.joints; "
        "print(sorted(m for m in sys.modules if m.split('.')[0] in ('pinocchio', 'numba')))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip() == "[]"
