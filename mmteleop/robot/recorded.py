"""A robot description as a recording's metadata (``robot_description``), and back.

Every recording names the robot it was made with, the embedded one included, so that
replay and the exports draw it from the same description the simulation used.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from mmteleop.exceptions import ParamsError
from mmteleop.robot.description import RobotDescription, parse_description
from mmteleop.robot.sources import resolve_urdf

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


def description_from_metadata(meta: Mapping[str, Any]) -> RobotDescription | None:
    """The robot a recording was made with, from its ``robot_description`` metadata.

    The URDF is looked for where it was recorded; if it is not there (a recording from
    another machine), the description's own ``urdf`` value is resolved on this one
    (``example-robot-data:…``), so a missing robots extra gives its usual line.

    Returns:
        The description; None for a recording without one (the embedded robot's,
        before every recording named its robot).

    Raises:
        ParamsError: the URDF is neither where it was recorded nor resolvable here, or
            the description no longer parses (one line).
    """
    rd = meta.get("robot_description")
    if not isinstance(rd, dict) or not isinstance(rd.get("source"), dict):
        return None
    source = dict(rd["source"])
    name = str(rd.get("name"))
    where = f"<recorded robot {name}>"
    recorded = Path(str(rd.get("urdf")))
    if recorded.is_file():
        urdf, dirs = recorded, tuple(str(d) for d in rd.get("package_dirs", []))
    else:
        try:
            urdf, dirs = resolve_urdf(source.get("urdf"), Path(where))
        except ParamsError as exc:
            raise ParamsError(f"the recorded robot {name} cannot be drawn here: {exc}") from None
    try:
        return parse_description(source, where, urdf, dirs)
    except (TypeError, ValueError) as exc:  # ParamsError is a ValueError
        raise ParamsError(f"the recorded robot {name} cannot be drawn: {exc}") from None
