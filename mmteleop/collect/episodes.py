"""Episodes into a collection: recorded under a temporary name, then added.

A generated episode is run first (its outcome is known at the end), then written with
its :class:`~mmteleop.io.dataset.EpisodeInfo` to ``episodes/.episode-N.mcap.part`` and
added (renamed, appended to the dataset): a process killed at any point leaves the
earlier episodes as they were (docs/lerobot.md).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from mmteleop.io.dataset import Collection, EpisodeEntry, EpisodeInfo
from mmteleop.sim.demo import DemoParams, demo_episode, run_demo_episode
from mmteleop.sim.simulation import Simulation
from mmteleop.state import StepState

DEMO_TASK = "move the tool to the target pose"
"""The default task text of generated episodes."""


def record_episode(collection: Collection, states: Sequence[StepState], info: EpisodeInfo,
                   metadata: dict[str, Any], dt: float) -> EpisodeEntry:
    """Write ``states`` as episode ``info.index`` of ``collection`` and add it
    (:meth:`Collection.record <mmteleop.io.dataset.Collection.record>`)."""
    return collection.record(states, info, metadata, dt)


@dataclass(frozen=True)
class DemoRun:
    """One generated episode of :func:`collect_demo`.

    Attributes:
        entry: The collection's entry.
        e_p: Final position error [m].
        e_o: Final orientation error ``|e_v|``.
        wall: Wall time it took [s].
    """

    entry: EpisodeEntry
    e_p: float
    e_o: float
    wall: float


def collect_demo(collection: Collection, sim: Simulation, n: int, *, seed: int = 0,
                 task: str = DEMO_TASK, dt: float = 0.001, params: DemoParams | None = None,
                 say: Callable[[DemoRun], None] | None = None) -> list[DemoRun]:
    """``n`` generated episodes (:mod:`mmteleop.sim.demo`) added to ``collection``,
    numbered on from its last one (episode ``i`` draws from ``(seed, i)``)."""
    params = params or DemoParams()
    runs: list[DemoRun] = []
    for _ in range(n):
        start = time.perf_counter()
        index = collection.next_index()
        episode = demo_episode(sim, seed, index, params)
        states, ok = run_demo_episode(sim, episode, dt, params)
        meta = sim.metadata()
        meta["scenario"] = {"name": "demo", "description": f"demo: {task}", "dt": dt,
                            "duration": params.duration}
        info = EpisodeInfo(index=index, task=task, outcome="success" if ok else "failed",
                           robot=sim.description.name,
                           controller=type(sim.controller).__name__,
                           input_device="scripted", details=episode.describe())
        entry = record_episode(collection, states, info, meta, dt)
        run = DemoRun(entry, float(np.linalg.norm(states[-1].e_p)),
                      float(np.linalg.norm(states[-1].e_o)), time.perf_counter() - start)
        runs.append(run)
        if say is not None:
            say(run)
    return runs
