"""The Robot folder: pause, reset, the paper scenario, gains and slip."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import viser

from mmteleop.runtime import ServedLoop

from ._host import Host


def toggle_pause(loop: ServedLoop) -> None:
    """Pause a running loop, resume a paused one."""
    if loop.paused:
        loop.resume()
    else:
        loop.pause()


def toggle_scenario(loop: ServedLoop) -> None:
    """Play the paper scenario, or stop the one playing."""
    if loop.scenario_active:
        loop.stop_scenario()
    else:
        loop.play_scenario()


def add_gain_slider(view: Host, gui: viser.GuiApi, which: str) -> viser.GuiSliderHandle[float]:
    """The ``K_p`` (``which="kp"``) or ``K_o`` (``"ko"``) slider [1/s] (eq. 17)."""
    loop = view.app.loop
    k = 0 if which == "kp" else 1
    slider = gui.add_slider(f"K_{which[1]} [1/s]", min=0.0, max=loop.limits.gain_max, step=0.1,
                            initial_value=view.shown.gains[k])

    @slider.on_update
    def _(event: viser.GuiEvent) -> None:
        shown = view.shown
        if not view.is_operator(event):
            slider.value = shown.gains[k]
            return
        try:
            gains = loop.set_gains(**{which: slider.value})
        except ValueError as exc:
            view.rejected(which, exc)
            gains = (loop.gains.kp, loop.gains.ko)
        shown.gains = gains
        if gains[k] != slider.value:
            slider.value = gains[k]

    return slider


def wire_number(
    view: Host,
    handle: viser.GuiInputHandle[float],
    what: str,
    *,
    shown: Callable[[], float],
    current: Callable[[], float],
    apply: Callable[[float], float],
    remember: Callable[[float], None] | None = None,
) -> None:
    """Wire a number input to a validating loop setter.

    A watcher's value is pushed back to ``shown()``; the operator's goes through
    ``apply`` (which clamps, or raises ValueError to keep ``current()``), and the
    applied value is shown back when it differs from what was typed.
    """

    @handle.on_update
    def _(event: viser.GuiEvent) -> None:
        if not view.is_operator(event):
            handle.value = shown()
            return
        try:
            applied = apply(handle.value)
        except ValueError as exc:
            view.rejected(what, exc)
            applied = current()
        if remember is not None:
            remember(applied)
        if applied != handle.value:
            handle.value = applied


def _slip_hint(loop: Any, hint: str) -> str:
    """``hint``, or why the robot cannot slip (a fixed base: the slider is disabled)."""
    if loop.sim.has_slip:
        return hint
    return f"{loop.sim.description.name} has a fixed base: it cannot slip."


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
                current=lambda: loop.command.v_y, apply=loop.set_v_y, remember=remember)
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
                current=lambda: loop.slip_noise, apply=loop.set_slip_noise)
    return slider
