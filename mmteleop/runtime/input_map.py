"""The mapping from a device's raw axes, buttons and keys to a :class:`MasterSample`.

The default mapping (W3C Gamepad API *standard* layout, Xbox names; the keyboard by
``KeyboardEvent.code``):

============  ===========================  ==================
motion        gamepad                      keyboard
============  ===========================  ==================
dead-man      hold LT                      (any mapped key held)
right / left  left stick x                 D / A
forward/back  left stick y                 W / S
up / down     right stick y                R / F
yaw           right stick x                Q / E
pitch         D-pad up / down              I / K
roll          RB / LB                      L / J
ε             RT (absolute: released = 0)  X / Z (up / down, as a rate)
============  ===========================  ==================

Forward is the camera's view direction on the floor (the ``"view"`` frame of
:mod:`mmteleop.runtime.master`). ``serve --input-map FILE.toml`` replaces any part::

    [settings]            # MasterSettings: speed [m/s], rotation_rate [rad/s], ...
    speed = 0.4
    [gamepad]             # terms: a<N> (axis N), b<N> (button N), summed with + and -
    deadman = "b4"
    eps = ""              # no absolute ε: ...
    eps_up = "b7"         # ... a rate instead, up with RT and down with LT
    eps_down = "b6"
    [keyboard]            # terms: KeyboardEvent.code names ("KeyW", "ArrowUp", "Space")
    up = "Space - ShiftLeft"

Every error is one line naming the file and the key.

A 3Dconnexion SpaceMouse (the Gamepad API's non-standard mapping, six axes and two
buttons) has a ``[spacemouse]`` table of its own, with the same terms
(:data:`DEFAULT_SPACEMOUSE`: the cap moves and turns the target the way it is pushed
and turned; no dead-man button: a deflection beyond the dead zone is the dead-man; the
two buttons move ε down / up as a rate).

The episode actions of ``serve --collect`` (:data:`EPISODE_ACTIONS`) have keys and
buttons of their own, fixed and kept out of the driving map (:data:`EPISODE_KEYS`:
Shift + N / Y / M / Backspace; :data:`EPISODE_BUTTONS`: Back held + Start / A / B / X);
a map that binds one of them is refused.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from mmteleop.exceptions import InputError, UsageError
from mmteleop.runtime.master import MasterSample, MasterSettings

try:
    import tomllib
except ModuleNotFoundError:  # pragma: no cover - Python 3.10
    import tomli as tomllib

MOTIONS = ("right", "forward", "up", "pitch", "roll", "yaw")
"""The ``"view"`` frame's components, linear then angular (``right`` is x, ...)."""
BINDINGS = (*MOTIONS, "deadman", "eps", "eps_up", "eps_down")
"""The keys of a ``[gamepad]`` or ``[keyboard]`` table."""
PRESSED = 0.5
"""A button (or key) counts as held from this value on (analog triggers: half-way)."""
MAX_AXES, MAX_BUTTONS = 16, 32
"""The largest gamepad axis and button counts read."""

Term = tuple[float, str]
"""One term of a binding: its sign (+1 / -1) and its source (``"a0"``, ``"b7"``,
``"KeyW"``)."""

_GAMEPAD_TERM = re.compile(r"^[ab](\d{1,2})$")
_KEY_TERM = re.compile(r"^[A-Za-z][A-Za-z0-9]{0,23}$")
PAD_NAMES = {
    "a0": "left stick x", "a1": "left stick y", "a2": "right stick x", "a3": "right stick y",
    "b0": "A", "b1": "B", "b2": "X", "b3": "Y", "b4": "LB", "b5": "RB", "b6": "LT",
    "b7": "RT", "b8": "Back", "b9": "Start", "b10": "left stick press",
    "b11": "right stick press", "b12": "D-pad up", "b13": "D-pad down",
    "b14": "D-pad left", "b15": "D-pad right", "b16": "Home",
}
"""The standard mapping's names of axes and buttons (Xbox layout)."""

