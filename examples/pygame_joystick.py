"""A joystick on the server machine, read with pygame (SDL2: Xbox, PlayStation, ...).

Run it with the page::

    pip install pygame
    mmteleop serve --master examples/pygame_joystick.py

The mapping follows the page's gamepad defaults (SDL's Xbox layout): hold LT (the
dead-man), the left stick moves the target on the floor relative to the operator's
camera, the right stick moves it up and down and turns it, RB / LB roll, the D-pad
pitches, RT sets ε. Without pygame, ``serve`` stops with a one-line install hint.
"""

from __future__ import annotations

from mmteleop import MasterSample

try:
    import pygame
except ModuleNotFoundError:
    raise SystemExit("this example needs pygame: pip install pygame") from None


def _axis(js: pygame.joystick.JoystickType, i: int) -> float:
    return float(js.get_axis(i)) if i < js.get_numaxes() else 0.0


def _button(js: pygame.joystick.JoystickType, i: int) -> float:
    return float(js.get_button(i)) if i < js.get_numbuttons() else 0.0


class PygameJoystick:
    """The first joystick SDL finds; released dead-man when there is none."""

    rate = 60.0

    def __init__(self) -> None:
        pygame.init()
        pygame.joystick.init()
        if pygame.joystick.get_count() == 0:
            raise SystemExit("no joystick found (is it plugged in?)")
        self.js = pygame.joystick.Joystick(0)
        self.name = f"pygame: {self.js.get_name()}"

    def read(self) -> MasterSample:
        pygame.event.pump()
        js = self.js
        trigger = lambda i: 0.5 * (_axis(js, i) + 1.0)  # SDL triggers: -1 released .. 1  # noqa: E731
        hat = js.get_hat(0) if js.get_numhats() else (0, 0)
        return MasterSample(
            linear=(_axis(js, 0), -_axis(js, 1), -_axis(js, 4)),
            angular=(float(hat[1]), _button(js, 5) - _button(js, 4), -_axis(js, 3)),
            eps=trigger(5), deadman=trigger(2) >= 0.5,
            axes=tuple(_axis(js, i) for i in range(js.get_numaxes())))

    def close(self) -> None:
        pygame.quit()


def make_master() -> PygameJoystick:
    return PygameJoystick()
