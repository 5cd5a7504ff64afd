"""Scenario playback in the loop: which scenario drives the robot, and since when."""

from __future__ import annotations

import dataclasses
import logging
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from mmteleop.sim.scenario import Scenario
    from mmteleop.sim.simulation import Command

logger = logging.getLogger(__name__)


class Playback:
    """The scenario being played (at most one) on the simulated clock.

    Written by the control thread only; other threads may read :attr:`scenario` and
    :meth:`progress`.
    """

    def __init__(self) -> None:
        self._scenario: Scenario | None = None
        self._t0 = 0.0

    @property
    def scenario(self) -> Scenario | None:
        """The scenario playing, else None."""
        return self._scenario

    @property
    def active(self) -> bool:
        """True while a scenario plays."""
        return self._scenario is not None

    def start(self, scenario: Scenario, t: float) -> None:
        """Play ``scenario`` from its beginning at simulated time ``t`` [s]."""
        self._scenario = scenario
        self._t0 = float(t)

    def stop(self) -> None:
        """End playback now (idempotent)."""
        self._scenario = None

    def command(self, t: float) -> Command | None:
        """The scenario's command at simulated time ``t`` [s]; None when none plays.

        At the end of the scenario this returns its last command with zero slip, and
        playback ends (control goes back to the operator).
        """
        sc = self._scenario
        if sc is None:
            return None
        elapsed = t - self._t0
        if elapsed < sc.duration:
            return sc.command_at(elapsed)
        self._scenario = None
        logger.info("scenario %r finished; control back to the operator", sc.name)
        return dataclasses.replace(sc.command_at(sc.duration), v_y=0.0)

    def progress(self, t: float) -> tuple[str, float, float] | None:
        """``(name, elapsed [s], duration [s])`` at simulated time ``t``, else None."""
        sc = self._scenario
        if sc is None:
            return None
        return sc.name, max(0.0, t - self._t0), float(sc.duration)
