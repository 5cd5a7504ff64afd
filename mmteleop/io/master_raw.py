"""The raw master-device channel of a recording: ``/master/raw`` (issue 27 item 3).

The operator's browser sends its gamepad's axes and buttons and the keys held at the
device's own rate (16-60 Hz), not once per control step; so they are not a field of
the per-step state (whose CSV, the paper scenario's included, must stay as it is) but
messages of their own channel, written by the same recorder beside the states. Each
message is stamped with the time and log time of the first state recorded after the
loop took the sample: the step from which the sample drove the target. A recording
without a device (any headless run) has no such channel.

Message (JSON, schema ``mmteleop.MasterRaw``)::

    {"t": 1.234, "device": "gamepad", "id": "Xbox 360 Controller",
     "axes": [0.0, -0.8, 0.0, 0.0], "buttons": [0, 0, 0, 0, 0, 0, 1, 0.4, ...],
     "keys": []}

``t`` is the time since the recording started [s], as the states'.
"""

from __future__ import annotations

import json
import threading
from collections import deque
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import orjson

from mmteleop.exceptions import RecordingError
from mmteleop.io.mcap_reader import scan_mcap
from mmteleop.io.mcap_writer import McapWriter, Pace, no_pace
from mmteleop.state import StepState

MASTER_RAW_TOPIC = "/master/raw"
"""MCAP topic of the raw device samples."""
MASTER_RAW_SCHEMA = "mmteleop.MasterRaw"
"""Its schema's name."""
MAX_PENDING = 4096
"""Most samples held for the writer (older ones are dropped: a stalled writer)."""
_SCHEMA = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": MASTER_RAW_SCHEMA,
    "type": "object",
    "properties": {
        "t": {"type": "number"},
        "device": {"type": "string"},
        "id": {"type": ["string", "null"]},
        "axes": {"type": "array", "items": {"type": "number"}},
        "buttons": {"type": "array", "items": {"type": "number"}},
        "keys": {"type": "array", "items": {"type": "string"}},
    },
    "required": ["t", "device", "axes", "buttons", "keys"],
}


@dataclass(frozen=True)
class MasterRawSample:
    """One raw sample of the operator's device.

    Attributes:
        t: Time since the recording started [s] (read back; 0 before writing).
        device: ``"gamepad"`` or ``"keyboard"`` (the one that drives; or the one there).
        gamepad_id: The gamepad's name, or None: none connected.
        axes: Its axes, each in [-1, 1].
        buttons: Its buttons' values, each in [0, 1].
        keys: The mapped keys held (``KeyboardEvent.code``), sorted.
    """

    t: float
    device: str
    gamepad_id: str | None
    axes: tuple[float, ...]
    buttons: tuple[float, ...]
    keys: tuple[str, ...]

    def to_json_bytes(self, t: float) -> bytes:
        """The message, at time ``t`` [s]."""
        return orjson.dumps({"t": float(t), "device": self.device, "id": self.gamepad_id,
                             "axes": list(self.axes), "buttons": list(self.buttons),
                             "keys": list(self.keys)})


class MasterRawChannel:
    """The ``/master/raw`` channel: an :class:`~mmteleop.io.record_batch.ExtraChannels`
    of the :class:`~mmteleop.io.recorder.Recorder`, fed from any thread with
    :meth:`note`; it writes nothing (not even its channel) until a sample comes."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._pending: deque[tuple[int, MasterRawSample]] = deque(maxlen=MAX_PENDING)
        self._writer: McapWriter | None = None
        self._channel: int | None = None
        self._seen = 0  # states of the batches handed to messages() so far

    def __getstate__(self) -> dict[str, Any]:
        """Pickled without its lock (for a recorder's spawned child)."""
        return {k: v for k, v in self.__dict__.items() if k != "_lock"}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._lock = threading.Lock()

    def note(self, index: int, sample: MasterRawSample) -> None:
        """Keep ``sample``, taken before the recording's ``index``-th state (from 0)."""
        with self._lock:
            self._pending.append((int(index), sample))

    def register(self, writer: McapWriter, pace: Pace = no_pace) -> None:
        """Keep the writer: the schema and channel are registered with the first sample."""
        self._writer = writer

    def messages(self, states: Sequence[StepState], t: np.ndarray, log_times: Sequence[int]
                 ) -> Iterator[tuple[int, list[int], list[bytes]]]:
        """The samples taken before one of this batch's states, each at that state's
        time (a sample noted before the batch's first state: at its first)."""
        first, end = self._seen, self._seen + len(states)
        self._seen = end
        due: list[tuple[int, MasterRawSample]] = []
        with self._lock:
            while self._pending and self._pending[0][0] < end:
                due.append(self._pending.popleft())
        if not due or self._writer is None:
            return
        if self._channel is None:
            schema = self._writer.register_schema(
                MASTER_RAW_SCHEMA, "jsonschema", json.dumps(_SCHEMA).encode())
            self._channel = self._writer.register_channel(MASTER_RAW_TOPIC, "json", schema)
        ks = [max(0, index - first) for index, _ in due]
        yield (self._channel, [int(log_times[k]) for k in ks],
               [sample.to_json_bytes(float(t[k])) for k, (_, sample) in zip(ks, due,
                                                                               strict=True)])

    def pending(self) -> int:
        """Samples waiting for their state."""
        with self._lock:
            return len(self._pending)


def read_master_raw(path: str | Path) -> list[MasterRawSample]:
    """The ``/master/raw`` samples of a recording, in file order (none: ``[]``).

    Raises:
        RecordingError: the file cannot be read, or a message does not decode.
    """
    path = Path(path)
    try:
        raw = scan_mcap(path, "mmteleop")
    except OSError as exc:
        raise RecordingError(f"cannot read {path}: {exc.strerror or exc}") from None
    ids = {c.id for c in raw.channels.values() if c.topic == MASTER_RAW_TOPIC}
    out = []
    for m in raw.messages:
        if m.channel_id not in ids:
            continue
        try:
            d: dict[str, Any] = json.loads(m.data)
            out.append(MasterRawSample(
                float(d["t"]), str(d["device"]), None if d.get("id") is None else str(d["id"]),
                tuple(float(v) for v in d["axes"]), tuple(float(v) for v in d["buttons"]),
                tuple(str(k) for k in d["keys"])))
        except (ValueError, KeyError, TypeError) as exc:
            raise RecordingError(f"{path}: a {MASTER_RAW_TOPIC} message does not decode: "
                                 f"{exc}") from None
    return out
