"""One batch of a recording's states: its times, log times and JSON messages.

The part of :class:`~mmteleop.io.recorder.Recorder`'s work that depends only on the
batch (and the :class:`ExtraChannels` protocol its other channels follow); see
:mod:`mmteleop.io.recorder` for the times.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from operator import attrgetter
from typing import Protocol

import numpy as np

from mmteleop.io.mcap_writer import McapWriter, Pace
from mmteleop.io.state_frames import frame_states
from mmteleop.state import StepState, encode_json_batch
from mmteleop.timebase import TimeGrid

_get_t = attrgetter("t")


class ExtraChannels(Protocol):
    """Channels a :class:`Recorder` writes beside the states, from its writer thread."""

    def register(self, writer: McapWriter, pace: Pace) -> None:
        """Register the schemas and channels (before any message); call ``pace`` before
        each piece of work that holds the GIL (see :data:`~mmteleop.io.mcap_writer.Pace`)."""

    def messages(self, states: Sequence[StepState], t: np.ndarray, log_times: Sequence[int]
                 ) -> Iterable[tuple[int, list[int], list[bytes]]]:
        """``(channel id, log times, messages)`` for a batch of states.

        Args:
            states: The states, in order.
            t: Their times since the recording started [s], as written.
            log_times: Their MCAP log times [ns].
        """
        return ()


Encoded = tuple[bytes, np.ndarray] | list[bytes]
"""A batch's state messages: as MCAP records laid out already and their sizes
(:func:`~mmteleop.io.state_frames.frame_states`), or one JSON text per state."""


def encode_batch(batch: Sequence[StepState], grid: TimeGrid | None, first: int,
                 start_ns: int, channel_id: int | None = None
                 ) -> tuple[np.ndarray, list[int], Encoded]:
    """The times [s], log times [ns] and messages of a batch of states.

    Args:
        batch: The states.
        grid: The control period's grid: the ``first``-th state written onward get its
            exact times. None: each state keeps its own ``t``.
        first: How many states the recording holds before the batch.
        start_ns: The recording's start [ns since the Unix epoch], added to the log times.
        channel_id: The state channel's id: lay the messages out as its MCAP records
            where :func:`~mmteleop.io.state_frames.frame_states` can (for
            ``McapWriter.add_records``). None: the JSON texts (``add_messages``).

    Returns:
        The times, the log times and the messages.

    Raises:
        ValueError: without ``grid``, ``t * 1e9`` of a state is not a log time (NaN,
            negative, beyond 2**63 ns from the start); a ``t`` that is no number
            raises numpy's TypeError or ValueError.
    """
    written: np.ndarray | None
    if grid is not None:
        k = np.arange(first, first + len(batch), dtype=np.int64)
        t = written = grid.times(k)
        offsets = grid.ns(k)
    else:
        t = np.array(list(map(_get_t, batch)), dtype=float)
        stamps = np.rint(t * 1e9)
        valid = (stamps >= 0.0) & (stamps < 2.0**63 - start_ns)
        if not valid.all():
            bad = float(t[np.flatnonzero(~valid)[0]])
            raise ValueError(f"a state's time t = {bad!r} s is not a valid MCAP log time")
        offsets = stamps.astype(np.int64)
        written = None
    log_times = offsets + np.int64(start_ns)
    if channel_id is not None:
        framed = frame_states(batch, written, channel_id, log_times)
        if framed is not None:
            return t, log_times.tolist(), framed
    return t, log_times.tolist(), encode_json_batch(batch, written)


def write_batch(writer: McapWriter, channel_id: int, batch: Sequence[StepState],
                grid: TimeGrid | None, first: int, start_ns: int) -> tuple[np.ndarray, list[int]]:
    """:func:`encode_batch` the states and hand their messages to ``writer`` on the state
    channel ``channel_id``; their times and log times.

    Raises:
        ValueError: see :func:`encode_batch`.
    """
    t, log_times, encoded = encode_batch(batch, grid, first, start_ns, channel_id)
    if isinstance(encoded, tuple):  # laid out as records already
        writer.add_records(channel_id, log_times, *encoded)
    else:
        writer.add_messages(channel_id, log_times, encoded)
    return t, log_times


def forward_sum(total: float, previous: float | None, t: np.ndarray) -> float:
    """``total`` plus the forward steps of ``t`` (after ``previous``, the time before it;
    None: none), added in order as one step at a time would: a step back adds nothing."""
    before = np.concatenate(([t[0] if previous is None else previous], t[:-1]))
    forward = np.where(t > before, t - before, 0.0)
    return float(np.add.accumulate(np.concatenate(([total], forward)))[-1])
