"""Per-segment metrics of a run, against closed forms on synthetic runs."""

from __future__ import annotations

import numpy as np
import pytest

from mmteleop.compare import segment_metrics, still_section
from mmteleop.sim.scenario import Scenario, Segment
from mmteleop.state import StepState

IDENTITY = (1.0, 0.0, 0.0, 0.0)
SCEN = Scenario("two", "two segments", 2.0,
                (Segment(0.0, 0.0, (1.0, 0.0, 0.5), IDENTITY),
                 Segment(1.0, 1.0, (1.0, 0.0, 0.5), IDENTITY)))


def _states(dt: float) -> list[StepState]:
    out = []
    for k in range(int(round(2.0 / dt)) + 1):
        t = k * dt
        first = t < 1.0 - 1e-9
        out.append(StepState(
            t=t, e_p=np.array([0.0, 0.3, 0.4]) if first else np.array([0.0, 0.0, -0.1]),
            e_o=np.array([0.0, 0.0, 0.2]),
            base=np.array([0.5 * (t + dt), 0.0, 0.0]) if first else np.array([0.5, 0.0, 0.0]),
            v_x=0.5 if first else 0.0, omega=0.0,
            dq=np.zeros(8) if first else np.full(8, 0.25)))
    return out


def test_segments_integrate_and_flag_the_still_section() -> None:
    dt = 0.01
    first, second = segment_metrics("x", _states(dt), SCEN, dt)
    assert (first.t_start, first.t_end, second.t_start, second.t_end) == (0.0, 1.0, 1.0, 2.0)
    assert first.int_e_p == pytest.approx(0.5 * 1.0)  # |e_p| = 0.5 for 1 s
    assert first.int_e_o == pytest.approx(0.2)
    assert first.platform_travel == pytest.approx(0.5 - 0.5 * dt)  # first step left out
    assert first.arm_travel == 0.0 and first.still == "arm" and first.still_exact is True
    assert second.final_e_z == pytest.approx(-0.1) and second.final_e_p == pytest.approx(0.1)
    assert second.arm_travel == pytest.approx(8 * 0.25 * (1.0 + dt))  # 101 steps
    assert second.still == "platform" and second.still_exact is True
    assert second.still_max_speed == 0.0


def test_a_moving_still_section_is_reported() -> None:
    dt = 0.01
    states = _states(dt)
    states[3] = StepState(t=states[3].t, dq=np.array([0, 0, 1e-12, 0, 0, 0, 0, 0.0]))
    first = segment_metrics("x", states, SCEN, dt)[0]
    assert first.still_exact is False and first.still_max_speed == pytest.approx(1e-12)


def test_still_section() -> None:
    assert (still_section(0.0), still_section(0.5), still_section(1.0)) == (
        "arm", None, "platform")
