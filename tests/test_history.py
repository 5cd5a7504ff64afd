"""Tests of the windowed history ring buffer."""

from __future__ import annotations

import numpy as np

from mmteleop.runtime import History, HistorySnapshot
from mmteleop.state import StepState


def test_history_ring_buffer_keeps_the_window_in_order() -> None:
    h = History(5)
    for k in range(8):
        h.push(StepState(t=float(k), eps=k / 10))
    snap = h.snapshot()
    assert isinstance(snap, HistorySnapshot)
    np.testing.assert_allclose(snap.t, [3, 4, 5, 6, 7])
    assert snap.dq.shape == (5, 8)
    assert len(HistorySnapshot.from_states([StepState(t=1.0), StepState(t=2.0)])) == 2
