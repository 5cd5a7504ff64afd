"""The ``"mmteleop"`` metadata record of a recording: encoding and decoding.

Values are stored as JSON strings (MCAP metadata is a string map); the writer adds
``schema_version`` and ``software_version`` to whatever the caller gives.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from mmteleop._version import __version__
from mmteleop.exceptions import RecordingError, one_line
from mmteleop.state import (
    SCHEMA_VERSION,
)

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
