"""The encoding of everything that crosses the shared-memory exchange (issue 26, H6).

The page's requests, the loop's replies, its status and its ghosts are JSON (orjson) of
plain types: numbers, strings, lists, dicts, None. A few values need more, and are
written as a one-key object whose key says which:

* ``{"__tuple": [...]}``, ``{"__path": "..."}``, ``{"__f": "nan"}`` (or ``"inf"``,
  ``"-inf"``: JSON has no such numbers);
* ``{"__nd": [dtype, shape, base64 bytes]}``: a numpy array of a numeric dtype (any
  other array goes as a list);
* ``{"__dc": [name, {field: value}]}``: a frozen dataclass of :data:`DATACLASSES`
  (built from its fields, so its own checks run);
* ``{"__exc": [name, message]}``: an exception of :data:`EXCEPTIONS` (others arrive as
  :class:`~mmteleop.exceptions.UsageError` naming their class).

Decoding never runs code a record names: anything else (a pickle, junk, an unknown
name) raises :class:`Malformed`, which the reader turns into one rate-limited line.

This module must not import viser.
"""

from __future__ import annotations

import base64
import dataclasses
import math
from pathlib import Path
from typing import Any

import numpy as np
import orjson

from mmteleop.control.settings import Gains
from mmteleop.exceptions import (
    InputError,
    MmteleopError,
    ParamsError,
    RecordingError,
    UsageError,
)
from mmteleop.runtime.commands import REQUEST_TYPES, LoopStatus
from mmteleop.runtime.ghosts import GhostStatus
from mmteleop.runtime.history import HistorySnapshot
from mmteleop.runtime.inputs import InputLimits
from mmteleop.runtime.leash import TargetLeash
from mmteleop.runtime.session import RecordingStatus
from mmteleop.runtime.stats import LoopStats
from mmteleop.sim.command import Command
from mmteleop.state import StepState

DATACLASSES: dict[str, type] = {cls.__name__: cls for cls in (
    Command, Gains, GhostStatus, HistorySnapshot, InputLimits, LoopStats, LoopStatus,
    RecordingStatus, StepState, TargetLeash, *REQUEST_TYPES)}
"""The values that cross the exchange as themselves (by class name): the requests
(:mod:`~mmteleop.runtime.commands`) too."""
EXCEPTIONS: dict[str, type[Exception]] = {cls.__name__: cls for cls in (
    InputError, UsageError, RecordingError, ParamsError, MmteleopError, ValueError,
    TypeError, RuntimeError, KeyError, OSError, FileExistsError, FileNotFoundError,
    PermissionError, NotImplementedError)}
"""The exceptions a reply raises as themselves on the page's side."""
_DTYPES = frozenset({"<f8", "<f4", "<i8", "<i4", "|b1", "<u8", "|u1"})
_MAX_DEPTH = 32
_NONFINITE = frozenset({"nan", "inf", "-inf"})


class Malformed(ValueError):
    """A record that is not a valid encoding (junk, a pickle, an unknown name)."""


def _plain(value: Any, depth: int = 0) -> Any:
    if depth > _MAX_DEPTH:
        raise UsageError("value nested too deeply for the exchange")
    if isinstance(value, (np.floating, np.integer, np.bool_)):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return {"__f": repr(value)}
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    if isinstance(value, (tuple, list, dict)):
        return _container(value, depth)
    return _object(value, depth)


def _container(value: tuple[Any, ...] | list[Any] | dict[Any, Any], depth: int) -> Any:
    if isinstance(value, dict):
        return {str(k): _plain(v, depth + 1) for k, v in value.items()}
    items = [_plain(v, depth + 1) for v in value]
    return {"__tuple": items} if isinstance(value, tuple) else items


