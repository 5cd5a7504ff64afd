"""A described robot's URDF loaded with its meshes, for drawing it (page, HTML, video).

``package://<pkg>/<path>`` names are resolved under the description's package folders
(for TIAGo and PR2: the example-robot-data package), other names relative to the
URDF's folder. A mesh file that is not there is left out: the rest of the robot is
drawn and one line is logged for the whole URDF (yourdfpy's own line per file is
silenced), never a traceback.
"""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Iterator
from pathlib import Path

import yourdfpy

from mmteleop.exceptions import ParamsError, one_line
from mmteleop.robot.description import RobotDescription

__all__ = ["load_robot_urdf", "mesh_resolver"]

logger = logging.getLogger(__name__)


def mesh_resolver(description: RobotDescription):  # noqa: ANN201 - yourdfpy's handler type
    """The ``filename_handler`` of yourdfpy for ``description``'s mesh names."""
    dirs = [Path(d) for d in description.package_dirs] or [description.urdf_path.parent]
    here = str(description.urdf_path.parent)

    def handler(fname: str) -> str:
        if fname.startswith("package://"):  # package://<pkg>/<path>: under a package folder
            rest = fname[len("package://"):]
            tail = rest.split("/", 1)[-1]
            for d in dirs:
                for candidate in (d / rest, d / tail):
                    if candidate.is_file():
                        return str(candidate)
        return str(yourdfpy.filename_handler_magic(fname, dir=here))

    return handler


@contextlib.contextmanager
def _quiet_yourdfpy() -> Iterator[None]:
    """yourdfpy logs one warning per missing mesh file: counted here instead."""
    log = logging.getLogger("yourdfpy")
    level = log.level
    log.setLevel(logging.ERROR)
    try:
        yield
    finally:
        log.setLevel(level)


def load_robot_urdf(description: RobotDescription) -> yourdfpy.URDF:
    """``description``'s URDF with its scene graph and the meshes that exist.

    Raises:
        ParamsError: the URDF or one of its meshes cannot be read (one line).
    """
    handler = mesh_resolver(description)
    missing: list[str] = []

    def counting(fname: str) -> str:
        path = handler(fname)
        if not Path(path).is_file():
            missing.append(fname)
        return path

    try:
        with _quiet_yourdfpy():
            urdf = yourdfpy.URDF.load(str(description.urdf_path), build_scene_graph=True,
                                      load_meshes=True, filename_handler=counting)
    except Exception as exc:  # a broken mesh or URDF: trimesh and lxml raise many kinds
        raise ParamsError(f"{description.urdf_path}: cannot load the robot's meshes: "
                          f"{one_line(exc)}") from None
    if missing:
        unique = sorted(set(missing))
        logger.warning("%s: %d mesh file(s) not found, drawing the rest (first: %s)",
                       description.name, len(unique), unique[0])
    return urdf