EPISODE_ACTIONS = ("start", "success", "failed", "discarded")
"""The episode actions of ``serve --collect``: start, save (success), mark failed,
discard (the order of :data:`EPISODE_KEYS`, :data:`EPISODE_BUTTONS` and of a device
state's press counts)."""
EPISODE_KEYS = ("KeyN", "KeyY", "KeyM", "Backspace")
"""Their keys (``KeyboardEvent.code``), each with Shift held (no Ctrl, Alt or Meta):
N(ew), Y(es: success), M(ark failed), Backspace (discard); none is a driving key."""
EPISODE_HOLD = "b8"
"""The gamepad button held for an episode action (Back / View / Select / Share)."""
EPISODE_BUTTONS = ("b9", "b0", "b1", "b2")
"""Their gamepad buttons, pressed while :data:`EPISODE_HOLD` is held: Start, A (Xbox
green: success), B (red: failed), X."""
_RESERVED = {True: {EPISODE_HOLD, *EPISODE_BUTTONS}, False: set(EPISODE_KEYS)}
SPACE_NAMES = {
    "a0": ("cap right", "cap left"), "a1": ("cap pulled", "cap pushed away"),
    "a2": ("cap pushed down", "cap lifted"), "a3": ("cap tilted back", "cap tilted forward"),
    "a4": ("cap tilted left", "cap tilted right"),
    "a5": ("cap twisted clockwise", "cap twisted counter-clockwise"),
    "b0": ("left button", "left button"), "b1": ("right button", "right button"),
}
"""The SpaceMouse's axes and buttons as Chromium reports them (HID order: tx, ty, tz,
rx, ry, rz; x right, y towards the operator, z down, rotations right-handed about
them), each with what makes it positive and negative (for the help)."""


def episode_help_rows() -> list[tuple[str, str, str]]:
    """``(action, gamepad, keyboard)`` of the episode actions, for the page's help."""
    what = ("start an episode", "save it (success)", "mark it failed", "discard it")
    hold = PAD_NAMES[EPISODE_HOLD]
    return [(w, f"hold {hold} + {PAD_NAMES[b]}", f"Shift + {_label(k)}")
            for w, b, k in zip(what, EPISODE_BUTTONS, EPISODE_KEYS)]


def parse_binding(text: Any, gamepad: bool, where: str) -> tuple[Term, ...]:
    """``"b12 - b13"`` as its terms; ``""`` as none.

    Raises:
        UsageError: not a string of terms (``where`` names the key).
    """
    if not isinstance(text, str) or len(text) > 200:
        raise UsageError(f"{where} must be a string such as \"a0\" or \"b12 - b13\"")
    terms: list[Term] = []
    sign: float | None = 1.0
    tokens = re.findall(r"[+-]|[^\s+-]+", text)
    for token in tokens:
        if token in "+-":
            if sign is not None and terms:  # two signs in a row
                raise UsageError(f"{where}: cannot read {text!r} (terms joined by + and -)")
            sign = (sign or 1.0) * (-1.0 if token == "-" else 1.0)
            continue
        if sign is None:  # two terms without a sign between them
            raise UsageError(f"{where}: cannot read {text!r} (terms joined by + and -)")
        ok = _GAMEPAD_TERM.match(token) if gamepad else _KEY_TERM.match(token)
        if ok is None or (gamepad and int(ok.group(1)) >= (
                MAX_AXES if token[0] == "a" else MAX_BUTTONS)):
            kind = ("a<N> (axis, N < 16) or b<N> (button, N < 32)" if gamepad
                    else "a KeyboardEvent.code such as KeyW or ArrowUp")
            raise UsageError(f"{where}: {token!r} is not {kind}")
        terms.append((sign, token))
        sign = None
    if tokens and sign is not None:  # ends with a sign
        raise UsageError(f"{where}: cannot read {text!r} (terms joined by + and -)")
    return tuple(terms)


@dataclass(frozen=True)
class DeviceMap:
    """One device's bindings: each a tuple of :data:`Term` s, summed and clipped.

    Attributes:
        device: ``"gamepad"``, ``"keyboard"`` or ``"spacemouse"``.
        bindings: By name (:data:`BINDINGS`); a missing or empty one is unbound.
    """

    device: str
    bindings: Mapping[str, tuple[Term, ...]] = field(default_factory=dict)

    def value(self, name: str, source: Mapping[str, float]) -> float:
        """The binding ``name``'s value for the raw ``source`` values, in [-1, 1]."""
        x = sum(sign * float(source.get(src, 0.0)) for sign, src in self.bindings.get(name, ()))
        return min(1.0, max(-1.0, x)) if math.isfinite(x) else 0.0

    def sample(self, source: Mapping[str, float], axes: tuple[float, ...] = ()) -> MasterSample:
        """The :class:`MasterSample` of the raw ``source`` (``{"a0": 0.5, "b6": 1}``, or
        keys held ``{"KeyW": 1}``)."""
        v = [self.value(m, source) for m in MOTIONS]
        dead = self.bindings.get("deadman", ())
        if dead:
            held = self.value("deadman", source) >= PRESSED
        else:  # no dead-man button: any bound input held is one
            held = any(abs(float(source.get(src, 0.0))) >= PRESSED
                       for terms in self.bindings.values() for _, src in terms)
        absolute = self.bindings.get("eps", ())
        eps = self.value("eps", source) if absolute else None
        rate = float(self.value("eps_up", source) - self.value("eps_down", source))
        return MasterSample(linear=(v[0], v[1], v[2]), angular=(v[3], v[4], v[5]),
                            eps=None if eps is None else max(0.0, eps), eps_rate=rate,
                            deadman=held, axes=axes)

    def sources(self) -> list[str]:
        """Every raw source bound (keys the browser must watch, in order)."""
        seen: dict[str, None] = {}
        for terms in self.bindings.values():
            for _, src in terms:
                seen[src] = None
        return list(seen)

    def help_rows(self) -> list[tuple[str, str]]:
        """``(what, how)`` for the help overlay, one row per bound input: what makes the
        motion positive, then (after " / ") what makes it negative."""
        rows = []
        label = _space_label if self.device == "spacemouse" else _label
        for name in ("deadman", *MOTIONS, "eps", "eps_up", "eps_down"):
            terms = self.bindings.get(name, ())
            if not terms:
                continue
            pos = [label(src, sign) for sign, src in terms if sign > 0 or src[0] == "a"]
            neg = [label(src, -sign) for sign, src in terms if sign < 0 or src[0] == "a"]
            how = " + ".join(pos)
            if name in MOTIONS or name in ("eps_up", "eps_down"):
                how = " / ".join(x for x in (how, " + ".join(neg)) if x)
            rows.append((_WHAT[name], how))
        if not self.bindings.get("deadman"):
            rows.insert(0, (_WHAT["deadman"], "cap pushed past the dead zone, or a "
                            "button held" if self.device == "spacemouse"
                            else "any key below held"))
        return rows


