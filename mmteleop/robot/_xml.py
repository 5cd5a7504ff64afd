"""URDF text helpers shared by the URDF generator and the visuals: numbers and origins.

The generated URDF must be the same text on every platform (a test compares the
committed file with a fresh one), so every number goes through :func:`fmt`.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["fmt", "origin_xml", "rpy_from_matrix"]


def fmt(x: float) -> str:
    """Format a float so that the URDF text is stable across platforms."""
    s = f"{x:.12g}"
    return "0" if s == "-0" else s


def rpy_from_matrix(R: np.ndarray) -> tuple[float, float, float]:
    """URDF roll-pitch-yaw (``R = Rz(y) Ry(p) Rx(r)``) of a rotation matrix, shape (3, 3)."""
    sy = -R[2, 0]
    pitch = math.asin(max(-1.0, min(1.0, sy)))
    if abs(sy) < 1.0 - 1e-12:
        roll = math.atan2(R[2, 1], R[2, 2])
        yaw = math.atan2(R[1, 0], R[0, 0])
    else:  # gimbal lock: put everything into yaw
        roll = 0.0
        yaw = math.atan2(-R[0, 1], R[1, 1])
    return roll, pitch, yaw


def origin_xml(T: np.ndarray) -> str:
    """``<origin>`` element of a homogeneous transform, shape (4, 4)."""
    r, p, y = rpy_from_matrix(T[:3, :3])
    xyz = " ".join(fmt(v) for v in T[:3, 3])
    return f'<origin xyz="{xyz}" rpy="{fmt(r)} {fmt(p)} {fmt(y)}"/>'
