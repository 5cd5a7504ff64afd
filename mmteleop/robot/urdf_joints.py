"""The joints of any URDF, read with the standard library (no Pinocchio).

A robot description (:mod:`mmteleop.robot.description`) checks its joint names, reads
the default velocity limits and the position limits from here, before anything loads
the URDF into Pinocchio. So this is also where a hostile URDF is refused in one line
(issue 26): a file too large, too many joints or a tree too deep (Pinocchio's URDF parser
recurses and crashed the process on a 10,000-link chain), and position limits that are
not numbers or not ordered (they used to be blamed on the description's ``home``).
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from collections import deque
from dataclasses import dataclass
from pathlib import Path

from mmteleop.exceptions import ParamsError

__all__ = ["MAX_URDF_BYTES", "MAX_URDF_DEPTH", "MAX_URDF_JOINTS", "MOVABLE", "UrdfInfo",
           "UrdfJoint", "read_urdf_info"]

MAX_URDF_BYTES = 16 * 2**20
"""Largest URDF file read [bytes]: 16 MiB (PR2's is 130 kB, TIAGo's 118 kB)."""
MAX_URDF_JOINTS = 1000
"""Most joints (of any type) in a URDF: PR2 has 81, TIAGo 77, the embedded robot 14."""
MAX_URDF_DEPTH = 256
"""Most joints on one path from the root link: TIAGo has 21, PR2 15, the embedded robot
14. (Pinocchio loaded a 2,000-joint chain and crashed on a 5,000-joint one.)"""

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
        depth: Most joints on one path from ``root``.
    """

    joints: tuple[UrdfJoint, ...]
    links: tuple[str, ...]
    root: str
    depth: int = 0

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


def _limit(path: Path, joint: str, limit: ET.Element, key: str, default: float) -> float:
    """The ``<limit>`` attribute ``key`` of ``joint``: a number (infinite allowed), or
    ``default`` where it is not given."""
    text = limit.get(key)
    if text is None:
        return default
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if math.isnan(value):
        raise ParamsError(f"{path}: joint {joint!r}: <limit {key}={text[:40]!r}> is not a "
                          "number")
    return value


def _velocity(limit: ET.Element) -> float | None:
    try:
        vel = float(limit.get("velocity", "nan"))
    except ValueError:
        return None
    return vel if math.isfinite(vel) and vel > 0.0 else None


def _read_root(path: Path) -> ET.Element:
    """The parsed file, read up to :data:`MAX_URDF_BYTES` (what is read is counted, not
    what ``stat`` says, so that a device or a growing file cannot get past the cap)."""
    try:
        with open(path, "rb") as f:
            data = f.read(MAX_URDF_BYTES + 1)
    except FileNotFoundError:
        raise ParamsError(f"URDF not found: {path}") from None
    except OSError as exc:
        raise ParamsError(f"cannot read URDF {path}: {' '.join(str(exc).split())}") from None
    if len(data) > MAX_URDF_BYTES:
        raise ParamsError(f"{path}: URDF larger than {MAX_URDF_BYTES // 2**20} MiB "
                          "(MAX_URDF_BYTES), refused")
    try:
        return ET.fromstring(data)
    except ET.ParseError as exc:
        raise ParamsError(f"cannot read URDF {path}: {' '.join(str(exc).split())}") from None


def _depth(joints: list[UrdfJoint], root: str) -> int:
    """Most joints on one path from ``root`` (breadth first: no recursion; links seen
    twice, as in a loop, are not walked again)."""
    children: dict[str, list[str]] = {}
    for j in joints:
        children.setdefault(j.parent, []).append(j.child)
    depth, seen, todo = 0, {root}, deque([(root, 0)])
    while todo:
        link, d = todo.popleft()
        depth = max(depth, d)
        for child in children.get(link, ()):
            if child not in seen:
                seen.add(child)
                todo.append((child, d + 1))
    return depth


def read_urdf_info(path: str | Path) -> UrdfInfo:
    """Joints, links and root link of the URDF at ``path``.

    Raises:
        ParamsError: the file is missing, not XML or not a ``<robot>`` with links; it is
            larger than :data:`MAX_URDF_BYTES`, has more than :data:`MAX_URDF_JOINTS`
            joints or a path from the root of more than :data:`MAX_URDF_DEPTH`; a joint's
            position limit is not a number, or its lower limit is above its upper one.
    """
    path = Path(path)
    root = _read_root(path)
    links = tuple(str(e.get("name")) for e in root.findall("link"))
    if root.tag != "robot" or not links:
        raise ParamsError(f"{path}: not a URDF (expected <robot> with <link> elements)")
    elements = root.findall("joint")
    if len(elements) > MAX_URDF_JOINTS:
        raise ParamsError(f"{path}: {len(elements)} joints, more than {MAX_URDF_JOINTS} "
                          "joints (MAX_URDF_JOINTS), refused")
    joints = []
    for e in elements:
        limit = e.find("limit")
        kind = str(e.get("type"))
        name = str(e.get("name"))
        lo, hi = -math.inf, math.inf
        vel = None
        if limit is not None:
            vel = _velocity(limit)
            if kind != "continuous":
                lo = _limit(path, name, limit, "lower", -math.inf)
                hi = _limit(path, name, limit, "upper", math.inf)
                if lo > hi:
                    raise ParamsError(f"{path}: joint {name!r}: <limit lower=\"{lo:g}\"> is "
                                      f"above upper=\"{hi:g}\"")
        parent, child = e.find("parent"), e.find("child")
        joints.append(UrdfJoint(
            name=name, kind=kind,
            parent="" if parent is None else str(parent.get("link")),
            child="" if child is None else str(child.get("link")),
            lower=lo, upper=hi, velocity=vel,
        ))
    children = {j.child for j in joints}
    roots = [name for name in links if name not in children]
    base = roots[0] if roots else links[0]
    depth = _depth(joints, base)
    if depth > MAX_URDF_DEPTH:
        raise ParamsError(f"{path}: a chain of {depth} joints from {base!r}, deeper than "
                          f"{MAX_URDF_DEPTH} (MAX_URDF_DEPTH), refused")
    return UrdfInfo(joints=tuple(joints), links=links, root=base, depth=depth)
