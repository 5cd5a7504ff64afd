"""The operator- and recording-facing methods of the control loop.

:class:`~mmteleop.runtime.loop.ControlLoop` keeps its thread, its clock and the step;
what the GUI calls on it (``loop.set_eps(...)``, ``loop.start_recording(...)``, ...) is
this class's, each forwarding to one of the loop's collaborators: :attr:`inputs`
(:class:`~mmteleop.runtime.inputs.Inputs`) or :attr:`session`
(:class:`~mmteleop.runtime.session.RecordingSession`).
"""

from __future__ import annotations

import functools
import time
from concurrent.futures import Future
from pathlib import Path
from typing import TYPE_CHECKING, Any

from mmteleop.exceptions import UsageError

if TYPE_CHECKING:
    from collections.abc import Mapping

    import numpy as np

    from mmteleop.control.controller import Gains
    from mmteleop.io.recorded_robot import RecordedRobot
    from mmteleop.runtime.ghosts import Ghost, GhostSet, GhostStatus
    from mmteleop.runtime.inputs import Inputs
    from mmteleop.runtime.session import RecordingSession, RecordingStatus
    from mmteleop.sim.scenario import Scenario
    from mmteleop.sim.simulation import Command, Simulation
    from mmteleop.state import StepState


REQUESTS = frozenset({
    "set_target", "set_eps", "set_eps_source", "set_slip_noise", "set_v_y", "set_gains",
    "pause", "resume", "reset", "release_operator", "play_scenario", "stop_scenario",
    "start_recording", "stop_recording", "reap_failed_recording", "note_master_raw", "stats",
    "add_ghost", "remove_ghost", "clear_ghosts",
})
"""The loop methods the page may :meth:`~LoopFacade.submit` (and a request of the
loop's process may call; anything else is answered by an error)."""


