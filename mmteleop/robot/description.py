"""A robot description (TOML) that turns any URDF into a mobile manipulator.

The format is documented in docs/robots.md. A description names the URDF, the
operating frame, the base kind (eqs. 3-6: ``skid-steer`` with offset ``a``,
``differential`` (``a = 0``), ``holonomic`` (``v_x, v_y, omega``) or ``fixed``), the
sections from the base to the tip (the base is the first section unless it is fixed),
the home configuration, the joints locked at home and the velocity limits per input.

Numpy-free and Pinocchio-free: the URDF's joints are read with the standard library
(:mod:`mmteleop.robot.urdf_joints`), so every error is found here, with one line that
names the file, the key and what was expected. :class:`mmteleop.model.RobotModel` builds the
Pinocchio model from a :class:`RobotDescription`.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mmteleop.exceptions import ParamsError
from mmteleop.robot.sources import resolve_urdf
from mmteleop.robot.urdf_joints import UrdfInfo, read_urdf_info

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

__all__ = [
    "BASE_INPUTS",
    "BASE_KINDS",
    "DEFAULT_BASE_VELOCITY",
    "DEFAULT_JOINT_VELOCITY",
    "RobotDescription",
    "Section",
    "load_description",
    "parse_description",
]

BASE_KINDS = ("skid-steer", "differential", "holonomic", "fixed")
"""The base kinds a description may give."""
BASE_INPUTS: dict[str, tuple[str, ...]] = {
    "skid-steer": ("v_x", "omega"),
    "differential": ("v_x", "omega"),
    "holonomic": ("v_x", "v_y", "omega"),
    "fixed": (),
}
"""The base's inputs per kind (body-frame velocities [m/s, rad/s], eqs. 4-5)."""
DEFAULT_BASE_VELOCITY = {"v_x": 1.0, "v_y": 1.0, "omega": 1.5}
"""The served defaults of the base inputs' velocity limits (``VelocityLimits``)."""
DEFAULT_JOINT_VELOCITY = 2.0
"""A joint's velocity limit when its URDF gives none [rad/s or m/s]."""
_TOP_KEYS = ("name", "urdf", "frame", "weighting", "base", "section", "home", "velocity",
             "locked")
_RULES = ("sequential", "bumps")


@dataclass(frozen=True)
class Section:
    """One section of joints, moved together by ``W(eps)``.

    Attributes:
        name: Display name (``"arm"``).
        joints: Joint names from the base side to the tip side.
        activation: Optional per-section weight function: ``(eps, s)`` points.
    """

    name: str
    joints: tuple[str, ...]
    activation: tuple[tuple[float, float], ...] | None = None


@dataclass(frozen=True)
class RobotDescription:
    """A mobile manipulator made of a URDF and the keys of docs/robots.md.

    Attributes:
        name: The robot's name.
        urdf_path: The URDF file.
        frame: The operating frame (a URDF link).
        base_kind: One of :data:`BASE_KINDS`.
        a: Offset ``a`` of eq. 5 [m] (skid-steer only; 0 otherwise).
        base_joints: The URDF's own planar joints ``(x, y, yaw)``, or ``()``: virtual
            joints are added in front of the URDF's root.
        sections: The joint sections after the base, base side first.
        home: Home value of every movable joint of the URDF, ``(name, value)``.
        base_home: Home pose of the base ``(x, y, yaw)`` [m, m, rad].
        velocity_limits: Velocity limit of every input, in input order.
        locked: The movable joints in no section (held at their home values).
        rule: The default ``W(eps)`` rule for more than two sections.
        package_dirs: Folders that resolve the URDF's ``package://`` paths.
        source: The description as given (plain data, for a recording's metadata).
    """

    name: str
    urdf_path: Path
    frame: str
    base_kind: str
    a: float
    base_joints: tuple[str, ...]
    sections: tuple[Section, ...]
    home: tuple[tuple[str, float], ...]
    base_home: tuple[float, float, float]
    velocity_limits: tuple[float, ...]
    locked: tuple[str, ...]
    rule: str = "sequential"
    package_dirs: tuple[str, ...] = ()
    source: Any = None

    @property
    def base_inputs(self) -> tuple[str, ...]:
        """Names of the base's inputs (:data:`BASE_INPUTS`)."""
        return BASE_INPUTS[self.base_kind]

    @property
    def joints(self) -> tuple[str, ...]:
        """The section joints in input order (after the base inputs)."""
        return tuple(j for s in self.sections for j in s.joints)

    @property
    def input_names(self) -> tuple[str, ...]:
        """Every input in order: the base's, then each section's joints."""
        return self.base_inputs + self.joints

    @property
    def all_sections(self) -> tuple[Section, ...]:
        """The sections ``W(eps)`` weighs: the base (named ``platform``) first, unless fixed."""
        if self.base_kind == "fixed":
            return self.sections
        return (Section("platform", self.base_inputs, None), *self.sections)

    @property
    def section_sizes(self) -> tuple[int, ...]:
        """Number of inputs per section of :attr:`all_sections`."""
        return tuple(len(s.joints) for s in self.all_sections)

    @property
    def home_map(self) -> dict[str, float]:
        """:attr:`home` as a dictionary."""
        return dict(self.home)


