"""The arm's Denavit-Hartenberg table (Table 1) and its standard-DH transforms."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mmteleop.robot.params import RobotParams

N_ARM = 8
"""Number of actuated arm joints (Table 1 rows 1-8); rows 9-10 are fixed."""


@dataclass(frozen=True)
class DHRow:
    """One row of a standard DH table: ``T = Rz(q + offset) Tz(d) Tx(a) Rx(alpha)``.

    Attributes:
        offset: Constant part of ``theta`` [rad]; the joint variable is added to it.
        d: Translation along the previous ``z`` [m].
        a: Translation along the new ``x`` [m].
        alpha: Rotation about the new ``x`` [rad].
        actuated: Whether a joint variable ``q_i`` is added to ``theta``.
    """

    offset: float
    d: float
    a: float
    alpha: float
    actuated: bool = True

    def fixed_part(self) -> np.ndarray:
        """``Rz(offset) Tz(d) Tx(a) Rx(alpha)``, the transform after the joint, shape (4, 4)."""
        return dh_transform(self.offset, self.d, self.a, self.alpha)


def dh_table(params: RobotParams) -> list[DHRow]:
    """Table 1 of the paper, rows 1-10, with the platform heading ``phi`` removed from row 1.

    Row 1 reads ``theta = phi + q_1``: the chain starts at ``O_r``'s frame, which
    already carries the heading ``phi`` (eq. 3), so only ``q_1`` remains here.
    """
    p = params
    return [
        DHRow(0.0, p.h, 0.0, math.pi / 2),
        DHRow(math.pi / 2, 0.0, p.l_T, 0.0),
        DHRow(math.pi / 2, p.l_b, 0.0, math.pi / 2),
        DHRow(math.pi / 2 + math.atan(30 / 264), 0.0, p.l_1a, 0.0),
        DHRow(3 * math.pi / 4 - math.atan(30 / 258), 0.0, -p.l_1b, math.pi / 2),
        DHRow(0.0, p.l_2, 0.0, -math.pi / 2),
        DHRow(0.0, 0.0, 0.0, math.pi / 2),
        DHRow(0.0, p.l_3, 0.0, 0.0),
        DHRow(0.0, 0.0, 0.0, math.pi / 2, actuated=False),
        DHRow(math.pi / 2, 0.0, 0.0, 0.0, actuated=False),
    ]


def dh_transform(theta: float, d: float, a: float, alpha: float) -> np.ndarray:
    """Standard DH transform ``Rz(theta) Tz(d) Tx(a) Rx(alpha)``, shape (4, 4)."""
    ct, st = math.cos(theta), math.sin(theta)
    ca, sa = math.cos(alpha), math.sin(alpha)
    return np.array(
        [
            [ct, -st * ca, st * sa, a * ct],
            [st, ct * ca, -ct * sa, a * st],
            [0.0, sa, ca, d],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )
