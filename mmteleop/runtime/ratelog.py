"""Rate-limited log lines: one line per kind of event per period, with a count.

A client can make the server log as often as it sends (wrong tokens, malformed
frames: issue 11, W13 found 2060 WARNING lines in 2 minutes of one attack). A
:class:`RateLimitedLog` writes the first line of each kind at once, then at most one
per ``period``; that line says how many like it were held back since the last one.

This module must not import viser.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass


@dataclass
class _Kind:
    next_at: float = float("-inf")
    held: int = 0


class RateLimitedLog:
    """At most one line per key per ``period`` seconds. Thread-safe.

    Args:
        logger: Where the lines go.
        period: Shortest time between two lines of one key [s].
        max_keys: Keys remembered at once (the oldest is forgotten beyond it), so a
            client varying its messages cannot grow this without bound.
        clock: Monotonic time source (tests pass a fake one).
    """

    def __init__(self, logger: logging.Logger, period: float = 10.0, *, max_keys: int = 256,
                 clock: Callable[[], float] = time.monotonic) -> None:
        if not period > 0:
            raise ValueError(f"period must be positive: {period}")
        self.logger = logger
        self.period = float(period)
        self.max_keys = int(max_keys)
        self._clock = clock
        self._kinds: dict[str, _Kind] = {}
        self._lock = threading.Lock()

    def held(self, key: str) -> int:
        """Lines of ``key`` held back since its last line."""
        with self._lock:
            kind = self._kinds.get(key)
            return 0 if kind is None else kind.held

    def line(self, level: int, key: str, msg: str, *args: object) -> bool:
        """Log ``msg % args`` at ``level`` unless a line of ``key`` was written less
        than ``period`` ago (then count it). Returns True if a line was written."""
        now = self._clock()
        with self._lock:
            kind = self._kinds.get(key)
            if kind is None:
                while len(self._kinds) >= self.max_keys:
                    self._kinds.pop(next(iter(self._kinds)))
                kind = self._kinds[key] = _Kind()
            if now < kind.next_at:
                kind.held += 1
                return False
            held, kind.held, kind.next_at = kind.held, 0, now + self.period
        if held:
            msg = f"{msg} (and {held} more like it in the last {self.period:.0f} s)"
        self.logger.log(level, msg, *args)
        return True

    def warn_line(self, key: str, msg: str, *args: object) -> bool:
        """:meth:`line` at WARNING."""
        return self.line(logging.WARNING, key, msg, *args)
