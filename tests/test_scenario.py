"""The paper's Section 3, headless: the claims of its Results, asserted."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from mmteleop.sim.scenario import (
    PAPER_ORIENTATION,
    SCENARIOS,
    Scenario,
    Segment,
    paper_scenario,
    run_scenario,
    scenario_settings,
)
from mmteleop.sim.simulation import Command, Simulation
from mmteleop.state import StepState

DT = 0.001


@pytest.fixture(scope="module")
def run() -> dict[str, np.ndarray]:
    states = run_scenario(paper_scenario(), dt=DT)
    return {
        "t": np.array([s.t for s in states]),
        "eps": np.array([s.eps for s in states]),
        "e_p": np.array([s.e_p for s in states]),
        "e_o": np.array([s.e_o for s in states]),
        "platform": np.array([[s.v_x, s.omega] for s in states]),
        "dq": np.array([s.dq for s in states]),
        "target": np.array([s.p_world_target for s in states]),
        "ee": np.array([s.p_world_ee for s in states]),
    }


def window(run: dict[str, np.ndarray], t0: float, t1: float) -> np.ndarray:
    return (run["t"] >= t0 - 1e-9) & (run["t"] < t1 - 1e-9)


def at(run: dict[str, np.ndarray], t: float) -> int:
    return int(np.argmin(np.abs(run["t"] - t)))


def test_timeline(run: dict[str, np.ndarray]) -> None:
    for t, eps in ((0, 0.0), (4.99, 0.0), (5, 1.0), (9.99, 1.0), (10, 0.0), (12.29, 0.0),
                   (12.3, 0.6), (19.99, 0.6), (20, 0.4), (30, 0.4)):
        assert run["eps"][at(run, t)] == eps, t
    assert run["t"][-1] == pytest.approx(30.0)
    t1, t2, t3 = (run["target"][at(run, t)] for t in (0, 10, 20))
    e0 = t1 - run["ee"][0]
    assert np.hypot(e0[0], e0[1]) >= 0.5 and abs(e0[2]) >= 0.05
    assert np.linalg.norm(t2 - t1) > 0.3 and np.linalg.norm(t3 - t2) > 0.3


def test_first_five_seconds_platform_only(run: dict[str, np.ndarray]) -> None:
    """[0, 5): XY errors tend to zero, the Z error stays constant, the arm is still."""
    w = window(run, 0, 5)
    e = run["e_p"][w]
    assert np.all(np.abs(e[-1, :2]) < 0.1 * np.abs(e[0, :2]))
    assert np.all(np.abs(e[:, 2] - e[0, 2]) <= 0.15 * abs(e[0, 2]))
    dq_max = np.abs(run["dq"]).max()
    assert np.abs(run["dq"][w]).max() < 0.05 * dq_max
    # Stronger than the paper's words: the section is off exactly, not approximately.
    assert np.all(run["dq"][w] == 0.0)
    assert np.all(e[:, 2] == e[0, 2])


def test_five_to_ten_arm_only(run: dict[str, np.ndarray]) -> None:
    """[5, 10): the platform is still, e_p reaches zero, the orientation error falls."""
    w = window(run, 5.3, 10)
    plat_max = np.abs(run["platform"]).max(axis=0)
    assert np.all(np.abs(run["platform"][w]).max(axis=0) < 0.05 * plat_max)
    assert np.all(run["platform"][window(run, 5, 10)] == 0.0)  # exactly, from the switch on
    assert np.linalg.norm(run["e_p"][at(run, 10) - 1]) < 5e-3
    e_o = np.linalg.norm(run["e_o"], axis=1)
    assert e_o[at(run, 10) - 1] < 0.05 < e_o[at(run, 5)]


def test_second_point(run: dict[str, np.ndarray]) -> None:
    """[10, 12.3): arm still; [12.3, 20): both move, the platform backs up, e_p -> 0."""
    dq_max = np.abs(run["dq"]).max()
    assert np.abs(run["dq"][window(run, 10, 12.3)]).max() < 0.05 * dq_max
    assert np.all(run["dq"][window(run, 10, 12.3)] == 0.0)
    w = window(run, 12.3, 20)
    assert np.abs(run["dq"][w]).max() > 0.05 * dq_max
    assert np.abs(run["platform"][w]).max() > 0.05 * np.abs(run["platform"]).max()
    backing = run["platform"][window(run, 12.3, 15), 0]
    assert backing.min() < -0.1 * np.abs(run["platform"][:, 0]).max()
    assert np.sum(backing) * DT < -0.05  # it really travels backwards, > 5 cm
    assert np.linalg.norm(run["e_p"][at(run, 20) - 1]) < 5e-3


def test_third_point(run: dict[str, np.ndarray]) -> None:
    """[20, 30]: continuous motion of all joints, errors to zero."""
    w = window(run, 20, 30)
    assert np.abs(run["dq"][w]).max() > 0.05 * np.abs(run["dq"]).max()
    assert np.abs(run["platform"][w]).max() > 0.05 * np.abs(run["platform"]).max()
    assert np.linalg.norm(run["e_p"][-1]) < 5e-3
    assert np.linalg.norm(run["e_o"][-1]) < 0.01


def test_a_period_that_does_not_divide_the_duration_stops_at_the_end() -> None:
    states = run_scenario(paper_scenario(), dt=0.07)
    assert len(states) == paper_scenario().n_steps(0.07) == 429
    assert states[-1].t <= 30.0 + 1e-9 < states[-1].t + 0.07


def test_scenarios_are_registered_by_name() -> None:
    assert SCENARIOS["paper"]().name == "paper"
    sc = paper_scenario()
    assert sc.command_at(11.0).eps == 0.0 and sc.command_at(12.3).eps == 0.6
    assert sc.command_at(-1.0).eps == 0.0 and sc.command_at(99.0).eps == 0.4


# --------------------------------------------------------- the per-segment command cache


def _fresh_command(scenario: Scenario, t: float) -> Command:
    """The command at ``t`` built from the segment's numbers, as before the cache."""
    seg = scenario.segment_at(t)
    return Command(
        p_world_target=np.array(seg.p_world_target),
        q_world_target=np.array(seg.q_world_target),
        eps=seg.eps,
        v_y=scenario.v_y,
        eps_source="scripted",
    )


