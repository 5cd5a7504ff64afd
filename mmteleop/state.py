"""The per-step state message: what one control step did (recorded, plotted, exported)."""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from itertools import repeat
from operator import attrgetter
from typing import Any

import numpy as np
import orjson

SCHEMA_NAME = "mmteleop.State"
"""MCAP schema name of :class:`StepState` messages."""
SCHEMA_VERSION = 1
"""Version of the state message and recording layout; bumped on incompatible change."""
STATE_TOPIC = "/mmteleop/state"
"""MCAP topic of the state messages."""

_VECTOR_FIELDS: dict[str, int] = {
    "p_world_target": 3,
    "q_world_target": 4,
    "p_world_ee": 3,
    "q_world_ee": 4,
    "e_p": 3,
    "e_o": 3,
    "base": 3,
    "q": 8,
    "dq": 8,
}
_VARIABLE_FIELDS = frozenset({"q", "dq"})
"""Vector fields whose length is the robot's number of section joints (8 for the embedded
robot; any for a described one, docs/robots.md): every message of a recording has the
same length, the one of its first message."""
_SCALAR_FIELDS = ("t", "eps", "v_x", "omega", "v_y")
_OPTIONAL_SCALAR_FIELDS: dict[str, float] = {"velocity_scale": 1.0}
"""Scalars added after the first recordings: defaulted when a message lacks them."""
_OPTIONAL_STRING_FIELDS: dict[str, str] = {"eps_source": "manual"}
"""Strings added after the first recordings: defaulted when a message lacks them."""


_NUMBER_FIELDS = (*_SCALAR_FIELDS, *_OPTIONAL_SCALAR_FIELDS)
"""The scalar fields, in the order of :meth:`StepState.to_json_dict` (``velocity_scale``
last): the columns of the batch encoder's scalar matrix."""
_get_numbers = attrgetter(*_NUMBER_FIELDS)
_VECTOR_GETTERS = tuple((attrgetter(name), n) for name, n in _VECTOR_FIELDS.items())
_STRING_GETTERS = tuple(attrgetter(name) for name in _OPTIONAL_STRING_FIELDS)
_FLOAT64 = np.dtype(np.float64)
_ORJSON_NUMPY = orjson.OPT_SERIALIZE_NUMPY


def _json_prefixes() -> tuple[tuple[bytes, ...], bytes]:
    """The JSON text before each field's value and after the last one.

    In the order of :meth:`StepState.to_json_dict`: ``b'{"t":'``, ``b',"eps":'``, ...,
    ``b',"p_world_target":['``, ``b'],"q_world_target":['``, ..., ``b',"eps_source":'``;
    then ``b"}"``.
    """
    kinds = (
        [(name, "number") for name in _SCALAR_FIELDS]
        + [(name, "vector") for name in _VECTOR_FIELDS]
        + [(name, "number") for name in _OPTIONAL_SCALAR_FIELDS]
        + [(name, "string") for name in _OPTIONAL_STRING_FIELDS]
    )
    prefixes = []
    previous = ""
    for i, (name, kind) in enumerate(kinds):
        text = "{" if i == 0 else ("]," if previous == "vector" else ",")
        text += json.dumps(name) + ":" + ("[" if kind == "vector" else "")
        prefixes.append(text.encode())
        previous = kind
    return tuple(prefixes), ("]}" if previous == "vector" else "}").encode()


_JSON_PREFIXES, _JSON_END = _json_prefixes()


def _vec(n: int) -> Any:
    return field(default_factory=lambda: np.zeros(n))


