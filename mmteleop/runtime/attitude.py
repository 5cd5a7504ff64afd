"""A device's absolute attitude driving the target's orientation (a phone, issue 27).

A phone reports its attitude, not a rate: the W3C DeviceOrientation event's ``alpha``,
``beta``, ``gamma`` [deg], intrinsic Tait-Bryan angles Z-X'-Y'' of the device frame
(x right of the screen, y its top, z out of the screen) in an Earth frame whose z is up
(x east, y north where the compass is known; else an arbitrary fixed heading).

*Absolute-relative* mapping, as TeleMoMa and TidyBot++ do: when the dead-man is pressed
the phone's attitude ``R0`` and the target's orientation ``q0`` are kept; later, with the
phone at ``R``, the target is ``q = M (R R0^T) M^T q0``: the phone's rotation since the
press, applied to the target as it was then. ``M`` is a rotation about the vertical
fixed at the press: it turns the phone's heading then (where its top points, on the
floor; where its back points if it is held upright) onto the operator's view direction.
So turning the phone about the vertical turns the target about the world's vertical by
the same angle, and tilting the phone's top up pitches the target up about the view's
right, whichever way the operator stands. Letting go and pressing again re-anchors
(a clutch), so the operator can re-grip without the target jumping.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from mmteleop.quaternion import matrix_from_quat, quat_multiply


def _axis_quat(axis: int, angle: float) -> np.ndarray:
    q = np.zeros(4)
    q[0] = math.cos(0.5 * angle)
    q[1 + axis] = math.sin(0.5 * angle)
    return q


def orientation_quat(alpha: float, beta: float, gamma: float) -> np.ndarray:
    """The device's attitude (4,) wxyz in the Earth frame from DeviceOrientation angles
    [deg]: ``Rz(alpha) Rx(beta) Ry(gamma)`` (the W3C specification's order)."""
    a, b, g = (math.radians(float(x)) for x in (alpha, beta, gamma))
    q = quat_multiply(quat_multiply(_axis_quat(2, a), _axis_quat(0, b)), _axis_quat(1, g))
    return q / float(np.linalg.norm(q))


def conjugate(q: Any) -> np.ndarray:
    """The inverse rotation of the unit quaternion ``q`` (4,) wxyz."""
    w, x, y, z = np.asarray(q, dtype=float).reshape(4)
    return np.array([w, -x, -y, -z])


def heading(q: Any) -> float:
    """The device's heading [rad] about the vertical (atan2 of the horizontal part of
    where its top points; of where its back points when the top is within 30 degrees
    of vertical)."""
    rot = matrix_from_quat(np.asarray(q, dtype=float))
    top, back = rot[:, 1], -rot[:, 2]
    h = top if math.hypot(top[0], top[1]) >= 0.5 else back
    return math.atan2(h[1], h[0])


@dataclass(frozen=True)
class AttitudeAnchor:
    """The press of the dead-man that anchors the mapping (see the module docstring).

    Attributes:
        device: The device's attitude at the press (4,) wxyz, Earth frame.
        target: The target's orientation at the press (4,) wxyz, world frame.
        mapping: ``M`` (4,) wxyz: a rotation about the vertical, Earth to world.
    """

    device: np.ndarray
    target: np.ndarray
    mapping: np.ndarray

    @staticmethod
    def press(device: Any, target: Any, view_forward: Any) -> AttitudeAnchor:
        """Anchor at ``device`` (4,) and ``target`` (4,), mapping the device's heading onto
        ``view_forward`` (3,), the view direction on the floor (world frame)."""
        fwd = np.asarray(view_forward, dtype=float).reshape(3)
        yaw = math.atan2(fwd[1], fwd[0]) - heading(device)
        return AttitudeAnchor(np.asarray(device, float).reshape(4),
                              np.asarray(target, float).reshape(4), _axis_quat(2, yaw))

    def rebase(self, device: Any, target: Any) -> AttitudeAnchor:
        """The same mapping carried on from ``target`` with the device at ``device``
        (another control moved the target, or the loop clamped it)."""
        return AttitudeAnchor(np.asarray(device, float).reshape(4),
                              np.asarray(target, float).reshape(4), self.mapping)

    def target_for(self, device: Any) -> np.ndarray:
        """The target's orientation (4,) wxyz for the device at ``device`` (4,)."""
        delta = quat_multiply(np.asarray(device, float).reshape(4), conjugate(self.device))
        world = quat_multiply(quat_multiply(self.mapping, delta), conjugate(self.mapping))
        q = quat_multiply(world, self.target)
        q = q / float(np.linalg.norm(q))
        return q if float(q @ self.target) >= 0.0 else -q  # the press's hemisphere
