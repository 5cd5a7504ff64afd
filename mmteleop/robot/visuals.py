"""Visual geometry of the robot for the URDF: URDF primitives with named materials.

Every function returns ``<visual>`` (or ``<material>``) XML as a list of lines, one
element line per string; :mod:`mmteleop.robot.urdf` indents them into the right link.
Only URDF primitives (box, cylinder, sphere) are used, so the URDF needs no mesh
files and loads the same in yourdfpy, Pinocchio and viser.

Layout (see ``assets/robot.toml``):

* Platform in ``base_link`` (``O_r`` on the ground, ``x`` forward): body and four
  wheels centred on the axle centre ``(-a, 0)`` (eq. 5), a fixed pedestal from the
  deck up towards joint 1, and a yellow front bumper so the heading is visible.
* Arm link ``k``: an orange joint housing on the joint axis (``z``) at the origin for
  actuated rows, and white tubes along the fixed part of DH row ``k``:
  ``Tz(d)`` first, then ``Tx(a)`` along ``x`` rotated by ``offset``.
* Operating end: a grey gripper (palm and two fingers) along the tool ``z`` with a
  red tip on the tool ``x`` side, so the tool orientation can be read.
"""

from __future__ import annotations

import math

import numpy as np

from mmteleop.robot._xml import fmt as _fmt
from mmteleop.robot._xml import origin_xml
from mmteleop.robot.dh import DHRow
from mmteleop.robot.params import RobotParams

MATERIALS: dict[str, tuple[float, float, float, float]] = {
    "body_grey": (0.22, 0.23, 0.25, 1.0),
    "deck_grey": (0.38, 0.40, 0.43, 1.0),
    "tyre_black": (0.05, 0.05, 0.05, 1.0),
    "hub_silver": (0.70, 0.72, 0.75, 1.0),
    "bumper_yellow": (0.95, 0.78, 0.10, 1.0),
    "joint_orange": (0.95, 0.45, 0.08, 1.0),
    "link_white": (0.93, 0.93, 0.91, 1.0),
    "tool_steel": (0.45, 0.50, 0.58, 1.0),
    "tip_red": (0.85, 0.10, 0.10, 1.0),
}
"""Named RGBA materials used by the visuals."""

# Platform (base_link coordinates, metres).
BODY_SIZE = (0.70, 0.50, 0.20)
"""Platform body box: length (x), width (y), height (z)."""
DECK_HEIGHT = 0.35
"""Height of the platform's top (deck) above the ground."""
WHEEL_RADIUS = 0.12
WHEEL_WIDTH = 0.08
WHEELBASE = 0.46
"""Distance between the front and rear axles."""
WHEEL_GAP = 0.015
"""Clearance between the body's side and a wheel."""
PEDESTAL_RADIUS = 0.075
TURNTABLE_HEIGHT = 0.08
"""Height of joint 1's housing, which sits on the pedestal."""

# Arm.
HOUSING_RADIUS = 0.055
HOUSING_LENGTH = 0.11
TUBE_RADIUS = 0.04

# Operating end (tool frame).
PALM_BOTTOM = 0.035
"""Distance along the tool ``z`` from the operating end to the gripper's palm."""
PALM_SIZE = (0.11, 0.045, 0.03)
FINGER_SIZE = (0.014, 0.03, 0.07)
FINGER_X = 0.04
_MIN_SEGMENT = 1e-9


def _pose(R: np.ndarray | None = None, p: tuple[float, float, float] | np.ndarray = (0, 0, 0)
          ) -> np.ndarray:
    T = np.eye(4)
    if R is not None:
        T[:3, :3] = R
    T[:3, 3] = p
    return T


def _rot_z_to(direction: np.ndarray) -> np.ndarray:
    """A rotation whose ``z`` column is the unit vector along ``direction``, shape (3, 3)."""
    z = direction / np.linalg.norm(direction)
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.column_stack([x, y, z])


def _rot_x_axis_y() -> np.ndarray:
    """Rotation taking a cylinder's local ``z`` onto ``y`` (a wheel's axle)."""
    return np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