@dataclass(frozen=True)
class StepState:
    """One control step: the state at its start and the inputs applied during it.

    SI units, radians, quaternions ``(w, x, y, z)``.

    Attributes:
        t: Simulated time [s].
        eps: The weighting variable ``epsilon`` in [0, 1] used for this step.
        p_world_target: Desired operating-end position ``x_rd`` in the world frame [m], (3,).
        q_world_target: Desired orientation, unit quaternion wxyz, (4,).
        p_world_ee: Operating-end position ``x_r`` in the world frame [m], (3,).
        q_world_ee: Operating-end orientation, unit quaternion wxyz, (4,).
        e_p: Position error ``x_rd - x_r`` (eq. 18), world frame [m], (3,).
        e_o: Vector part ``e_v`` of the quaternion error (eq. 20), (3,).
        base: Platform pose ``q_M = (x, y, phi)`` (eq. 3) [m, m, rad], (3,).
        v_x: Forward velocity of the platform applied this step [m/s].
        omega: Yaw rate of the platform applied this step [rad/s].
        v_y: Lateral slip velocity applied this step (eq. 4), a disturbance [m/s].
        q: Arm joint positions ``q_1 .. q_8`` [rad], (8,); for a described robot
            (docs/robots.md) its section joints' positions in input order, (n,).
        dq: Arm joint velocities applied this step (after the joint-limit clip) [rad/s],
            (8,); for a described robot its section joints' velocities, (n,).
        velocity_scale: Factor in (0, 1] by which the controller scaled ``eta`` down to
            meet the velocity limits (1: not limited).
        eps_source: Where ``eps`` came from: ``"manual"`` (operator), ``"scripted"``
            (a scenario's timeline) or the name of an automatic policy
            (``"reach"``, ``"manipulability"``; see :mod:`mmteleop.control.policies`).
    """

    t: float = 0.0
    eps: float = 0.0
    p_world_target: np.ndarray = _vec(3)
    q_world_target: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0, 0.0]))
    p_world_ee: np.ndarray = _vec(3)
    q_world_ee: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0, 0.0]))
    e_p: np.ndarray = _vec(3)
    e_o: np.ndarray = _vec(3)
    base: np.ndarray = _vec(3)
    v_x: float = 0.0
    omega: float = 0.0
    v_y: float = 0.0
    q: np.ndarray = _vec(8)
    dq: np.ndarray = _vec(8)
    velocity_scale: float = 1.0
    eps_source: str = "manual"

    def to_json_dict(self) -> dict[str, Any]:
        """Plain-JSON form: floats and lists of floats, keyed by attribute name."""
        out: dict[str, Any] = {name: float(getattr(self, name)) for name in _SCALAR_FIELDS}
        for name in _VECTOR_FIELDS:
            out[name] = [float(v) for v in getattr(self, name)]
        for name in _OPTIONAL_SCALAR_FIELDS:
            out[name] = float(getattr(self, name))
        for name in _OPTIONAL_STRING_FIELDS:
            out[name] = str(getattr(self, name))
        return out

    def to_json_bytes(self) -> bytes:
        """``json.dumps(self.to_json_dict(), separators=(",", ":")).encode()``.

        The reference encoding of one state; the recorder encodes many at once with
        :func:`encode_json_batch` (the same values, faster).
        """
        return json.dumps(self.to_json_dict(), separators=(",", ":")).encode()

    @classmethod
    def from_json_dict(cls, data: dict[str, Any]) -> StepState:
        """Inverse of :meth:`to_json_dict`.

        ``velocity_scale`` and ``eps_source`` may be absent (older recordings): they
        default to 1 and ``"manual"``.

        Raises:
            ValueError: a field is missing or has the wrong length or type.
        """
        try:
            kwargs: dict[str, Any] = {name: float(data[name]) for name in _SCALAR_FIELDS}
            for name, n in _VECTOR_FIELDS.items():
                arr = np.asarray(data[name], dtype=float)
                if name in _VARIABLE_FIELDS and arr.ndim == 1:
                    pass
                elif arr.shape != (n,):
                    raise ValueError(f"field {name!r} must have {n} numbers, got {arr.shape}")
                kwargs[name] = arr
            for name, default in _OPTIONAL_SCALAR_FIELDS.items():
                kwargs[name] = float(data.get(name, default))
            for name, text in _OPTIONAL_STRING_FIELDS.items():
                value = data.get(name, text)
                if not isinstance(value, str):
                    raise ValueError(f"field {name!r} must be a string, got {value!r}")
                kwargs[name] = value
        except KeyError as exc:
            raise ValueError(f"state message misses field {exc.args[0]!r}") from None
        except (TypeError, ValueError) as exc:
            raise ValueError(f"bad state message: {exc}") from None
        return cls(**kwargs)


