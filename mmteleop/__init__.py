"""mmteleop: weighted motion and shape control of a redundant mobile manipulator.

The public API, for scripts and notebooks (no private module path needed)::

    from mmteleop import Simulation, open_recorder, paper_scenario, run_scenario

    sim = Simulation()
    with open_recorder("paper.mcap", sim.metadata()) as rec:
        states = run_scenario(paper_scenario(), dt=0.001, sim=sim, on_step=rec.write)

Names are loaded when first used, so ``import mmteleop`` (and any light submodule,
such as :mod:`mmteleop.weighting`) does not load Pinocchio or numba.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from mmteleop._version import __version__

_EXPORTS = {
    # robot and model
    "RobotParams": "mmteleop.robot.params",
    "default_params": "mmteleop.robot.params",
    "MobileManipulator": "mmteleop.model",
    "EEKinematics": "mmteleop.model",
    # weighting (eqs. 9-11) and the controller (eq. 17)
    "WeightParams": "mmteleop.weighting",
    "activations": "mmteleop.weighting",
    "WeightedController": "mmteleop.control.controller",
    "ReferenceController": "mmteleop.control.reference",
    "ControllerSettings": "mmteleop.control.settings",
    "Gains": "mmteleop.control.settings",
    "ControlOutput": "mmteleop.control.settings",
    "JointLimits": "mmteleop.control.limits",
    "VelocityLimits": "mmteleop.control.limits",
    "CONTROLLERS": "mmteleop.control.controllers.registry",
    "make_controller": "mmteleop.control.controllers.registry",
    # eps policies
    "EpsPolicy": "mmteleop.control.policies",
    "ManualEps": "mmteleop.control.policies",
    "ScriptedEps": "mmteleop.control.policies",
    "ReachEps": "mmteleop.control.policies",
    "ManipulabilityEps": "mmteleop.control.policies",
    "make_eps_policy": "mmteleop.control.policies",
    # simulation and scenarios
    "Simulation": "mmteleop.sim.simulation",
    "Command": "mmteleop.sim.simulation",
    "SlipParams": "mmteleop.sim.simulation",
    "Scenario": "mmteleop.sim.scenario",
    "Segment": "mmteleop.sim.scenario",
    "SCENARIOS": "mmteleop.sim.scenario",
    "paper_scenario": "mmteleop.sim.scenario",
    "run_scenario": "mmteleop.sim.scenario",
    # states and recordings
    "StepState": "mmteleop.state",
    "Recorder": "mmteleop.io.recorder",
    "ProcessRecorder": "mmteleop.io.recorder_process",
    "open_recorder": "mmteleop.io.recorder_process",
    "Recording": "mmteleop.io.recording",
    "read_recording": "mmteleop.io.recording",
    "export_csv": "mmteleop.io.export",
    "export_plots": "mmteleop.io.export",
    # any robot (docs/robots.md): descriptions, k sections, model, controller, simulation
    "RobotDescription": "mmteleop.robot.description",
    "load_description": "mmteleop.robot.description",
    "robot_description": "mmteleop.robot.shipped",
    "SectionWeighting": "mmteleop.sections",
    "section_activations": "mmteleop.sections",
    "RobotModel": "mmteleop.model",
    "reach_scenario": "mmteleop.sim.scenario",
    # master devices (velocity mode; docs/devices.md)
    "MasterInput": "mmteleop.runtime.master",
    "MasterSample": "mmteleop.runtime.master",
    "MasterSettings": "mmteleop.runtime.master",
    "MasterIntegrator": "mmteleop.runtime.master",
    # errors
    "MmteleopError": "mmteleop.exceptions",
    "InputError": "mmteleop.exceptions",
    "ParamsError": "mmteleop.exceptions",
    "RecordingError": "mmteleop.exceptions",
}

__all__ = [
    "CONTROLLERS",
    "Command",
    "ControlOutput",
    "ControllerSettings",
    "EEKinematics",
    "EpsPolicy",
    "Gains",
    "InputError",
    "JointLimits",
    "ManipulabilityEps",
    "ManualEps",
    "MasterInput",
    "MasterIntegrator",
    "MasterSample",
    "MasterSettings",
    "MmteleopError",
    "MobileManipulator",
    "ParamsError",
    "ProcessRecorder",
    "ReachEps",
    "Recorder",
    "Recording",
    "RecordingError",
    "ReferenceController",
    "RobotDescription",
    "RobotModel",
    "RobotParams",
    "SCENARIOS",
    "Scenario",
    "ScriptedEps",
    "SectionWeighting",
    "Segment",
    "Simulation",
    "SlipParams",
    "StepState",
    "VelocityLimits",
    "WeightParams",
    "WeightedController",
    "__version__",
    "activations",
    "default_params",
    "export_csv",
    "export_plots",
    "load_description",
    "make_controller",
    "make_eps_policy",
    "open_recorder",
    "paper_scenario",
    "reach_scenario",
    "read_recording",
    "robot_description",
    "run_scenario",
    "section_activations",
]


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'mmteleop' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value  # later look-ups skip this function
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *_EXPORTS})


if TYPE_CHECKING:  # what the type checker sees: the same names, imported eagerly
    from mmteleop.control.controller import WeightedController
    from mmteleop.control.controllers.registry import CONTROLLERS, make_controller
    from mmteleop.control.limits import JointLimits, VelocityLimits
    from mmteleop.control.policies import (
        EpsPolicy,
        ManipulabilityEps,
        ManualEps,
        ReachEps,
        ScriptedEps,
        make_eps_policy,
    )
    from mmteleop.control.reference import ReferenceController
    from mmteleop.control.settings import ControllerSettings, ControlOutput, Gains
    from mmteleop.exceptions import InputError, MmteleopError, ParamsError, RecordingError
    from mmteleop.io.export import export_csv, export_plots
    from mmteleop.io.recorder import Recorder
    from mmteleop.io.recorder_process import ProcessRecorder, open_recorder
    from mmteleop.io.recording import Recording, read_recording
    from mmteleop.model import EEKinematics, MobileManipulator
    from mmteleop.robot.params import RobotParams, default_params
    from mmteleop.sim.scenario import SCENARIOS, Scenario, Segment, paper_scenario, run_scenario
    from mmteleop.sim.simulation import Command, Simulation, SlipParams
    from mmteleop.state import StepState
    from mmteleop.weighting import WeightParams, activations