def _visual(name: str, T: np.ndarray, geometry: str, material: str) -> list[str]:

    if material not in MATERIALS:
        raise KeyError(f"unknown material {material!r}")
    return [
        f'<visual name="{name}">',
        "  " + origin_xml(T),
        f"  <geometry>{geometry}</geometry>",
        f'  <material name="{material}"/>',
        "</visual>",
    ]


def _box(name: str, T: np.ndarray, size: tuple[float, float, float], material: str
         ) -> list[str]:
    dims = " ".join(_fmt(s) for s in size)
    return _visual(name, T, f'<box size="{dims}"/>', material)


def _cylinder(name: str, T: np.ndarray, radius: float, length: float, material: str
              ) -> list[str]:
    geometry = f'<cylinder radius="{_fmt(radius)}" length="{_fmt(length)}"/>'
    return _visual(name, T, geometry, material)


def _sphere(name: str, T: np.ndarray, radius: float, material: str) -> list[str]:
    return _visual(name, T, f'<sphere radius="{_fmt(radius)}"/>', material)


def _tube(name: str, p0: np.ndarray, p1: np.ndarray, radius: float, material: str
          ) -> list[str]:
    """A cylinder from ``p0`` to ``p1``; nothing if they coincide."""
    p0, p1 = np.asarray(p0, dtype=float), np.asarray(p1, dtype=float)
    length = float(np.linalg.norm(p1 - p0))
    if length < _MIN_SEGMENT:
        return []
    return _cylinder(name, _pose(_rot_z_to(p1 - p0), (p0 + p1) / 2), radius, length, material)


def materials_xml() -> list[str]:
    """Top-level ``<material>`` definitions."""
    lines = []
    for name, rgba in MATERIALS.items():
        lines.append(f'  <material name="{name}">')
        lines.append(f'    <color rgba="{" ".join(_fmt(c) for c in rgba)}"/>')
        lines.append("  </material>")
    return lines


def _pedestal_top(params: RobotParams) -> float:
    """Height where the fixed pedestal ends and joint 1's turntable housing begins."""
    return max(DECK_HEIGHT, params.h - HOUSING_RADIUS - TURNTABLE_HEIGHT)


def platform_visuals(params: RobotParams) -> list[str]:
    """``<visual>`` elements of the platform, in ``base_link`` (``O_r``) coordinates."""
    cx = -params.a  # axle centre, eq. 5
    length, width, height = BODY_SIZE
    out: list[str] = []
    out += _box("body", _pose(p=(cx, 0.0, DECK_HEIGHT - height / 2)), BODY_SIZE, "body_grey")
    out += _box("deck", _pose(p=(cx, 0.0, DECK_HEIGHT + 0.005)),
                (length - 0.04, width - 0.04, 0.01), "deck_grey")
    wheel_y = width / 2 + WHEEL_GAP + WHEEL_WIDTH / 2
    for tag, sx in (("front", 1.0), ("rear", -1.0)):
        for side, sy in (("left", 1.0), ("right", -1.0)):
            p = (cx + sx * WHEELBASE / 2, sy * wheel_y, WHEEL_RADIUS)
            out += _cylinder(f"wheel_{tag}_{side}", _pose(_rot_x_axis_y(), p),
                             WHEEL_RADIUS, WHEEL_WIDTH, "tyre_black")
            hub = (p[0], sy * (wheel_y + WHEEL_WIDTH / 2), WHEEL_RADIUS)
            out += _cylinder(f"hub_{tag}_{side}", _pose(_rot_x_axis_y(), hub),
                             0.05, 0.012, "hub_silver")
    out += _box("bumper_front", _pose(p=(cx + length / 2 + 0.015, 0.0, DECK_HEIGHT - 0.09)),
                (0.03, width * 0.9, 0.07), "bumper_yellow")
    out += _box("bumper_rear", _pose(p=(cx - length / 2 - 0.015, 0.0, DECK_HEIGHT - 0.09)),
                (0.03, width * 0.9, 0.07), "tyre_black")
    top = _pedestal_top(params)
    if top > DECK_HEIGHT:
        out += _tube("pedestal", np.array([0.0, 0.0, DECK_HEIGHT]), np.array([0.0, 0.0, top]),
                     PEDESTAL_RADIUS, "body_grey")
    out += _cylinder("pedestal_flange", _pose(p=(0.0, 0.0, DECK_HEIGHT + 0.01)),
                     PEDESTAL_RADIUS + 0.025, 0.02, "deck_grey")
    return out


