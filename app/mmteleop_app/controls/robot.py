"""The Robot folder: pause, reset, the paper scenario, gains and slip.

:func:`add_robot_folder` builds it and tells the view (:meth:`Host.bind
<mmteleop_app.controls._host.Host.bind>`) which loop value each control shows and when
it is enabled: a new control of this folder is added here alone (with its request in
``mmteleop.runtime.commands`` and its setter in ``mmteleop.runtime.inputs``;
docs/architecture.md, "Adding a control").
"""

from __future__ import annotations

from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import dataclass
from typing import Any

import viser

from mmteleop.runtime.commands import (
    Pause,
    PlayScenario,
    Request,
    Reset,
    Resume,
    SetGains,
    SetSlipNoise,
    SetVy,
    StopScenario,
)

from ._host import Bound, Host, Role, add_operator_button


@dataclass(frozen=True)
class RobotFolder:
    """The Robot folder's widgets (:func:`add_robot_folder`)."""

    pause_btn: viser.GuiButtonHandle
    reset_btn: viser.GuiButtonHandle
    scenario_btn: viser.GuiButtonHandle
    scenario_md: viser.GuiMarkdownHandle
    """The playing scenario's progress (hidden when none plays)."""
    kp: viser.GuiSliderHandle[float]
    ko: viser.GuiSliderHandle[float]
    v_y: viser.GuiSliderHandle[float]
    slip_noise: viser.GuiSliderHandle[float]

    def show_role(self, role: Role) -> None:
        """The buttons' labels for the loop's state (paused, a scenario playing)."""
        self.pause_btn.label = "Resume" if role.paused else "Pause"
        self.pause_btn.icon = (viser.Icon.PLAYER_PLAY if role.paused
                               else viser.Icon.PLAYER_PAUSE)
        self.scenario_btn.label = "Stop scenario" if role.scenario else "Play paper scenario"


def add_robot_folder(view: Host, g: viser.GuiApi) -> RobotFolder:
    """The Robot folder: pause, reset, the paper scenario; gains and slip folded away."""
    with g.add_folder("Robot", order=4):
        pause = add_operator_button(view, g, "Pause", viser.Icon.PLAYER_PAUSE,
                                    lambda: toggle_pause(view), refresh=False)
        reset = add_operator_button(view, g, "Reset robot", viser.Icon.REFRESH,
                                    lambda: ask(view, "reset", Reset(), "Reset"),
                                    refresh=False)
        scenario = add_operator_button(
            view, g, "Play paper scenario", viser.Icon.MOVIE,
            lambda: toggle_scenario(view), refresh=False, color="violet",
            hint="Section 3 of the paper: three targets, five ε segments over 30 s.",
        )
        scenario_md = g.add_markdown("", visible=False)
        for button in (pause, reset, scenario):
            _enable(view, button, lambda role: role.operator)
        # Rarely changed: folded away, so that Record fits a 720-px-high window.
        with g.add_folder("Gains and slip", expand_by_default=False):
            kp = add_gain_slider(view, g, "kp")
            ko = add_gain_slider(view, g, "ko")
            v_y = add_slip_slider(view, g)
            slip_noise = add_slip_noise_slider(view, g)
    return RobotFolder(pause, reset, scenario, scenario_md, kp, ko, v_y, slip_noise)


def _enable(view: Host, handle: Any, enabled: Callable[[Role], bool]) -> None:
    """Enable ``handle`` by ``enabled`` (it shows no value of the loop's)."""
    view.bind(Bound("", handle, None, enabled))


def ask(view: Host, key: str, request: Request, what: str) -> None:
    """Send ``request`` to the loop without waiting; a refusal is told, then every
    browser's inputs are re-evaluated (paused, scenario)."""

    def answered(fut: Future[Any], latest: bool) -> None:
        try:
            fut.result()
        except Exception as exc:
            view.notify(f"{what} refused", str(exc))
        view.app.refresh_roles()

    view.requests.send(key, request, answered=answered)


def toggle_pause(view: Host) -> None:
    """Pause a running loop, resume a paused one."""
    ask(view, "pause", Resume() if view.app.loop.status().paused else Pause(), "Pause")


def toggle_scenario(view: Host) -> None:
    """Play the paper scenario, or stop the one playing."""
    active = view.app.loop.status().scenario_active
    ask(view, "scenario", StopScenario() if active else PlayScenario(), "Scenario")


