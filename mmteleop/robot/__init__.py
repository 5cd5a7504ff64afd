"""The robot: its parameters, the DH table (Table 1), joint names, and its URDF text.

Numpy only: nothing here loads Pinocchio (that is :mod:`mmteleop.model`).
"""

from __future__ import annotations

from mmteleop.robot.dh import DHRow, dh_table
from mmteleop.robot.joints import (
    ARM_INPUTS,
    ARM_JOINTS,
    BASE_JOINTS,
    EE_FRAME,
    N_ARM,
    N_INPUTS,
    N_Q,
    PLATFORM_INPUTS,
)
from mmteleop.robot.params import DEFAULT_URDF_PATH, RobotParams, default_params
from mmteleop.robot.tree import LinkShape, RobotTree, TreeJoint
from mmteleop.robot.urdf import generate_urdf, write_urdf

__all__ = [
    "ARM_INPUTS",
    "ARM_JOINTS",
    "BASE_JOINTS",
    "DEFAULT_URDF_PATH",
    "EE_FRAME",
    "N_ARM",
    "N_INPUTS",
    "N_Q",
    "PLATFORM_INPUTS",
    "DHRow",
    "LinkShape",
    "RobotParams",
    "RobotTree",
    "TreeJoint",
    "default_params",
    "dh_table",
    "generate_urdf",
    "write_urdf",
]
