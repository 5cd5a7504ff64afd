"""The *Device* folder's speed settings: speed, rotation rate and dead zone, live.

Three number boxes, defaulting to ``serve --input-map``'s ``[settings]``, set the
:class:`~mmteleop.runtime.master.MasterSettings` of *this browser's* integrator (each
browser has its own, :class:`~mmteleop_app.devices.DeviceChannel`): the next device
message already integrates with them. Only the operator may change them: a viewer's
change is refused ("Watching only") and the box shows the value in force again. A value
out of range is clamped, a box with no number keeps the value in force, each with one
short notice. The handler only replaces a frozen value: it never waits for anything.

The boxes are viser number boxes, so they commit on Enter or leaving the box
(:mod:`mmteleop_app.number_boxes`), not on every keystroke.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import viser

from mmteleop.runtime.master import MasterIntegrator

from .controls import Host

NOTICE = "Device setting kept within range"
"""The title of the notice that a typed setting was clamped or refused."""


@dataclass(frozen=True)
class SpeedField:
    """One number box of :class:`SpeedBoxes`.

    Attributes:
        name: The :class:`~mmteleop.runtime.master.MasterSettings` field.
        label: The box's label (with its unit).
        scale: Shown value per settings value (degrees per radian for the rotation rate).
        lo: Smallest value shown (and accepted) in the box's unit.
        hi: Largest value shown (and accepted) in the box's unit.
        step: The box's spinner step.
        digits: Decimals shown.
    """

    name: str
    label: str
    scale: float
    lo: float
    hi: float
    step: float
    digits: int = 3


FIELDS = (
    SpeedField("speed", "Speed [m/s]", 1.0, 0.01, 2.0, 0.05),
    SpeedField("rotation_rate", "Rotation rate [°/s]", math.degrees(1.0), 1.0, 340.0, 5.0, 1),
    SpeedField("dead_zone", "Dead zone", 1.0, 0.0, 0.9, 0.05),
)
"""The boxes: speed [m/s] and rotation rate [°/s] at full deflection, the dead zone (a
fraction of full deflection, in [0, 0.9])."""


def clamp_setting(value: Any, field: SpeedField, current: float) -> tuple[float, str | None]:
    """``value`` (in the box's unit) clamped to ``field``'s range, and a notice (or None).

    A value that is not a finite number gives ``current`` back (with a notice).
    """
    try:
        x = float(value)
    except (TypeError, ValueError):
        x = math.nan
    if not math.isfinite(x):
        return current, f"{field.label}: {value!r} is not a number; kept {current:g}."
    clamped = min(field.hi, max(field.lo, x))
    if clamped != x:
        return clamped, (f"{field.label} must be in [{field.lo:g}, {field.hi:g}]; "
                         f"{x:g} became {clamped:g}.")
    return x, None


class SpeedBoxes:
    """The speed settings' boxes of one browser (see the module docstring).

    Args:
        view: The browser's controls.
        gui: Where the boxes go (the *Device* folder).
        integrator: The browser's integrator, whose ``settings`` the boxes replace.
    """

    def __init__(self, view: Host, gui: viser.GuiApi, integrator: MasterIntegrator) -> None:
        self.view, self.integrator = view, integrator
        self.boxes: dict[str, Any] = {}
        for f in FIELDS:
            box = gui.add_number(f.label, initial_value=self.shown(f), step=f.step,
                                 hint=f"At full deflection, from [settings] of "
                                 f"--input-map; {f.lo:g} to {f.hi:g}. Operator only.")
            self.boxes[f.name] = box
            box.on_update(self._handler(f))

    def shown(self, f: SpeedField) -> float:
        """The value in force of ``f``, in the box's unit (rounded for display)."""
        return round(getattr(self.integrator.settings, f.name) * f.scale, f.digits)

    def _handler(self, f: SpeedField) -> Any:
        async def changed(event: viser.GuiEvent) -> None:
            box = self.boxes[f.name]
            if not self.view.is_operator(event):  # a viewer's: refused (it is told)
                self._show(f)
                return
            value, notice = clamp_setting(box.value, f, self.shown(f))
            if notice is not None:
                self.view.notify(NOTICE, notice, color="yellow")
            if value != self.shown(f):  # (the value in force as shown: kept exactly)
                self.integrator.settings = replace(self.integrator.settings,
                                                   **{f.name: value / f.scale})
            self._show(f)

        return changed

    def _show(self, f: SpeedField) -> None:
        box, value = self.boxes[f.name], self.shown(f)
        if box.value != value:
            box.value = value
