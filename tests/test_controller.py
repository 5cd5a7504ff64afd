"""The weighted two-level controller of eq. 17: invariants and the section switch."""

from __future__ import annotations

import numpy as np
import pytest

from mmteleop.control.controller import ControllerSettings, Gains, WeightedController
from mmteleop.model import MobileManipulator
from mmteleop.quaternion import matrix_from_quat, quat_from_matrix
from mmteleop.sim.simulation import Command, Simulation, home_configuration
from mmteleop.weighting import WeightParams

UNDAMPED = ControllerSettings(damping_p=0.0, damping_o=0.0, damping_null=0.0)


@pytest.fixture(scope="module")
def mm() -> MobileManipulator:
    return MobileManipulator()


def random_case(rng: np.random.Generator, mm: MobileManipulator):
    q = home_configuration() + np.concatenate([rng.uniform(-1, 1, 3), rng.uniform(-0.6, 0.6, 8)])
    kin = mm.kinematics(q)
    target = kin.p_world_ee + rng.uniform(-0.3, 0.3, 3)
    quat = rng.normal(size=4)
    return q, kin, target, quat / np.linalg.norm(quat)


def test_secondary_never_disturbs_primary(mm: MobileManipulator) -> None:
    """Undamped, J_p eta = K_p e_p exactly, whatever the orientation task asks."""
    rng = np.random.default_rng(0)
    ctrl = WeightedController(Gains(kp=1.3, ko=2.0), UNDAMPED)
    for eps in (0.2, 0.4, 0.6, 0.8):
        for _ in range(20):
            _, kin, target, quat = random_case(rng, mm)
            out = ctrl.compute(None, target, quat, eps, kin=kin)
            np.testing.assert_allclose(kin.J_p @ out.eta, 1.3 * out.e_p, atol=1e-9)
            # and the secondary part alone lies in the primary's null space
            primary_only = WeightedController(Gains(kp=1.3, ko=0.0), UNDAMPED)
            eta_p = primary_only.compute(None, target, quat, eps, kin=kin).eta
            np.testing.assert_allclose(kin.J_p @ (out.eta - eta_p), 0.0, atol=1e-9)


def test_both_tasks_are_met_by_the_arm_alone_at_eps_1(mm: MobileManipulator) -> None:
    rng = np.random.default_rng(1)
    ctrl = WeightedController(Gains(kp=1.0, ko=1.0), UNDAMPED)
    for _ in range(20):
        _, kin, target, quat = random_case(rng, mm)
        out = ctrl.compute(None, target, quat, 1.0, kin=kin)
        assert np.all(out.eta[:2] == 0.0)
        np.testing.assert_allclose(kin.J_p @ out.eta, out.e_p, atol=1e-8)
        # e_v lives in the end-effector frame: J_o (world) rotated into it
        np.testing.assert_allclose(kin.R_world_ee.T @ kin.J_o @ out.eta, out.e_v, atol=1e-8)


@pytest.mark.parametrize("eps, frozen", [(0.0, slice(2, 10)), (1.0, slice(0, 2))])
def test_extremes_freeze_a_section_exactly(mm: MobileManipulator, eps: float,
                                           frozen: slice) -> None:
    rng = np.random.default_rng(2)
    ctrl = WeightedController()
    for _ in range(20):
        _, kin, target, quat = random_case(rng, mm)
        eta = ctrl.compute(None, target, quat, eps, kin=kin).eta
        assert np.all(eta[frozen] == 0.0)
        assert np.linalg.norm(eta) > 0


def test_at_eps_0_the_z_error_is_left_alone(mm: MobileManipulator) -> None:
    """Section 3: with eps = 0 only the platform moves, and it cannot change Z."""
    _, kin, _, _ = random_case(np.random.default_rng(3), mm)
    target = kin.p_world_ee + np.array([0.0, 0.0, 0.2])
    quat = quat_from_matrix(kin.R_world_ee)
    eta = WeightedController().compute(None, target, quat, 0.0, kin=kin).eta
    assert np.all(eta == 0.0) or abs((kin.J_p @ eta)[2]) < 1e-15


