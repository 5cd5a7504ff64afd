"""Compatibility shim: the live app is :mod:`app.teleop`, its scene :mod:`app.scene`."""

from __future__ import annotations

from typing import Any

from mmteleop.runtime import is_loopback_host

from . import teleop as _teleop
from .scene import PIN_ARM_MARKERS, POSE_TOLERANCE, RobotScene, UrdfPoser, load_urdf
from .teleop import TeleopApp, default_loop

__all__ = [
    "PIN_ARM_MARKERS",
    "POSE_TOLERANCE",
    "RobotScene",
    "TeleopApp",
    "UrdfPoser",
    "default_loop",
    "is_loopback_host",
    "load_urdf",
    "serve",
]


def serve(*args: Any, **kwargs: Any) -> None:
    """:func:`app.teleop.serve`, with this module's ``is_loopback_host`` (a test replaces
    it here to serve as on a network interface)."""
    _teleop.is_loopback_host = is_loopback_host
    _teleop.serve(*args, **kwargs)
