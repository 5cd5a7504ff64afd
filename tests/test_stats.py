"""Tests of the loop's timing statistics."""

from __future__ import annotations

import pytest

from mmteleop.runtime import LoopStats
from mmteleop.runtime.stats import TimingStats


def test_timing_stats_over_the_window() -> None:
    timing = TimingStats(rate=100.0, window=0.2)  # 20 samples kept
    empty = timing.snapshot()
    assert empty.rate_achieved == 0.0 and empty.steps == 0 and empty.step_median_ms == 0.0
    for k in range(50):
        timing.record(start=0.01 * k, duration=0.001 if k % 2 else 0.003)
    timing.count_late()
    timing.count_dropped(3)
    stats = timing.snapshot()
    assert isinstance(stats, LoopStats)
    assert stats.rate_target == 100.0 and stats.window_s == 0.2
    assert stats.rate_achieved == pytest.approx(100.0)  # 19 periods over the last 20 starts
    assert stats.step_median_ms == pytest.approx(2.0)
    assert stats.step_p99_ms == pytest.approx(3.0)
    assert (stats.steps, stats.late_steps, stats.dropped_steps) == (50, 1, 3)
    assert "100.0/100 Hz" in stats.summary() and "dropped 3" in stats.summary()


def test_timing_stats_keep_at_least_16_samples() -> None:
    timing = TimingStats(rate=10.0, window=0.1)
    for k in range(16):
        timing.record(start=float(k), duration=0.0)
    assert timing.snapshot().rate_achieved == pytest.approx(1.0)


def test_recent_shares_forget_what_happened_more_than_a_minute_ago() -> None:
    from mmteleop.runtime.stats import RECENT_S

    timing = TimingStats(rate=100.0, window=1.0)
    # A bad first minute: every other step late, one deadline in ten dropped ...
    for k in range(6000):
        if k % 2:
            timing.count_late()
        if k % 10 == 0:
            timing.count_dropped(1)
        timing.record(start=0.01 * k, duration=0.001)
    bad = timing.snapshot()
    assert bad.on_time == pytest.approx(0.5, abs=0.01)
    assert bad.dropped_share == pytest.approx(600 / 6600, abs=0.01)
    # ... then two clean minutes: the recent shares are clean, the totals remember.
    for k in range(6000, 18000):
        timing.record(start=0.01 * k, duration=0.001)
    good = timing.snapshot()
    assert good.on_time == 1.0 and good.dropped_share == 0.0
    assert good.recent_s == pytest.approx(RECENT_S, abs=1.0)
    assert (good.late_steps, good.dropped_steps) == (3000, 600)
    # One late step in the last minute's 6000: 99.98 % on time.
    timing.count_late()
    timing.record(start=180.0, duration=0.001)
    assert timing.snapshot().on_time == pytest.approx(1.0 - 1.0 / 6001, abs=2e-4)


def test_recent_shares_before_any_step() -> None:
    empty = TimingStats(rate=100.0, window=1.0).snapshot()
    assert (empty.recent_s, empty.on_time, empty.dropped_share) == (0.0, 1.0, 0.0)
