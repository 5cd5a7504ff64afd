"""The URDF as a tree of links: each joint's transform and each link's shapes.

What a viewer that knows nothing of Pinocchio needs to draw the robot (e.g. Foxglove's
3D panel, :mod:`mmteleop.io.foxglove`): for a configuration, the pose of every link in
its parent (``T_parent_child = origin * motion(q)``, the URDF's own composition), and the
visual shapes of each link in the link's frame. Parsed with :mod:`xml.etree` (no mesh is
loaded; importing yourdfpy would pull in trimesh, a second's import); numpy only.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mmteleop.robot.params import DEFAULT_URDF_PATH

__all__ = ["LinkShape", "RobotTree", "TreeJoint"]

_GREY = (0.6, 0.6, 0.6, 1.0)


@dataclass(frozen=True)
class TreeJoint:
    """One URDF joint.

    Attributes:
        name: Joint name.
        kind: ``"revolute"``, ``"continuous"``, ``"prismatic"`` or ``"fixed"``.
        parent: Parent link.
        child: Child link.
        T_parent_joint: The joint's ``<origin>`` in the parent link, (4, 4).
        axis: Unit axis in the joint frame, (3,).
    """

    name: str
    kind: str
    parent: str
    child: str
    T_parent_joint: np.ndarray
    axis: np.ndarray

    def transform(self, value: float) -> np.ndarray:
        """``T_parent_child`` at joint position ``value`` [rad or m], (4, 4)."""
        motion = np.eye(4)
        if self.kind in ("revolute", "continuous"):
            motion[:3, :3] = _rotation(self.axis, value)
        elif self.kind == "prismatic":
            motion[:3, 3] = self.axis * value
        return self.T_parent_joint @ motion


@dataclass(frozen=True)
class LinkShape:
    """One visual of a link.

    Attributes:
        link: The link whose frame the shape is in.
        kind: ``"box"``, ``"cylinder"``, ``"sphere"`` or ``"mesh"``.
        T_link_shape: Pose of the shape in the link, (4, 4); a cylinder's axis is its z.
        size: Box edges (x, y, z); cylinder (2r, 2r, length); sphere (2r, 2r, 2r);
            a mesh's scale [m].
        rgba: Colour, each in [0, 1].
        mesh: The mesh file name (``kind == "mesh"``), else ``""``.
    """

    link: str
    kind: str
    T_link_shape: np.ndarray
    size: tuple[float, float, float]
    rgba: tuple[float, float, float, float]
    mesh: str = ""


def _rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rotation by ``angle`` about the unit ``axis`` (Rodrigues), (3, 3)."""
    x, y, z = axis
    K = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    return np.eye(3) + np.sin(angle) * K + (1.0 - np.cos(angle)) * (K @ K)


class RobotTree:
    """The links, joints and shapes of a URDF.

    Args:
        urdf_path: The URDF; defaults to the embedded robot's.
    """

    def __init__(self, urdf_path: str | Path | None = None) -> None:
        self.urdf_path = Path(urdf_path) if urdf_path is not None else DEFAULT_URDF_PATH
        try:
            robot = ET.parse(self.urdf_path).getroot()
        except ET.ParseError as exc:
            raise ValueError(f"{self.urdf_path}: not a URDF: {exc}") from None
        self.joints: tuple[TreeJoint, ...] = tuple(
            TreeJoint(
                name=j.get("name", ""), kind=j.get("type", "fixed"),
                parent=_child_attr(j, "parent", "link"), child=_child_attr(j, "child", "link"),
                T_parent_joint=_origin(j.find("origin")),
                axis=_unit(_floats(j.find("axis"), "xyz", (1.0, 0.0, 0.0))),
            )
            for j in robot.findall("joint")
        )
        links = [link.get("name", "") for link in robot.findall("link")]
        children = {j.child for j in self.joints}
        roots = [name for name in links if name not in children]
        self.root: str = roots[0] if roots else (links[0] if links else "world")
        colours = {m.get("name", ""): rgba for m in robot.findall("material")
                   if (rgba := _rgba(m)) is not None}
        self.shapes: tuple[LinkShape, ...] = tuple(
            shape for link in robot.findall("link") for visual in link.findall("visual")
            if (shape := _shape(link.get("name", ""), visual, colours)) is not None
        )

    def link_transforms(self, values: Mapping[str, float]
                        ) -> list[tuple[str, str, np.ndarray]]:
        """``(parent, child, T_parent_child)`` of every joint, in URDF order.

        Args:
            values: Position of each moving joint by name [rad, m]; a missing one is 0.
        """
        return [(j.parent, j.child, j.transform(float(values.get(j.name, 0.0))))
                for j in self.joints]

    def pose_in_root(self, link: str, values: Mapping[str, float]) -> np.ndarray:
        """``T_root_link`` by composing the joints from the root to ``link``, (4, 4)."""
        by_child = {child: (parent, T) for parent, child, T in self.link_transforms(values)}
        T = np.eye(4)
        while link != self.root:
            parent, T_parent_link = by_child[link]
            T = T_parent_link @ T
            link = parent
        return T