def _short_scenario() -> Scenario:
    o = PAPER_ORIENTATION
    return Scenario(
        name="short",
        description="three quick segments",
        duration=0.3,
        segments=(
            Segment(0.0, 0.2, (1.2, 0.3, 0.5), o),
            Segment(0.1, 0.9, (1.3, -0.2, 0.6), o),
            Segment(0.2, 0.5, (1.25, 0.0, 0.4), o),
        ),
        v_y=0.01,
    )


def test_command_at_is_the_segments_command() -> None:
    for scenario in (paper_scenario(), _short_scenario(), *(f() for f in SCENARIOS.values())):
        for t in (-1.0, 0.0, 0.05, 0.1, 4.999, 5.0, 12.3, 12.29999, 20.0, 99.0):
            got, want = scenario.command_at(t), _fresh_command(scenario, t)
            assert got.p_world_target.tobytes() == want.p_world_target.tobytes(), (t, got)
            assert got.q_world_target.tobytes() == want.q_world_target.tobytes(), (t, got)
            assert (got.eps, got.v_y, got.eps_source) == (want.eps, want.v_y, want.eps_source)
            assert got.p_world_target.dtype == np.float64


def test_cached_commands_are_read_only() -> None:
    """The states of a segment share its command's arrays: none can change them."""
    states = run_scenario(_short_scenario(), dt=0.01)
    with pytest.raises(ValueError):
        states[0].p_world_target[0] = 5.0
    with pytest.raises(ValueError):
        states[0].q_world_target[0] = 5.0
    assert states[0].p_world_target.tolist() == [1.2, 0.3, 0.5] == states[9].p_world_target.tolist()


def test_cached_commands_run_exactly_as_fresh_ones() -> None:
    """The cache changes no bit of a run (segment switches included)."""
    scenario = _short_scenario()
    dt = 0.001
    cached = run_scenario(scenario, dt=dt)
    sim = Simulation()
    sim.reset()
    with scenario_settings(sim, scenario):
        n = scenario.n_steps(dt)
        fresh = [sim.step(dt, _fresh_command(scenario, k * dt)) for k in range(n)]
    assert len(cached) == len(fresh) == 301
    for a, b in zip(cached, fresh, strict=True):
        for f in dataclasses.fields(StepState):
            x, y = getattr(a, f.name), getattr(b, f.name)
            if isinstance(x, str):
                assert x == y
            else:
                assert np.asarray(x, dtype=float).tobytes() == np.asarray(y, dtype=float).tobytes()
