"""Operator inputs of the loop: validated setters and a mailbox for the control thread.

Setters run in the caller's thread (the GUI's): they validate their arguments there
(raising :class:`~mmteleop.exceptions.InputError`, a ``ValueError``, for non-finite
values, clamping out-of-range ones), swap
small values under a short lock and return what was applied. The control thread takes
the command and the pending one-shot requests at the start of each step
(:meth:`Inputs.take`), so nothing a setter accepts can raise in the control thread.
"""

from __future__ import annotations

import dataclasses
import math
import reprlib
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

from mmteleop.control.policies import EPS_SOURCES, make_eps_policy
from mmteleop.exceptions import InputError
from mmteleop.runtime.leash import TargetLeash
from mmteleop.runtime.playback import Playback

if TYPE_CHECKING:
    from mmteleop.control.controller import Gains
    from mmteleop.sim.scenario import Scenario
    from mmteleop.sim.simulation import Command, Simulation, SlipModel
    from mmteleop.state import StepState


@dataclass(frozen=True)
class InputLimits:
    """Ranges that operator inputs are clamped to.

    Attributes:
        target_min: Lower corner of the allowed target-position box, world frame [m].
        target_max: Upper corner of the allowed target-position box [m].
        v_y_max: Largest magnitude of the injected lateral slip [m/s].
        slip_noise_max: Largest intensity of the slip's random walk [m/s per sqrt(s)].
        gain_max: Largest ``K_p`` / ``K_o`` [1/s].
        leash: The workspace around the robot that an operator's target is kept in
            (:class:`~mmteleop.runtime.leash.TargetLeash`), within the box above.

    The page's widgets take their ranges from here too: one source of truth, so that
    no value the loop accepts is outside a widget's range.
    """

    target_min: tuple[float, float, float] = (-25.0, -25.0, 0.0)
    target_max: tuple[float, float, float] = (25.0, 25.0, 2.0)
    v_y_max: float = 1.0
    slip_noise_max: float = 0.2
    gain_max: float = 20.0
    leash: TargetLeash = TargetLeash()


_SHORT = reprlib.Repr()
_SHORT.maxlist = _SHORT.maxtuple = 6
_SHORT.maxstring = _SHORT.maxother = 40


def short_repr(value: Any) -> str:
    """``repr(value)``, cut short: a message about a bad value stays one short line, however
    large the value a client sent."""
    return _SHORT.repr(value)


def finite_float(value: Any, name: str) -> float:
    """``value`` as a finite float.

    Raises:
        InputError: not a number, or not finite (``name`` says which input).
    """
    if isinstance(value, (str, bytes)) and len(value) > 64:
        raise InputError(f"{name} must be a number, got {short_repr(value)}")
    try:
        x = float(value)
    except (TypeError, ValueError, OverflowError):
        raise InputError(f"{name} must be a number, got {short_repr(value)}") from None
    if not math.isfinite(x):
        raise InputError(f"{name} must be finite, got {short_repr(value)}")
    return x


def finite_vector(value: Any, n: int, name: str) -> np.ndarray:
    """``value`` as ``n`` finite floats, shape (n,).

    Raises:
        InputError: not ``n`` numbers, or one is not finite (``name`` says which input).
    """
    if isinstance(value, (list, tuple)) and len(value) != n:
        raise InputError(f"{name} must be {n} numbers, got {len(value)}")
    try:
        arr = np.array(value, dtype=float).reshape(-1)
    except (TypeError, ValueError, OverflowError):
        raise InputError(f"{name} must be {n} numbers, got {short_repr(value)}") from None
    if arr.shape != (n,):
        raise InputError(f"{name} must be {n} numbers, got {arr.shape[0]}")
    if not np.all(np.isfinite(arr)):
        raise InputError(f"{name} must be finite, got {short_repr(arr.tolist())}")
    return arr


def validate_quaternion(value: Any) -> np.ndarray:
    """A finite wxyz quaternion normalised to unit length, shape (4,).

    The quaternion is divided by its largest component before its norm is taken, so
    that no finite input overflows the norm (``[0, 0, 1e200, 0]`` is a valid rotation).

    Raises:
        InputError: not 4 finite numbers, or zero length.
    """
    q = finite_vector(value, 4, "target orientation")
    biggest = float(np.max(np.abs(q)))
    if not biggest > 0.0:
        raise InputError("target orientation quaternion has zero length")
    q = q / biggest
    return q / float(np.linalg.norm(q))


