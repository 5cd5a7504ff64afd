"""The joints of any URDF, read with the standard library (no Pinocchio).

A robot description (:mod:`mmteleop.robot.description`) checks its joint names, reads
the default velocity limits and the position limits from here, before anything loads
the URDF into Pinocchio.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

from mmteleop.exceptions import ParamsError

__all__ = ["MOVABLE", "UrdfInfo", "UrdfJoint", "read_urdf_info"]

MOVABLE = ("revolute", "continuous", "prismatic")
"""URDF joint types of one degree of freedom (the only ones a section may hold)."""


@dataclass(frozen=True)
class UrdfJoint:
    """One joint of a URDF.

    Attributes:
        name: The joint's name.
        kind: URDF type (``revolute``, ``continuous``, ``prismatic``, ``fixed``, ...).
        parent: Parent link.
        child: Child link.
        lower: Lower position limit [rad or m] (-inf if none, e.g. continuous).
        upper: Upper position limit (+inf if none).
        velocity: The ``<limit velocity>`` attribute [rad/s or m/s], or None.
    """

    name: str
    kind: str
    parent: str
    child: str
    lower: float
    upper: float
    velocity: float | None


@dataclass(frozen=True)
class UrdfInfo:
    """What a description needs of a URDF: its joints, links and root.

    Attributes:
        joints: Every joint, in file order.
        links: Every link name.
        root: The link that is no joint's child.
    """

    joints: tuple[UrdfJoint, ...]
    links: tuple[str, ...]
    root: str

    def joint(self, name: str) -> UrdfJoint | None:
        """The joint called ``name``, or None."""
        for j in self.joints:
            if j.name == name:
                return j
        return None

    @property
    def movable(self) -> tuple[str, ...]:
        """Names of the one-degree-of-freedom joints, in file order."""
        return tuple(j.name for j in self.joints if j.kind in MOVABLE)


def _float(text: str | None, default: float) -> float:
    if text is None:
        return default
    try:
        return float(text)
    except ValueError:
        return default


def read_urdf_info(path: str | Path) -> UrdfInfo:
    """Joints, links and root link of the URDF at ``path``.

    Raises:
        ParamsError: the file is missing, not XML or not a ``<robot>`` with links.
    """
    path = Path(path)
    try:
        root = ET.parse(path).getroot()
    except FileNotFoundError:
        raise ParamsError(f"URDF not found: {path}") from None
    except (OSError, ET.ParseError) as exc:
        raise ParamsError(f"cannot read URDF {path}: {' '.join(str(exc).split())}") from None
    links = tuple(str(e.get("name")) for e in root.findall("link"))
    if root.tag != "robot" or not links:
        raise ParamsError(f"{path}: not a URDF (expected <robot> with <link> elements)")
    joints = []
    for e in root.findall("joint"):
        limit = e.find("limit")
        kind = str(e.get("type"))
        lo, hi = -math.inf, math.inf
        vel = None
        if limit is not None:
            vel = _float(limit.get("velocity"), math.nan)
            vel = vel if math.isfinite(vel) and vel > 0.0 else None
            if kind != "continuous":
                lo, hi = _float(limit.get("lower"), -math.inf), _float(limit.get("upper"), math.inf)
        parent, child = e.find("parent"), e.find("child")
        joints.append(UrdfJoint(
            name=str(e.get("name")), kind=kind,
            parent="" if parent is None else str(parent.get("link")),
            child="" if child is None else str(child.get("link")),
            lower=lo, upper=hi, velocity=vel,
        ))
    children = {j.child for j in joints}
    roots = [name for name in links if name not in children]
    return UrdfInfo(joints=tuple(joints), links=links, root=roots[0] if roots else links[0])
