"""The per-step state message: what one control step did (recorded, plotted, exported)."""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from operator import attrgetter
from typing import Any, cast

import numpy as np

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
_SCALAR_FIELDS = ("t", "eps", "v_x", "omega", "v_y")
_OPTIONAL_SCALAR_FIELDS: dict[str, float] = {"velocity_scale": 1.0}
"""Scalars added after the first recordings: defaulted when a message lacks them."""
_OPTIONAL_STRING_FIELDS: dict[str, str] = {"eps_source": "manual"}
"""Strings added after the first recordings: defaulted when a message lacks them."""


_JSON_TEMPLATE = (
    "{"
    + ",".join(
        [f'"{name}":%r' for name in _SCALAR_FIELDS]
        + [f'"{name}":[' + ",".join(["%r"] * n) + "]" for name, n in _VECTOR_FIELDS.items()]
        + [f'"{name}":%r' for name in _OPTIONAL_SCALAR_FIELDS]
        + [f'"{name}":%s' for name in _OPTIONAL_STRING_FIELDS]
    )
    + "}"
)
"""The compact JSON text of :meth:`StepState.to_json_dict` with a ``%r`` per float (JSON
writes a finite float as its ``repr``) and a ``%s`` per (JSON-encoded) string."""
_JSON_VECTOR_SHAPES = tuple((n,) for n in _VECTOR_FIELDS.values())


def _fields_getter(names: Iterable[str]) -> Callable[[Any], tuple[Any, ...]]:
    """``obj -> tuple(getattr(obj, name) for name in names)`` in one C call."""
    fields = tuple(names)
    get = attrgetter(*fields)
    if len(fields) == 1:  # attrgetter of one name returns the value itself
        return lambda obj: (get(obj),)
    return cast(Callable[[Any], tuple[Any, ...]], get)


_get_scalars = _fields_getter(_SCALAR_FIELDS)
_get_vectors = _fields_getter(_VECTOR_FIELDS)
_get_optional_scalars = _fields_getter(_OPTIONAL_SCALAR_FIELDS)
_get_optional_strings = _fields_getter(_OPTIONAL_STRING_FIELDS)
_FLOAT64 = np.dtype(np.float64)
_json_strings: dict[str, str] = {}
"""JSON encodings of the few distinct ``eps_source`` values seen (a small cache)."""


def _json_string(text: str) -> str:
    out = _json_strings.get(text)
    if out is None:
        out = json.dumps(text)
        if len(_json_strings) < 64:
            _json_strings[text] = out
    return out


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
        q: Arm joint positions ``q_1 .. q_8`` [rad], (8,).
        dq: Arm joint velocities applied this step (after the joint-limit clip) [rad/s], (8,).
        velocity_scale: Factor in (0, 1] by which the controller scaled ``eta`` down to
            meet the velocity limits (1: not limited).
        eps_source: Where ``eps`` came from: ``"manual"`` (operator), ``"scripted"``
            (a scenario's timeline) or the name of an automatic policy
            (``"reach"``, ``"manipulability"``; see :mod:`mmteleop.policies`).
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
        """``json.dumps(self.to_json_dict(), separators=(",", ":")).encode()``, faster.

        The recorder's encoding. The same bytes, from a preformatted template
        (:data:`_JSON_TEMPLATE`: a finite float's JSON text is its ``repr``) filled with
        the fields' ``tolist()``: 17 instead of 26 us per state (the 45 ``repr`` calls,
        ~13 us, are the same in both; the dictionary and its lists are saved). Falls
        back to ``json.dumps`` of :meth:`to_json_dict` for anything the template does not
        cover: a non-finite value (``NaN``, ``Infinity``), a vector that is not a float64
        array of its length, or a subclass that overrides :meth:`to_json_dict`.
        """
        if type(self).to_json_dict is StepState.to_json_dict and isinstance(self.eps_source, str):
            values = [float(v) for v in _get_scalars(self)]
            for v, shape in zip(_get_vectors(self), _JSON_VECTOR_SHAPES):
                if type(v) is not np.ndarray or v.dtype is not _FLOAT64 or v.shape != shape:
                    break
                values += v.tolist()
            else:
                values += [float(v) for v in _get_optional_scalars(self)]
                # a sum of finite floats is finite unless it overflows (then: the slow path)
                if math.isfinite(sum(values)):
                    strings = [_json_string(s) for s in _get_optional_strings(self)]
                    return (_JSON_TEMPLATE % (*values, *strings)).encode()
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
                if arr.shape != (n,):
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


def state_json_schema() -> dict[str, Any]:
    """JSON Schema (draft 2020-12) of :meth:`StepState.to_json_dict`, for the MCAP schema record."""
    props: dict[str, Any] = {name: {"type": "number"} for name in _SCALAR_FIELDS}
    for name, n in _VECTOR_FIELDS.items():
        props[name] = {"type": "array", "items": {"type": "number"}, "minItems": n, "maxItems": n}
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
