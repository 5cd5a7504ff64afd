"""The simulated robot stepped by the controller (eqs. 3-6), and scripted scenarios."""

from __future__ import annotations

from typing import TYPE_CHECKING

from mmteleop._lazy import lazy_exports

if TYPE_CHECKING:
    from mmteleop.sim.command import Command
    from mmteleop.sim.scenario import (
        SCENARIOS,
        Scenario,
        Segment,
        paper_scenario,
        reach_scenario,
        run_scenario,
        scenario_settings,
    )
    from mmteleop.sim.simulation import (
        Simulation,
        SlipModel,
        SlipParams,
        home_configuration,
    )

_EXPORTS = {
    "SCENARIOS": "mmteleop.sim.scenario",
    "Scenario": "mmteleop.sim.scenario",
    "Segment": "mmteleop.sim.scenario",
    "paper_scenario": "mmteleop.sim.scenario",
    "reach_scenario": "mmteleop.sim.scenario",
    "run_scenario": "mmteleop.sim.scenario",
    "scenario_settings": "mmteleop.sim.scenario",
    "Command": "mmteleop.sim.command",
    "Simulation": "mmteleop.sim.simulation",
    "SlipModel": "mmteleop.sim.simulation",
    "SlipParams": "mmteleop.sim.simulation",
    "home_configuration": "mmteleop.sim.simulation",
}

__all__ = [
    "SCENARIOS",
    "Command",
    "Scenario",
    "Segment",
    "Simulation",
    "SlipModel",
    "SlipParams",
    "home_configuration",
    "paper_scenario",
    "reach_scenario",
    "run_scenario",
    "scenario_settings",
]

__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
