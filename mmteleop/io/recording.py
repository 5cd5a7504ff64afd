"""Recordings: what an mmteleop MCAP file holds, and reading one back.

A recording is an MCAP file with

* one metadata record named ``"mmteleop"`` whose values are JSON-encoded strings (the caller's
  metadata plus ``schema_version`` and ``software_version``), written first;
* one JSON-schema record :data:`~mmteleop.state.SCHEMA_NAME` and one channel on
  :data:`~mmteleop.state.STATE_TOPIC` with ``json`` message encoding;
* one message per control step; ``t`` is the time since the recording started (the
  first state at 0, ``t = n dt`` from the message's index ``n`` when the recorder knew
  the period ``dt``) and ``log_time = publish_time`` is the wall-clock start plus ``t``
  in nanoseconds; the start is in the metadata under ``time_base``
  (:func:`~mmteleop.io.metadata.time_base_metadata`);
* optionally Foxglove's own channels (``/tf``, ``/scene``, ``/joint_states``:
  :mod:`mmteleop.io.foxglove`), which :func:`read_recording` ignores.

Older recordings (no ``time_base``) used the simulation's clock (``log_time =
int(t * 1e9)``; a page recording started at the server's uptime); read with
``validate=True`` their times are rebuilt as the new recorder writes them (``t = n dt``
with the recorded loop or scenario period, else shifted to start at 0), and
:attr:`Recording.retimed` says so.

:class:`~mmteleop.io.recorder.Recorder` writes such files; :func:`read_recording` reads them
and recovers the complete part of a truncated one.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mmteleop.exceptions import RecordingError, one_line
from mmteleop.io.foxglove import FOXGLOVE_TOPICS
from mmteleop.io.master_raw import MASTER_RAW_TOPIC
from mmteleop.io.mcap_reader import McapContents, scan_mcap
from mmteleop.io.metadata import METADATA_NAME, TimeBase, decode_metadata
from mmteleop.state import (
    SCHEMA_NAME,
    SCHEMA_VERSION,
    STATE_TOPIC,
    StepState,
)
from mmteleop.timebase import TimeGrid


@dataclass(frozen=True)
class Recording:
    """A recording read back from disk.

    Attributes:
        path: The file read.
        metadata: The ``"mmteleop"`` metadata record, values JSON-decoded.
        states: The recorded states in file order.
        truncated: The file has no valid end (e.g. the recording process was killed); the
            states are the complete ones before the damage.
        warnings: Human-readable notes about problems that did not prevent reading.
        start_ns: Wall-clock time of the first state [ns since the Unix epoch], if the
            recording says (older page recordings: from ``started_unix``).
        retimed: An older recording whose ``t`` (the simulation's clock) was rebuilt as
            the time since the recording started.
    """

    path: Path
    metadata: dict[str, Any]
    states: tuple[StepState, ...]
    truncated: bool
    warnings: tuple[str, ...] = ()
    start_ns: int | None = None
    retimed: bool = False

    @property
    def duration(self) -> float:
        """Simulated time span [s] from the first to the last state (0 if fewer than two)."""
        if len(self.states) < 2:
            return 0.0
        return self.states[-1].t - self.states[0].t


def _is_valid(state: StepState) -> bool:
    """``t`` finite and ``eps`` in [0, 1]: what the replay's timeline and tints rely on.

    Other fields keep whatever the recorder wrote, non-finite values included (a file
    round-trips every state bit for bit).
    """
    return math.isfinite(state.t) and 0.0 <= state.eps <= 1.0


def read_recording(path: str | Path, *, validate: bool = True,
                   state_class: type[StepState] = StepState) -> Recording:
    """Read a recording written by :class:`~mmteleop.io.recorder.Recorder`.

    A file without a valid end (killed recorder, copy cut short) is read up to the damage; the
    result then has ``truncated=True`` and a warning. A damaged chunk is skipped and the rest
    read (:func:`~mmteleop.io.mcap_reader.scan_mcap`, which also bounds the memory a file
    can cost). With ``validate`` (the default, for readers that show or export the
    states) a state whose ``t`` is not finite or whose ``eps`` is outside [0, 1] is
    skipped; without it every state comes back exactly as written. Each of these is said
    once in :attr:`Recording.warnings`. ``state_class``: the class the messages decode
    into (its field table, :mod:`mmteleop.state_fields`; a subclass that records more).

    Raises:
        RecordingError: the file is missing, empty, not MCAP, not an mmteleop recording, of
            another schema version, or holds a state message that does not decode.
    """
    path = Path(path)
    raw = _scan(path)
    warnings: list[str] = []
    metadata = _metadata(raw, path, warnings)
    states, n_other, invalid = _states(raw, _state_channels(raw, path), path, validate,
                                       state_class)
    base = TimeBase.from_metadata(metadata)
    retimed = validate and not base.since_start and bool(states)
    if retimed:
        states = _retime(states, base.dt)
    if invalid:
        warnings.append(f"skipped {len(invalid)} state messages with a non-finite t or an eps "
                        f"outside [0, 1] (the first is message {invalid[0]})")
    if n_other:
        warnings.append(f"ignored {n_other} messages on other topics than {STATE_TOPIC}")
    last = f" up to t={states[-1].t:.3f}s" if states else ""
    if raw.skipped:
        warnings[:0] = [f"recording is damaged: {line}" for line in raw.skipped]
        warnings.insert(len(raw.skipped), f"recovered {len(states)} steps{last}")
    elif not raw.complete:
        warnings.insert(
            0, f"recording is truncated (process killed?): recovered {len(states)} steps{last}"
        )
    return Recording(path=path, metadata=metadata, states=tuple(states),
                     truncated=not raw.complete, warnings=tuple(warnings),
                     start_ns=base.start_ns, retimed=retimed)


def _retime(states: list[StepState], dt: float | None) -> list[StepState]:
    """An older recording's states with ``t`` since the first one: ``n dt``, else shifted.

    With the period known (``loop.dt``, ``scenario.dt``) the ``n``-th state gets ``n dt``
    exactly, as the recorder now writes it: a reset of the robot during the recording
    (``t`` back to 0) then does not run the time backwards. Without it ``t`` is only
    shifted so that the first state is at 0.
    """
    if dt is not None:
        t = TimeGrid.of(dt).times(np.arange(len(states)))
    else:
        t = np.array([s.t for s in states]) - states[0].t
    return [dataclasses.replace(s, t=v) for s, v in zip(states, t.tolist(), strict=True)]


def _scan(path: Path) -> McapContents:
    if not path.exists():
        raise RecordingError(f"no such recording: {path}")
    if path.is_dir():
        raise RecordingError(f"{path} is a folder, not a recording")
    try:
        if path.stat().st_size == 0:
            raise RecordingError(f"recording {path} is empty (0 bytes)")
        return scan_mcap(path, METADATA_NAME)
    except OSError as exc:
        raise RecordingError(f"cannot read {path}: {one_line(exc)}") from None


def _metadata(raw: McapContents, path: Path, warnings: list[str]) -> dict[str, Any]:
    """The decoded ``"mmteleop"`` metadata, of this schema version."""
    if raw.metadata is None:
        if raw.complete or raw.messages or raw.channels:
            raise RecordingError(
                f"not an mmteleop recording (no {METADATA_NAME!r} metadata): {path}"
            )
        raise RecordingError(f"{path} is damaged or cut short before any mmteleop data")
    metadata = decode_metadata(raw.metadata, warnings)
    if "schema_version" not in metadata:
        raise RecordingError(f"not an mmteleop recording (no schema_version in metadata): {path}")
    version = metadata["schema_version"]
    if version != SCHEMA_VERSION:
        raise RecordingError(
            f"{path} was recorded with schema version {version}, "
            f"this mmteleop reads version {SCHEMA_VERSION}"
        )
    return metadata


def _state_channels(raw: McapContents, path: Path) -> set[int]:
    """Ids of the channels on :data:`STATE_TOPIC`, each checked to carry our JSON schema."""
    ids: set[int] = set()
    for channel in raw.channels.values():
        if channel.topic != STATE_TOPIC:
            continue
        schema = raw.schemas.get(channel.schema_id)
        if schema is None or schema.name != SCHEMA_NAME or channel.message_encoding != "json":
            raise RecordingError(
                f"not an mmteleop recording ({STATE_TOPIC} does not carry {SCHEMA_NAME} JSON): "
                f"{path}"
            )
        ids.add(channel.id)
    return ids


def _states(raw: McapContents, channels: set[int], path: Path, validate: bool,
            state_class: type[StepState]) -> tuple[list[StepState], int, list[int]]:
    """The valid states, the count of messages on other channels (Foxglove's own not
    counted: the recorder writes them), the invalid ones' numbers."""
    states: list[StepState] = []
    n_other = 0
    invalid: list[int] = []
    companions = {c.id for c in raw.channels.values()
                  if c.topic in FOXGLOVE_TOPICS or c.topic == MASTER_RAW_TOPIC}
    for message in raw.messages:
        if message.channel_id not in channels:
            n_other += message.channel_id not in companions
            continue
        try:
            data = json.loads(message.data)
            if not isinstance(data, dict):
                raise ValueError("not a JSON object")
            state = state_class.from_json_dict(data)
        except (ValueError, RecursionError) as exc:  # RecursionError: absurdly nested JSON
            raise RecordingError(
                f"{path}: state message {len(states) + len(invalid) + 1} "
                f"(log time {message.log_time / 1e9:.3f}s) does not decode: {one_line(exc)}"
            ) from None
        if not validate or _is_valid(state):
            states.append(state)
        else:
            invalid.append(len(states) + len(invalid) + 1)
    return states, n_other, invalid
