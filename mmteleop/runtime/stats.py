"""Timing statistics of the control loop: a window of step start times and durations."""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class LoopStats:
    """Timing statistics of the control loop.

    Attributes:
        rate_target: Requested rate [Hz].
        rate_achieved: Steps per second over the statistics window [Hz].
        step_median_ms: Median duration of one step (controller + bookkeeping) [ms].
        step_p99_ms: 99th percentile of the step duration [ms].
        late_steps: Steps that began more than a quarter period after their deadline.
        dropped_steps: Deadlines skipped because the loop fell a whole period behind.
        steps: Steps run since start (paused ticks included).
        window_s: Length of the window the rate and percentiles are taken over [s].
    """

    rate_target: float
    rate_achieved: float
    step_median_ms: float
    step_p99_ms: float
    late_steps: int
    dropped_steps: int
    steps: int
    window_s: float

    def summary(self) -> str:
        """One line for logs and the status panel."""
        return (
            f"{self.rate_achieved:.1f}/{self.rate_target:.0f} Hz, step median "
            f"{self.step_median_ms:.3f} ms, p99 {self.step_p99_ms:.3f} ms, "
            f"late {self.late_steps}, dropped {self.dropped_steps}"
        )


class TimingStats:
    """Ring buffer of the latest step timings and the loop's counters. Thread-safe.

    The control thread calls :meth:`record` once per tick (paused ticks included) and
    :meth:`count_late` / :meth:`count_dropped` when a deadline slips; any thread may
    take a :meth:`snapshot`.

    Args:
        rate: Requested rate [Hz].
        window: Length of the window the rate and percentiles are taken over [s]; at
            least 16 steps are kept.
    """

    def __init__(self, rate: float, window: float) -> None:
        self.rate = float(rate)
        self.window = float(window)
        n = max(16, math.ceil(window * rate))
        self._start = np.zeros(n)
        self._duration = np.zeros(n)
        self._head = 0
        self._count = 0
        self._lock = threading.Lock()
        self._late = 0
        self._dropped = 0
        self._ticks = 0

    def record(self, start: float, duration: float) -> None:
        """One tick began at ``start`` (``perf_counter`` [s]) and took ``duration`` [s]."""
        with self._lock:
            i = self._head
            self._start[i] = start
            self._duration[i] = duration
            cap = self._start.shape[0]
            self._head = (i + 1) % cap
            self._count = min(self._count + 1, cap)
            self._ticks += 1

    def count_late(self) -> None:
        """A tick began more than the late tolerance after its deadline."""
        self._late += 1

    def count_dropped(self, missed: int) -> None:
        """``missed`` deadlines were skipped (the loop fell whole periods behind)."""
        self._dropped += missed

    def snapshot(self) -> LoopStats:
        """The statistics over the window (see :class:`LoopStats`)."""
        with self._lock:
            n, head = self._count, self._head
            cap = self._start.shape[0]
            idx = (head - n + np.arange(n)) % cap
            starts = self._start[idx]
            durs = self._duration[idx]
            late, dropped, ticks = self._late, self._dropped, self._ticks
        if n >= 2 and starts[-1] > starts[0]:
            achieved = (n - 1) / (starts[-1] - starts[0])
        else:
            achieved = 0.0
        med = float(np.median(durs)) * 1e3 if n else 0.0
        p99 = float(np.percentile(durs, 99)) * 1e3 if n else 0.0
        return LoopStats(
            rate_target=self.rate,
            rate_achieved=float(achieved),
            step_median_ms=med,
            step_p99_ms=p99,
            late_steps=late,
            dropped_steps=dropped,
            steps=ticks,
            window_s=self.window,
        )
