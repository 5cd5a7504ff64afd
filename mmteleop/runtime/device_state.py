"""What a browser's device script sends: the raw state of its gamepad and keys.

The page's script (``mmteleop_app.devices``) writes a compact JSON object into a hidden
text input at most every 60 ms while a device is in use::

    {"g": {"id": "Xbox 360 Controller", "ax": [0.0, -0.8, 0.0, 0.0],
           "bt": [0, 0, 0, 0, 0, 0, 1, 0.4, ...]} | null,   # navigator.getGamepads()
     "s": {"id": "3Dconnexion SpaceMouse ...", "ax": [0, -0.5, 0, 0, 0, 0],
           "bt": [0, 0]} | null,                      # a SpaceMouse (non-standard)
     "k": ["KeyW"],          # keys held (KeyboardEvent.code), only the mapped ones
     "p": {"d": 1,           # the phone page (/?phone=1), or absent: dead-man held,
           "o": [30.0, 45.0, -5.0] | null,  # DeviceOrientation alpha, beta, gamma [deg]
           "v": [0.2, 0.9, 0.0],            # touch pad right, forward; strip up: [-1, 1]
           "e": 0.4 | null},                # the ε slider (null: not touched yet)
     "h": 0,                 # 1: the tab is hidden (visibilitychange): dead-man
     "e": [1, 0, 0, 0],      # serve --collect: episode actions pressed since the page
                             # loaded (start, success, failed, discarded): counts
     "t": 1766628000123.5}   # Date.now() when the state was read [ms] (latency only)

:func:`parse_device_state` checks it (anything a client sends: bounded, finite, one
line on error) and :func:`device_sample` turns it into a
:class:`~mmteleop.runtime.master.MasterSample` through an
:class:`~mmteleop.runtime.input_map.InputMap`.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, replace
from typing import Any

from mmteleop.exceptions import InputError
from mmteleop.runtime.attitude import orientation_quat
from mmteleop.runtime.input_map import (
    EPISODE_ACTIONS,
    MAX_AXES,
    MAX_BUTTONS,
    PRESSED,
    InputMap,
    gamepad_source,
)
from mmteleop.runtime.master import MasterSample

MAX_PAYLOAD = 2048
"""Longest accepted message [characters]."""
MAX_KEYS = 16
"""Most keys held at once that are read."""
MAX_PRESSES = 10**9
"""Largest press count accepted."""


@dataclass(frozen=True)
class PhoneState:
    """What the phone page sends (see the module docstring and ``docs/devices.md``).

    Attributes:
        deadman: True while its dead-man area is held.
        angles: DeviceOrientation ``(alpha, beta, gamma)`` [deg], or None (no event yet,
            or no secure context).
        velocity: Touch pad and strip (3,): right, forward (the view's), up, in [-1, 1].
        eps: The ε slider in [0, 1], or None (not touched since the page loaded).
    """

    deadman: bool = False
    angles: tuple[float, float, float] | None = None
    velocity: tuple[float, float, float] = (0.0, 0.0, 0.0)
    eps: float | None = None

    def sample(self) -> MasterSample:
        """The phone as a master: the pad's velocity in the view frame, the attitude
        (absolute-relative: :mod:`mmteleop.runtime.attitude`), ε absolute."""
        att = None if self.angles is None else tuple(float(x) for x in
                                                    orientation_quat(*self.angles))
        axes = self.velocity + (() if self.angles is None else self.angles)
        return MasterSample(linear=self.velocity, eps=self.eps, deadman=self.deadman,
                            attitude=att, axes=axes)  # type: ignore[arg-type]


def _phone(value: Any) -> PhoneState | None:
    if value is None:
        return None
    if not isinstance(value, dict):
        raise InputError("device state: p must be an object or null")
    angles = value.get("o")
    if angles is not None:
        a = _numbers(angles, 3, -360.0, "p.o", hi=360.0)
        if len(a) != 3:
            raise InputError("device state: p.o must be 3 angles [deg] or null")
        angles = a
    v = _numbers(value.get("v", [0, 0, 0]), 3, -1.0, "p.v")
    if len(v) != 3:
        raise InputError("device state: p.v must be 3 numbers")
    eps = value.get("e")
    if eps is not None:
        eps = _numbers([eps], 1, 0.0, "p.e")[0]
    return PhoneState(bool(value.get("d")), angles, v, eps)  # type: ignore[arg-type]


@dataclass(frozen=True)
class DeviceState:
    """One message of a browser's device script (see the module docstring).

    Attributes:
        gamepad_id: The gamepad's name (at most 60 characters), or None: none connected.
        axes: Its axes, each in [-1, 1].
        buttons: Its buttons' values, each in [0, 1].
        keys: The mapped keys held.
        hidden: True if the tab is hidden.
        t_ms: The browser's ``Date.now()`` when read [ms], or None.
        presses: The episode actions' press counts since the page loaded, in the order
            of :data:`~mmteleop.runtime.input_map.EPISODE_ACTIONS` (``()``: none sent).
        phone: The phone page's controls, or None (not the phone page).
    """

    gamepad_id: str | None = None
    axes: tuple[float, ...] = ()
    buttons: tuple[float, ...] = ()
    keys: frozenset[str] = frozenset()
    hidden: bool = False
    t_ms: float | None = None
    presses: tuple[int, ...] = ()
    space_id: str | None = None
    """The SpaceMouse's name (at most 60 characters), or None: none connected."""
    space_axes: tuple[float, ...] = ()
    """Its six axes (tx, ty, tz, rx, ry, rz, as Chromium gives them), each in [-1, 1]."""
    space_buttons: tuple[float, ...] = ()
    """Its buttons' values, each in [0, 1]."""
    phone: PhoneState | None = None
    """The phone page's controls (``/?phone=1``), or None: not a phone page."""


def _pad(pad: Any, name: str) -> tuple[str | None, tuple[float, ...], tuple[float, ...]]:
    """A device object ``{"id", "ax", "bt"}`` (or None) as its id, axes and buttons."""
    if pad is None:
        return None, (), ()
    if not isinstance(pad, dict):
        raise InputError(f"device state: {name} must be an object or null")
    return (str(pad.get("id", "gamepad"))[:60] or "gamepad",
            _numbers(pad.get("ax", []), MAX_AXES, -1.0, "ax"),
            _numbers(pad.get("bt", []), MAX_BUTTONS, 0.0, "bt"))


def _numbers(value: Any, n: int, lo: float, name: str,
             hi: float = 1.0) -> tuple[float, ...]:
    if not isinstance(value, list) or len(value) > n:
        raise InputError(f"device state: {name} must be a list of at most {n} numbers")
    out = []
    for x in value:
        if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
            raise InputError(f"device state: {name} must be finite numbers")
        out.append(min(hi, max(lo, float(x))))
    return tuple(out)


def parse_device_state(text: Any) -> DeviceState:
    """The :class:`DeviceState` in ``text``.

    Raises:
        InputError: not such a message (too long, not JSON, wrong types), one line.
    """
    if not isinstance(text, str) or len(text) > MAX_PAYLOAD:
        raise InputError("device state: not a string of at most 2048 characters")
    try:
        data = json.loads(text)
    except ValueError:
        raise InputError("device state: not JSON") from None
    if not isinstance(data, dict):
        raise InputError("device state: not a JSON object")
    pad = data.get("g")
    gid: str | None = None
    axes: tuple[float, ...] = ()
    buttons: tuple[float, ...] = ()
    if pad is not None:
        if not isinstance(pad, dict):
            raise InputError("device state: g must be an object or null")
        gid = str(pad.get("id", "gamepad"))[:60] or "gamepad"
        axes = _numbers(pad.get("ax", []), MAX_AXES, -1.0, "ax")
        buttons = _numbers(pad.get("bt", []), MAX_BUTTONS, 0.0, "bt")
    keys = data.get("k", [])
    if not isinstance(keys, list) or len(keys) > MAX_KEYS or not all(
            isinstance(k, str) and len(k) <= 24 for k in keys):
        raise InputError(f"device state: k must be at most {MAX_KEYS} key names")
    t = data.get("t")
    t_ms = float(t) if isinstance(t, (int, float)) and math.isfinite(t) else None
    presses = data.get("e", [])
    if not isinstance(presses, list) or len(presses) > len(EPISODE_ACTIONS) or not all(
            type(n) is int and 0 <= n <= MAX_PRESSES for n in presses):
        raise InputError(f"device state: e must be at most {len(EPISODE_ACTIONS)} press "
                         "counts")
    space = _pad(data.get("s"), "s")
    return DeviceState(gid, axes, buttons, frozenset(keys), bool(data.get("h")), t_ms,
                       tuple(presses), *space, phone=_phone(data.get("p")))


def new_presses(before: tuple[int, ...], now: tuple[int, ...]) -> list[str]:
    """The episode actions pressed between two states' press counts (each once, in the
    order of :data:`~mmteleop.runtime.input_map.EPISODE_ACTIONS`; a count that went
    down, a reloaded script's, is no press)."""
    return [a for i, a in enumerate(EPISODE_ACTIONS)
            if i < len(now) and now[i] > (before[i] if i < len(before) else 0)]


def spacemouse_sample(state: DeviceState, input_map: InputMap,
                      dead_zone: float | None = None) -> MasterSample | None:
    """The SpaceMouse's sample (None: no SpaceMouse). A SpaceMouse springs back to
    the centre and has no button to spare, so, unless ``[spacemouse]`` binds a
    ``deadman``, the dead-man is held while any bound motion is deflected beyond the
    dead zone (``dead_zone``, default ``settings.dead_zone``) or an ε button is held:
    let go of the cap, and the target holds."""
    if state.space_id is None:
        return None
    smap = input_map.spacemouse
    source = gamepad_source(state.space_axes, state.space_buttons)
    sample = smap.sample(source, state.space_axes + state.space_buttons)
    if smap.bindings.get("deadman"):
        return sample
    dz = input_map.settings.dead_zone if dead_zone is None else dead_zone
    moved = any(abs(x) > dz for x in (*sample.linear, *sample.angular))
    eps = any(smap.value(k, source) >= PRESSED for k in ("eps_up", "eps_down"))
    return replace(sample, deadman=moved or eps)


def device_sample(state: DeviceState, input_map: InputMap,
                  prefer: str | None = None,
                  dead_zone: float | None = None) -> tuple[str | None, MasterSample]:
    """The device that drives and its sample: the phone page's while its dead-man is
    held, else the gamepad while its dead-man is held, else the SpaceMouse while it is
    deflected (:func:`spacemouse_sample`), else the keyboard while a mapped key is held,
    else (nothing held) ``prefer`` or whichever is there, with the dead-man released. A
    hidden tab drives nothing.

    Returns:
        ``(device, sample)``: device ``"phone"``, ``"gamepad"``, ``"spacemouse"``,
        ``"keyboard"`` or None (none present).
    """
    if state.hidden:
        return prefer, MasterSample()
    if state.phone is not None:
        phone = state.phone.sample()
        if phone.deadman:
            return "phone", phone
    pad = None
    if state.gamepad_id is not None:
        raw = state.axes + state.buttons
        pad = input_map.gamepad.sample(gamepad_source(state.axes, state.buttons), raw)
        if pad.deadman:
            return "gamepad", pad
    space = spacemouse_sample(state, input_map, dead_zone)
    if space is not None and space.deadman:
        return "spacemouse", space
    held = {k: 1.0 for k in state.keys}
    keys = input_map.keyboard.sample(held, tuple(float(k in held) for k in
                                                 input_map.keyboard.sources()))
    if keys.deadman:
        return "keyboard", keys
    return _idle(pad, space, prefer, state.phone is not None)


def _idle(pad: MasterSample | None, space: MasterSample | None, prefer: str | None,
          phone: bool) -> tuple[str | None, MasterSample]:
    """Nothing held: ``prefer`` if it is there, else the gamepad, else the SpaceMouse
    (their samples, the dead-man released), else the phone page (``phone``: this is
    one)."""
    if space is not None and (prefer == "spacemouse" or pad is None and prefer != "keyboard"):
        return "spacemouse", space
    if pad is not None and prefer != "keyboard":
        return "gamepad", pad
    if prefer is None and phone:
        prefer = "phone"
    return prefer, MasterSample()
