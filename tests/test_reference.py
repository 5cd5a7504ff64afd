"""The numpy reference solver of eq. 17 (mmteleop.control.reference)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from mmteleop.control.reference import ReferenceController, solve_reference
from mmteleop.model import MobileManipulator
from mmteleop.sim.simulation import home_configuration
from mmteleop.weighting import WeightParams, activations


def same_bits(a: object, b: object) -> bool:
    """The same float64 values, bit for bit (shape, signs of zeros and NaNs included)."""
    x = np.asarray(a, dtype=float)
    y = np.asarray(b, dtype=float)
    return x.shape == y.shape and x.tobytes() == y.tobytes()


@pytest.fixture(scope="module")
def mm() -> MobileManipulator:
    return MobileManipulator()


def test_solve_reference_is_the_unweighted_two_level_formula(mm: MobileManipulator) -> None:
    """With s = 1 and no damping, eq. 17 is the classic two-level CLIK (pinv)."""
    rng = np.random.default_rng(0)
    for _ in range(50):
        q = home_configuration()
        q[3:] += rng.uniform(-0.5, 0.5, 8)
        kin = mm.kinematics(q)
        J_p, J_o = kin.J_p, kin.R_world_ee.T @ kin.J_o
        xdot_p, xdot_h = rng.normal(size=3), rng.normal(size=3)
        J_p_pinv = np.linalg.pinv(J_p)
        N_p = np.eye(10) - J_p_pinv @ J_p
        Jt_o = J_o @ N_p
        expected = J_p_pinv @ xdot_p + N_p @ np.linalg.pinv(Jt_o) @ (
            xdot_h - J_o @ J_p_pinv @ xdot_p)
        got = solve_reference(J_p, J_o, xdot_p, xdot_h, np.ones(10), 0.0, 0.0, 0.0)
        np.testing.assert_allclose(got, expected, atol=1e-9)
        z = rng.normal(size=10)
        with_z = solve_reference(J_p, J_o, xdot_p, xdot_h, np.ones(10), 0.0, 0.0, 0.0, z)
        np.testing.assert_allclose(J_p @ with_z, J_p @ got, atol=1e-9)  # z* moves no task
        np.testing.assert_allclose(J_o @ with_z, J_o @ got, atol=1e-9)


def test_compute_with_or_without_kin_is_the_same(mm: MobileManipulator) -> None:
    ctrl = ReferenceController(model=mm)
    rng = np.random.default_rng(1)
    for _ in range(20):
        q = home_configuration() + rng.uniform(-0.3, 0.3, 11)
        target = rng.normal(size=3)
        quat = rng.normal(size=4)
        quat /= np.linalg.norm(quat)
        a = ctrl.compute(q, target, quat, 0.4)
        b = ctrl.compute(q, target, quat, 0.4, kin=mm.kinematics(q))
        for name in a._fields:
            if getattr(a, name) is not None:
                assert same_bits(getattr(a, name), getattr(b, name)), name


def test_cached_activations_follow_eps_and_weights() -> None:
    ctrl = ReferenceController()
    for eps in (0.0, 0.3, 0.3, 1.0, 0.3, 0.0):
        s = ctrl.activations(eps)
        assert same_bits(s, activations(eps)) and not s.flags.writeable
    literal = WeightParams(normalise=False)
    ctrl.settings = replace(ctrl.settings, weights=literal)
    assert same_bits(ctrl.activations(0.0), activations(0.0, literal))