def _clamp(x: float, lo: float, hi: float) -> float:
    return min(hi, max(lo, x))


@dataclass
class _Requests:
    """One-shot requests from other threads, consumed by the control thread."""

    reset: bool = False
    hold: bool = False
    gains: tuple[float, float] | None = None
    scenario: Scenario | None = None
    stop_scenario: bool = False
    eps_source: str | None = None
    slip_sigma: float | None = None


class Taken(NamedTuple):
    """What the control thread took from :class:`Inputs` for one step (a value).

    Attributes:
        command: The command of this step.
        paused: True when this step must not advance the simulation.
        reset_state: The home state when this step reset the simulation, else None.
    """

    command: Command
    paused: bool
    reset_state: StepState | None


def _leashed(leash: TargetLeash, p: np.ndarray, current: np.ndarray,
             ee_position: Callable[[], np.ndarray]) -> np.ndarray:
    """``p`` on the ``leash`` around the end effector, unless it is the ``current``
    target's position (a new orientation alone does not move the target)."""
    return p if np.array_equal(p, current) else leash.apply(p, ee_position())


def _target_position(limits: InputLimits, p_world: Any, current: np.ndarray,
                     ee_position: Callable[[], np.ndarray]) -> np.ndarray:
    """A target position as set: 3 finite numbers [m], clamped to the target box of
    ``limits``, then on its leash (:func:`_leashed`)."""
    p = np.clip(finite_vector(p_world, 3, "target position"), limits.target_min,
                limits.target_max)
    return _leashed(limits.leash, p, current, ee_position)


def _slip_model(sigma: float) -> SlipModel | None:
    """A random walk of intensity ``sigma`` added to the slip (None for 0); imported here,
    in the loop's process: the page's never loads the simulation (issue 23)."""
    if sigma <= 0:
        return None
    from mmteleop.sim.simulation import SlipModel, SlipParams

    return SlipModel(SlipParams(sigma=sigma))


def _check_slip(sim: Simulation, value: float) -> None:
    """A fixed base cannot slip: any slip but 0 is refused with the reason."""
    if value != 0.0 and not sim.has_slip:
        raise InputError(f"{sim.description.name} has a fixed base: it cannot slip")


