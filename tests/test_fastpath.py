"""The hot path equals its reference bit for bit (docs/performance.md).

Every fast function is compared with the reference it replaces on random inputs,
including the corner cases: activations with zeros, damping 0, rank-deficient and
singular matrices (the least-squares fallback), non-finite values, every branch of
the quaternion conversion. "Equal" means the same bytes (signs of zeros included),
not merely close.
"""

from __future__ import annotations

import dataclasses
import warnings
from dataclasses import replace

import numpy as np
import pinocchio as pin
import pytest

from mmteleop.controller import (
    ControllerSettings,
    Gains,
    SingularityDamping,
    TertiaryObjective,
    WeightedController,
)
from mmteleop.limits import JointLimits, VelocityLimits
from mmteleop.model import N_INPUTS, EEKinematics, MobileManipulator
from mmteleop.pseudoinverse import weighted_pinv, weighted_pinv_shared
from mmteleop.quaternion import (
    orientation_error,
    orientation_error_floats,
    quat_from_matrix,
    quat_from_rows,
)
from mmteleop.scenario import SCENARIOS, Scenario, run_scenario
from mmteleop.simulation import Simulation, home_configuration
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


# ---------------------------------------------------------------------- pseudo-inverse


def test_weighted_pinv_shared_is_weighted_pinv_bit_for_bit() -> None:
    rng = np.random.default_rng(0)
    for _ in range(3000):
        J = rng.normal(size=(3, N_INPUTS)) * rng.choice([1e-3, 1.0, 30.0])
        if rng.random() < 0.3:  # rank-deficient Jacobian
            J[rng.integers(3)] = rng.uniform() * J[rng.integers(3)]
        if rng.random() < 0.2:
            J[rng.integers(3)] = 0.0
        s = random_activations(rng)
        damping = float(rng.choice([0.0, 0.0, 1e-3, 0.1, rng.uniform(0, 2)]))
        JS = J * s
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # the fast path adds no warning either
            fast = weighted_pinv_shared(JS, JS @ J.T, damping)
        assert same_bits(fast, weighted_pinv(J, s, damping))


def test_weighted_pinv_shared_singular_and_non_finite() -> None:
    J = np.zeros((3, 4))
    J[:2, :2] = np.eye(2)
    J[2, 2:] = 1.0
    for s in (np.array([1.0, 1.0, 0.0, 0.0]), np.zeros(4), np.ones(4)):
        for damping in (0.0, 1e-3, 0.1):
            JS = J * s
            assert same_bits(weighted_pinv_shared(JS, JS @ J.T, damping),
                             weighted_pinv(J, s, damping))
    s = np.array([1.0, 1.0, 0.0, 0.0])
    JS = J * s  # undamped and singular: the least-squares limit, finite
    assert np.all(np.isfinite(weighted_pinv_shared(JS, JS @ J.T, 0.0)))
    J_nan = J.copy()
    J_nan[0, 0] = np.nan
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # numpy warns in both
        JS = J_nan * np.ones(4)
        fast = weighted_pinv_shared(JS, JS @ J_nan.T, 0.1)
        assert same_bits(fast, weighted_pinv(J_nan, np.ones(4), 0.1))


# ----------------------------------------------------------------------------- eq. 17


SETTINGS = {
    "default": ControllerSettings(),
    "undamped": ControllerSettings(damping_p=0.0, damping_o=0.0, damping_null=0.0),
    "undamped null": ControllerSettings(damping_null=0.0),
    "singularity": ControllerSettings(singularity=SingularityDamping()),
    "singularity strong": ControllerSettings(
        singularity=SingularityDamping(sigma_0=0.5, lambda_max=0.3)
    ),
}


@pytest.mark.parametrize("name", list(SETTINGS))
def test_solve_is_solve_reference_bit_for_bit(mm: MobileManipulator, name: str) -> None:
    ctrl = WeightedController(Gains(kp=1.5, ko=2.0), SETTINGS[name], mm)
    rng = np.random.default_rng(1)
    lo, hi = mm.arm_lower, mm.arm_upper
    for i in range(300):
        q = home_configuration()
        q[:3] = rng.uniform(-3, 3, 3)
        if i % 3 == 0:
            q[3:] = rng.uniform(lo, hi)
        elif i % 3 == 1:
            q[3:] = rng.normal(scale=0.02, size=8)  # near the stretched, singular arm
        kin = mm.kinematics(q)
        e_p = rng.normal(size=3) * rng.choice([1e-4, 0.3, 3.0])
        e_v = rng.normal(size=3) * 0.3
        s = random_activations(rng)
        z = rng.normal(size=N_INPUTS) if i % 2 else None
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the undamped reference may warn; so may we
            expected = ctrl.solve_reference(kin, e_p, e_v, s, z)
            got = ctrl.solve(kin, e_p, e_v, s, z)
        assert same_bits(got, expected), (i, got, expected)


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


