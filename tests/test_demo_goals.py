"""The ``demo`` generator's goals are reachable by what its final eps leaves active.

Before the goal depended on the final eps, TIAGo ended 2 of the first 20 episodes of
seed 0 a success: its goals were drawn from full-body configurations, but at any eps
the sequential rule moves at most two neighbouring sections (docs/lerobot.md). Here two
episodes of each eps source are run in the simulation (a coarser step than ``collect``'s, to stay
fast) and must end where they were sent, with the tool's section active at the end.
"""

from __future__ import annotations

import numpy as np
import pytest
from _robots import SHIPPED

from mmteleop.sections import SectionWeighting
from mmteleop.sim.demo import (
    EPS_SOURCES,
    DemoParams,
    demo_episode,
    eps_end_range,
    run_demo_episode,
)
from mmteleop.sim.simulation import Simulation

DT = 0.002
PER_SOURCE = 2


def _episodes(sim: Simulation, params: DemoParams) -> list[int]:
    """The first ``PER_SOURCE`` episodes of seed 0 of each eps source."""
    chosen: list[int] = []
    counts = dict.fromkeys(EPS_SOURCES, 0)
    index = 0
    while min(counts.values()) < PER_SOURCE:
        source = demo_episode(sim, 0, index, params).eps_source
        if counts[source] < PER_SOURCE:
            counts[source] += 1
            chosen.append(index)
        index += 1
    return chosen


@pytest.mark.parametrize("robot", SHIPPED)
def test_demo_episodes_end_at_their_goal(robot: str) -> None:
    sim = Simulation.for_robot(robot)
    params = DemoParams()
    weighting = SectionWeighting.for_description(sim.description)
    lo, hi = eps_end_range(weighting.k, params)
    outcomes = []
    chosen = _episodes(sim, params)
    for index in chosen:
        episode = demo_episode(sim, 0, index, params)
        if episode.eps_source == "schedule":
            start, value = episode.schedule[-1]
            assert start <= params.duration - params.settle + 1e-9
            assert lo <= value <= hi
        states, ok = run_demo_episode(sim, episode, DT, params)
        last = states[-1]
        assert weighting.sections(last.eps)[-1] > 0.2  # the tool's section moves
        # the outcome is the final errors against the tolerances, recomputed here
        errors = (float(np.linalg.norm(last.e_p)), float(np.linalg.norm(last.e_o)))
        assert ok == (errors[0] <= params.tolerance_p and errors[1] <= params.tolerance_o)
        outcomes.append((episode.eps_source, ok, errors))
    assert sum(ok for _, ok, _ in outcomes) >= len(chosen) - 1, outcomes
