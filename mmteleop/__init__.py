"""mmteleop: weighted motion and shape control of a redundant mobile manipulator."""

from __future__ import annotations

from mmteleop._version import __version__
from mmteleop.robot.params import RobotParams, default_params
from mmteleop.state import StepState

__all__ = ["RobotParams", "StepState", "__version__", "default_params"]
