"""The target's leash: how far from the robot an operator may put the target.

A target is a command to the closed loop (eq. 17): the end effector is driven towards
it at up to the velocity limits, whatever the distance. A typo ("1e9", or 19 for 1.9)
or a drag far off-screen would send the robot on a long drive and make ``e_p`` jump by
metres (issue 25). So every target an operator sets — typed into the box or dragged
with the gizmo — is kept within a workspace around the robot:

* at most :attr:`TargetLeash.radius` from the *current* end effector (the robot can
  still be led anywhere, one leash length at a time, and it never has more than that
  to make up at once);
* at a height between :attr:`TargetLeash.z_min` and :attr:`TargetLeash.z_max` (not
  into the floor, not above what any of the shipped robots can reach).

Scripted scenarios set their targets themselves and are not leashed.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True)
class TargetLeash:
    """The workspace an operator's target is kept in (see the module docstring).

    Attributes:
        radius: Largest distance from the current end-effector position [m]. 1.5 m:
            beyond the reach policy's "far" radius (about 1.05 m on the shipped
            robots), so every ε source keeps its range, and 1.5 s of driving at the
            served loop's 1 m/s limit.
        z_min: Lowest target height, world frame [m] (the floor).
        z_max: Highest target height [m] (above the arm's reach of every shipped robot:
            PR2's tool reaches about 1.8 m with its torso up).
    """

    radius: float = 1.5
    z_min: float = 0.0
    z_max: float = 2.0

    def __post_init__(self) -> None:
        if not (np.isfinite(self.radius) and self.radius > 0.0):
            raise ValueError(f"leash radius must be a positive number, got {self.radius}")
        if not (np.isfinite(self.z_min) and np.isfinite(self.z_max)
                and self.z_min <= self.z_max):
            raise ValueError(f"leash height range must be finite with z_min <= z_max, "
                             f"got [{self.z_min}, {self.z_max}]")

    def apply(self, p_world: Any, p_world_ee: Any) -> np.ndarray:
        """``p_world`` (3,) [m] kept within the leash of the end effector at
        ``p_world_ee`` (3,): first pulled onto the sphere of :attr:`radius` around it
        (along the line to the end effector), then its height clipped to the range.

        Clipping the height only brings the point nearer to an end effector whose own
        height is in the range, so the result is within both bounds; the height range
        wins otherwise. Returns a new array.
        """
        p = np.array(p_world, dtype=float).reshape(3)
        ee = np.asarray(p_world_ee, dtype=float).reshape(3)
        offset = p - ee
        dist = float(np.linalg.norm(offset))
        if dist > self.radius:
            p = ee + offset * (self.radius / dist)
        p[2] = min(self.z_max, max(self.z_min, p[2]))
        return p

    def describe(self) -> str:
        """The bounds in words, for the operator's notice and the docs."""
        return (f"within {self.radius:g} m of the end effector, "
                f"at {self.z_min:g} to {self.z_max:g} m height")
