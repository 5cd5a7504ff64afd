"""Tests of :mod:`mmteleop.timebase`, and of the exact step times the simulation keeps."""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest

from mmteleop.sim.scenario import paper_scenario
from mmteleop.sim.simulation import Simulation
from mmteleop.timebase import TimeGrid


@pytest.mark.parametrize(("dt", "num", "den"), [
    (0.001, 1, 1000), (0.005, 1, 200), (1 / 300, 1, 300), (0.0003, 3, 10000), (2.5, 5, 2),
])
def test_the_period_is_the_simplest_fraction_that_rounds_to_it(dt: float, num: int,
                                                               den: int) -> None:
    grid = TimeGrid.of(dt)
    assert (grid.num, grid.den) == (num, den) and num / den == dt


@pytest.mark.parametrize("dt", [0.001, 0.005, 1 / 300, 0.0003, 1 / 3000])
def test_times_are_the_nearest_double_to_k_dt(dt: float) -> None:
    grid = TimeGrid.of(dt)
    k = np.arange(0, 40001, 7)
    exact = [Fraction(int(i) * grid.num, grid.den) for i in k]
    assert grid.times(k).tolist() == [float(x) for x in exact]  # float(): correctly rounded
    assert [grid.time(int(i)) for i in k[:500]] == [float(x) for x in exact[:500]]
    ns = grid.ns(k)
    assert ns.dtype == np.int64
    assert ns.tolist() == [round(x * 10**9) for x in exact]
    assert [grid.index(t) for t in grid.times(k[:500])] == k[:500].tolist()


def test_millisecond_times_print_without_noise() -> None:
    grid = TimeGrid.of(0.001)
    texts = [repr(t) for t in grid.times(np.arange(30001)).tolist()]
    assert texts[12001] == "12.001" and texts[10] == "0.01" and texts[-1] == "30.0"
    assert all(len(text.split(".")[1]) <= 3 for text in texts)  # never 0.010000000000000002
    assert grid.ns(np.array([12001]))[0] == 12_001_000_000  # int(12.001 * 1e9) = ...999


@pytest.mark.parametrize("dt", [0.0, -1e-3, float("nan"), float("inf")])
def test_a_bad_period_is_refused(dt: float) -> None:
    with pytest.raises(ValueError, match="positive"):
        TimeGrid.of(dt)


def test_the_simulation_clock_is_the_step_index_times_dt() -> None:
    sim = Simulation()
    sim.reset()
    command = paper_scenario().command_at(0.0)
    times = [sim.step(0.001, command).t for _ in range(3000)]
    assert times == [k / 1000 for k in range(3000)]  # k/1000: the double nearest k ms
    assert sim.t == 3.0  # summing 3000 steps of 1 ms gives 3.0000000000000027
    sim.step(0.005, command)  # another period: counts afresh from where it is
    assert sim.t == 3.005
    sim.reset()
    assert sim.t == 0.0 and sim.step(0.002, command).t == 0.0 and sim.t == 0.002