class _NotFast(Exception):
    """A batch holds something the fast encoder does not take (odd types or shapes)."""


def _json_numbers(values: np.ndarray) -> bytes:
    """orjson's JSON array of a C-contiguous float64 array (NaN and infinities as ``null``)."""
    return orjson.dumps(values, option=_ORJSON_NUMPY)


def _stacks(values: np.ndarray, getter: tuple[Any, int], name: str, n: int) -> bool:
    """Whether a field's stacked values are float64 (n, size) (any size > 0 for q, dq)."""
    if values.dtype != _FLOAT64 or values.ndim != 2 or values.shape[0] != n:
        return False
    return values.shape[1] == getter[1] or (name in _VARIABLE_FIELDS and values.shape[1] > 0)


def _stacked(states: Sequence[StepState]
             ) -> tuple[np.ndarray, list[np.ndarray], list[list[str]]]:
    """The scalar matrix, the vector fields and the string fields of a batch.

    Raises:
        _NotFast: a state is of a class that overrides ``to_json_dict``, or a field's
            values do not stack into a float64 array of the field's shape, or a string
            field is not a ``str``.
    """
    n = len(states)
    for cls in set(map(type, states)):
        if getattr(cls, "to_json_dict", None) is not StepState.to_json_dict:
            raise _NotFast
    try:
        # float64 arrays: numpy converts each value as float() does (a float32, int or
        # bool exactly as to_json_dict's float(v)); anything else (str, object, ragged
        # shapes) gives another dtype or shape, or raises.
        numbers = np.array(list(map(_get_numbers, states)))
        vectors = [np.array(list(map(get, states))) for get, _ in _VECTOR_GETTERS]
    except (TypeError, ValueError, OverflowError):
        raise _NotFast from None
    if numbers.dtype != _FLOAT64 or numbers.shape != (n, len(_NUMBER_FIELDS)):
        raise _NotFast
    if not all(map(_stacks, vectors, _VECTOR_GETTERS, _VECTOR_FIELDS, repeat(n))):
        raise _NotFast
    strings = [list(map(get, states)) for get in _STRING_GETTERS]
    if any(set(map(type, texts)) != {str} for texts in strings):
        raise _NotFast
    return numbers, vectors, strings


def _encode_fast(states: Sequence[StepState], t: np.ndarray | None) -> list[bytes]:
    """:func:`encode_json_batch` field by field, in a few calls per batch.

    Raises:
        _NotFast: see :func:`_stacked`.
    """
    n = len(states)
    numbers, vectors, strings = _stacked(states)
    if t is not None:
        numbers[:, 0] = t
    # One orjson call per field: "[a,b,...]" for a scalar column, "[[a,b],[c,d],...]" for
    # a vector field; cut into one text per state.
    number_json = [_json_numbers(column) for column in np.ascontiguousarray(numbers.T)]
    vector_json = [_json_numbers(values) for values in vectors]
    # a finite float's text has no "n" (digits, "-", "+", ".", "e"): memchr for "null"
    non_finite = any(b"n" in text for text in (*number_json, *vector_json))
    number_texts = [text[1:-1].split(b",") for text in number_json]
    vector_texts = [text[2:-2].split(b"],[") for text in vector_json]
    string_texts = []
    for texts in strings:
        encoded = {text: json.dumps(text).encode() for text in set(texts)}
        string_texts.append(list(map(encoded.__getitem__, texts)))
    n_scalars = len(_SCALAR_FIELDS)
    fields = [*number_texts[:n_scalars], *vector_texts, *number_texts[n_scalars:], *string_texts]
    columns: list[Iterable[bytes]] = []
    for prefix, pieces in zip(_JSON_PREFIXES, fields, strict=True):
        columns += (repeat(prefix, n), pieces)
    columns.append(repeat(_JSON_END, n))
    messages = list(map(b"".join, zip(*columns)))
    if non_finite:  # orjson wrote a NaN or an infinity as null: json.dumps those states
        finite = np.isfinite(numbers).all(axis=1)
        for values in vectors:
            finite &= np.isfinite(values).all(axis=1)
        for i in np.flatnonzero(~finite).tolist():
            messages[i] = _retimed(states[i], t, i).to_json_bytes()
    return messages