_WHAT = {
    "right": "right / left", "forward": "forward (the camera's view) / back",
    "up": "up / down", "pitch": "pitch up / down (about the view's right)",
    "roll": "roll right / left (about the view direction)",
    "yaw": "yaw left / right (about the vertical)",
    "deadman": "dead-man (hold to drive)", "eps": "ε (absolute)", "eps_up": "ε up",
    "eps_down": "ε down",
}


_STICK_WAYS = {"a0": ("right", "left"), "a1": ("down", "up"), "a2": ("right", "left"),
               "a3": ("down", "up")}


def _label(src: str, sign: float = 1.0) -> str:
    """A source's name for the help: a stick's axis with the way it is pushed."""
    if src in _STICK_WAYS:
        ways = _STICK_WAYS[src]
        stick = "L" if src in ("a0", "a1") else "R"
        return f"{stick} stick {ways[0] if sign > 0 else ways[1]}"
    if src in PAD_NAMES:
        return PAD_NAMES[src]
    for prefix in ("Key", "Digit"):
        if src.startswith(prefix) and len(src) > len(prefix):
            return src[len(prefix):]
    return src


def _space_label(src: str, sign: float = 1.0) -> str:
    """A SpaceMouse source's name for the help (the way it is pushed)."""
    ways = SPACE_NAMES.get(src)
    return src if ways is None else ways[0 if sign > 0 else 1]


def _bindings(table: Mapping[str, str], gamepad: bool) -> dict[str, tuple[Term, ...]]:
    return {k: parse_binding(v, gamepad, k) for k, v in table.items()}


DEFAULT_GAMEPAD = DeviceMap("gamepad", _bindings({
    "deadman": "b6", "right": "a0", "forward": "-a1", "up": "-a3", "yaw": "-a2",
    "pitch": "b12 - b13", "roll": "b5 - b4", "eps": "b7"}, True))
DEFAULT_KEYBOARD = DeviceMap("keyboard", _bindings({
    "right": "KeyD - KeyA", "forward": "KeyW - KeyS", "up": "KeyR - KeyF",
    "yaw": "KeyQ - KeyE", "pitch": "KeyI - KeyK", "roll": "KeyL - KeyJ",
    "eps_up": "KeyX", "eps_down": "KeyZ"}, False))
DEFAULT_SPACEMOUSE = DeviceMap("spacemouse", _bindings({
    "right": "a0", "forward": "-a1", "up": "-a2", "pitch": "a3", "roll": "-a4",
    "yaw": "-a5", "eps_up": "b1", "eps_down": "b0"}, True))
"""The SpaceMouse's default: push the cap away and the target moves forward (the
view's direction), lift it and the target goes up, tilt it forward (away) and the target
pitches down, twist it counter-clockwise (seen from above) and the target yaws left; the
right button raises ε, the left one lowers it (a rate). No dead-man button: see
:func:`~mmteleop.runtime.device_state.spacemouse_sample`."""


