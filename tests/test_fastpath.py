"""The Python-level fast paths equal their numpy references bit for bit.

The float helpers of the hot path (quaternion and its error, joint-limit checks, the
singularity certificate, cached activations, the input mapping of the kinematics,
integration) are compared with the numpy forms they replace on random inputs,
including the corner cases: every branch of the quaternion conversion, NaN, values at
the thresholds. "Equal" means the same bytes (signs of zeros included), not merely
close. The compiled eq. 17 is tested against its reference in test_kernel.py.
"""

from __future__ import annotations

import dataclasses
from dataclasses import replace

import numpy as np
import pinocchio as pin
import pytest

from mmteleop.control._kernel import quat_from_rotation
from mmteleop.control.controller import (
    SingularityDamping,
    WeightedController,
)
from mmteleop.control.limits import JointLimits, VelocityLimits
from mmteleop.model import N_INPUTS, EEKinematics, MobileManipulator
from mmteleop.quaternion import (
    orientation_error,
    orientation_error_floats,
    quat_from_matrix,
    quat_from_rows,
)
from mmteleop.sim.simulation import Simulation, home_configuration
from mmteleop.state import StepState
from mmteleop.weighting import WeightParams, activations


def same_bits(a: object, b: object) -> bool:
    """The same float64 values, bit for bit (shape, signs of zeros and NaNs included)."""
    x = np.asarray(a, dtype=float)
    y = np.asarray(b, dtype=float)
    return x.shape == y.shape and x.tobytes() == y.tobytes()


@pytest.fixture(scope="module")
def mm() -> MobileManipulator:
    return MobileManipulator()


def random_activations(rng: np.random.Generator) -> np.ndarray:
    """Activations in [0, 1] with exact zeros and ones, sometimes a section off."""
    kind = rng.integers(5)
    if kind == 0:
        return activations(float(rng.choice([0.0, 1.0, rng.uniform()])))
    s = rng.uniform(0.0, 1.0, N_INPUTS)
    if kind == 1:
        s[rng.random(N_INPUTS) < 0.4] = 0.0
    elif kind == 2:
        s[:2] = 0.0  # platform frozen
    elif kind == 3:
        s[2:] = 0.0  # arm frozen: J_p S J_p^T has an exactly zero row (the Z one)
    return s


# ----------------------------------------------------------------------- checks


def test_singularity_damping_certificate_matches_the_svd(mm: MobileManipulator) -> None:
    """The fast certificate (no SVD) never changes lambda_N, also right at sigma_0."""
    rng = np.random.default_rng(2)
    damping = SingularityDamping()
    for i in range(600):
        J_p = rng.normal(size=(3, N_INPUTS))
        if i % 2:  # put the smallest singular value of J_a close to sigma_0
            U, _, Vt = np.linalg.svd(J_p[:, 2:], full_matrices=False)
            sigma = np.array([1.0, 0.5, damping.sigma_0 * (1.0 + rng.normal(scale=1e-5))])
            J_p[:, 2:] = U @ np.diag(sigma) @ Vt
        sigma_min = float(np.linalg.svd(J_p[:, 2:], compute_uv=False).min())
        ratio = sigma_min / damping.sigma_0
        expected = 1e-3 if ratio >= 1.0 else max(
            1e-3, damping.lambda_max * (1.0 - ratio * ratio) ** 2
        )
        assert damping.damping(J_p, 1e-3) == expected


def test_joint_limit_checks_match_their_numpy_forms() -> None:
    limits = JointLimits()
    rng = np.random.default_rng(3)
    lo, hi = limits.lower_array, limits.upper_array
    for _ in range(3000):
        q = rng.uniform(lo - 0.1, hi + 0.1)
        if rng.random() < 0.5:
            q = np.where(rng.random(8) < 0.5, lo + rng.uniform(-0.01, 0.3, 8), q)
        dq = rng.normal(size=8) * rng.choice([0.0, 1.0, 100.0])
        if rng.random() < 0.05:
            dq[rng.integers(8)] = np.nan
        if limits.clear_of_margins(q, dq):  # then the reference's first pass breaks
            assert np.all(limits.factors(q, dq) == 1.0)
        d = np.where(dq > 0.0, hi - q, q - lo)
        assert limits.clear_of_margins(q, dq) == (float(d.min()) >= limits.margin)
        dt = float(rng.choice([1e-3, 0.01, 0.1]))
        q_next = q + dq * dt
        assert limits.step_within(q, dq, dt) == (
            not (np.any(q_next > hi) or np.any(q_next < lo))
        )


def test_cached_activations_follow_eps_and_weights() -> None:
    ctrl = WeightedController()
    for eps in (0.0, 0.3, 0.3, 1.0, 0.3, 0.0):
        s = ctrl.activations(eps)
        assert same_bits(s, activations(eps)) and not s.flags.writeable
    literal = WeightParams(normalise=False)
    ctrl.settings = replace(ctrl.settings, weights=literal)
    assert same_bits(ctrl.activations(0.0), activations(0.0, literal))


# ------------------------------------------------------------------------- quaternion


def random_rotations(rng: np.random.Generator) -> list[np.ndarray]:
    rotations = [np.eye(3), np.diag([1.0, -1.0, -1.0]), np.diag([-1.0, 1.0, -1.0]),
                 np.diag([-1.0, -1.0, 1.0])]
    for _ in range(4000):
        axis = rng.normal(size=3)
        angle = float(rng.choice([rng.uniform(0, np.pi), rng.uniform(2.5, np.pi), np.pi]))
        R = pin.exp3(axis / np.linalg.norm(axis) * angle)
        if rng.random() < 0.2:
            R = R + rng.normal(scale=1e-9, size=(3, 3))  # not quite orthonormal
        rotations.append(R)
    return rotations


