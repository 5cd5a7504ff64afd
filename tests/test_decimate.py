"""The charts' min/max envelope (app/mmteleop_app/decimate.py), against a plain loop
over the buckets."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mmteleop_app.decimate import bucket_starts, envelope


def _window(n: int = 400, rate: float = 20.0, t0: float = 123.37) -> np.ndarray:
    return t0 + np.arange(n) / rate


def test_every_bucket_keeps_its_min_and_max() -> None:
    rng = np.random.default_rng(0)
    t = _window()
    ys = [np.sin(t), rng.normal(size=t.size), np.where(t > 130.0, 1.0, 0.0)]
    ys[1][77] = 40.0  # one spike in one sample
    x, out = envelope(t, ys, 0.5)
    keys = np.floor(t / 0.5)
    buckets = sorted(set(keys.tolist()))
    assert x.shape == (2 * len(buckets),)
    for b, key in enumerate(buckets):
        inside = keys == key
        assert x[2 * b] == pytest.approx(t[inside][0], abs=1e-4)  # float32 of ~130 s
        assert x[2 * b + 1] == pytest.approx(t[inside][-1], abs=1e-4)
        for y, v in zip(ys, out, strict=True):
            pair = v[2 * b: 2 * b + 2]
            assert min(pair) == pytest.approx(y[inside].min(), abs=1e-6)
            assert max(pair) == pytest.approx(y[inside].max(), abs=1e-6)
    assert max(out[1]) == pytest.approx(40.0)


def test_min_and_max_come_in_the_order_they_occurred() -> None:
    t = _window()
    rising, falling = t - t[0], t[0] - t
    _, (up, down) = envelope(t, [rising, falling], 0.5)
    assert np.all(np.diff(up) >= 0.0) and np.all(np.diff(down) <= 0.0)


def test_the_plotted_span_is_the_whole_window() -> None:
    t = _window()
    x, _ = envelope(t, [np.cos(t)], 0.5)
    assert x[0] == pytest.approx(t[0], abs=1e-4) and x[-1] == pytest.approx(t[-1], abs=1e-4)
    assert np.all(np.diff(x) >= 0.0)


def test_size_is_what_the_chart_can_show() -> None:
    t = _window(400)  # 20 s
    x, out = envelope(t, [t, t, t], 0.5)
    assert x.size <= 2 * (math.ceil(20.0 / 0.5) + 1)
    assert x.dtype == np.float32 and all(v.dtype == np.float32 for v in out)


def test_buckets_are_aligned_to_absolute_time() -> None:
    """A sample stays in the same bucket when the window scrolls: the points of the
    buckets both windows cover fully are identical."""
    t = _window(400)
    y = np.sin(3.0 * t)
    x1, (v1,) = envelope(t[:-10], [y[:-10]], 0.5)
    x2, (v2,) = envelope(t[10:], [y[10:]], 0.5)
    common = np.intersect1d(x1[2:-2], x2[2:-2])
    assert common.size > 50
    for xc in common:
        assert v1[x1 == xc].tolist() == v2[x2 == xc].tolist()


def test_no_bucket_means_every_sample() -> None:
    t = _window(10)
    x, (v,) = envelope(t, [t * 2.0], 0.0)
    assert np.allclose(x, t, atol=1e-4) and np.allclose(v, 2.0 * t, rtol=1e-6)
    assert bucket_starts(np.zeros(0), 0.5).size == 0