@dataclass(frozen=True)
class InputMap:
    """The devices' mappings and the integrator's settings.

    Attributes:
        gamepad: The gamepad's bindings (standard mapping).
        keyboard: The keyboard's bindings.
        settings: Speeds, dead zone, rate cap (:class:`MasterSettings`).
        source: ``"default"`` or the file it was read from.
        spacemouse: The SpaceMouse's bindings (:data:`DEFAULT_SPACEMOUSE`).
    """

    gamepad: DeviceMap = DEFAULT_GAMEPAD
    keyboard: DeviceMap = DEFAULT_KEYBOARD
    settings: MasterSettings = MasterSettings()
    source: str = "default"
    spacemouse: DeviceMap = DEFAULT_SPACEMOUSE

    def describe(self) -> dict[str, Any]:
        """Plain values for a recording's metadata (the mapping in use)."""
        def table(d: DeviceMap) -> dict[str, str]:
            return {k: " ".join(("-" if s < 0 else "+") + src for s, src in v)
                    for k, v in d.bindings.items() if v}

        return {"source": self.source, "gamepad": table(self.gamepad),
                "keyboard": table(self.keyboard),
                "spacemouse": table(self.spacemouse),
                "settings": {f.name: getattr(self.settings, f.name)
                             for f in fields(self.settings)}}


def _merge(base: DeviceMap, table: Any, gamepad: bool, where: str,
           reserved: bool = True) -> DeviceMap:
    if not isinstance(table, Mapping):
        raise UsageError(f"{where} must be a table")
    unknown = sorted(set(table) - set(BINDINGS))
    if unknown:
        raise UsageError(f"{where}: unknown key {unknown[0]!r}; use one of "
                         f"{', '.join(BINDINGS)}")
    merged = dict(base.bindings)
    merged.update({k: parse_binding(v, gamepad, f"{where}.{k}") for k, v in table.items()})
    for k in table:
        taken = [src for _, src in merged[k] if reserved and src in _RESERVED[gamepad]]
        if taken:
            raise UsageError(f"{where}.{k}: {taken[0]!r} is kept for the episode actions "
                             "(docs/devices.md#episode-actions)")
    if "eps" in table and merged.get("eps") and ("eps_up" in table or "eps_down" in table):
        raise UsageError(f"{where}: give eps (absolute) or eps_up / eps_down (a rate), "
                         "not both")
    if merged.get("eps") and ("eps_up" in table or "eps_down" in table):
        merged["eps"] = ()  # a rate given: the default absolute trigger is dropped
    return replace(base, bindings=merged)


def _settings(table: Any, where: str) -> MasterSettings:
    if not isinstance(table, Mapping):
        raise UsageError(f"{where} must be a table")
    names = [f.name for f in fields(MasterSettings)]
    unknown = sorted(set(table) - set(names))
    if unknown:
        raise UsageError(f"{where}: unknown key {unknown[0]!r}; use one of {', '.join(names)}")
    try:
        return MasterSettings(**table)
    except (InputError, TypeError) as exc:
        raise UsageError(f"{where}: {exc}") from None


def parse_input_map(data: Mapping[str, Any], source: str = "default") -> InputMap:
    """An :class:`InputMap` from a TOML document's tables (missing parts: defaults).

    Raises:
        UsageError: an unknown table or key, or a value that does not parse (one line).
    """
    unknown = sorted(set(data) - {"settings", "gamepad", "keyboard", "spacemouse"})
    if unknown:
        raise UsageError(f"input map {source}: unknown table {unknown[0]!r}; use "
                         "settings, gamepad, keyboard, spacemouse")
    pre = f"input map {source}: "
    return InputMap(
        gamepad=_merge(DEFAULT_GAMEPAD, data.get("gamepad", {}), True, pre + "gamepad"),
        keyboard=_merge(DEFAULT_KEYBOARD, data.get("keyboard", {}), False, pre + "keyboard"),
        settings=_settings(data.get("settings", {}), pre + "settings"),
        source=source,
        spacemouse=_merge(DEFAULT_SPACEMOUSE, data.get("spacemouse", {}), True,
                          pre + "spacemouse", reserved=False))


def load_input_map(path: str | Path) -> InputMap:
    """Read ``serve --input-map FILE.toml``.

    Raises:
        UsageError: missing, not TOML, or not a valid map (one line).
    """
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise UsageError(f"input map not found: {path}") from None
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise UsageError(f"cannot read input map {path}: {' '.join(str(exc).split())}") from None
    return parse_input_map(data, str(path))


def gamepad_source(axes: Sequence[float], buttons: Sequence[float]) -> dict[str, float]:
    """The raw values of a standard gamepad by term name (``{"a0": ..., "b6": ...}``)."""
    out = {f"a{i}": float(x) for i, x in enumerate(axes[:MAX_AXES])}
    out.update({f"b{i}": float(x) for i, x in enumerate(buttons[:MAX_BUTTONS])})
    return out
