"""Timing statistics of the control loop: a window of step start times and durations,
the late and dropped counters, and their rates over the last minute."""

from __future__ import annotations

import math
import threading
from collections import deque
from dataclasses import dataclass

import numpy as np

RECENT_S = 60.0
"""Length of the recent window of :attr:`LoopStats.on_time` and ``dropped_share`` [s]."""
_SAMPLE_S = 1.0
"""How often the counters are sampled for the recent window [s]."""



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
        recent_s: Length of the recent window the two shares below are taken over
            [s]: up to :data:`RECENT_S`, less just after start.
        on_time: Share of the steps in the recent window that began on time (not late).
        dropped_share: Share of the deadlines in the recent window that were dropped.
    """

    rate_target: float
    rate_achieved: float
    step_median_ms: float
    step_p99_ms: float
    late_steps: int
    dropped_steps: int
    steps: int
    window_s: float
    recent_s: float = 0.0
    on_time: float = 1.0
    dropped_share: float = 0.0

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
        # (perf_counter, ticks, late, dropped), one per _SAMPLE_S: the recent window.
        self._samples: deque[tuple[float, int, int, int]] = deque(
            maxlen=int(RECENT_S / _SAMPLE_S) + 1)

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
            samples = self._samples
            if not samples or start - samples[-1][0] >= _SAMPLE_S:
                samples.append((start, self._ticks, self._late, self._dropped))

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
            first = self._samples[0] if self._samples else None
            last_start = self._start[(head - 1) % cap] if n else 0.0
        recent_s, on_time, dropped_share = 0.0, 1.0, 0.0
        if first is not None:
            d_ticks, d_late, d_dropped = ticks - first[1], late - first[2], dropped - first[3]
            recent_s = max(0.0, float(last_start - first[0]))
            if d_ticks > 0:
                on_time = 1.0 - min(d_late, d_ticks) / d_ticks
                dropped_share = d_dropped / (d_ticks + d_dropped)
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
            recent_s=recent_s,
            on_time=on_time,
            dropped_share=dropped_share,
        )
