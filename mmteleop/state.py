"""The per-step state message: what one control step did (recorded, plotted, exported)."""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from itertools import repeat
from operator import attrgetter
from typing import Any, TypeVar

import numpy as np
import orjson

from mmteleop.state_fields import Field, layout, number, table, table_doc, text, vector
from mmteleop.state_rows import RowBlock

SCHEMA_NAME = "mmteleop.State"
"""MCAP schema name of :class:`StepState` messages."""
SCHEMA_VERSION = 1
"""Version of the state message and recording layout; bumped on incompatible change."""
STATE_TOPIC = "/mmteleop/state"
"""MCAP topic of the state messages."""

_S = TypeVar("_S", bound="StepState")
_Q = ("qw", "qx", "qy", "qz")
_XYZ = ("x", "y", "z")


@dataclass(frozen=True)
class StepState:
    """One control step: the state at its start and the inputs applied during it.

    SI units, radians, quaternions ``(w, x, y, z)``. This class body is the field
    table of the recorded state (:mod:`mmteleop.state_fields`): the JSON, the
    shared ring's row, the history's columns and the CSV follow it. The attributes,
    with their units and shapes, are listed below (generated from the table).
    """

    t: float = number(0.0, "s", "Simulated time", csv="t", history=True)
    eps: float = number(0.0, "", "The weighting variable epsilon in [0, 1] used for this "
                        "step", csv="eps", history=True)
    p_world_target: np.ndarray = vector(
        3, "m", "Desired operating-end position x_rd in the world frame",
        csv=tuple(f"target_{a}" for a in _XYZ), history=True)
    q_world_target: np.ndarray = vector(
        4, "", "Desired orientation, unit quaternion wxyz", default=(1.0, 0.0, 0.0, 0.0),
        csv=tuple(f"target_{a}" for a in _Q))
    p_world_ee: np.ndarray = vector(
        3, "m", "Operating-end position x_r in the world frame",
        csv=tuple(f"ee_{a}" for a in _XYZ), history=True)
    q_world_ee: np.ndarray = vector(
        4, "", "Operating-end orientation, unit quaternion wxyz", default=(1.0, 0.0, 0.0, 0.0),
        csv=tuple(f"ee_{a}" for a in _Q))
    e_p: np.ndarray = vector(3, "m", "Position error x_rd - x_r (eq. 18), world frame",
                             csv=tuple(f"ep_{a}" for a in _XYZ), history=True)
    e_o: np.ndarray = vector(3, "", "Vector part e_v of the quaternion error (eq. 20)",
                             csv=tuple(f"eo_{a}" for a in _XYZ), history=True)
    base: np.ndarray = vector(3, "m, m, rad", "Platform pose q_M = (x, y, phi) (eq. 3)",
                              csv=("base_x", "base_y", "base_phi"), history=True)
    v_x: float = number(0.0, "m/s", "Forward velocity of the platform applied this step",
                        csv="v_x", history=True)
    omega: float = number(0.0, "rad/s", "Yaw rate of the platform applied this step",
                          csv="omega", history=True)
    v_y: float = number(0.0, "m/s", "Lateral slip velocity applied this step (eq. 4), a "
                        "disturbance", csv="v_y", history=True)
    q: np.ndarray = vector(None, "rad", "Arm joint positions q_1 .. q_8; for a described "
                           "robot (docs/robots.md) its section joints' positions in input "
                           "order", csv="q")
    dq: np.ndarray = vector(None, "rad/s", "Arm joint velocities applied this step (after "
                            "the joint-limit clip); for a described robot its section "
                            "joints' velocities", csv="dq", history=True)
    velocity_scale: float = number(1.0, "", "Factor in (0, 1] by which the controller "
                                   "scaled eta down to meet the velocity limits (1: not "
                                   "limited)", optional=True)
    eps_source: str = text("manual", "Where eps came from: 'manual' (operator), "
                           "'scripted' (a scenario's timeline) or the name of an automatic "
                           "policy ('reach', 'manipulability'; mmteleop.control.policies)",
                           codes=("manual", "scripted", "reach", "manipulability"),
                           optional=True)

    def to_json_dict(self) -> dict[str, Any]:
        """Plain-JSON form: floats and lists of floats (strings for string fields),
        keyed by attribute name, in the table's JSON order."""
        out: dict[str, Any] = {}
        for f in layout(type(self)).json_order:
            value = getattr(self, f.name)
            if f.kind == "number":
                out[f.name] = float(value)
            elif f.kind == "vector":
                out[f.name] = [float(v) for v in value]
            else:
                out[f.name] = str(value)
        return out

    def to_json_bytes(self) -> bytes:
        """``json.dumps(self.to_json_dict(), separators=(",", ":")).encode()``.

        The reference encoding of one state; the recorder encodes many at once with
        :func:`encode_json_batch` (the same values, faster).
        """
        return json.dumps(self.to_json_dict(), separators=(",", ":")).encode()

    @classmethod
    def from_json_dict(cls: type[_S], data: dict[str, Any]) -> _S:
        """Inverse of :meth:`to_json_dict`.

        An optional field (``velocity_scale``, ``eps_source``: added after the first
        recordings) may be absent: it takes its default (1, ``"manual"``).

        Raises:
            ValueError: a field is missing or has the wrong length or type.
        """
        kwargs: dict[str, Any] = {}
        try:
            for f in layout(cls).fields:
                if f.optional and f.name not in data:
                    kwargs[f.name] = np.array(f.default) if f.kind == "vector" else f.default
                    continue
                value = data[f.name]
                if f.kind == "number":
                    kwargs[f.name] = float(value)
                elif f.kind == "vector":
                    arr = np.asarray(value, dtype=float)
                    if not (f.size is None and arr.ndim == 1) and arr.shape != (f.size,):
                        raise ValueError(f"field {f.name!r} must have {f.width(8)} numbers, "
                                         f"got {arr.shape}")
                    kwargs[f.name] = arr
                elif not isinstance(value, str):
                    raise ValueError(f"field {f.name!r} must be a string, got {value!r}")
                else:
                    kwargs[f.name] = value
        except KeyError as exc:
            raise ValueError(f"state message misses field {exc.args[0]!r}") from None
        except (TypeError, ValueError) as exc:
            raise ValueError(f"bad state message: {exc}") from None
        return cls(**kwargs)