def _retimed(state: StepState, t: np.ndarray | None, i: int) -> StepState:
    """``state`` with ``t[i]`` as its time (itself if ``t`` is None)."""
    return state if t is None else dataclasses.replace(state, t=float(t[i]))


def encode_json_batch(states: Sequence[StepState],
                      t: Sequence[float] | np.ndarray | None = None) -> list[bytes]:
    """The JSON message of each state: what the recorder writes, for many states at once.

    Each message is a compact JSON object that ``json.loads`` turns into exactly
    :meth:`StepState.to_json_dict` (every float bit for bit: a finite float is written
    as its shortest text that reads back to the same double, by ``orjson``; ``NaN`` and
    ``+-Infinity`` as ``json.dumps`` writes them), with the keys in the same order. The
    bytes are those of :meth:`StepState.to_json_bytes` except for the spelling of some
    numbers (``1e-07`` there is ``1e-7`` here).

    For a batch of states of the simulation (float64 arrays of the right lengths, float
    scalars, a ``str`` source) the values are stacked into one float64 array per field
    and formatted by ``orjson`` in one call per field, and the messages are assembled
    from the pieces without a Python loop per state (the cost per state against
    :meth:`StepState.to_json_bytes` is in docs/performance.md). A batch holding anything
    else (a subclass overriding ``to_json_dict``, a vector of another length or a
    non-numeric value, a non-string ``eps_source``) is encoded state by state with
    :meth:`StepState.to_json_bytes`; so is every state with a non-finite value.

    Args:
        states: The states, in any order.
        t: The time [s] to write for each state instead of its own ``t`` (the
            recorder's time since the recording started); None: their own.

    Returns:
        One message per state, in the same order.

    Raises:
        ValueError: ``t`` does not have one time per state.
    """
    if not states:
        return []
    times = None if t is None else np.asarray(t, dtype=np.float64)
    if times is not None and times.shape != (len(states),):
        raise ValueError(f"need {len(states)} times, got shape {times.shape}")
    try:
        return _encode_fast(states, times)
    except _NotFast:
        return [_retimed(state, times, i).to_json_bytes() for i, state in enumerate(states)]


def state_json_schema() -> dict[str, Any]:
    """JSON Schema (draft 2020-12) of :meth:`StepState.to_json_dict`, for the MCAP schema record."""
    props: dict[str, Any] = {name: {"type": "number"} for name in _SCALAR_FIELDS}
    for name, n in _VECTOR_FIELDS.items():
        props[name] = {"type": "array", "items": {"type": "number"}, "minItems": n, "maxItems": n}
        if name in _VARIABLE_FIELDS:  # one per section joint: 8 for the embedded robot
            props[name] = {"type": "array", "items": {"type": "number"}, "minItems": 1}
    required = list(props)
    for name in _OPTIONAL_SCALAR_FIELDS:
        props[name] = {"type": "number"}
    for name in _OPTIONAL_STRING_FIELDS:
        props[name] = {"type": "string"}
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": SCHEMA_NAME,
        "type": "object",
        "properties": props,
        "required": required,
    }
