"""Decimation of a chart's series to what the chart can show: a min/max envelope per
time bucket, shared by all the series of one chart (uPlot charts share one x array).

A chart 430 px wide shows its 20-s window at ~20 px/s; the history holds a sample every
50 ms (1 px). Sending every sample to every viewer costs bytes nobody can see, but
dropping samples naively hides spikes. Here each bucket of ``bucket`` seconds (aligned
to absolute time, so that a sample stays in the same bucket while the window scrolls
and the line does not shimmer) becomes two points: the bucket's smallest and largest
value of each series, in the order they occurred, at the bucket's first and last
sample time. Every bucket's min and max are kept exactly; a value's time is off by
less than one bucket.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def bucket_starts(t: np.ndarray, bucket: float) -> np.ndarray:
    """Index of the first sample of each bucket of ``t`` (n,) [s], ascending, in buckets
    ``floor(t / bucket)`` of ``bucket`` [s] (0: one bucket per sample)."""
    n = int(t.shape[0])
    if n == 0:
        return np.zeros(0, dtype=np.intp)
    if bucket <= 0.0:
        return np.arange(n)
    k = np.floor(np.asarray(t, dtype=float) / bucket)
    return np.concatenate([[0], np.flatnonzero(np.diff(k)) + 1]).astype(np.intp)


def envelope(
    t: np.ndarray, ys: Sequence[np.ndarray], bucket: float, dtype: type = np.float32,
    starts: np.ndarray | None = None,
) -> tuple[np.ndarray, tuple[np.ndarray, ...]]:
    """The min/max envelope of ``ys`` over buckets of ``t``.

    Args:
        t: Sample times (n,) [s], ascending.
        ys: Series (n,) each, sampled at ``t``.
        bucket: Bucket width [s] (0 or fewer samples than buckets: no decimation).
        dtype: Type of the returned arrays (float32: what a chart needs, half the bytes).
        starts: :func:`bucket_starts` of ``t`` and ``bucket``, if known already.

    Returns:
        ``(x, ys_out)``: x (2b,) is each bucket's first and last sample time (b buckets);
        each series (2b,) holds the bucket's min and max, in the order they occurred.
    """
    t = np.asarray(t, dtype=float)
    starts = bucket_starts(t, bucket) if starts is None else starts
    n, b = int(t.shape[0]), int(starts.shape[0])
    if b == n:  # nothing to merge
        return t.astype(dtype), tuple(np.asarray(y, dtype=float).astype(dtype) for y in ys)
    ends = np.append(starts[1:], n) - 1  # last sample of each bucket
    seg = np.repeat(np.arange(b), np.diff(np.append(starts, n)))
    x = np.empty(2 * b)
    x[0::2], x[1::2] = t[starts], t[ends]
    out: list[np.ndarray] = []
    for series in ys:
        y = np.asarray(series, dtype=float)
        order = np.lexsort((y, seg))  # by bucket, then by value
        i_min, i_max = order[starts], order[ends]
        first, second = np.minimum(i_min, i_max), np.maximum(i_min, i_max)
        v = np.empty(2 * b)
        v[0::2], v[1::2] = y[first], y[second]
        out.append(v.astype(dtype))
    return x.astype(dtype), tuple(out)