def test_literal_eq9_weights_move_the_arm_at_eps_0(mm: MobileManipulator) -> None:
    """Why we normalise: finite weights let the arm do the Z the platform cannot."""
    _, kin, _, _ = random_case(np.random.default_rng(4), mm)
    target = kin.p_world_ee + np.array([0.0, 0.0, 0.2])
    quat = quat_from_matrix(kin.R_world_ee)
    literal = WeightedController(settings=ControllerSettings(
        damping_p=0.0, damping_o=0.0, damping_null=0.0, weights=WeightParams(normalise=False)))
    eta = literal.compute(None, target, quat, 0.0, kin=kin).eta
    assert np.max(np.abs(eta[2:])) > 1e-3
    assert (kin.J_p @ eta)[2] == pytest.approx(literal.gains.kp * 0.2, rel=1e-6)


def test_zero_error_gives_zero_velocity(mm: MobileManipulator) -> None:
    _, kin, _, _ = random_case(np.random.default_rng(5), mm)
    quat = quat_from_matrix(kin.R_world_ee)
    out = WeightedController().compute(None, kin.p_world_ee, quat, 0.5, kin=kin)
    np.testing.assert_allclose(out.eta, 0.0, atol=1e-12)


def test_orientation_converges_without_disturbing_position() -> None:
    """A 90 degree rotation of the tool at eps = 1: e_v shrinks monotonically, e_p stays ~0."""
    sim = Simulation()
    p0, q0 = sim.ee_pose()
    R_target = matrix_from_quat(q0) @ np.array([[0, -1.0, 0], [1.0, 0, 0], [0, 0, 1.0]])
    cmd = Command(p_world_target=p0, q_world_target=quat_from_matrix(R_target), eps=1.0)
    errors, positions = [], []
    for _ in range(4000):
        state = sim.step(0.002, cmd)
        errors.append(np.linalg.norm(state.e_o))
        positions.append(np.linalg.norm(state.e_p))
    assert errors[0] == pytest.approx(np.sin(np.pi / 4), abs=1e-9)
    assert np.all(np.diff(errors) <= 1e-12)
    assert errors[-1] < 1e-2
    assert max(positions) < 1e-3  # the damped projector must not leak into the primary


def test_bounded_and_finite_near_singularities(mm: MobileManipulator) -> None:
    ctrl = WeightedController()
    q = home_configuration()
    q[3:] = 0.0  # arm stretched flat (Table 1 at q = 0)
    kin = mm.kinematics(q)
    quat = quat_from_matrix(kin.R_world_ee)
    for target in (kin.p_world_ee + [0, 0, 5.0], kin.p_world_ee + [3.0, 0, 0]):
        for eps in (0.0, 0.5, 1.0):
            eta = ctrl.compute(None, target, quat, eps, kin=kin).eta
            assert np.all(np.isfinite(eta))
            # damped least squares: |eta| <= |xdot| / (2 lambda) per level, roughly
            assert np.linalg.norm(eta) < 2 * ctrl.gains.kp * 5.0 / (2 * 0.1) + 1.0


def test_a_non_finite_target_stops_the_robot_when_velocity_limits_are_on(
    mm: MobileManipulator,
) -> None:
    """NaN * 0 is NaN: a non-finite eta must become zeros, not NaN (the robot stops)."""
    from mmteleop.control.limits import VelocityLimits

    ctrl = WeightedController(settings=ControllerSettings(velocity_limits=VelocityLimits()))
    kin = mm.kinematics(home_configuration())
    quat = quat_from_matrix(kin.R_world_ee)
    with np.errstate(invalid="ignore"):  # inf - inf inside eq. 17 is the point here
        out = ctrl.compute(None, np.array([np.inf, 0.0, 0.0]), quat, 0.5, kin=kin)
    assert out.velocity_scale == 0.0
    assert np.all(out.eta == 0.0)
