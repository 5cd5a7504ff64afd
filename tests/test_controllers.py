"""The controller plug-ins: each satisfies its own defining property."""

from __future__ import annotations

import numpy as np
import pytest

from mmteleop.control.controller import WeightedController
from mmteleop.control.controllers import (
    CONTROLLERS,
    DEFAULT_CONTROLLER,
    ExactPinvController,
    LiteralController,
    UnweightedController,
    make_controller,
    parse_controller_names,
)
from mmteleop.exceptions import UsageError
from mmteleop.model import MobileManipulator
from mmteleop.robot.joints import ARM_INPUTS, PLATFORM_INPUTS
from mmteleop.sim.scenario import PAPER_ORIENTATION, PAPER_TARGET_1
from mmteleop.sim.simulation import Command, Simulation, home_configuration
from mmteleop.weighting import WeightParams, weights

TARGET = np.array(PAPER_TARGET_1)
QUAT = np.array(PAPER_ORIENTATION)


@pytest.fixture(scope="module")
def model() -> MobileManipulator:
    return MobileManipulator()


def _q() -> np.ndarray:
    q = home_configuration()
    q[:3] = (0.2, -0.1, 0.3)  # a turned platform: no axis-aligned coincidence
    return q


def _kkt(controller, model, q, eps, w_diag) -> np.ndarray:  # noqa: ANN001
    """``argmin eta^T W eta`` s.t. both tasks of eq. 17 hold, by its KKT system."""
    kin = model.kinematics(q)
    out = controller.compute(None, TARGET, QUAT, eps, kin=kin)
    A = np.vstack([kin.J_p, kin.R_world_ee.T @ kin.J_o])  # e_v is in the ee frame (eq. 20)
    b = np.concatenate([controller.gains.kp * out.e_p, controller.gains.ko * out.e_v])
    n, m = A.shape[1], A.shape[0]
    K = np.block([[np.diag(w_diag), A.T], [A, np.zeros((m, m))]])
    return np.linalg.solve(K, np.concatenate([np.zeros(n), b]))[:n]


@pytest.mark.parametrize("eps", [0.0, 0.25, 0.6, 1.0])
def test_exact_pinv_is_the_kkt_minimum_W_norm_solve(model: MobileManipulator, eps: float) -> None:
    c = ExactPinvController(model=model)
    q = _q()
    eta = c.compute(None, TARGET, QUAT, eps, kin=model.kinematics(q)).eta
    w = weights(eps, WeightParams())  # the paper's W(eps), Section-3 assignment
    np.testing.assert_allclose(eta, _kkt(c, model, q, eps, w), rtol=1e-7, atol=1e-10)


@pytest.mark.parametrize("eps", [0.0, 0.4, 1.0])
def test_literal_puts_f1_on_the_platform(model: MobileManipulator, eps: float) -> None:
    c = LiteralController(model=model)
    p = WeightParams()
    s = c.activations(eps)
    np.testing.assert_allclose(s[PLATFORM_INPUTS], 1.0 / p.f1(eps))
    np.testing.assert_allclose(s[ARM_INPUTS], 1.0 / p.f2(eps))
    w = np.concatenate([np.full(2, p.f1(eps)), np.full(8, p.f2(eps))])
    q = _q()
    eta = c.compute(None, TARGET, QUAT, eps, kin=model.kinematics(q)).eta
    np.testing.assert_allclose(eta, _kkt(c, model, q, eps, w), rtol=1e-7, atol=1e-10)


def test_literal_moves_the_arm_and_barely_the_platform_at_eps_0(model: MobileManipulator) -> None:
    eta_lit = LiteralController(model=model).compute(_q(), TARGET, QUAT, 0.0).eta
    eta_w = make_controller("weighted", model).compute(_q(), TARGET, QUAT, 0.0).eta
    assert np.all(eta_w[ARM_INPUTS] == 0.0)  # Section 3: the arm is still at eps = 0
    assert np.abs(eta_lit[ARM_INPUTS]).max() > 10.0 * np.abs(eta_lit[PLATFORM_INPUTS]).max()


def test_unweighted_ignores_eps_and_is_the_plain_minimum_norm(model: MobileManipulator) -> None:
    c = UnweightedController(model=model)
    q = _q()
    kin = model.kinematics(q)
    etas = [c.compute(None, TARGET, QUAT, eps, kin=kin).eta for eps in (0.0, 0.3, 0.7, 1.0)]
    for eta in etas[1:]:
        np.testing.assert_array_equal(eta, etas[0])
    np.testing.assert_allclose(etas[0], _kkt(c, model, q, 0.5, np.ones(10)), rtol=1e-7,
                               atol=1e-10)
    with pytest.raises(ValueError, match="finite"):
        c.compute(None, TARGET, QUAT, float("nan"), kin=kin)


def test_exact_pinv_moves_the_arm_at_eps_0_and_fixes_z(model: MobileManipulator) -> None:
    sims = {name: Simulation(model, make_controller(name, model))
            for name in ("weighted", "exact-pinv")}
    cmd = Command(TARGET, QUAT, eps=0.0)
    for sim in sims.values():
        for _ in range(4000):
            state = sim.step(0.001, cmd)
        sim.last = state  # type: ignore[attr-defined]
    w, x = sims["weighted"].last, sims["exact-pinv"].last  # type: ignore[attr-defined]
    assert np.all(w.dq == 0.0) and w.e_p[2] == pytest.approx(-0.10, abs=0.01)
    assert np.abs(x.dq).max() > 1e-3 and abs(x.e_p[2]) < 0.01


def test_registry_names_and_descriptions(model: MobileManipulator) -> None:
    assert list(CONTROLLERS) == ["weighted", "literal", "exact-pinv", "unweighted", "pink"]
    assert DEFAULT_CONTROLLER == "weighted"
    for name, plugin in CONTROLLERS.items():
        assert plugin.name == name and "\n" not in plugin.description and plugin.description
    assert type(make_controller("weighted", model)) is WeightedController
    assert make_controller("literal", model).model is model
    for cls, name in ((LiteralController, "literal"), (ExactPinvController, "exact-pinv"),
                      (UnweightedController, "unweighted")):  # named, imported at first use
        assert CONTROLLERS[name].cls is cls
    # Found without importing pink (which imports Pinocchio): what importing it says.
    from mmteleop.control.controllers.pink_ik import PinkController, pink_available

    assert CONTROLLERS["pink"].available() == pink_available()
    assert CONTROLLERS["pink"].cls is PinkController
    assert parse_controller_names(" weighted, literal ") == ["weighted", "literal"]
    with pytest.raises(UsageError, match="unknown controller 'nope'"):
        parse_controller_names("weighted,nope")
    with pytest.raises(UsageError, match="twice"):
        parse_controller_names("weighted,weighted")
    with pytest.raises(UsageError, match="no controller"):
        parse_controller_names(" , ")
    with pytest.raises(UsageError, match="unknown controller"):
        make_controller("nope", model)
