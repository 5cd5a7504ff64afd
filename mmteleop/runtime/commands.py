"""The control loop's protocol as values: one frozen dataclass per request, one status.

A request says what to change, with the raw values a browser, a device or a script
sent; :meth:`Request.apply` runs it on the loop (a
:class:`~mmteleop.runtime.loop.ControlLoop`, on its thread's side of the inputs' lock,
or in the loop's own process) and returns what was applied, or raises what the
validating setter raised. Every loop takes them the same way,
:meth:`LoopClient.submit <mmteleop.runtime.client.LoopClient.submit>`, and they cross
the process exchange as themselves (:mod:`~mmteleop.runtime.wire`, by class name).

:class:`LoopStatus` is everything a page reads of the loop between steps, as one value:
the thread loop builds it on demand, the loop's process publishes it after every
request and every :data:`~mmteleop.runtime.loop_process.STATUS_PERIOD`.

Adding a control (docs/architecture.md walks through it): a setter in
:mod:`~mmteleop.runtime.inputs`, a request here (with its field of :class:`LoopStatus`
if the value is not part of the :class:`~mmteleop.sim.command.Command`), and the widget
in ``app/mmteleop_app/controls/``.

This module must not import viser.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

from mmteleop.exceptions import UsageError

if TYPE_CHECKING:
    from mmteleop.control.settings import Gains
    from mmteleop.runtime.ghosts import GhostSet
    from mmteleop.runtime.history import History
    from mmteleop.runtime.inputs import InputLimits, Inputs
    from mmteleop.runtime.session import RecordingSession, RecordingStatus
    from mmteleop.runtime.stats import LoopStats
    from mmteleop.sim.command import Command
    from mmteleop.sim.simulation import Simulation
    from mmteleop.state import StepState


class Loop(Protocol):
    """What a request acts on and a status is read from:
    :class:`mmteleop.runtime.loop.ControlLoop` (in either process; a protocol, so that
    this module stays below the loop's)."""

    sim: Simulation
    rate: float
    dt: float
    inputs: Inputs
    session: RecordingSession
    ghosts: GhostSet
    history: History
    limits: InputLimits
    history_rate: float
    history_from: int
    recording_from: int

    @property
    def step_count(self) -> int: ...  # noqa: D102

    @property
    def latest(self) -> StepState: ...  # noqa: D102

    @property
    def last_error(self) -> str | None: ...  # noqa: D102

    @property
    def scheduling(self) -> str: ...  # noqa: D102

    @property
    def decimation(self) -> int: ...  # noqa: D102

    def stats(self) -> LoopStats: ...  # noqa: D102


@dataclass(frozen=True, eq=False)
class Request:
    """A request to the control loop (the base of every one below)."""

    def apply(self, loop: Loop) -> Any:
        """Run it on ``loop``; returns what was applied (raises what was refused)."""
        raise NotImplementedError


# ---------------------------------------------------------------- the operator's inputs


@dataclass(frozen=True, eq=False)
class SetTarget(Request):
    """The target: position ``p_world`` (3,) [m] and/or orientation ``q_world`` (4,),
    wxyz (None: keep). Applied: ``(p, q)`` after the clamp and the leash
    (:meth:`Inputs.set_target <mmteleop.runtime.inputs.Inputs.set_target>`)."""

    p_world: Any = None
    q_world: Any = None

    def apply(self, loop: Loop) -> tuple[Any, Any]:  # noqa: D102
        return loop.inputs.set_target(self.p_world, self.q_world)


@dataclass(frozen=True, eq=False)
class SetEps(Request):
    """The weighting variable ε ∈ [0, 1] (eqs. 9-11); applied: the clamped value."""

    eps: Any

    def apply(self, loop: Loop) -> float:  # noqa: D102
        return loop.inputs.set_eps(self.eps)


@dataclass(frozen=True, eq=False)
class SetEpsSource(Request):
    """Where ε comes from (:data:`~mmteleop.control.policies.EPS_SOURCES`)."""

    name: Any

    def apply(self, loop: Loop) -> str:  # noqa: D102
        return loop.inputs.set_eps_source(self.name)


@dataclass(frozen=True, eq=False)
class SetSlipNoise(Request):
    """Intensity of the random-walk slip [m/s per sqrt(s)] (0: none)."""

    sigma: Any

    def apply(self, loop: Loop) -> float:  # noqa: D102
        return loop.inputs.set_slip_noise(self.sigma)


@dataclass(frozen=True, eq=False)
class SetVy(Request):
    """The lateral slip ``v_y`` [m/s] (eq. 6)."""

    v_y: Any

    def apply(self, loop: Loop) -> float:  # noqa: D102
        return loop.inputs.set_v_y(self.v_y)


@dataclass(frozen=True, eq=False)
class SetGains(Request):
    """The controller gains ``K_p``, ``K_o`` [1/s] (eq. 17; None: keep)."""

    kp: Any = None
    ko: Any = None

    def apply(self, loop: Loop) -> tuple[float, float]:  # noqa: D102
        return loop.inputs.set_gains(self.kp, self.ko)


@dataclass(frozen=True, eq=False)
class Pause(Request):
    """Stop stepping the simulation (the thread keeps its schedule)."""

    def apply(self, loop: Loop) -> None:  # noqa: D102
        loop.inputs.pause()


@dataclass(frozen=True, eq=False)
class Resume(Request):
    """Continue stepping after :class:`Pause`."""

    def apply(self, loop: Loop) -> None:  # noqa: D102
        loop.inputs.resume()


@dataclass(frozen=True, eq=False)
class Reset(Request):
    """Back to the home configuration at ``t = 0``, holding the home pose: clears the
    history and cancels playback; applied at the next step (at once when nobody steps)."""

    def apply(self, loop: Loop) -> None:  # noqa: D102
        loop.inputs.reset()


@dataclass(frozen=True, eq=False)
class ReleaseOperator(Request):
    """Nobody operates: the loop holds the pose (the dead-man's release)."""

    def apply(self, loop: Loop) -> None:  # noqa: D102
        loop.inputs.release_operator()


@dataclass(frozen=True, eq=False)
class PlayScenario(Request):
    """Drive target and ε from ``scenario`` (None: the paper's) from now on; when it
    ends, control returns to the operator, holding the last target and ε, zero slip.
    (Only None crosses the process exchange.)"""

    scenario: Any = None

    def apply(self, loop: Loop) -> None:  # noqa: D102
        scenario = self.scenario
        if scenario is None:
            from mmteleop.sim.scenario import paper_scenario

            scenario = paper_scenario()
        loop.inputs.play_scenario(scenario)


@dataclass(frozen=True, eq=False)
class StopScenario(Request):
    """End playback now; the scenario's current target is held."""

    def apply(self, loop: Loop) -> None:  # noqa: D102
        loop.inputs.stop_scenario()


# ---------------------------------------------------------------- recording


@dataclass(frozen=True, eq=False)
class StartRecording(Request):
    """Record every step to ``path`` (MCAP) with the simulation's and the loop's
    metadata (``loop.rate``, ``loop.dt``, ``started_unix``) and ``metadata``. An
    existing file is never overwritten (``name-1.mcap``, ...). Applied: the path
    written. Raises RuntimeError while a recording is in progress, or what the recorder
    raises when it cannot open the file."""

    path: Any
    metadata: Any = None

    def apply(self, loop: Loop) -> Path:  # noqa: D102
        meta: dict[str, Any] = dict(loop.sim.metadata())
        meta["loop"] = {"rate": loop.rate, "dt": loop.dt}
        meta["started_unix"] = time.time()
        if self.metadata:
            meta.update(self.metadata)
        path = loop.session.start(Path(self.path), meta)
        loop.recording_from = loop.step_count  # the next step is its first
        return path


@dataclass(frozen=True, eq=False)
class StopRecording(Request):
    """Finalise the recording in progress; applied: its final status (None if none)."""

    def apply(self, loop: Loop) -> RecordingStatus | None:  # noqa: D102
        return loop.session.stop()


@dataclass(frozen=True, eq=False)
class ReapFailedRecording(Request):
    """Finalise the recording in progress if it failed; applied: its status if so
    (:meth:`RecordingSession.reap_failed
    <mmteleop.runtime.session.RecordingSession.reap_failed>`; the page asks twice a
    second)."""

    def apply(self, loop: Loop) -> RecordingStatus | None:  # noqa: D102
        return loop.session.reap_failed()


@dataclass(frozen=True, eq=False)
class NoteMasterRaw(Request):
    """The operator's raw device sample, recorded at the next recorded step
    (``/master/raw``, :mod:`mmteleop.io.master_raw`); the values are the checked ones of
    :class:`~mmteleop.runtime.device_state.DeviceState`. Applied: True if a recording
    in progress took it."""

    device: Any
    gamepad_id: Any
    axes: Any
    buttons: Any
    keys: Any

    def apply(self, loop: Loop) -> bool:  # noqa: D102
        from mmteleop.io.master_raw import MasterRawSample
        from mmteleop.runtime.device_state import MAX_KEYS
        from mmteleop.runtime.input_map import MAX_AXES, MAX_BUTTONS

        sample = MasterRawSample(
            0.0, str(self.device)[:16],
            None if self.gamepad_id is None else str(self.gamepad_id)[:60],
            tuple(float(v) for v in self.axes)[:MAX_AXES],
            tuple(float(v) for v in self.buttons)[:MAX_BUTTONS],
            tuple(sorted(str(k)[:24] for k in self.keys))[:MAX_KEYS])
        return loop.session.note_master_raw(sample)


# ---------------------------------------------------------------- statistics, ghosts


@dataclass(frozen=True, eq=False)
class GetStats(Request):
    """The loop's timing statistics now (:class:`~mmteleop.runtime.stats.LoopStats`)."""

    def apply(self, loop: Loop) -> LoopStats:  # noqa: D102
        return loop.stats()


@dataclass(frozen=True, eq=False)
class AddGhost(Request):
    """Run controller ``name`` as a ghost on the operator's input, from the robot's
    state now (:meth:`GhostSet.add <mmteleop.runtime.ghosts.GhostSet.add>`); the page
    reads it from the loop's ghosts."""

    name: Any

    def apply(self, loop: Loop) -> None:  # noqa: D102
        loop.ghosts.add(self.name, loop.sim)


@dataclass(frozen=True, eq=False)
class RemoveGhost(Request):
    """Remove ghost ``name``; applied: True if there was one."""

    name: Any

    def apply(self, loop: Loop) -> bool:  # noqa: D102
        return loop.ghosts.remove(self.name)


@dataclass(frozen=True, eq=False)
class ClearGhosts(Request):
    """Remove every ghost."""

    def apply(self, loop: Loop) -> None:  # noqa: D102
        loop.ghosts.clear()


@dataclass(frozen=True, eq=False)
class StopLoop(Request):
    """Stop the loop's process (answered, once stopped, with the recording's final
    status). Only a loop in a process of its own takes it."""

    def apply(self, loop: Loop) -> None:  # noqa: D102
        raise UsageError("StopLoop is for a loop in a process of its own: call stop()")


REQUEST_TYPES: tuple[type[Request], ...] = (
    SetTarget, SetEps, SetEpsSource, SetSlipNoise, SetVy, SetGains, Pause, Resume, Reset,
    ReleaseOperator, PlayScenario, StopScenario, StartRecording, StopRecording,
    ReapFailedRecording, NoteMasterRaw, GetStats, AddGhost, RemoveGhost, ClearGhosts,
    StopLoop)
"""Every request: what crosses the process exchange as itself."""


# ---------------------------------------------------------------- the status


@dataclass(frozen=True)
class LoopStatus:
    """What a page reads of the loop between steps (see the module doc).

    Attributes:
        command: The command the next step uses (target, ε, slip).
        gains: The controller's gains.
        eps_source: Where ε comes from.
        paused: True while paused.
        slip_noise: Intensity of the random-walk slip [m/s per sqrt(s)].
        scenario_active: True while a scenario drives the robot (or is about to).
        command_revision: Incremented whenever the loop itself changes the command
            (hold, reset, scenario), so a page knows when to re-sync its widgets.
        scenario_progress: ``(name, elapsed, duration)`` [s] of the playing scenario.
        last_error: The last exception of a simulation step, if any.
        recording: True while a recording is in progress.
        recording_status: That recording's status, else the last finished one's.
        scheduling: How the control thread is scheduled (and in which process).
        limits: The input ranges the loop clamps to.
        rate: Control rate [Hz].
        history_rate: Sampling rate of the history [Hz].
        history_capacity: Samples the history keeps.
        decimation: Steps per history sample.
        history_from: The step the history starts at (the last reset's).
        recording_from: The step count when the last recording started (it holds
            steps from this one on).
        published: Steps run (for a loop in its own process: in the state ring).
        held: Why the dead-man holds (None: it does not).
        pid: Process id of the loop.
    """

    command: Command
    gains: Gains
    eps_source: str
    paused: bool
    slip_noise: float
    scenario_active: bool
    command_revision: int
    scenario_progress: tuple[str, float, float] | None
    last_error: str | None
    recording: bool
    recording_status: RecordingStatus | None
    scheduling: str
    limits: InputLimits
    rate: float
    history_rate: float
    history_capacity: int
    decimation: int
    history_from: int = 0
    recording_from: int = 0
    published: int = 0
    held: str | None = None
    pid: int = field(default_factory=os.getpid)

    @classmethod
    def of(cls, loop: Loop, *, published: int | None = None,
           held: str | None = None) -> LoopStatus:
        """The status of ``loop`` now (``published``: default its step count)."""
        inputs = loop.inputs
        return cls(
            command=inputs.command, gains=inputs.gains, eps_source=inputs.eps_source,
            paused=inputs.paused, slip_noise=inputs.slip_noise,
            scenario_active=inputs.scenario_active, command_revision=inputs.revision,
            scenario_progress=inputs.scenario_progress(loop.latest.t),
            last_error=loop.last_error, recording=loop.session.active,
            recording_status=loop.session.status(), scheduling=loop.scheduling,
            limits=loop.limits, rate=loop.rate, history_rate=loop.history_rate,
            history_capacity=loop.history.capacity, decimation=loop.decimation,
            history_from=loop.history_from, recording_from=loop.recording_from,
            published=loop.step_count if published is None else published, held=held)
