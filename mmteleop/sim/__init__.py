"""The simulated robot stepped by the controller (eqs. 3-6), and scripted scenarios."""

from __future__ import annotations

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
    Command,
    Simulation,
    SlipModel,
    SlipParams,
    home_configuration,
)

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