class Inputs:
    """The command of the next step, the pending requests and the scenario playback.

    Thread-safe. While a scenario plays (or is about to), the operator's target, ``eps``
    and slip are ignored and the scenario's current values returned.

    Args:
        sim: The simulation the requests apply to (in the control thread).
        limits: Input ranges.
        eps: Initial weighting variable (clamped to [0, 1]).
        on_request: Called after a request that must take effect even when nobody steps.
        ee_position: The end-effector position (3,) [m] the leash is measured from.
    """

    def __init__(self, sim: Simulation, limits: InputLimits, eps: float = 0.0,
                 on_request: Callable[[], None] | None = None,
                 ee_position: Callable[[], np.ndarray] | None = None) -> None:
        self._sim, self.limits = sim, limits
        self._ee_position = ee_position or (lambda: sim.ee_pose()[0])
        self._on_request = on_request or (lambda: None)
        self._lock = threading.Lock()  # guards _command, _requests, _paused
        self._command: Command = sim.hold_command(_clamp(float(eps), 0.0, 1.0))
        self._revision = 0
        self._requests = _Requests()
        self._paused = False
        self._playback = Playback()
        self._eps_source = "manual"
        self._slip_sigma = 0.0

    @property
    def command(self) -> Command:
        """The command the next step will use."""
        return self._command

    @property
    def revision(self) -> int:
        """Incremented whenever the loop itself changes the command (hold, reset,
        scenario), so a GUI knows when to re-sync its widgets."""
        return self._revision

    @property
    def paused(self) -> bool:
        """True while paused."""
        return self._paused

    @property
    def eps_source(self) -> str:
        """The selected source of ``eps`` (see :data:`EPS_SOURCES`)."""
        return self._eps_source

    @property
    def slip_noise(self) -> float:
        """Intensity of the random-walk slip [m/s per sqrt(s)] (0: none)."""
        return self._slip_sigma

    @property
    def scenario_active(self) -> bool:
        """True while a scenario drives the robot (or is about to)."""
        return self._playback.active or self._requests.scenario is not None

    def scenario_progress(self, t: float) -> tuple[str, float, float] | None:
        """``(name, elapsed, duration)`` [s] of the playing scenario at ``t``, else None."""
        return self._playback.progress(t)

    # ------------------------------------------------------------------ operator values

    def _update_command(self, **changes: Any) -> Command:
        """Apply an operator's ``changes`` unless a scenario drives; the command after."""
        with self._lock:
            if not self._playback.active and self._requests.scenario is None:
                self._command = dataclasses.replace(self._command, **changes)
            return self._command

    def set_target(self, p_world: Any, q_world: Any = None) -> tuple[np.ndarray, np.ndarray]:
        """Set the desired operating-end pose: ``x_rd`` of eq. 18, ``(r_d, v_d)`` of eq. 20.

        Args:
            p_world: Position, 3 numbers [m] (None: kept); clamped to the target box
                of :class:`InputLimits`; a new position is then kept on its
                :class:`~mmteleop.runtime.leash.TargetLeash` around the end effector.
            q_world: Orientation wxyz (normalised here); None keeps the current one.

        Returns:
            The position (3,) and orientation (4,) actually applied.

        Raises:
            InputError: non-finite numbers, wrong length, or a zero quaternion.
        """
        changes = {} if p_world is None else {"p_world_target": _target_position(
            self.limits, p_world, self._command.p_world_target, self._ee_position)}
        if q_world is not None:
            changes["q_world_target"] = validate_quaternion(q_world)
        cmd = self._update_command(**changes)
        return cmd.p_world_target.copy(), cmd.q_world_target.copy()

    def set_eps(self, eps: Any) -> float:
        """Set the weighting variable (clamped to [0, 1]); returns the applied value.

        Raises:
            InputError: ``eps`` is not a finite number.
        """
        value = _clamp(finite_float(eps, "eps"), 0.0, 1.0)
        return float(self._update_command(eps=value).eps)

    def set_v_y(self, v_y: Any) -> float:
        """Set the injected lateral slip [m/s] (clamped); returns the applied value.

        Raises:
            InputError: not a finite number, or the robot has a fixed base.
        """
        vmax = self.limits.v_y_max
        value = _clamp(finite_float(v_y, "v_y"), -vmax, vmax)
        _check_slip(self._sim, value)
        return float(self._update_command(v_y=value).v_y)

    # ------------------------------------------------------------------ requests

    def set_eps_source(self, name: Any) -> str:
        """Choose where ``eps`` comes from (one of :data:`EPS_SOURCES`) from the next step.

        An automatic source starts from the current ``eps`` and changes it at a limited
        rate; switching back to ``"manual"`` keeps the current value (no jump).

        Raises:
            InputError: ``name`` is not one of :data:`EPS_SOURCES`.
        """
        if not isinstance(name, str) or name not in EPS_SOURCES:
            raise InputError(f"unknown eps source {short_repr(name)}; choose one of "
                             f"{', '.join(EPS_SOURCES)}")
        with self._lock:
            self._requests.eps_source = name
            self._eps_source = name
        self._on_request()
        return name

    def set_slip_noise(self, sigma: Any) -> float:
        """Add a random walk to the slip (:class:`~mmteleop.sim.simulation.SlipModel`).

        ``sigma`` [m/s per sqrt(s)] is clamped to ``[0, slip_noise_max]``; 0 switches the random
        part off. The dead-man (operator gone) and a reset switch it off too.

        Returns:
            The applied ``sigma``.

        Raises:
            InputError: not a finite number, or the robot has a fixed base.
        """
        value = _clamp(finite_float(sigma, "slip noise"), 0.0, self.limits.slip_noise_max)
        _check_slip(self._sim, value)
        with self._lock:
            self._requests.slip_sigma = value
            self._slip_sigma = value
        self._on_request()
        return value

    def set_gains(self, kp: Any | None = None, ko: Any | None = None) -> tuple[float, float]:
        """Change ``K_p`` (eq. 18) and/or ``K_o`` (eq. 19), clamped to ``[0, gain_max]`` [1/s].

        Returns:
            The gains ``(kp, ko)`` that will apply from the next step.

        Raises:
            InputError: a given gain is not a finite number.
        """
        gmax = self.limits.gain_max
        with self._lock:
            cur = self._requests.gains or (self.gains.kp, self.gains.ko)
            new_kp = cur[0] if kp is None else _clamp(finite_float(kp, "K_p"), 0.0, gmax)
            new_ko = cur[1] if ko is None else _clamp(finite_float(ko, "K_o"), 0.0, gmax)
            self._requests.gains = (new_kp, new_ko)
        return new_kp, new_ko

    @property
    def gains(self) -> Gains:
        """The controller's current :class:`~mmteleop.control.controller.Gains`."""
        return self._sim.controller.gains

    def pause(self) -> None:
        """Stop stepping the simulation (the loop keeps its schedule)."""
        with self._lock:
            self._paused = True

    def resume(self) -> None:
        """Continue stepping after :meth:`pause`."""
        with self._lock:
            self._paused = False

    def reset(self) -> None:
        """Back home at ``t = 0`` holding the home pose; cancels scenario playback."""
        with self._lock:
            self._requests.reset = True
            self._requests.scenario = None
        self._on_request()

    def release_operator(self) -> None:
        """Dead-man: target := current operating-end pose and zero slip, from the next step.

        With zero errors the controller outputs ``eta = 0`` (eq. 17), so all velocities are zero
        within one control step. Also cancels scenario playback.
        """
        with self._lock:
            self._requests.hold = True
            self._requests.scenario = None
        self._on_request()

    def play_scenario(self, scenario: Scenario) -> None:
        """Drive target and ``eps`` from ``scenario`` from the next step on."""
        with self._lock:
            self._requests.scenario = scenario
            self._requests.stop_scenario = False

    def stop_scenario(self) -> None:
        """End playback at the next step; the scenario's current target is held."""
        with self._lock:
            self._requests.scenario = None
            self._requests.stop_scenario = True

    # ------------------------------------------------------------------ control thread

    def take(self, eps_now: float) -> Taken:
        """Consume the pending requests and return this step's command (control thread).

        Args:
            eps_now: ``eps`` of the latest step: an automatic source starts from it, and
                switching back to manual keeps it.
        """
        with self._lock:
            req, self._requests = self._requests, _Requests()
            paused, cmd = self._paused, self._command
        self._apply_settings(req)
        revised = self._apply_eps_source(req, cmd, eps_now)
        if revised is not None:
            cmd = revised
        reset_state = None
        if req.reset:
            reset_state = self._sim.reset()
        if req.reset or req.hold:
            self._playback.stop()
            cmd = revised = self._sim.hold_command(cmd.eps)
        played = self._apply_playback(req, cmd)
        if played is not None:
            cmd = revised = played
        if revised is not None:
            with self._lock:
                # An operator input that arrived meanwhile loses against the loop's own
                # change of command (hold / reset / scenario): that is the point.
                self._command = cmd
                self._revision += 1
        return Taken(cmd, paused, reset_state)

    def hold_after_error(self) -> None:
        """After a failed step: hold the current pose and end playback (control thread)."""
        with self._lock:
            self._command = self._sim.hold_command(self._command.eps)
            self._revision += 1
            self._playback.stop()

    def _apply_settings(self, req: _Requests) -> None:
        """Gains and slip noise; a reset or hold switches the slip off."""
        sim = self._sim
        if req.gains is not None:
            sim.set_gains(kp=req.gains[0], ko=req.gains[1])
        if req.slip_sigma is not None:
            sim.slip = _slip_model(req.slip_sigma)
        if req.reset or req.hold:  # nothing may keep pushing a held or reset robot
            sim.slip = None
            with self._lock:
                self._slip_sigma = 0.0

    def _apply_eps_source(self, req: _Requests, cmd: Command, eps_now: float) -> Command | None:
        """Install the chosen eps policy; the revised command when back to manual."""
        if req.eps_source is None:
            return None
        self._sim.set_eps_policy(make_eps_policy(req.eps_source, self._sim.home_reach),
                                 eps0=eps_now)
        if req.eps_source != "manual":
            return None
        return dataclasses.replace(cmd, eps=eps_now)  # carry on from the automatic value

    def _apply_playback(self, req: _Requests, cmd: Command) -> Command | None:
        """Stop, start or advance the scenario; its command if it changes this step's.

        A scenario plays as written: its timeline sets ``eps`` and has its own slip, so
        an automatic eps source and the slip noise are switched off when it starts.
        """
        sim, stopped = self._sim, None
        if req.stop_scenario and self._playback.active:
            self._playback.stop()
            stopped = dataclasses.replace(cmd, v_y=0.0)
        if req.scenario is not None:
            self._playback.start(req.scenario, sim.t)
            if sim.eps_policy is not None:
                sim.set_eps_policy(None)
                with self._lock:
                    self._eps_source = "manual"
            if sim.slip is not None:
                sim.slip = None
                with self._lock:
                    self._slip_sigma = 0.0
        return self._playback.command(sim.t) or stopped
