"""Exact times of control steps: ``t_k = k dt`` from the step index, never summed.

Summing ``t += dt`` drifts (after 30,000 steps of 1 ms, ``t = 30.00000000001368``) and
spells most times with noise (``0.010000000000000002``); ``int(t * 1e9)`` then truncates
1 ns below the millisecond grid. A :class:`TimeGrid` instead writes the period as a
fraction ``dt = num / den`` (``0.001 = 1/1000``, ``1/300`` for a 300-Hz loop) and gives

* ``time(k) = (k num) / den``: one correctly rounded division of two exact integers, the
  double nearest to the exact ``k dt`` (so ``repr`` prints ``12.001``, not ``12.000999...``);
* ``ns(k) = round(k num 1e9 / den)`` [ns]: integer arithmetic, the nearest nanosecond
  (``k * 1_000_000`` for 1 ms), for MCAP log times.

Numpy only (no Pinocchio, no numba): the simulation and the recorder both use it.
"""

from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction

import numpy as np

__all__ = ["MAX_DENOMINATOR", "TimeGrid"]

MAX_DENOMINATOR = 10**9
"""Largest denominator tried for the fraction of ``dt`` (a nanosecond grid and finer)."""
_EXACT = 2**53
"""Integers below this are exact doubles."""


@dataclass(frozen=True)
class TimeGrid:
    """The times ``t_k = k dt`` of a fixed control period ``dt``.

    Attributes:
        dt: The period [s], > 0.
        num: Numerator of ``dt = num / den``.
        den: Denominator of ``dt = num / den``; ``num / den`` rounds to ``dt``.
    """

    dt: float
    num: int
    den: int

    @classmethod
    def of(cls, dt: float) -> TimeGrid:
        """The grid of period ``dt`` [s]: the simplest fraction that rounds to ``dt``.

        ``0.001`` is ``1/1000``, ``1/300`` is ``1/300``, ``0.0003`` is ``3/10000``; a
        period with no such fraction of denominator up to :data:`MAX_DENOMINATOR` is
        taken as the exact value of its double.

        Raises:
            ValueError: ``dt`` is not a positive finite number.
        """
        dt = float(dt)
        if not (dt > 0.0 and np.isfinite(dt)):
            raise ValueError(f"a time step must be a positive number of seconds, got {dt!r}")
        frac = Fraction(dt).limit_denominator(MAX_DENOMINATOR)
        if frac == 0 or frac.numerator / frac.denominator != dt:
            frac = Fraction(dt)
        return cls(dt, frac.numerator, frac.denominator)

    def time(self, k: int) -> float:
        """``t_k`` [s] of step ``k`` (>= 0): the double nearest to the exact ``k dt``.

        Python's ``int / int`` is correctly rounded, whatever the sizes.
        """
        return (int(k) * self.num) / self.den

    def times(self, k: np.ndarray) -> np.ndarray:
        """``t_k`` [s] of the step indices ``k`` (ints >= 0), float64, the shape of ``k``."""
        k = np.asarray(k, dtype=np.int64)
        if k.size and int(k.max()) * self.num < _EXACT and self.den < _EXACT:
            return (k * self.num).astype(np.float64) / float(self.den)
        return np.array([float(Fraction(int(i) * self.num, self.den)) for i in k.ravel()],
                        dtype=np.float64).reshape(k.shape)

    def ns(self, k: np.ndarray) -> np.ndarray:
        """``k dt`` in nanoseconds, rounded to the nearest (ties to even), int64.

        Exact integer arithmetic: ``k * dt_ns`` when ``dt`` is a whole number of
        nanoseconds, else ``round(k num 1e9 / den)``.
        """
        k = np.asarray(k, dtype=np.int64)
        scaled = Fraction(self.num * 10**9, self.den)
        if scaled.denominator == 1:
            return k * np.int64(scaled.numerator)
        return np.array([round(int(i) * scaled) for i in k.ravel()],
                        dtype=np.int64).reshape(k.shape)

    def index(self, t: float) -> int:
        """The step index whose time is nearest to ``t`` [s]."""
        return round(Fraction(float(t)) / Fraction(self.num, self.den))
