"""A robot description as a recording's metadata (``robot_description``), and back.

Every recording names the robot it was made with, the embedded one included, so that
replay and the exports draw it from the same description the simulation used.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from mmteleop.exceptions import ParamsError
from mmteleop.robot.description import RobotDescription, parse_description

__all__ = ["description_from_metadata", "description_metadata"]


def description_metadata(desc: RobotDescription) -> dict[str, Any]:
    """The whole description as plain data, for a recording's metadata (``robot_description``)."""
    return {
        "name": desc.name,
        "urdf": str(desc.urdf_path),
        "frame": desc.frame,
        "base": {"kind": desc.base_kind, "a": desc.a, "joints": list(desc.base_joints),
                 "home": list(desc.base_home)},
        "sections": [{"name": s.name, "joints": list(s.joints),
                      "activation": None if s.activation is None
                      else [list(p) for p in s.activation]}
                     for s in desc.all_sections],
        "input_names": list(desc.input_names),
        "joints": list(desc.joints),
        "locked": list(desc.locked),
        "home": {k: v for k, v in desc.home},
        "velocity_limits": list(desc.velocity_limits),
        "weighting": desc.rule,
        "package_dirs": list(desc.package_dirs),
        "source": desc.source,
    }


def description_from_metadata(meta: dict[str, Any]) -> RobotDescription | None:
    """The robot a recording was made with, from its ``robot_description`` metadata.

    None for a recording without one (the embedded robot's, before every recording
    named its robot), or if the recorded URDF is not found on this machine (then the
    caller draws the embedded robot, with a warning).
    """
    rd = meta.get("robot_description")
    if not isinstance(rd, dict) or not isinstance(rd.get("source"), dict):
        return None
    try:
        return parse_description(dict(rd["source"]), f"<recorded {rd.get('name')}>",
                                 Path(str(rd.get("urdf"))),
                                 tuple(str(d) for d in rd.get("package_dirs", [])))
    except (ParamsError, TypeError, ValueError):
        return None
