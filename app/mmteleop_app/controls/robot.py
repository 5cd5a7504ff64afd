"""The Robot folder: pause, reset, the paper scenario, gains and slip."""

from __future__ import annotations

from collections.abc import Callable
from concurrent.futures import Future
from typing import Any

import viser

from ._host import Host


def ask(view: Host, key: str, name: str, what: str) -> None:
    """Ask the loop for ``name()`` without waiting; a refusal is told, then every
    browser's inputs are re-evaluated (paused, scenario)."""

    def answered(fut: Future[Any], latest: bool) -> None:
        try:
            fut.result()
        except Exception as exc:
            view.notify(f"{what} refused", str(exc))
        view.app.refresh_roles()

    view.requests.send(key, name, answered=answered)


def toggle_pause(view: Host) -> None:
    """Pause a running loop, resume a paused one."""
    ask(view, "pause", "resume" if view.app.loop.paused else "pause", "Pause")


def toggle_scenario(view: Host) -> None:
    """Play the paper scenario, or stop the one playing."""
    loop = view.app.loop
    ask(view, "scenario", "stop_scenario" if loop.scenario_active else "play_scenario",
        "Scenario")


def add_gain_slider(view: Host, gui: viser.GuiApi, which: str) -> viser.GuiSliderHandle[float]:
    """The ``K_p`` (``which="kp"``) or ``K_o`` (``"ko"``) slider [1/s] (eq. 17)."""
    loop = view.app.loop
    k = 0 if which == "kp" else 1
    slider = gui.add_slider(f"K_{which[1]} [1/s]", min=0.0, max=loop.limits.gain_max, step=0.1,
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
                gains = (float(loop.gains.kp), float(loop.gains.ko))
            if latest:  # an older answer would overwrite a newer value
                shown.gains = (gains[0], gains[1])
                if gains[k] != slider.value:
                    slider.value = gains[k]

        view.requests.send(which, "set_gains", kwargs={which: slider.value},
                           answered=answered)

    return slider


def wire_number(
    view: Host,
    handle: viser.GuiInputHandle[float],
    what: str,
    *,
    shown: Callable[[], float],
    current: Callable[[], float],
    request: str,
    remember: Callable[[float], None] | None = None,
) -> None:
    """Wire a number input to a validating loop setter, without waiting for it.

    A watcher's value is pushed back to ``shown()``; the operator's is sent as request
    ``request`` (the setter clamps, or raises ValueError to keep ``current()``), and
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

        view.requests.send(what, request, (handle.value,), answered=answered)


def _slip_hint(loop: Any, hint: str) -> str:
    """``hint``, or why the robot cannot slip (a fixed base: the slider is disabled)."""
    if loop.robot.has_slip:
        return hint
    return f"{loop.robot.name} has a fixed base: it cannot slip."


def add_slip_slider(view: Host, gui: viser.GuiApi) -> viser.GuiSliderHandle[float]:
    """The lateral slip ``v_y`` [m/s] (a disturbance, eq. 4)."""
    loop = view.app.loop
    lim = loop.limits
    slider = gui.add_slider("Slip v_y [m/s]", min=-lim.v_y_max, max=lim.v_y_max,
                            step=0.01, initial_value=view.shown.v_y,
                            hint=_slip_hint(loop, "Lateral slip of the platform (a "
                                                  "disturbance, eq. 4)."))

    def remember(value: float) -> None:
        view.shown.v_y = value

    wire_number(view, slider, "slip", shown=lambda: view.shown.v_y,
                current=lambda: loop.command.v_y, request="set_v_y", remember=remember)
    return slider


def add_slip_noise_slider(view: Host, gui: viser.GuiApi) -> viser.GuiSliderHandle[float]:
    """The slip's random walk σ [m/s per √s]."""
    loop = view.app.loop
    slider = gui.add_slider(
        "Slip noise σ", min=0.0, max=loop.limits.slip_noise_max, step=0.005,
        initial_value=loop.slip_noise,
        hint=_slip_hint(loop, "Random walk added to the slip [m/s per √s] (0: none)."),
    )
    wire_number(view, slider, "slip noise", shown=lambda: loop.slip_noise,
                current=lambda: loop.slip_noise, request="set_slip_noise")
    return slider