def _unit(axis: tuple[float, ...]) -> np.ndarray:
    """``axis`` normalised; a zero axis (PR2's fixed joints write ``0 0 0``) is x."""
    a = np.array(axis, dtype=float)
    norm = float(np.linalg.norm(a))
    return a / norm if norm > 0.0 else np.array([1.0, 0.0, 0.0])


def _child_attr(element: ET.Element, tag: str, attr: str) -> str:
    child = element.find(tag)
    return "" if child is None else child.get(attr, "")


def _floats(element: ET.Element | None, attr: str, default: tuple[float, ...]
            ) -> tuple[float, ...]:
    """The numbers of ``element``'s attribute ``attr`` (space-separated), or ``default``."""
    if element is None or element.get(attr) is None:
        return default
    values = tuple(float(v) for v in str(element.get(attr)).split())
    if len(values) != len(default):
        raise ValueError(f"URDF {element.tag} {attr}={element.get(attr)!r}: "
                         f"{len(default)} numbers expected")
    return values


def _origin(element: ET.Element | None) -> np.ndarray:
    """The transform of an ``<origin xyz rpy>`` (``R = Rz(y) Ry(p) Rx(r)``), (4, 4)."""
    x, y, z = _floats(element, "xyz", (0.0, 0.0, 0.0))
    r, p, w = _floats(element, "rpy", (0.0, 0.0, 0.0))
    cr, sr, cp, sp, cy, sy = (math.cos(r), math.sin(r), math.cos(p), math.sin(p),
                              math.cos(w), math.sin(w))
    T = np.eye(4)
    T[:3, :3] = [[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                 [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                 [-sp, cp * sr, cp * cr]]
    T[:3, 3] = (x, y, z)
    return T


def _rgba(material: ET.Element | None) -> tuple[float, float, float, float] | None:
    if material is None:
        return None
    colour = material.find("color")
    if colour is None:
        return None
    r, g, b, a = _floats(colour, "rgba", (0.6, 0.6, 0.6, 1.0))
    return (r, g, b, a)


def _shape(link: str, visual: ET.Element, colours: Mapping[str, tuple[float, ...]]
           ) -> LinkShape | None:
    """The :class:`LinkShape` of a ``<visual>``, None for a geometry we cannot draw."""
    T = _origin(visual.find("origin"))
    material = visual.find("material")
    rgba = _rgba(material) or (colours.get(material.get("name", "")) if material is not None
                               else None) or _GREY
    colour = (float(rgba[0]), float(rgba[1]), float(rgba[2]), float(rgba[3]))
    geometry = visual.find("geometry")
    if geometry is None:
        return None
    for kind in ("box", "cylinder", "sphere", "mesh"):
        element = geometry.find(kind)
        if element is None:
            continue
        if kind == "box":
            x, y, z = _floats(element, "size", (0.0, 0.0, 0.0))
            return LinkShape(link, kind, T, (x, y, z), colour)
        if kind == "cylinder":
            d = 2.0 * float(element.get("radius", "0"))
            return LinkShape(link, kind, T, (d, d, float(element.get("length", "0"))), colour)
        if kind == "sphere":
            d = 2.0 * float(element.get("radius", "0"))
            return LinkShape(link, kind, T, (d, d, d), colour)
        scale = _floats(element, "scale", (1.0, 1.0, 1.0))
        return LinkShape(link, kind, T, (scale[0], scale[1], scale[2]), colour,
                         mesh=element.get("filename", ""))
    return None
