"""The ``"mmteleop"`` metadata record of a recording: encoding and decoding.

Values are stored as JSON strings (MCAP metadata is a string map); the writer adds
``schema_version`` and ``software_version`` to whatever the caller gives.
"""

from __future__ import annotations

import dataclasses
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
        dt: The control loop's period [s]; None where the recording does not say
            (headless scenarios store theirs under ``scenario``).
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
