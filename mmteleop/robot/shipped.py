"""The robots shipped with mmteleop and where their URDFs come from.

* ``embedded``: the paper's Table 1 robot (``assets/robots/embedded.toml`` and
  ``assets/mm_robot.urdf``), the default; no extra files, no network.
* ``tiago``, ``pr2``: descriptions in ``assets/robots/``, URDFs (and meshes) from the
  ``example-robot-data`` package, the optional extra ``pip install -e ".[robots]"``.

:func:`robot_description` takes a shipped name or a path to a description (TOML).
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from mmteleop.exceptions import ParamsError
from mmteleop.robot.description import (
    RobotDescription,
    load_description,
    parse_description,
    read_toml,
)
from mmteleop.robot.params import RobotParams, assets_dir
from mmteleop.robot.sources import (
    ERD_PREFIX,
    ROBOTS_EXTRA_HINT,
    example_robot_data_dir,
    resolve_urdf,
)

__all__ = [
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


def embedded_description(
    urdf_path: str | Path | None = None, params: RobotParams | None = None
) -> RobotDescription:
    """The paper's Table 1 robot: ``assets/robots/embedded.toml`` (skid-steer + 8-joint arm).

    Loaded like every other description. Args override what a regenerated robot
    changes (``mmteleop urdf --params``): ``urdf_path`` the URDF, ``params`` the offset
    ``a`` of eq. 5.
    """
    path = assets_dir() / "robots" / "embedded.toml"
    if urdf_path is None:
        desc = load_description(path)
    else:  # the same keys, checked against the other URDF
        urdf = Path(urdf_path).resolve()
        desc = parse_description(read_toml(path), str(path), urdf, (str(urdf.parent),))
    if params is not None:
        desc = replace(desc, a=params.a)
    return desc


def robot_description(robot: str | Path | None) -> RobotDescription:
    """A shipped robot by name, or the description at a path (``*.toml``).

    Args:
        robot: ``None`` or ``"embedded"`` (the default robot), ``"tiago"``, ``"pr2"``, or a
            path to a description.

    Raises:
        ParamsError: an unknown name, a missing file, an invalid description, or the
            robots extra is missing.
    """
    text = "embedded" if robot is None else str(robot)
    if text in SHIPPED_ROBOTS:
        return load_description(assets_dir() / "robots" / f"{text}.toml")
    if text.endswith(".toml") or Path(text).exists():
        return load_description(Path(text))
    raise ParamsError(f"unknown robot {text!r}: expected one of {list(SHIPPED_ROBOTS)} or a "
                      "path to a description (.toml)")
