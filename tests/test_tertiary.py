"""The default controller is still eq. 17; the tertiary objective (eq. 14's z*) stays in
the null space of both tasks."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from mmteleop.control.controller import (
    ControllerSettings,
    Gains,
    SingularityDamping,
    TertiaryObjective,
    WeightedController,
    manipulability_gradient,
)
from mmteleop.control.limits import JointLimits, manipulability
from mmteleop.model import EEKinematics, MobileManipulator
from mmteleop.pseudoinverse import weighted_pinv
from mmteleop.quaternion import orientation_error, quat_from_matrix
from mmteleop.sim.simulation import Simulation, home_configuration
from mmteleop.weighting import activations

UNDAMPED = ControllerSettings(damping_p=0.0, damping_o=0.0, damping_null=0.0)


@pytest.fixture(scope="module")
def mm() -> MobileManipulator:
    return MobileManipulator()


def random_case(
    rng: np.random.Generator, mm: MobileManipulator
) -> tuple[np.ndarray, EEKinematics, np.ndarray, np.ndarray]:
    q = home_configuration() + np.concatenate([rng.uniform(-1, 1, 3), rng.uniform(-0.6, 0.6, 8)])
    kin = mm.kinematics(q)
    target = kin.p_world_ee + rng.uniform(-0.4, 0.4, 3)
    quat = rng.normal(size=4)
    return q, kin, target, quat / np.linalg.norm(quat)


def eq17_reference(
    kin: EEKinematics, target: np.ndarray, quat: np.ndarray, eps: float
) -> np.ndarray:
    """A copy of eq. 17 as the controller computed it before the additions of issue 4."""
    s = activations(eps)
    kp = ko = 1.5
    damping_p, damping_o, damping_null = 0.1, 0.1, 1e-3
    q_ee = quat_from_matrix(kin.R_world_ee)
    e_p = np.asarray(target, dtype=float) - kin.p_world_ee
    _, e_v = orientation_error(q_ee, quat)
    xdot_p, xdot_h = kp * e_p, ko * e_v
    J_p = kin.J_p
    J_o = kin.R_world_ee.T @ kin.J_o
    eta_p = weighted_pinv(J_p, s, damping_p) @ xdot_p
    N_p = np.eye(10) - weighted_pinv(J_p, s, damping_null) @ J_p
    Jt_o = J_o @ N_p
    Jt_o_pinv = weighted_pinv(Jt_o, s, damping_o)
    return eta_p + N_p @ (Jt_o_pinv @ (xdot_h - J_o @ eta_p))


EQ17_ATOL = 1e-12
"""The compiled kernel re-associates eq. 17 (no 10x10 projector, Cholesky instead of LU):
it agrees with the numpy form to rounding, ~2e-14 at worst over 3000 random cases."""


def test_default_controller_is_eq17(mm: MobileManipulator) -> None:
    rng = np.random.default_rng(11)
    plain = WeightedController()
    with_limits = Simulation(model=mm).controller  # default: joint limits on
    for eps in (0.0, 0.1, 0.4, 0.6, 0.9, 1.0):
        for _ in range(15):
            q, kin, target, quat = random_case(rng, mm)
            expected = eq17_reference(kin, target, quat, eps)
            out = plain.compute(None, target, quat, eps, kin=kin)
            np.testing.assert_allclose(out.eta, expected, rtol=0, atol=EQ17_ATOL)
            assert out.velocity_scale == 1.0 and out.z_star is None
            np.testing.assert_allclose(plain.compute(q, target, quat, eps, kin=kin).eta,
                                       expected, rtol=0, atol=EQ17_ATOL)
            # far from every limit and singularity the simulation's default controller
            # (joint limits and singularity damping on) is eq. 17 too
            assert JointLimits().factors(q[3:], expected[2:]).min() == 1.0
            assert SingularityDamping().damping(kin.J_p, 1e-3) == 1e-3
            np.testing.assert_allclose(
                with_limits.compute(q, target, quat, eps, kin=kin).eta, expected,
                rtol=0, atol=EQ17_ATOL,
            )


def tertiary_part(ctrl: WeightedController, kin: EEKinematics, target: np.ndarray,
                  quat: np.ndarray, eps: float, q: np.ndarray) -> np.ndarray:
    base = WeightedController(ctrl.gains, replace(ctrl.settings, tertiary=TertiaryObjective()))
    return (ctrl.compute(q, target, quat, eps, kin=kin).eta
            - base.compute(None, target, quat, eps, kin=kin).eta)


@pytest.mark.parametrize("objective", [
    TertiaryObjective(k_centre=1.0),
    TertiaryObjective(k_manip=20.0),
    TertiaryObjective(k_centre=0.7, k_manip=10.0),
])
def test_tertiary_motion_disturbs_neither_task(mm: MobileManipulator,
                                               objective: TertiaryObjective) -> None:
    """Undamped, intermediate eps (full rank): J_p eta_3 = 0 and J_o eta_3 = 0."""
    rng = np.random.default_rng(12)
    ctrl = WeightedController(Gains(), replace(UNDAMPED, tertiary=objective), model=mm)
    moved = 0.0
    for eps in (0.2, 0.4, 0.5, 0.6, 0.8):
        for _ in range(10):
            q, kin, target, quat = random_case(rng, mm)
            eta_3 = tertiary_part(ctrl, kin, target, quat, eps, q)
            np.testing.assert_allclose(kin.J_p @ eta_3, 0.0, atol=1e-9)
            np.testing.assert_allclose(kin.J_o @ eta_3, 0.0, atol=1e-9)
            moved = max(moved, float(np.abs(eta_3).max()))
    assert moved > 1e-2  # the objective really moves the robot


def test_tertiary_keeps_a_frozen_section_frozen(mm: MobileManipulator) -> None:
    rng = np.random.default_rng(13)
    ctrl = WeightedController(settings=ControllerSettings(
        tertiary=TertiaryObjective(k_centre=1.0, k_manip=10.0)), model=mm)
    for _ in range(10):
        q, kin, target, quat = random_case(rng, mm)
        out0 = ctrl.compute(q, target, quat, 0.0, kin=kin)
        assert np.all(out0.eta[2:] == 0.0)
        assert out0.z_star is not None and np.all(out0.z_star[:2] == 0.0)
        out1 = ctrl.compute(q, target, quat, 1.0, kin=kin)
        assert np.all(out1.eta[:2] == 0.0)


def test_tertiary_needs_the_configuration(mm: MobileManipulator) -> None:
    kin = mm.kinematics(home_configuration())
    quat = quat_from_matrix(kin.R_world_ee)
    ctrl = WeightedController(settings=ControllerSettings(
        tertiary=TertiaryObjective(k_manip=1.0)))
    with pytest.raises(ValueError, match="configuration"):
        ctrl.compute(None, kin.p_world_ee, quat, 0.5, kin=kin)
    with pytest.raises(ValueError, match="model"):
        ctrl.compute(home_configuration(), kin.p_world_ee, quat, 0.5, kin=kin)
    with pytest.raises(ValueError):
        TertiaryObjective(k_centre=-1.0)


def test_manipulability_gradient_is_an_ascent_direction(mm: MobileManipulator) -> None:
    rng = np.random.default_rng(14)
    for _ in range(10):
        q, kin, _, _ = random_case(rng, mm)
        g = manipulability_gradient(mm, q)
        w0 = manipulability(kin.J_p)
        # directional derivative along a random direction matches the gradient
        d = rng.normal(size=8)
        qd = q.copy()
        qd[3:] += 1e-5 * d
        slope = (manipulability(mm.kinematics(qd).J_p) - w0) / 1e-5
        assert slope == pytest.approx(float(g @ d), rel=1e-3, abs=1e-7)
        qg = q.copy()
        qg[3:] += 1e-3 * g / np.linalg.norm(g)
        assert manipulability(mm.kinematics(qg).J_p) > w0


def test_centring_and_manipulability_act_while_the_pose_is_held() -> None:
    """Holding the pose at eps = 1, z* re-shapes the arm and the pose does not move."""
    sim = Simulation()
    sim.q[3:] += np.array([0.9, 0.5, -0.6, 0.5, -0.6, 0.4, 0.5, 0.4])  # off-centre
    sim.q0 = sim.q.copy()
    sim.reset()
    sim.controller.settings = replace(
        sim.controller.settings, tertiary=TertiaryObjective(k_centre=1.0, k_manip=5.0))
    cmd = sim.hold_command(1.0)
    limits = sim.joint_limits
    offcentre0 = np.linalg.norm((sim.q[3:] - limits.middle) / limits.half_range)
    w0 = manipulability(sim.model.kinematics(sim.q).J_p)
    errors = []
    for _ in range(3000):
        state = sim.step(0.002, cmd)
        errors.append(max(np.linalg.norm(state.e_p), np.linalg.norm(state.e_o)))
    offcentre = np.linalg.norm((sim.q[3:] - limits.middle) / limits.half_range)
    w = manipulability(sim.model.kinematics(sim.q).J_p)
    print(f"off-centre {offcentre0:.3f} -> {offcentre:.3f}, w {w0:.4f} -> {w:.4f}, "
          f"max task error {max(errors):.2e}")
    assert max(errors) < 5e-3
    assert offcentre < 0.9 * offcentre0 or w > 1.1 * w0