def add_gain_slider(view: Host, gui: viser.GuiApi, which: str) -> viser.GuiSliderHandle[float]:
    """The ``K_p`` (``which="kp"``) or ``K_o`` (``"ko"``) slider [1/s] (eq. 17)."""
    loop = view.app.loop
    k = 0 if which == "kp" else 1
    slider = gui.add_slider(f"K_{which[1]} [1/s]", min=0.0, max=loop.status().limits.gain_max,
                            step=0.1,
                            initial_value=view.shown.gains[k])

    @slider.on_update
    async def _(event: viser.GuiEvent) -> None:
        shown = view.shown
        if not view.is_operator(event):
            slider.value = shown.gains[k]
            return

        def answered(fut: Future[Any], latest: bool) -> None:
            try:
                gains = tuple(float(g) for g in fut.result())
            except Exception as exc:
                view.rejected(which, exc)
                now = loop.status().gains
                gains = (float(now.kp), float(now.ko))
            if latest:  # an older answer would overwrite a newer value
                shown.gains = (gains[0], gains[1])
                if gains[k] != slider.value:
                    slider.value = gains[k]

        view.requests.send(which, SetGains(**{which: slider.value}), answered=answered)

    _enable(view, slider, lambda role: role.operator)
    return slider


def wire_number(
    view: Host,
    handle: viser.GuiInputHandle[float],
    what: str,
    *,
    shown: Callable[[], float],
    current: Callable[[], float],
    request: Callable[[float], Request],
    remember: Callable[[float], None] | None = None,
) -> None:
    """Wire a number input to a validating loop setter, without waiting for it.

    A watcher's value is pushed back to ``shown()``; the operator's is sent as request
    ``request(value)`` (the setter clamps, or raises ValueError to keep ``current()``), and
    the newest answer is shown back when it differs from the input's value.
    """

    @handle.on_update
    async def _(event: viser.GuiEvent) -> None:
        if not view.is_operator(event):
            handle.value = shown()
            return

        def answered(fut: Future[Any], latest: bool) -> None:
            try:
                applied = float(fut.result())
            except Exception as exc:
                view.rejected(what, exc)
                applied = current()
            if not latest:  # an older answer would overwrite a newer value
                return
            if remember is not None:
                remember(applied)
            if applied != handle.value:
                handle.value = applied

        view.requests.send(what, request(handle.value), answered=answered)


def _slip_hint(loop: Any, hint: str) -> str:
    """``hint``, or why the robot cannot slip (a fixed base: the slider is disabled)."""
    if loop.robot.has_slip:
        return hint
    return f"{loop.robot.name} has a fixed base: it cannot slip."


def add_slip_slider(view: Host, gui: viser.GuiApi) -> viser.GuiSliderHandle[float]:
    """The lateral slip ``v_y`` [m/s] (a disturbance, eq. 4)."""
    loop = view.app.loop
    lim = loop.status().limits
    slider = gui.add_slider("Slip v_y [m/s]", min=-lim.v_y_max, max=lim.v_y_max,
                            step=0.01, initial_value=view.shown.v_y,
                            hint=_slip_hint(loop, "Lateral slip of the platform (a "
                                                  "disturbance, eq. 4)."))

    def remember(value: float) -> None:
        view.shown.v_y = value

    wire_number(view, slider, "slip", shown=lambda: view.shown.v_y,
                current=lambda: loop.status().command.v_y, request=SetVy, remember=remember)
    slips = loop.robot.has_slip  # a fixed base: the hint says why it is disabled
    _enable(view, slider, lambda role: role.drives and slips)
    return slider


def add_slip_noise_slider(view: Host, gui: viser.GuiApi) -> viser.GuiSliderHandle[float]:
    """The slip's random walk σ [m/s per √s]."""
    loop = view.app.loop
    slider = gui.add_slider(
        "Slip noise σ", min=0.0, max=loop.status().limits.slip_noise_max, step=0.005,
        initial_value=loop.status().slip_noise,
        hint=_slip_hint(loop, "Random walk added to the slip [m/s per √s] (0: none)."),
    )
    wire_number(view, slider, "slip noise", shown=lambda: loop.status().slip_noise,
                current=lambda: loop.status().slip_noise, request=SetSlipNoise)
    slips = loop.robot.has_slip
    view.bind(Bound("slip noise", slider, lambda status: status.slip_noise,
                       lambda role: role.drives and slips))
    return slider
