"""Visual geometry of the robot for the URDF (placeholder: replaced by the visuals work)."""

from __future__ import annotations

from mmteleop.dh import DHRow
from mmteleop.params import RobotParams


def materials_xml() -> list[str]:
    """Top-level ``<material>`` definitions."""
    return []


def platform_visuals(params: RobotParams) -> list[str]:
    """``<visual>`` elements of the platform, in ``base_link`` (``O_r``) coordinates."""
    return []


def arm_link_visuals(k: int, row: DHRow, params: RobotParams) -> list[str]:
    """``<visual>`` elements of ``link_k``."""
    return []


def ee_visuals(params: RobotParams) -> list[str]:
    """``<visual>`` elements of the operating end."""
    return []