def test_quaternion_is_the_kernels_bit_for_bit_and_pinocchios() -> None:
    """Every branch (trace > 0, each largest diagonal entry): quat_from_matrix, the
    kernel's quaternion and the general path's are the same bits, and equal to
    Pinocchio's (Eigen's) to rounding."""
    for R in random_rotations(np.random.default_rng(4)):
        quat = quat_from_matrix(R)
        assert same_bits(quat_from_rows(R.tolist()), quat), R
        assert same_bits(quat_from_rotation(R), quat), R
        x, y, z, w = pin.Quaternion(R).coeffs()
        eigen = np.array([w, x, y, z]) / np.linalg.norm([w, x, y, z])
        np.testing.assert_allclose(quat, eigen if eigen[0] >= 0 else -eigen, atol=5e-16)


def test_orientation_error_floats_is_orientation_error_bit_for_bit() -> None:
    rng = np.random.default_rng(5)
    for _ in range(4000):
        q1, q2 = rng.normal(size=4), rng.normal(size=4)
        q1, q2 = q1 / np.linalg.norm(q1), q2 / np.linalg.norm(q2)
        if rng.random() < 0.1:
            q2 = -q1  # e_r = -1 exactly: the flip
        e_r, e_v = orientation_error(q1, q2)
        assert same_bits(orientation_error_floats(q1, q2), np.r_[e_r, e_v])


# ------------------------------------------------------------------ model, simulation


def kinematics_reference(model: MobileManipulator, q: np.ndarray) -> EEKinematics:
    """``MobileManipulator.kinematics`` before the fast path (numpy column arithmetic)."""
    pm, pd, fid = model.model, model.data, model.ee_frame_id
    pin.computeJointJacobians(pm, pd, q)
    pin.updateFramePlacement(pm, pd, fid)
    J = pin.getFrameJacobian(pm, pd, fid, pin.LOCAL_WORLD_ALIGNED)
    c, s, a = np.cos(q[2]), np.sin(q[2]), model.a
    J_eta = np.empty((6, N_INPUTS))
    J_eta[:, 0] = c * J[:, 0] + s * J[:, 1]
    J_eta[:, 1] = -a * s * J[:, 0] + a * c * J[:, 1] + J[:, 2]
    J_eta[:, 2:] = J[:, 3:]
    oMf = pd.oMf[fid]
    return EEKinematics(np.array(oMf.translation), np.array(oMf.rotation), J_eta[:3], J_eta[3:])


def integrate_reference(model: MobileManipulator, q: np.ndarray, eta: np.ndarray, v_y: float,
                        dt: float) -> np.ndarray:
    """``MobileManipulator.integrate`` before the fast path (numpy scalars)."""
    v_x, omega = eta[0], eta[1]
    phi_mid = q[2] + 0.5 * omega * dt
    c, s = np.cos(phi_mid), np.sin(phi_mid)
    out = q.copy()
    out[0] += (c * v_x - model.a * s * omega - s * v_y) * dt
    out[1] += (s * v_x + model.a * c * omega + c * v_y) * dt
    out[2] += omega * dt
    out[3:] += eta[2:] * dt
    return out


def test_kinematics_and_integrate_match_their_references(mm: MobileManipulator) -> None:
    rng = np.random.default_rng(6)
    for _ in range(1000):
        q = np.concatenate([rng.uniform(-20, 20, 3), rng.uniform(-3, 3, 8)])
        fast, ref = mm.kinematics(q), kinematics_reference(mm, q)
        for f in dataclasses.fields(EEKinematics):
            assert same_bits(getattr(fast, f.name), getattr(ref, f.name))
        eta = rng.normal(size=N_INPUTS)
        v_y, dt = float(rng.normal()), float(rng.choice([1e-3, 0.02, rng.uniform()]))
        assert same_bits(mm.integrate(q, eta, v_y, dt), integrate_reference(mm, q, eta, v_y, dt))


def test_kinematics_never_aliases_an_earlier_result(mm: MobileManipulator) -> None:
    q = home_configuration()
    first = mm.kinematics(q)
    kept = {f.name: getattr(first, f.name).copy() for f in dataclasses.fields(EEKinematics)}
    mm.kinematics(q + 0.3)
    for name, value in kept.items():
        assert same_bits(getattr(first, name), value)


def test_step_states_do_not_alias_the_simulation() -> None:
    sim = Simulation()
    sim.reset()
    cmd = sim.hold_command(0.5)
    cmd = replace(cmd, p_world_target=cmd.p_world_target + np.array([0.2, 0.0, 0.0]))
    first = sim.step(0.001, cmd)
    kept = {f.name: np.array(getattr(first, f.name)) for f in dataclasses.fields(StepState)
            if isinstance(getattr(first, f.name), np.ndarray)}
    for _ in range(5):
        sim.step(0.001, cmd)
    sim.q[:] += 1.0  # even an in-place change of the simulation's state
    for name, value in kept.items():
        assert same_bits(getattr(first, name), value), name


def test_velocity_limits_scale_unchanged() -> None:
    limits = VelocityLimits()
    rng = np.random.default_rng(9)
    for _ in range(500):
        eta = rng.normal(size=N_INPUTS) * rng.choice([0.1, 1.0, 10.0])
        ratio = np.abs(eta) / limits.as_array()
        worst = float(np.max(ratio))
        assert limits.scale(eta) == (1.0 if worst <= 1.0 else 1.0 / worst)
    assert limits.scale(np.full(N_INPUTS, np.nan)) == 0.0
