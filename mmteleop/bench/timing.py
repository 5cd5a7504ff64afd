"""Timing tools of the bench: the clock, interleaved repetitions, summaries, memory."""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Callable

import numpy as np

CLOCK = time.perf_counter_ns
"""Timer of all per-call measurements [ns]."""


# ------------------------------------------------------------------------------ helpers


def summarise_ns(samples_ns: np.ndarray) -> dict[str, float]:
    """Median, p99 and mean of per-call durations given in ns, in microseconds."""
    us = np.asarray(samples_ns, dtype=float) / 1e3
    return {
        "median_us": float(np.median(us)),
        "p99_us": float(np.percentile(us, 99)),
        "mean_us": float(np.mean(us)),
        "n": int(us.size),
    }


def timer_overhead_ns(n: int = 2000) -> float:
    """Median cost of one empty timed interval [ns] (already inside every figure)."""
    buf = np.empty(n, dtype=np.int64)
    for i in range(n):
        t0 = CLOCK()
        buf[i] = CLOCK() - t0
    return float(np.median(buf))


Factory = Callable[[], Callable[[], object]]
"""Builds, once per round (untimed), the call to time."""


def interleaved(cases: dict[str, Factory], reps: int, rounds: int, warmup: int
                ) -> dict[str, np.ndarray]:
    """Time every case ``reps`` times per round, the cases interleaved round by round.

    Args:
        cases: Name -> factory of the call to time (the factory runs untimed each round).
        reps: Timed calls per case and round.
        rounds: Rounds.
        warmup: Untimed calls per case before the first round.

    Returns:
        Name -> all per-call durations [ns], shape (reps * rounds,).
    """
    out = {name: np.empty(reps * rounds, dtype=np.int64) for name in cases}
    for factory in cases.values():
        fn = factory()
        for _ in range(warmup):
            fn()
    for r in range(rounds):
        for name, factory in cases.items():
            fn = factory()
            buf = out[name]
            base = r * reps
            for i in range(reps):
                t0 = CLOCK()
                fn()
                buf[base + i] = CLOCK() - t0
    return out


def rss_bytes() -> int:
    """Resident set size of this process [bytes] (peak RSS where /proc is missing)."""
    try:
        with open("/proc/self/statm", encoding="ascii") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError, IndexError):  # pragma: no cover - not Linux
        import resource

        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        return int(peak if sys.platform == "darwin" else peak * 1024)
