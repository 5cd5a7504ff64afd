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


def encode_batch(batch: Sequence[StepState], grid: TimeGrid | None, first: int,
                 start_ns: int) -> tuple[np.ndarray, list[int], list[bytes]]:
    """The times [s], log times [ns] and JSON messages of a batch of states.

    Args:
        batch: The states.
        grid: The control period's grid: the ``first``-th state written onward get its
            exact times. None: each state keeps its own ``t``.
        first: How many states the recording holds before the batch.
        start_ns: The recording's start [ns since the Unix epoch], added to the log times.

    Raises:
        ValueError: without ``grid``, ``t * 1e9`` of a state is not a log time (NaN,
            negative, beyond 2**63 ns from the start); a ``t`` that is no number
            raises numpy's TypeError or ValueError.
    """
    if grid is not None:
        k = np.arange(first, first + len(batch), dtype=np.int64)
        t = grid.times(k)
        offsets = grid.ns(k)
        encoded = encode_json_batch(batch, t)
    else:
        t = np.array(list(map(_get_t, batch)), dtype=float)
        stamps = np.rint(t * 1e9)
        valid = (stamps >= 0.0) & (stamps < 2.0**63 - start_ns)
        if not valid.all():
            bad = float(t[np.flatnonzero(~valid)[0]])
            raise ValueError(f"a state's time t = {bad!r} s is not a valid MCAP log time")
        offsets = stamps.astype(np.int64)
        encoded = encode_json_batch(batch)
    return t, (offsets + np.int64(start_ns)).tolist(), encoded


def forward_sum(total: float, previous: float | None, t: np.ndarray) -> float:
    """``total`` plus the forward steps of ``t`` (after ``previous``, the time before it;
    None: none), added in order as one step at a time would: a step back adds nothing."""
    before = np.concatenate(([t[0] if previous is None else previous], t[:-1]))
    forward = np.where(t > before, t - before, 0.0)
    return float(np.add.accumulate(np.concatenate(([total], forward)))[-1])
