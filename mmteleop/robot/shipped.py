"""The robots shipped with mmteleop and where their URDFs come from.

* ``embedded``: the paper's Table 1 robot (``assets/mm_robot.urdf``), the default; no
  extra files, no network.
* ``tiago``, ``pr2``: descriptions in ``assets/robots/``, URDFs (and meshes) from the
  ``example-robot-data`` package, the optional extra ``pip install -e ".[robots]"``.

:func:`robot_description` takes a shipped name or a path to a description (TOML).
"""

from __future__ import annotations

from pathlib import Path

from mmteleop.exceptions import ParamsError
from mmteleop.robot.description import (
    RobotDescription,
    load_description,
    parse_description,
)
from mmteleop.robot.params import DEFAULT_URDF_PATH, assets_dir, default_params
from mmteleop.robot.sources import (
    ERD_PREFIX,
    ROBOTS_EXTRA_HINT,
    example_robot_data_dir,
    resolve_urdf,
)

__all__ = [
    "EMBEDDED_HOME_ARM",
    "ERD_PREFIX",
    "ROBOTS_EXTRA_HINT",
    "SHIPPED_ROBOTS",
    "embedded_description",
    "example_robot_data_dir",
    "resolve_urdf",
    "robot_description",
]

SHIPPED_ROBOTS = ("embedded", "tiago", "pr2")
"""The names :func:`robot_description` knows."""
EMBEDDED_HOME_ARM = (1.84, 0.7, -0.35, 0.45, -1.55, 0.25, 0.75, -0.15)
"""The embedded robot's home arm configuration [rad] (``sim.simulation.HOME_ARM``)."""


def embedded_description() -> RobotDescription:
    """The paper's Table 1 robot as a description (skid-steer platform + 8-joint arm)."""
    arm = [f"joint_{k}" for k in range(1, 9)]
    data = {
        "name": "embedded",
        "urdf": str(DEFAULT_URDF_PATH),
        "frame": "ee",
        "base": {"kind": "skid-steer", "a": default_params().a,
                 "joints": ["base_x", "base_y", "base_yaw"]},
        "section": [{"name": "arm", "joints": arm}],
        "home": dict(zip(arm, EMBEDDED_HOME_ARM)),
    }
    return parse_description(data, "<embedded robot>", DEFAULT_URDF_PATH,
                             (str(DEFAULT_URDF_PATH.parent),))


def robot_description(robot: str | Path | None) -> RobotDescription:
    """A shipped robot by name, or the description at a path (``*.toml``).

    Args:
        robot: ``None`` or ``"embedded"`` (the default robot), ``"tiago"``, ``"pr2"``, or a
            path to a description.

    Raises:
        ParamsError: an unknown name, a missing file, an invalid description, or the
            robots extra is missing.
    """
    if robot is None or robot == "embedded":
        return embedded_description()
    text = str(robot)
    if text in SHIPPED_ROBOTS:
        return load_description(assets_dir() / "robots" / f"{text}.toml")
    if text.endswith(".toml") or Path(text).exists():
        return load_description(Path(text))
    raise ParamsError(f"unknown robot {text!r}: expected one of {list(SHIPPED_ROBOTS)} or a "
                      "path to a description (.toml)")
