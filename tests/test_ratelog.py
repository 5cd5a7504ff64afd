"""RateLimitedLog: one line per kind per period, and the count of those held back."""

from __future__ import annotations

import logging

import pytest

from mmteleop.runtime import RateLimitedLog


class FakeClock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def test_one_line_per_period_with_the_count_held_back(caplog: pytest.LogCaptureFixture) -> None:
    clock = FakeClock()
    log = RateLimitedLog(logging.getLogger("t.ratelog"), period=10.0, clock=clock)
    with caplog.at_level(logging.WARNING, logger="t.ratelog"):
        written = [log.warn_line("token", "wrong token from client %d", i) for i in range(2060)]
        assert written[0] and not any(written[1:])
        assert log.held("token") == 2059
        assert log.warn_line("other", "another kind")  # kinds are counted apart
        clock.now += 10.0
        assert log.warn_line("token", "wrong token from client %d", 7)
    lines = [r.getMessage() for r in caplog.records]
    assert lines == ["wrong token from client 0", "another kind",
                     "wrong token from client 7 (and 2059 more like it in the last 10 s)"]
    assert log.held("token") == 0


def test_keys_are_bounded() -> None:
    log = RateLimitedLog(logging.getLogger("t.ratelog2"), max_keys=4, clock=FakeClock())
    for i in range(1000):
        log.warn_line(f"k{i}", "x")
    assert len(log._kinds) == 4


def test_bad_period() -> None:
    with pytest.raises(ValueError):
        RateLimitedLog(logging.getLogger("t"), period=0.0)
