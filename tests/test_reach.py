"""Tests of the out-of-reach criterion on the windowed history."""

from __future__ import annotations

import numpy as np
import pytest

from mmteleop.runtime import HistorySnapshot, ReachCheck, reach_check
from mmteleop.state import StepState


def _snapshot(errors: list[float], dt: float = 0.1, moving: bool = False) -> HistorySnapshot:
    states = [
        StepState(t=k * dt, e_p=np.array([e, 0.0, 0.0]),
                  p_world_target=np.array([0.1 * k if moving else 1.0, 0.0, 0.5]))
        for k, e in enumerate(errors)
    ]
    return HistorySnapshot.from_states(states)


def test_a_stalled_error_is_out_of_reach() -> None:
    check = reach_check(_snapshot([0.3] * 30))
    assert isinstance(check, ReachCheck)
    assert check.out_of_reach and check.error == pytest.approx(0.3)
    assert check.progress == pytest.approx(0.0) and check.window == 2.0


def test_progress_a_small_error_or_a_moving_target_is_not() -> None:
    assert not reach_check(_snapshot(list(np.linspace(0.5, 0.2, 30)))).out_of_reach
    assert not reach_check(_snapshot([0.01] * 30)).out_of_reach
    assert not reach_check(_snapshot([0.3] * 30, moving=True)).out_of_reach


def test_a_history_shorter_than_the_window_says_no() -> None:
    check = reach_check(_snapshot([0.3] * 5))
    assert not check.out_of_reach and check.error == pytest.approx(0.3)
    assert reach_check(_snapshot([])).error == 0.0