def _object(value: Any, depth: int) -> Any:
    if isinstance(value, np.ndarray):
        arr = np.ascontiguousarray(value)
        if arr.dtype.str not in _DTYPES:  # strings (a client's junk): as a list
            return _plain(arr.tolist(), depth + 1)
        return {"__nd": [arr.dtype.str, list(arr.shape),
                         base64.b64encode(arr.tobytes()).decode("ascii")]}
    if isinstance(value, Path):
        return {"__path": str(value)}
    if isinstance(value, BaseException):
        name = type(value).__name__
        if name not in EXCEPTIONS:
            return {"__exc": ["UsageError", f"{name}: {value}"]}
        return {"__exc": [name, str(value.args[0]) if len(value.args) == 1 else str(value)]}
    cls = type(value)
    if not (dataclasses.is_dataclass(value) and DATACLASSES.get(cls.__name__) is cls):
        raise UsageError(f"a {cls.__name__} cannot cross the exchange")
    return {"__dc": [cls.__name__, {f.name: _plain(getattr(value, f.name), depth + 1)
                                    for f in dataclasses.fields(value)}]}


def _typed(value: Any, depth: int = 0) -> Any:
    if depth > _MAX_DEPTH:
        raise Malformed("nested too deeply")
    if isinstance(value, list):
        return [_typed(v, depth + 1) for v in value]
    if not isinstance(value, dict):
        return value
    if len(value) == 1:
        ((key, body),) = value.items()
        decoder = _TAGGED.get(key)
        if decoder is not None:
            return decoder(body, depth)
    return {k: _typed(v, depth + 1) for k, v in value.items()}


def _tuple(body: Any, depth: int) -> tuple[Any, ...]:
    if not isinstance(body, list):
        raise Malformed("bad tuple")
    return tuple(_typed(v, depth + 1) for v in body)


def _path(body: Any, depth: int) -> Path:
    if not isinstance(body, str):
        raise Malformed("bad path")
    return Path(body)


def _nonfinite(body: Any, depth: int) -> float:
    if body not in _NONFINITE:
        raise Malformed("bad number")
    return float(body)


def _array(body: Any, depth: int) -> np.ndarray:
    if not (isinstance(body, list) and len(body) == 3 and body[0] in _DTYPES
            and isinstance(body[1], list) and isinstance(body[2], str)):
        raise Malformed("bad array")
    try:
        raw = base64.b64decode(body[2], validate=True)
        return np.frombuffer(raw, dtype=body[0]).reshape(
            [int(n) for n in body[1]]).copy()
    except (ValueError, TypeError) as exc:
        raise Malformed(f"bad array: {exc}") from None


def _dataclass(body: Any, depth: int) -> Any:
    if not (isinstance(body, list) and len(body) == 2 and isinstance(body[1], dict)):
        raise Malformed("bad value")
    cls = DATACLASSES.get(body[0]) if isinstance(body[0], str) else None
    if cls is None:
        raise Malformed(f"unknown value {str(body[0])[:40]!r}")
    try:
        return cls(**{k: _typed(v, depth + 1) for k, v in body[1].items()})
    except (TypeError, ValueError) as exc:
        raise Malformed(f"bad {cls.__name__}: {exc}") from None


def _exception(body: Any, depth: int) -> Exception:
    if not (isinstance(body, list) and len(body) == 2 and isinstance(body[1], str)):
        raise Malformed("bad exception")
    cls = EXCEPTIONS.get(body[0]) if isinstance(body[0], str) else None
    if cls is None:
        return UsageError(f"{str(body[0])[:40]}: {body[1]}")
    return cls(body[1])


_TAGGED: dict[str, Any] = {"__tuple": _tuple, "__path": _path, "__f": _nonfinite,
                           "__nd": _array, "__dc": _dataclass, "__exc": _exception}


def encode(value: Any) -> bytes:
    """``value`` as the exchange's JSON (see the module doc).

    Raises:
        UsageError: it holds something that cannot cross the exchange.
    """
    return orjson.dumps(_plain(value))


def decode(data: bytes) -> Any:
    """The value :func:`encode` wrote.

    Raises:
        Malformed: ``data`` is not such an encoding.
    """
    try:
        plain = orjson.loads(data)
    except orjson.JSONDecodeError as exc:
        raise Malformed(f"not JSON ({exc})") from None
    return _typed(plain)