class LoopFacade:
    """The loop's inputs and recording, as methods of the loop (see the module doc).

    Attributes:
        sim: The simulation the loop steps.
        rate: Control rate [Hz].
        dt: Control period [s].
        inputs: The validated setters and the request mailbox.
        session: The recording in progress, if any.
    """

    sim: Simulation
    rate: float
    dt: float
    inputs: Inputs
    session: RecordingSession
    ghosts: GhostSet
    _latest: StepState

    @functools.cached_property
    def robot(self) -> RecordedRobot:
        """The robot as the page draws it: from the simulation's metadata, through the
        builder replay uses (:func:`~mmteleop.io.recorded_robot.published_robot`), as a
        loop in its own process publishes it (issue 23)."""
        from mmteleop.io.recorded_robot import published_robot

        return published_robot(self.sim.metadata())

    def submit(self, name: str, *args: Any, **kwargs: Any) -> Future[Any]:
        """Run ``name(*args, **kwargs)`` (one of :data:`REQUESTS`) and return its future:
        here, already resolved (the setters take a short lock). The loop in a process
        of its own answers the same call later
        (:meth:`RemoteLoop.submit <mmteleop.runtime.remote_loop.RemoteLoop.submit>`)."""
        fut: Future[Any] = Future()
        try:
            if name not in REQUESTS:
                raise UsageError(f"the control loop has no request {name!r}")
            fut.set_result(getattr(self, name)(*args, **kwargs))
        except Exception as exc:
            fut.set_exception(exc)
        return fut

    # ---------------------------------------------------------------- ghosts

    def add_ghost(self, name: str) -> Ghost:
        """See :meth:`GhostSet.add <mmteleop.runtime.ghosts.GhostSet.add>` (from the robot now)."""
        return self.ghosts.add(name, self.sim)

    def remove_ghost(self, name: str) -> bool:
        """See :meth:`GhostSet.remove <mmteleop.runtime.ghosts.GhostSet.remove>`."""
        return self.ghosts.remove(name)

    def clear_ghosts(self) -> None:
        """See :meth:`GhostSet.clear <mmteleop.runtime.ghosts.GhostSet.clear>`."""
        self.ghosts.clear()

    def ghost_status(self) -> GhostStatus:
        """See :meth:`GhostSet.status <mmteleop.runtime.ghosts.GhostSet.status>`."""
        return self.ghosts.status()

    # ---------------------------------------------------------------- inputs

    def set_target(self, p_world: Any, q_world: Any | None = None) -> tuple[np.ndarray, np.ndarray]:
        """See :meth:`Inputs.set_target <mmteleop.runtime.inputs.Inputs.set_target>`."""
        return self.inputs.set_target(p_world, q_world)

    def set_eps(self, eps: Any) -> float:
        """See :meth:`Inputs.set_eps <mmteleop.runtime.inputs.Inputs.set_eps>`."""
        return self.inputs.set_eps(eps)

    def set_eps_source(self, name: Any) -> str:
        """See :meth:`Inputs.set_eps_source <mmteleop.runtime.inputs.Inputs.set_eps_source>`."""
        return self.inputs.set_eps_source(name)

    def set_slip_noise(self, sigma: Any) -> float:
        """See :meth:`Inputs.set_slip_noise <mmteleop.runtime.inputs.Inputs.set_slip_noise>`."""
        return self.inputs.set_slip_noise(sigma)

    def set_v_y(self, v_y: Any) -> float:
        """See :meth:`Inputs.set_v_y <mmteleop.runtime.inputs.Inputs.set_v_y>`."""
        return self.inputs.set_v_y(v_y)

    def set_gains(self, kp: Any | None = None, ko: Any | None = None) -> tuple[float, float]:
        """See :meth:`Inputs.set_gains <mmteleop.runtime.inputs.Inputs.set_gains>`."""
        return self.inputs.set_gains(kp, ko)

    def pause(self) -> None:
        """Stop stepping the simulation (the thread keeps its schedule)."""
        self.inputs.pause()

    def resume(self) -> None:
        """Continue stepping after :meth:`pause`."""
        self.inputs.resume()

    def reset(self) -> None:
        """Back to the home configuration at ``t = 0``, holding the home pose.

        Clears the history and cancels scenario playback. Applied at the next step
        (immediately when the thread is not running).
        """
        self.inputs.reset()

    def release_operator(self) -> None:
        """See :meth:`Inputs.release_operator <mmteleop.runtime.inputs.Inputs.release_operator>`."""
        self.inputs.release_operator()

    def play_scenario(self, scenario: Scenario | None = None) -> None:
        """Drive target and ``eps`` from ``scenario`` (default: the paper's) from now on.

        When the scenario ends, control returns to the operator, holding the last
        target and ``eps`` with zero slip.
        """
        if scenario is None:
            from mmteleop.sim.scenario import paper_scenario

            scenario = paper_scenario()
        self.inputs.play_scenario(scenario)

    def stop_scenario(self) -> None:
        """End playback now; the scenario's current target is held."""
        self.inputs.stop_scenario()

    def scenario_progress(self) -> tuple[str, float, float] | None:
        """``(name, elapsed, duration)`` [s] of the playing scenario, else None."""
        return self.inputs.scenario_progress(self._latest.t)

    @property
    def gains(self) -> Gains:
        """The controller's current :class:`~mmteleop.control.controller.Gains`."""
        return self.inputs.gains

    @property
    def paused(self) -> bool:
        """True while paused."""
        return self.inputs.paused

    @property
    def eps_source(self) -> str:
        """The selected source of ``eps`` (see :data:`~mmteleop.control.policies.EPS_SOURCES`)."""
        return self.inputs.eps_source

    @property
    def slip_noise(self) -> float:
        """Intensity of the random-walk slip [m/s per sqrt(s)] (0: none)."""
        return self.inputs.slip_noise

    @property
    def scenario_active(self) -> bool:
        """True while a scenario drives the robot (or is about to)."""
        return self.inputs.scenario_active

    @property
    def command(self) -> Command:
        """The command the next step will use."""
        return self.inputs.command

    @property
    def command_revision(self) -> int:
        """Incremented whenever the loop itself changes the command (hold, reset,
        scenario), so a GUI knows when to re-sync its widgets."""
        return self.inputs.revision

    # ---------------------------------------------------------------- recording

    def start_recording(self, path: str | Path, metadata: Mapping[str, Any] | None = None) -> Path:
        """Start recording every step to ``path`` (an MCAP file), with the simulation's and
        the loop's metadata (``loop.rate``, ``loop.dt``, ``started_unix``) and ``metadata``.

        An existing file is never overwritten: ``name-1.mcap``, ``name-2.mcap`` ... are
        tried instead.

        Returns:
            The path actually written.

        Raises:
            RuntimeError: a recording is already in progress (stop it first).
            Exception: whatever the recorder raises when it cannot open the file.
        """
        meta: dict[str, Any] = dict(self.sim.metadata())
        meta["loop"] = {"rate": self.rate, "dt": self.dt}
        meta["started_unix"] = time.time()
        if metadata:
            meta.update(metadata)
        return self.session.start(Path(path), meta)

    def stop_recording(self) -> RecordingStatus | None:
        """Finalise the recording in progress. Returns its final status (None if none)."""
        return self.session.stop()

    def recording_status(self) -> RecordingStatus | None:
        """Status of the recording in progress, else of the last finished one."""
        return self.session.status()

    def reap_failed_recording(self) -> RecordingStatus | None:
        """Finalise the recording in progress if it failed; returns its status if so.

        Call this now and then from a non-control thread (the page does it twice a
        second); the session goes on either way and the part already flushed stays
        readable. See :meth:`RecordingSession.reap_failed
        <mmteleop.runtime.session.RecordingSession.reap_failed>`.
        """
        return self.session.reap_failed()

    def note_master_raw(self, device: Any, gamepad_id: Any, axes: Any, buttons: Any,
                        keys: Any) -> bool:
        """Record the operator's raw device sample (``/master/raw``,
        :mod:`mmteleop.io.master_raw`) at the next recorded step; nothing if no recording
        is in progress. The values are the checked ones of
        :class:`~mmteleop.runtime.device_state.DeviceState` (the page's side).

        Returns:
            True if the recording in progress took it.
        """
        from mmteleop.io.master_raw import MasterRawSample
        from mmteleop.runtime.device_state import MAX_KEYS
        from mmteleop.runtime.input_map import MAX_AXES, MAX_BUTTONS

        sample = MasterRawSample(0.0, str(device)[:16], None if gamepad_id is None
                                 else str(gamepad_id)[:60],
                                 tuple(float(v) for v in axes)[:MAX_AXES],
                                 tuple(float(v) for v in buttons)[:MAX_BUTTONS],
                                 tuple(sorted(str(k)[:24] for k in keys))[:MAX_KEYS])
        return self.session.note_master_raw(sample)

    @property
    def recording(self) -> bool:
        """True while a recording is in progress."""
        return self.session.active
