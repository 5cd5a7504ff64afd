"""Where a description's URDF comes from: a path, or the example-robot-data package."""

from __future__ import annotations

import importlib.metadata
from pathlib import Path

from mmteleop.exceptions import ParamsError

__all__ = ["ERD_PREFIX", "ROBOTS_EXTRA_HINT", "example_robot_data_dir", "resolve_urdf"]

ERD_PREFIX = "example-robot-data:"
"""A description's ``urdf`` value with this prefix names a file of example-robot-data."""
ROBOTS_EXTRA_HINT = 'pip install -e ".[robots]"'
"""How to install the robot-model package."""


def example_robot_data_dir() -> Path:
    """The ``robots`` folder of the installed example-robot-data package.

    Raises:
        ParamsError: the package is not installed (one line with the pip command).
    """
    try:
        dist = importlib.metadata.distribution("example-robot-data")
    except importlib.metadata.PackageNotFoundError:
        raise ParamsError(
            f"this robot needs the example-robot-data package: {ROBOTS_EXTRA_HINT}"
        ) from None
    folder = Path(str(dist.locate_file("cmeel.prefix/share/example-robot-data/robots")))
    if not folder.is_dir():
        raise ParamsError(f"example-robot-data has no robots folder at {folder}; reinstall it: "
                          f"{ROBOTS_EXTRA_HINT}")
    return folder


def resolve_urdf(value: object, description: Path) -> tuple[Path, tuple[str, ...]]:
    """The URDF a description's ``urdf`` key names, and the folders of its packages.

    Args:
        value: The ``urdf`` value: a path (relative to the description's folder) or
            ``example-robot-data:<path under robots/>``.
        description: The description's file (for relative paths and errors).

    Raises:
        ParamsError: not a string, or the file does not exist.
    """
    if not isinstance(value, str) or not value:
        raise ParamsError(f"{description}: key 'urdf': expected a URDF path or "
                          f"'{ERD_PREFIX}<path>', got {value!r}")
    if value.startswith(ERD_PREFIX):
        robots = example_robot_data_dir()
        path = robots / value[len(ERD_PREFIX):]
        dirs: tuple[str, ...] = (str(robots.parent.parent), str(robots))
    else:
        path = Path(value)
        if not path.is_absolute():
            path = (description.parent / path).resolve()
        dirs = (str(path.parent),)
    if not path.is_file():
        raise ParamsError(
            f"{description}: key 'urdf': expected an existing file, got {str(path)!r}"
        )
    return path, dirs
