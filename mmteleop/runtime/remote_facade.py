"""The reads and requests of :class:`~mmteleop.runtime.remote_loop.RemoteLoop`: the
:class:`~mmteleop.runtime.facade.LoopFacade` of a loop in another process.

Reads come from the status blob the loop's process rewrites after every request and
every few steps; each request is a call of the loop's method of the same name in its
process, answered after its next step (:meth:`RemoteFacade._call`).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from collections.abc import Mapping

    import numpy as np

    from mmteleop.control.controller import Gains
    from mmteleop.runtime.ghosts import GhostStatus
    from mmteleop.runtime.remote_loop import RemoteGhosts
    from mmteleop.runtime.session import RecordingStatus
    from mmteleop.sim.scenario import Scenario
    from mmteleop.sim.simulation import Command


class RemoteFacade:
    """The status reads and the requests of a loop in another process (module doc)."""

    ghosts: RemoteGhosts
    gone: str | None
    segment: Any

    def _status(self) -> dict[str, Any]:  # pragma: no cover - RemoteLoop's
        raise NotImplementedError

    def _call(self, name: str, *args: Any, **kwargs: Any) -> Any:  # pragma: no cover
        raise NotImplementedError

    # ---------------------------------------------------------------- reads of the status

    @property
    def command(self) -> Command:
        """The command the next step will use."""
        return self._status()["command"]

    @property
    def command_revision(self) -> int:
        """Incremented whenever the loop itself changes the command (hold, reset,
        scenario), so a GUI knows when to re-sync its widgets."""
        return int(self._status()["command_revision"])

    @property
    def gains(self) -> Gains:
        """The controller's current gains."""
        return self._status()["gains"]

    @property
    def paused(self) -> bool:
        """True while paused."""
        return bool(self._status()["paused"])

    @property
    def eps_source(self) -> str:
        """The selected source of ``eps``."""
        return str(self._status()["eps_source"])

    @property
    def slip_noise(self) -> float:
        """Intensity of the random-walk slip [m/s per sqrt(s)]."""
        return float(self._status()["slip_noise"])

    @property
    def scenario_active(self) -> bool:
        """True while a scenario drives the robot."""
        return bool(self._status()["scenario_active"])

    def scenario_progress(self) -> tuple[str, float, float] | None:
        """``(name, elapsed, duration)`` [s] of the playing scenario, else None."""
        return self._status()["scenario_progress"]

    @property
    def recording(self) -> bool:
        """True while a recording is in progress."""
        return bool(self._status()["recording"])

    def recording_status(self) -> RecordingStatus | None:
        """Status of the recording in progress, else of the last finished one."""
        return self._status()["recording_status"]

    def ghost_status(self) -> GhostStatus:
        """See :meth:`GhostSet.status <mmteleop.runtime.ghosts.GhostSet.status>`."""
        return self.ghosts.status()

    # ---------------------------------------------------------------- requests

    def set_target(self, p_world: Any, q_world: Any | None = None) -> tuple[np.ndarray, np.ndarray]:
        """See :meth:`Inputs.set_target <mmteleop.runtime.inputs.Inputs.set_target>`."""
        return self._call("set_target", p_world, q_world)

    def set_eps(self, eps: Any) -> float:
        """See :meth:`Inputs.set_eps <mmteleop.runtime.inputs.Inputs.set_eps>`."""
        return self._call("set_eps", eps)

    def set_eps_source(self, name: Any) -> str:
        """See :meth:`Inputs.set_eps_source <mmteleop.runtime.inputs.Inputs.set_eps_source>`."""
        return self._call("set_eps_source", name)

    def set_slip_noise(self, sigma: Any) -> float:
        """See :meth:`Inputs.set_slip_noise <mmteleop.runtime.inputs.Inputs.set_slip_noise>`."""
        return self._call("set_slip_noise", sigma)

    def set_v_y(self, v_y: Any) -> float:
        """See :meth:`Inputs.set_v_y <mmteleop.runtime.inputs.Inputs.set_v_y>`."""
        return self._call("set_v_y", v_y)

    def set_gains(self, kp: Any | None = None, ko: Any | None = None) -> tuple[float, float]:
        """See :meth:`Inputs.set_gains <mmteleop.runtime.inputs.Inputs.set_gains>`."""
        return self._call("set_gains", kp, ko)

    def pause(self) -> None:
        """Stop stepping the simulation."""
        self._call("pause")

    def resume(self) -> None:
        """Continue stepping after :meth:`pause`."""
        self._call("resume")

    def reset(self) -> None:
        """Back to the home configuration at ``t = 0`` (see ``ControlLoop.reset``)."""
        self._call("reset")

    def release_operator(self) -> None:
        """Hold the current pose, velocities zero (the operator left)."""
        self._call("release_operator")

    def play_scenario(self, scenario: Scenario | None = None) -> None:
        """Drive target and ``eps`` from ``scenario`` (default: the paper's)."""
        self._call("play_scenario", scenario)

    def stop_scenario(self) -> None:
        """End playback now; the scenario's current target is held."""
        self._call("stop_scenario")

    def start_recording(self, path: str | Path, metadata: Mapping[str, Any] | None = None) -> Path:
        """Start recording every step to ``path``; the loop's process writes the file (see
        :meth:`LoopFacade.start_recording <mmteleop.runtime.facade.LoopFacade.start_recording>`)."""
        meta = dict(metadata or {})
        meta.setdefault("loop_process", True)
        return self._call("start_recording", Path(path), meta)

    def stop_recording(self) -> RecordingStatus | None:
        """Finalise the recording in progress. Returns its final status (None if none)."""
        if self.segment is None:
            return None
        return self._call("stop_recording")

    def reap_failed_recording(self) -> RecordingStatus | None:
        """Finalise the recording in progress if it failed; returns its status if so (see
        :meth:`LoopFacade.reap_failed_recording
        <mmteleop.runtime.facade.LoopFacade.reap_failed_recording>`)."""
        if self.gone is not None:
            return None
        return self._call("reap_failed_recording")

    def add_ghost(self, name: str) -> None:
        """See :meth:`ControlLoop.add_ghost <mmteleop.runtime.facade.LoopFacade.add_ghost>`."""
        self._call("add_ghost", name)

    def remove_ghost(self, name: str) -> bool:
        """See :meth:`GhostSet.remove <mmteleop.runtime.ghosts.GhostSet.remove>`."""
        return bool(self._call("remove_ghost", name))

    def clear_ghosts(self) -> None:
        """Remove every ghost."""
        self._call("clear_ghosts")
