"""The ``"mmteleop"`` metadata record of a recording: encoding and decoding.

Values are stored as JSON strings (MCAP metadata is a string map); the writer adds
``schema_version`` and ``software_version`` to whatever the caller gives, and the
recorder its time base (:data:`TIME_BASE_KEY`, :func:`time_base_metadata`): the states'
``t`` is the time since the recording started (the first state at 0), and the
wall-clock start is stored here, once. Recordings without that key (written before it)
kept the simulation's own clock (a page recording started at the server's uptime, e.g.
2848 s); :func:`~mmteleop.io.recording.read_recording` rebuilds their times.
"""

from __future__ import annotations

import dataclasses
import datetime
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mmteleop._version import __version__
from mmteleop.exceptions import RecordingError, one_line
from mmteleop.robot.joints import ARM_JOINTS, BASE_JOINTS
from mmteleop.state import (
    SCHEMA_VERSION,
)
from mmteleop.weighting import WeightParams

METADATA_NAME = "mmteleop"
"""Name of the MCAP metadata record that marks a file as an mmteleop recording."""
TIME_BASE_KEY = "time_base"
"""Metadata key of the recording's time base (:func:`time_base_metadata`)."""
TIME_SINCE_START = "since_start"
"""``time_base.t`` of recordings whose ``t`` is the time since the first recorded state."""


def time_base_metadata(start_ns: int, dt: float | None) -> dict[str, Any]:
    """The :data:`TIME_BASE_KEY` value the recorder writes.

    Args:
        start_ns: Wall-clock time of the first recorded state [ns since the Unix epoch];
            every message's MCAP log time is ``start_ns`` plus its ``t`` in ns.
        dt: The control period [s] when ``t`` is the step index times ``dt``; None when
            the states' own times were kept.

    Returns:
        ``{"t": "since_start", "start_ns": ..., "start_utc": "2026-...Z", "dt": ...}``.
    """
    start = datetime.datetime.fromtimestamp(start_ns // 10**9, tz=datetime.timezone.utc)
    utc = start.strftime("%Y-%m-%dT%H:%M:%S") + f".{start_ns % 10**9:09d}Z"
    return {"t": TIME_SINCE_START, "start_ns": int(start_ns), "start_utc": utc, "dt": dt}


@dataclass(frozen=True)
class TimeBase:
    """A recording's time base, decoded from its metadata.

    Attributes:
        since_start: ``t`` is the time since the recording started (written with a time
            base); False for older recordings, whose ``t`` is the simulation's clock.
        start_ns: Wall-clock start [ns since the Unix epoch], if known (older page
            recordings stored ``started_unix`` in seconds).
        dt: The recorder's step period [s], else the loop's or the scenario's, if known.
    """

    since_start: bool
    start_ns: int | None
    dt: float | None

    @classmethod
    def from_metadata(cls, meta: Mapping[str, Any]) -> TimeBase:
        """Decode it (values already JSON-decoded); unusable values count as unknown."""
        base = meta.get(TIME_BASE_KEY)
        if isinstance(base, dict) and base.get("t") == TIME_SINCE_START:
            start = base.get("start_ns")
            dt = _period(base.get("dt"))
            return cls(True, start if isinstance(start, int) and start >= 0 else None,
                       dt if dt is not None else RunMetadata.from_metadata(meta).dt)
        started = meta.get("started_unix")
        start_ns = None
        if isinstance(started, (int, float)) and math.isfinite(started) and started >= 0:
            start_ns = round(started * 1e9)
        return cls(False, start_ns, RunMetadata.from_metadata(meta).dt)


def _period(value: Any) -> float | None:
    """``value`` as a positive finite period [s], else None."""
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        if math.isfinite(value) and value > 0:
            return float(value)
    return None


def _json_default(value: Any) -> Any:
    """``json.dumps`` fallback for numpy values in metadata."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"{type(value).__name__} is not JSON-serializable")


def encode_metadata(metadata: Mapping[str, Any]) -> dict[str, str]:
    """JSON-encode each metadata value and add the version keys.

    Raises:
        RecordingError: a key is not a string or a value is not JSON-serializable.
    """
    out: dict[str, str] = {}
    for key, value in metadata.items():
        if not isinstance(key, str):
            raise RecordingError(f"metadata keys must be strings, got {key!r}")
        try:
            out[key] = json.dumps(value, default=_json_default)
        except (TypeError, ValueError) as exc:
            raise RecordingError(f"metadata {key!r} cannot be stored: {one_line(exc)}") from None
    out["schema_version"] = json.dumps(SCHEMA_VERSION)
    out["software_version"] = json.dumps(__version__)
    return out


def decode_metadata(raw: dict[str, str], warnings: list[str]) -> dict[str, Any]:
    """JSON-decode metadata values; undecodable values are kept as strings with a warning."""
    out: dict[str, Any] = {}
    for key, text in raw.items():
        try:
            out[key] = json.loads(text)
        except ValueError:
            out[key] = text
            warnings.append(f"metadata {key!r} is not JSON; kept as text")
    return out


@dataclass(frozen=True)
class RunMetadata:
    """What a reader needs of a recording's metadata, decoded once, with defaults.

    Attributes:
        dt: The control loop's period [s] (``loop.dt``, else a headless scenario's
            ``scenario.dt``); None where the recording does not say.
        weights: The weight parameters of eqs. 9-11 the run used; None: the defaults
            (not recorded, or unusable — then ``warnings`` says so).
        joint_names: The 11 configuration names ``[x, y, phi, q1 .. q8]``; the embedded
            robot's where not recorded.
        warnings: One line per value that was present but unusable.
    """

    dt: float | None
    weights: WeightParams | None
    joint_names: tuple[str, ...]
    warnings: tuple[str, ...] = ()

    @classmethod
    def from_metadata(cls, meta: Mapping[str, Any]) -> RunMetadata:
        """Decode the ``"mmteleop"`` metadata record (values already JSON-decoded)."""
        warnings: list[str] = []
        dt = None
        loop_meta = meta.get("loop")
        if isinstance(loop_meta, dict) and isinstance(loop_meta.get("dt"), (int, float)):
            dt = float(loop_meta["dt"])
            if not (math.isfinite(dt) and dt > 0):
                warnings.append(f"the recorded loop period {dt!r} is unusable; ignored")
                dt = None
        scenario = meta.get("scenario")
        if dt is None and isinstance(scenario, dict):
            dt = _period(scenario.get("dt"))
        names = meta.get("joint_names")
        default = BASE_JOINTS + ARM_JOINTS
        joint_names = default
        if isinstance(names, list) and len(names) == len(default):
            if all(isinstance(n, str) for n in names):
                joint_names = tuple(names)
        return cls(dt, _weights(meta.get("weights"), warnings), joint_names, tuple(warnings))


def _weights(value: Any, warnings: list[str]) -> WeightParams | None:
    if not isinstance(value, dict):
        return None
    names = {f.name for f in dataclasses.fields(WeightParams)}
    kwargs = {k: v for k, v in value.items() if k in names}
    for key in ("platform_inputs", "arm_inputs"):
        if key in kwargs:
            kwargs[key] = tuple(kwargs[key])
    try:
        return WeightParams(**kwargs)
    except (TypeError, ValueError):
        warnings.append("the recorded weight parameters are unusable; using the defaults")
        return None