StepState.__doc__ = (StepState.__doc__ or "") + table_doc(table(StepState))


def _json_prefixes(order: Sequence[Field]) -> tuple[tuple[bytes, ...], bytes]:
    """The JSON text before each field's value and after the last one.

    In the JSON order: ``b'{"t":'``, ``b',"eps":'``, ..., ``b',"p_world_target":['``,
    ``b'],"q_world_target":['``, ..., ``b',"eps_source":'``; then ``b"}"``.
    """
    prefixes = []
    previous = ""
    for i, f in enumerate(order):
        text = "{" if i == 0 else ("]," if previous == "vector" else ",")
        text += json.dumps(f.name) + ":" + ("[" if f.kind == "vector" else "")
        prefixes.append(text.encode())
        previous = f.kind
    return tuple(prefixes), ("]}" if previous == "vector" else "}").encode()


@dataclass(frozen=True)
class _Encoding:
    """What the fast batch encoder needs of a state class, derived from its table."""

    order: tuple[Field, ...]
    numbers: tuple[Field, ...]
    vectors: tuple[Field, ...]
    strings: tuple[Field, ...]
    get_numbers: Any
    vector_getters: tuple[Any, ...]
    string_getters: tuple[Any, ...]
    prefixes: tuple[bytes, ...]
    end: bytes
    t_column: int

    @classmethod
    def of(cls, state_class: type) -> _Encoding:
        known = _ENCODINGS.get(state_class)
        if known is not None:
            return known
        order = layout(state_class).json_order
        numbers = tuple(f for f in order if f.kind == "number")
        vectors = tuple(f for f in order if f.kind == "vector")
        strings = tuple(f for f in order if f.kind == "string")
        prefixes, end = _json_prefixes(order)
        names = [f.name for f in numbers]
        get = attrgetter(*names) if len(names) > 1 else (lambda s: (attrgetter(names[0])(s),))
        return _ENCODINGS.setdefault(state_class, cls(
            order, numbers, vectors, strings, get, tuple(attrgetter(f.name) for f in vectors),
            tuple(attrgetter(f.name) for f in strings), prefixes, end, names.index("t")))


_ENCODINGS: dict[type, _Encoding] = {}


_FLOAT64 = np.dtype(np.float64)
_ORJSON_NUMPY = orjson.OPT_SERIALIZE_NUMPY


class _NotFast(Exception):
    """A batch holds something the fast encoder does not take (odd types or shapes)."""


def _json_numbers(values: np.ndarray) -> bytes:
    """orjson's JSON array of a C-contiguous float64 array (NaN and infinities as ``null``)."""
    return orjson.dumps(values, option=_ORJSON_NUMPY)


def _stacks(values: np.ndarray, f: Field, n: int) -> bool:
    """Whether a field's stacked values are float64 (n, size) (any size > 0 per joint)."""
    if values.dtype != _FLOAT64 or values.ndim != 2 or values.shape[0] != n:
        return False
    return values.shape[1] == f.size or (f.size is None and values.shape[1] > 0)