# ------------------------------------------------------------------------ parsing


class _Where:
    """Builds the one-line errors: ``FILE: key 'K': expected ...``."""

    def __init__(self, where: str) -> None:
        self.where = where

    def error(self, key: str, expected: str, got: object = None) -> ParamsError:
        tail = "" if got is None else f", got {got!r}"
        return ParamsError(f"{self.where}: key {key!r}: expected {expected}{tail}")


def _number(w: _Where, key: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise w.error(key, "a finite number", value)
    return float(value)


def _names(w: _Where, key: str, value: object) -> tuple[str, ...]:
    if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
        raise w.error(key, "a list of joint names", value)
    return tuple(value)


def _check_joints(w: _Where, key: str, names: tuple[str, ...], info: UrdfInfo) -> None:
    for name in names:
        joint = info.joint(name)
        if joint is None:
            raise w.error(key, f"joints of the URDF {list(info.movable)}", name)
        if joint.kind not in ("revolute", "continuous", "prismatic"):
            raise w.error(key, "a revolute, continuous or prismatic joint",
                          f"{name} ({joint.kind})")


def _activation(w: _Where, key: str, value: object) -> tuple[tuple[float, float], ...]:
    expected = "[[eps, s], ...] rising from eps 0 to 1, s in [0, 1]"
    if not isinstance(value, list) or len(value) < 2:
        raise w.error(key, expected)
    try:
        points = tuple((float(p[0]), float(p[1])) for p in value if len(p) == 2)
    except (TypeError, ValueError):
        raise w.error(key, expected) from None
    eps = [p[0] for p in points]
    if (len(points) != len(value) or eps[0] != 0.0 or eps[-1] != 1.0
            or any(b <= a for a, b in zip(eps, eps[1:]))
            or not all(0.0 <= p[1] <= 1.0 for p in points)):
        raise w.error(key, expected)
    return points


def _sections(w: _Where, raw: object, info: UrdfInfo) -> tuple[Section, ...]:
    if not isinstance(raw, list) or not raw or not all(isinstance(s, dict) for s in raw):
        raise w.error("section", "one or more [[section]] tables")
    out = []
    for i, s in enumerate(raw):
        unknown = set(s) - {"name", "joints", "activation"}
        if unknown:
            raise w.error(f"section[{i}]", "keys name, joints, activation", sorted(unknown))
        joints = _names(w, f"section[{i}].joints", s.get("joints"))
        if not joints:
            raise w.error(f"section[{i}].joints", "at least one joint")
        _check_joints(w, f"section[{i}].joints", joints, info)
        name = s.get("name", f"section {i + 1}")
        if not isinstance(name, str):
            raise w.error(f"section[{i}].name", "a string", name)
        act = s.get("activation")
        table = None if act is None else _activation(w, f"section[{i}].activation", act)
        out.append(Section(name, joints, table))
    flat = [j for s in out for j in s.joints]
    dupes = sorted({j for j in flat if flat.count(j) > 1})
    if dupes:
        raise w.error("section", "each joint in one section only", dupes)
    return tuple(out)


def _base(w: _Where, raw: object, info: UrdfInfo) -> tuple[str, float, tuple[str, ...], Any]:
    if not isinstance(raw, dict):
        raise w.error("base", "a [base] table with kind = one of " + ", ".join(BASE_KINDS))
    unknown = set(raw) - {"kind", "a", "joints", "velocity", "home"}
    if unknown:
        raise w.error("base", "keys kind, a, joints, velocity, home", sorted(unknown))
    kind = raw.get("kind")
    if kind not in BASE_KINDS:
        raise w.error("base.kind", "one of " + ", ".join(BASE_KINDS), kind)
    a = _number(w, "base.a", raw.get("a", 0.0))
    if a != 0.0 and kind != "skid-steer":
        raise w.error("base.a", "0 (only a skid-steer base has an offset a)", a)
    joints = _names(w, "base.joints", raw.get("joints", []))
    if joints:
        if len(joints) != 3 or kind == "fixed":
            raise w.error("base.joints", "the URDF's 3 planar joints [x, y, yaw] (not fixed)",
                          list(joints))
        _check_joints(w, "base.joints", joints, info)
    return str(kind), a, joints, raw


def _velocities(w: _Where, raw: dict[str, Any], base_raw: dict[str, Any], kind: str,
                joints: tuple[str, ...], info: UrdfInfo) -> tuple[float, ...]:
    names = BASE_INPUTS[kind]
    base_v = base_raw.get("velocity", [DEFAULT_BASE_VELOCITY[n] for n in names])
    if not isinstance(base_v, list) or len(base_v) != len(names):
        raise w.error("base.velocity", f"{len(names)} limits for {list(names)}", base_v)
    out = [_number(w, "base.velocity", v) for v in base_v]
    if not isinstance(raw, dict):
        raise w.error("velocity", "a [velocity] table of joint = limit", raw)
    unknown = sorted(set(raw) - set(joints))
    if unknown:
        raise w.error("velocity", f"section joints {list(joints)}", unknown)
    for name in joints:
        urdf_v = info.joint(name).velocity  # type: ignore[union-attr]
        out.append(_number(w, f"velocity.{name}",
                           raw.get(name, urdf_v if urdf_v is not None else DEFAULT_JOINT_VELOCITY)))
    if not all(v > 0.0 for v in out):
        raise w.error("velocity", "limits > 0", out)
    return tuple(out)


def _home(w: _Where, raw: object, info: UrdfInfo) -> tuple[tuple[str, float], ...]:
    if not isinstance(raw, dict):
        raise w.error("home", "a [home] table of joint = value", raw)
    movable = info.movable
    unknown = sorted(set(raw) - set(movable))
    if unknown:
        raise w.error("home", f"joints of the URDF {list(movable)}", unknown)
    out = []
    for name in movable:
        j = info.joint(name)
        assert j is not None
        default = min(max(0.0, j.lower), j.upper)
        value = _number(w, f"home.{name}", raw.get(name, default))
        if not j.lower <= value <= j.upper:
            raise w.error(f"home.{name}", f"a value in [{j.lower:g}, {j.upper:g}]", value)
        out.append((name, value))
    return tuple(out)


def parse_description(
    data: dict[str, Any], where: str, urdf_path: Path, package_dirs: tuple[str, ...] = ()
) -> RobotDescription:
    """A :class:`RobotDescription` from parsed TOML and its resolved URDF.

    Args:
        data: The TOML's contents (``urdf`` already resolved to ``urdf_path``).
        where: The file name for error messages.
        urdf_path: The URDF file.
        package_dirs: Folders resolving ``package://`` paths.

    Raises:
        ParamsError: a key is missing, unknown or invalid (one line naming file and key).
    """
    w = _Where(where)
    unknown = sorted(set(data) - set(_TOP_KEYS))
    if unknown:
        raise w.error("(top level)", "keys " + ", ".join(_TOP_KEYS), unknown)
    info = read_urdf_info(urdf_path)
    frame = data.get("frame")
    if not isinstance(frame, str) or frame not in info.links:
        raise w.error("frame", f"a link of the URDF (e.g. {list(info.links[-3:])})", frame)
    kind, a, base_joints, base_raw = _base(w, data.get("base"), info)
    sections = _sections(w, data.get("section"), info)
    if kind == "fixed" and len(sections) < 2:
        raise w.error("section", "at least 2 sections on a fixed base (W(eps) weighs >= 2)")
    joints = tuple(j for s in sections for j in s.joints)
    if set(joints) & set(base_joints):
        both = sorted(set(joints) & set(base_joints))
        raise w.error("section", "no base joint in a section", both)
    locked_raw = _names(w, "locked", data.get("locked", []))
    _check_joints(w, "locked", locked_raw, info)
    if set(locked_raw) & set(joints):
        raise w.error("locked", "joints in no section", sorted(set(locked_raw) & set(joints)))
    locked = tuple(j for j in info.movable if j not in joints and j not in base_joints)
    rule = data.get("weighting", "sequential")
    if rule not in _RULES:
        raise w.error("weighting", "one of " + ", ".join(_RULES), rule)
    home_pose = base_raw.get("home", [0.0, 0.0, 0.0])
    if not isinstance(home_pose, list) or len(home_pose) != 3:
        raise w.error("base.home", "[x, y, yaw]", home_pose)
    name = data.get("name", Path(where).stem)
    if not isinstance(name, str) or not name:
        raise w.error("name", "a non-empty string", name)
    return RobotDescription(
        name=name, urdf_path=urdf_path, frame=frame, base_kind=kind, a=a,
        base_joints=base_joints, sections=sections,
        home=_home(w, data.get("home", {}), info),
        base_home=tuple(_number(w, "base.home", v) for v in home_pose),  # type: ignore[arg-type]
        velocity_limits=_velocities(w, data.get("velocity", {}), base_raw, kind, joints, info),
        locked=locked, rule=str(rule), package_dirs=package_dirs, source=data,
    )


def read_toml(path: Path) -> dict[str, Any]:
    """The TOML file at ``path``.

    Raises:
        ParamsError: missing, unreadable or not TOML (one line).
    """
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ParamsError(f"robot description not found: {path}") from None
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ParamsError(f"cannot read robot description {path}: "
                          f"{' '.join(str(exc).split())}") from None


def load_description(path: str | Path) -> RobotDescription:
    """Load the description at ``path`` (``urdf`` a path relative to the file).

    ``urdf = "example-robot-data:tiago_description/robots/tiago.urdf"`` names a URDF of
    the ``example-robot-data`` package (:func:`mmteleop.robot.sources.example_robot_data_dir`).

    Raises:
        ParamsError: as :func:`parse_description`, or the URDF cannot be found.
    """
    path = Path(path)
    data = read_toml(path)
    urdf, dirs = resolve_urdf(data.get("urdf"), path)
    return parse_description(data, str(path), urdf, dirs)