def test_quat_from_rows_is_quat_from_matrix_bit_for_bit() -> None:
    rng = np.random.default_rng(4)
    rotations = [np.eye(3), np.diag([1.0, -1.0, -1.0]), np.diag([-1.0, 1.0, -1.0]),
                 np.diag([-1.0, -1.0, 1.0])]
    for _ in range(4000):
        axis = rng.normal(size=3)
        angle = float(rng.choice([rng.uniform(0, np.pi), rng.uniform(2.5, np.pi), np.pi]))
        R = pin.exp3(axis / np.linalg.norm(axis) * angle)
        if rng.random() < 0.2:
            R = R + rng.normal(scale=1e-9, size=(3, 3))  # not quite orthonormal
        rotations.append(R)
    for R in rotations:  # every branch: trace > 0 and each largest diagonal entry
        assert same_bits(quat_from_rows(R.tolist()), quat_from_matrix(R)), R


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


class ReferenceController(WeightedController):
    """The controller with eq. 17 as written (every pseudo-inverse formed)."""

    solve = WeightedController.solve_reference


def short(scenario: Scenario, seconds: float) -> Scenario:
    """The first ``seconds`` of a scenario, plus each later segment's first ``seconds``."""
    segments = tuple(replace(seg, t_start=i * seconds) for i, seg in enumerate(scenario.segments))
    return replace(scenario, segments=segments, duration=seconds * len(segments))


@pytest.mark.parametrize("name", ["paper", "auto-reach", "limits"])
def test_scenarios_run_bit_for_bit_as_with_the_reference_controller(name: str) -> None:
    """Joint-limit fading, velocity limits, z*, eps policy: the whole step, not just eq. 17."""
    scenario = short(SCENARIOS[name](), 0.4)
    fast = run_scenario(scenario, dt=0.001, sim=Simulation())
    sim = Simulation()
    sim.controller = ReferenceController(sim.controller.gains, sim.controller.settings, sim.model)
    ref = run_scenario(scenario, dt=0.001, sim=sim)
    assert len(fast) == len(ref)
    for a, b in zip(fast, ref, strict=True):
        for f in dataclasses.fields(StepState):
            x, y = getattr(a, f.name), getattr(b, f.name)
            assert (x == y) if isinstance(x, str) else same_bits(x, y), (f.name, a.t)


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


def test_tertiary_and_limits_compute_equals_reference_compute(mm: MobileManipulator) -> None:
    """compute() with every option on, fast solve vs reference solve."""
    settings = ControllerSettings(
        joint_limits=JointLimits.from_model(mm), singularity=SingularityDamping(),
        velocity_limits=VelocityLimits(v_x=0.2, omega=0.2, arm=(0.3,) * 8),
        tertiary=TertiaryObjective(k_centre=0.5, k_manip=0.2),
    )
    fast = WeightedController(settings=settings, model=mm)
    ref = ReferenceController(settings=settings, model=mm)
    rng = np.random.default_rng(10)
    lo, hi = mm.arm_lower, mm.arm_upper
    for _ in range(150):
        q = home_configuration()
        q[3:] = np.where(rng.random(8) < 0.5, lo + rng.uniform(0, 0.25, 8),
                         hi - rng.uniform(0, 0.25, 8))
        kin = mm.kinematics(q)
        target = kin.p_world_ee + rng.normal(size=3)
        quat = rng.normal(size=4)
        quat /= np.linalg.norm(quat)
        eps = float(rng.uniform())
        a = fast.compute(kin, target, quat, eps, q=q)
        b = ref.compute(kin, target, quat, eps, q=q)
        for f in dataclasses.fields(a):
            assert same_bits(getattr(a, f.name), getattr(b, f.name)), f.name