def arm_link_visuals(k: int, row: DHRow, params: RobotParams) -> list[str]:
    """``<visual>`` elements of ``link_k``.

    ``link_k``'s frame is DH frame ``k - 1`` rotated by ``q_k``; joint ``k`` turns
    about its ``z``. The geometry up to the next joint is row ``k``'s fixed part
    ``Rz(offset) Tz(d) Tx(a) Rx(alpha)``: ``d`` along ``z``, then ``a`` along ``x``
    rotated by ``offset``.
    """
    out: list[str] = []
    start = np.zeros(3)
    if k == 1:
        # Joint 1 sits at O_r on the ground; draw its housing as a turntable on the
        # platform's pedestal instead of inside the body.
        z0 = _pedestal_top(params)
        out += _cylinder(f"housing_{k}", _pose(p=(0.0, 0.0, z0 + TURNTABLE_HEIGHT / 2)),
                         HOUSING_RADIUS + 0.01, TURNTABLE_HEIGHT, "joint_orange")
        start = np.array([0.0, 0.0, min(z0 + TURNTABLE_HEIGHT, row.d)])
    elif row.actuated:
        out += _cylinder(f"housing_{k}", _pose(), HOUSING_RADIUS, HOUSING_LENGTH,
                         "joint_orange")
    corner = np.array([0.0, 0.0, row.d])
    end = corner + row.a * np.array([math.cos(row.offset), math.sin(row.offset), 0.0])
    out += _tube(f"tube_{k}_d", start, corner, TUBE_RADIUS, "link_white")
    out += _tube(f"tube_{k}_a", corner, end, TUBE_RADIUS, "link_white")
    if row.actuated and row.a != 0.0 and row.d != 0.0:
        out += _sphere(f"elbow_{k}", _pose(p=corner), TUBE_RADIUS, "link_white")
    if not row.actuated:
        out += _fixed_link_visuals(k)
    return out


def _fixed_link_visuals(k: int) -> list[str]:
    """Rows 9-10 have no length: draw the tool flange (row 9) and adapter (row 10)."""
    if k == 9:
        # link_9 = frame 8, whose z is the last link's axis: a flange at its tip.
        return _cylinder("flange", _pose(p=(0.0, 0.0, -0.01)), TUBE_RADIUS + 0.01, 0.02,
                         "tool_steel")
    # link_10 = frame 9, whose z is the tool axis: a short adapter up to the gripper's palm.
    return _cylinder("tool_adapter", _pose(p=(0.0, 0.0, PALM_BOTTOM / 2)), 0.03, PALM_BOTTOM,
                     "tool_steel")


def ee_visuals(params: RobotParams) -> list[str]:
    """``<visual>`` elements of the operating end: a two-finger gripper along the tool ``z``.

    The fingers open along the tool ``x``; the ``+x`` finger has a red tip so that a
    half-turn about the tool axis is visible.
    """
    palm_top = PALM_BOTTOM + PALM_SIZE[2]
    out: list[str] = []
    out += _box("palm", _pose(p=(0.0, 0.0, PALM_BOTTOM + PALM_SIZE[2] / 2)), PALM_SIZE,
                "tool_steel")
    for side, sx in (("pos", 1.0), ("neg", -1.0)):
        out += _box(f"finger_{side}", _pose(p=(sx * FINGER_X, 0.0, palm_top + FINGER_SIZE[2] / 2)),
                    FINGER_SIZE, "tool_steel")
    tip = (FINGER_SIZE[0] + 0.002, FINGER_SIZE[1] + 0.002, 0.012)
    out += _box("finger_tip_pos", _pose(p=(FINGER_X, 0.0, palm_top + FINGER_SIZE[2] - 0.005)),
                tip, "tip_red")
    return out
