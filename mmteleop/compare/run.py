"""Run several controllers on the same scenario, each recorded: ``mmteleop compare``.

Every controller (:data:`~mmteleop.control.controllers.CONTROLLERS`) gets its own
:class:`~mmteleop.sim.simulation.Simulation` of the same robot from the same initial
configuration and the same timeline of targets and ``eps``
(:func:`~mmteleop.sim.scenario.run_scenario`); each run is recorded to
``DIR/<name>.mcap`` (the usual schema; the controller's name and description in the
metadata under ``"controller"``) and measured per ``eps`` segment
(:mod:`mmteleop.compare.metrics`).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mmteleop.compare.metrics import SegmentMetrics, segment_metrics
from mmteleop.control.controllers import CONTROLLERS, make_controller
from mmteleop.control.reference import ReferenceController
from mmteleop.exceptions import RecordingError
from mmteleop.io import open_recorder
from mmteleop.model import RobotModel
from mmteleop.robot.description import RobotDescription
from mmteleop.sim.scenario import Scenario, run_scenario, scenario_settings
from mmteleop.sim.simulation import Simulation
from mmteleop.state import StepState

__all__ = ["ControllerRun", "controller_metadata", "run_compare"]

PROGRESS_EVERY = 5.0
"""Simulated seconds between two progress lines of one run."""


@dataclass(frozen=True)
class ControllerRun:
    """One controller's run of the scenario.

    Attributes:
        name: The controller's short name.
        states: One state per control step.
        rows: Its rows of the compare table, one per ``eps`` segment.
        recording: The MCAP file written, or None.
        wall_seconds: How long the run took [s].
    """

    name: str
    states: list[StepState]
    rows: list[SegmentMetrics]
    recording: Path | None
    wall_seconds: float


def controller_metadata(name: str) -> dict[str, str]:
    """The ``"controller"`` metadata of a recording made with controller ``name``."""
    return {"name": name, "description": CONTROLLERS[name].description}


def _one_run(name: str, controller: ReferenceController, model: RobotModel,
             scenario: Scenario, dt: float, out: Path | None,
             say: Callable[[str], None]) -> ControllerRun:
    sim = Simulation(model, controller)
    with scenario_settings(sim, scenario):
        meta = sim.metadata()
    meta["scenario"] = {"name": scenario.name, "description": scenario.description,
                        "dt": dt, "duration": scenario.duration}
    meta["controller"] = controller_metadata(name)
    path = None if out is None else out / f"{name}.mcap"
    next_report = [PROGRESS_EVERY]
    start = time.perf_counter()
    rec = None if path is None else open_recorder(path, meta)

    def on_step(state: StepState) -> None:
        if rec is not None:
            rec.write(state)
        if state.t + dt >= next_report[0] - 1e-9:
            next_report[0] += PROGRESS_EVERY
            say(f"  {name:<11} t = {state.t + dt:5.1f} s  |e_p| = "
                f"{np.linalg.norm(state.e_p):.4f} m  |e_v| = {np.linalg.norm(state.e_o):.4f}")

    try:
        states = run_scenario(scenario, dt=dt, sim=sim, on_step=on_step)
    finally:
        if rec is not None:
            rec.close()
    if rec is not None and rec.error:
        raise RecordingError(f"recording {path} failed: {rec.error}")
    wall = time.perf_counter() - start
    return ControllerRun(name, states, segment_metrics(name, states, scenario, dt), path, wall)


def run_compare(
    scenario: Scenario,
    names: Sequence[str],
    out: Path | None = None,
    dt: float = 0.001,
    say: Callable[[str], None] = lambda line: None,
    robot: RobotDescription | None = None,
) -> list[ControllerRun]:
    """Run each controller of ``names`` on ``scenario``, recording to ``out/<name>.mcap``.

    Every controller is built first, so a missing extra fails before any file is
    written.

    Args:
        scenario: The timeline every controller follows.
        names: Controller names (:data:`~mmteleop.control.controllers.CONTROLLERS`).
        out: Folder of the recordings (must exist); None: no recording.
        dt: Control period [s].
        say: Called with each progress line.
        robot: The robot (default: the embedded one).

    Raises:
        UsageError: an unknown controller.
        ExtraMissingError: a controller's extra is not installed.
        RecordingError: a recording cannot be written.
    """
    model = RobotModel(robot)
    controllers = [(name, make_controller(name, model)) for name in names]
    runs = []
    for name, controller in controllers:
        say(f"{name}: {CONTROLLERS[name].description}")
        run = _one_run(name, controller, model, scenario, dt, out, say)
        say(f"  {name:<11} done in {run.wall_seconds:.1f} s"
            + ("" if run.recording is None else f" -> {run.recording}"))
        runs.append(run)
    return runs
