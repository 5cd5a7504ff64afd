"""The ``pink`` controller: converges on a target, holds a frozen section, or says why not."""

from __future__ import annotations

import sys

import numpy as np
import pytest

from mmteleop.control.controllers import ExtraMissingError, PinkController, make_controller
from mmteleop.model import MobileManipulator
from mmteleop.sim.scenario import PAPER_ORIENTATION
from mmteleop.sim.simulation import Command, Simulation


def test_missing_extra_is_one_line(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "pink", None)
    with pytest.raises(ExtraMissingError) as info:
        PinkController()
    assert 'pip install -e ".[bench]"' in str(info.value) and "\n" not in str(info.value)


@pytest.fixture(scope="module")
def model() -> MobileManipulator:
    pytest.importorskip("pink")
    return MobileManipulator()


def test_pink_converges_on_a_target(model: MobileManipulator) -> None:
    sim = Simulation(model, make_controller("pink", model))
    p0, _ = sim.ee_pose()
    target = p0 + np.array([0.25, -0.15, 0.10])
    cmd = Command(target, np.array(PAPER_ORIENTATION), eps=0.5)
    first = sim.step(0.01, cmd)
    for _ in range(800):  # 8 s at 100 Hz
        state = sim.step(0.01, cmd)
    assert np.linalg.norm(first.e_p) > 0.2
    assert np.linalg.norm(state.e_p) < 1e-3
    assert np.linalg.norm(state.e_o) < 1e-3


def test_pink_holds_a_frozen_section_exactly_and_never_slips(model: MobileManipulator) -> None:
    controller = make_controller("pink", model)
    sim = Simulation(model, controller)
    cmd = Command(np.array([1.45, 0.55, 0.50]), np.array(PAPER_ORIENTATION), eps=0.0)
    for _ in range(100):
        state = sim.step(0.01, cmd)
        assert np.all(state.dq == 0.0)  # eps = 0: the arm's activation is 0
    assert np.hypot(*state.base[:2]) > 0.01  # the platform moved
    out = controller.compute(sim.q, cmd.p_world_target, cmd.q_world_target, 1.0)
    assert np.all(out.eta[:2] == 0.0)  # eps = 1: the platform's
