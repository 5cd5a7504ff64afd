"""Names and sizes of the robot's coordinates and inputs (eqs. 2-5), without dependencies.

The configuration is ``q = [x, y, phi, q_1 .. q_8]`` (11, eqs. 2-3), the inputs are
``eta = [v_x, omega, qdot_1 .. qdot_8]`` (10, eq. 5). This module imports nothing, so
that the math modules (:mod:`mmteleop.weighting` and the like) can use these names
without loading Pinocchio or numba.
"""

from __future__ import annotations

__all__ = [
    "ARM_INPUTS",
    "ARM_JOINTS",
    "BASE_JOINTS",
    "EE_FRAME",
    "N_ARM",
    "N_INPUTS",
    "N_Q",
    "PLATFORM_INPUTS",
]

N_ARM = 8
"""Number of arm joints ``q_1 .. q_8``."""
N_Q = 3 + N_ARM
"""Configuration size: ``x, y, phi`` and the 8 arm joints (also Pinocchio's nq = nv)."""
N_INPUTS = 2 + N_ARM
"""Number of inputs ``eta = [v_x, omega, qdot_1 .. qdot_8]``."""
PLATFORM_INPUTS = slice(0, 2)
"""Indices of the platform inputs ``v_x, omega`` in ``eta``."""
ARM_INPUTS = slice(2, N_INPUTS)
"""Indices of the arm inputs ``qdot_1 .. qdot_8`` in ``eta``."""

BASE_JOINTS = ("base_x", "base_y", "base_yaw")
"""Names of the platform's virtual joints ``x, y, phi`` (eq. 3)."""
ARM_JOINTS = tuple(f"joint_{k}" for k in range(1, N_ARM + 1))
"""Names of the arm's actuated joints ``q_1 .. q_8``."""
EE_FRAME = "ee"
"""Name of the operating-end frame (after Table 1 row 10)."""
