"""The robot: its parameters, the DH table (Table 1), joint names, and its URDF text.

Numpy only: nothing here loads Pinocchio (that is :mod:`mmteleop.model`).
"""

from __future__ import annotations

from mmteleop.robot.description import (
    BASE_KINDS,
    RobotDescription,
    Section,
    load_description,
)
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
from mmteleop.robot.shipped import SHIPPED_ROBOTS, embedded_description, robot_description
from mmteleop.robot.tree import LinkShape, RobotTree, TreeJoint
from mmteleop.robot.urdf import generate_urdf, write_urdf

__all__ = [
    "ARM_INPUTS",
    "ARM_JOINTS",
    "BASE_JOINTS",
    "BASE_KINDS",
    "DEFAULT_URDF_PATH",
    "EE_FRAME",
    "N_ARM",
    "N_INPUTS",
    "N_Q",
    "PLATFORM_INPUTS",
    "SHIPPED_ROBOTS",
    "DHRow",
    "LinkShape",
    "RobotDescription",
    "RobotParams",
    "RobotTree",
    "Section",
    "TreeJoint",
    "default_params",
    "dh_table",
    "embedded_description",
    "generate_urdf",
    "load_description",
    "robot_description",
    "write_urdf",
]