def _stacked(states: Sequence[StepState]
             ) -> tuple[_Encoding, np.ndarray, list[np.ndarray], list[list[str]]]:
    """The encoding, the number matrix, the vector fields and the string fields of a batch.

    Raises:
        _NotFast: the states are of several classes, or of a class that overrides
            ``to_json_dict``, or a field's values do not stack into a float64 array of
            the field's shape, or a string field is not a ``str``.
    """
    n = len(states)
    classes = set(map(type, states))
    if len(classes) != 1:
        raise _NotFast
    (state_class,) = classes
    if getattr(state_class, "to_json_dict", None) is not StepState.to_json_dict:
        raise _NotFast
    enc = _Encoding.of(state_class)
    try:
        # float64 arrays: numpy converts each value as float() does (a float32, int or
        # bool exactly as to_json_dict's float(v)); anything else (str, object, ragged
        # shapes) gives another dtype or shape, or raises.
        numbers = np.array(list(map(enc.get_numbers, states)))
        vectors = [np.array(list(map(get, states))) for get in enc.vector_getters]
    except (TypeError, ValueError, OverflowError):
        raise _NotFast from None
    if numbers.dtype != _FLOAT64 or numbers.shape != (n, len(enc.numbers)):
        raise _NotFast
    if not all(map(_stacks, vectors, enc.vectors, repeat(n))):
        raise _NotFast
    strings = [list(map(get, states)) for get in enc.string_getters]
    if any(set(map(type, texts)) != {str} for texts in strings):
        raise _NotFast
    return enc, numbers, vectors, strings


def _stacked_rows(block: RowBlock
                  ) -> tuple[_Encoding, np.ndarray, list[np.ndarray], list[list[str]]]:
    """:func:`_stacked` of states that are rows (:class:`~mmteleop.state_rows.RowBlock`):
    the columns are the rows' own (the same float64 values the states would give)."""
    enc = _Encoding.of(block.state_class)
    rows, column = block.rows, block.row.column
    numbers = rows[:, [column(f.name).start for f in enc.numbers]]
    vectors = [np.ascontiguousarray(rows[:, column(f.name)]) for f in enc.vectors]
    strings = []
    for f in enc.strings:
        codes = rows[:, column(f.name).start].astype(np.int64).tolist()
        strings.append(list(map(f.text_of, codes)))
    return enc, numbers, vectors, strings


def _encode_fast(states: Sequence[StepState], t: np.ndarray | None) -> list[bytes]:
    """:func:`encode_json_batch` field by field, in a few calls per batch.

    Raises:
        _NotFast: see :func:`_stacked`.
    """
    n = len(states)
    if isinstance(states, RowBlock):
        enc, numbers, vectors, strings = _stacked_rows(states)
        state_at: Any = states.state
    else:
        enc, numbers, vectors, strings = _stacked(states)
        state_at = states.__getitem__
    if t is not None:
        numbers[:, enc.t_column] = t
    # One orjson call per field: "[a,b,...]" for a scalar column, "[[a,b],[c,d],...]" for
    # a vector field; cut into one text per state.
    number_json = [_json_numbers(column) for column in np.ascontiguousarray(numbers.T)]
    vector_json = [_json_numbers(values) for values in vectors]
    # a finite float's text has no "n" (digits, "-", "+", ".", "e"): memchr for "null"
    non_finite = any(b"n" in text for text in (*number_json, *vector_json))
    pieces = {"number": iter([text[1:-1].split(b",") for text in number_json]),
              "vector": iter([text[2:-2].split(b"],[") for text in vector_json])}
    string_texts = []
    for texts in strings:
        encoded = {text: json.dumps(text).encode() for text in set(texts)}
        string_texts.append(list(map(encoded.__getitem__, texts)))
    pieces["string"] = iter(string_texts)
    columns: list[Iterable[bytes]] = []
    for prefix, f in zip(enc.prefixes, enc.order, strict=True):
        columns += (repeat(prefix, n), next(pieces[f.kind]))
    columns.append(repeat(enc.end, n))
    messages = list(map(b"".join, zip(*columns)))
    if non_finite:  # orjson wrote a NaN or an infinity as null: json.dumps those states
        finite = np.isfinite(numbers).all(axis=1)
        for values in vectors:
            finite &= np.isfinite(values).all(axis=1)
        for i in np.flatnonzero(~finite).tolist():
            messages[i] = _retimed(state_at(i), t, i).to_json_bytes()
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


def state_json_schema(state_class: type[StepState] = StepState) -> dict[str, Any]:
    """JSON Schema (draft 2020-12) of :meth:`StepState.to_json_dict`, for the MCAP schema
    record (of ``state_class``'s table)."""
    props: dict[str, Any] = {}
    for f in layout(state_class).json_order:
        if f.kind == "vector" and f.size is None:  # one per section joint: 8 embedded
            props[f.name] = {"type": "array", "items": {"type": "number"}, "minItems": 1}
        elif f.kind == "vector":
            props[f.name] = {"type": "array", "items": {"type": "number"},
                             "minItems": f.size, "maxItems": f.size}
        else:
            props[f.name] = {"type": f.kind}
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": SCHEMA_NAME,
        "type": "object",
        "properties": props,
        "required": [f.name for f in layout(state_class).json_order if not f.optional],
    }
