"""The compiled kernel (mmteleop.control._kernel): its entry points, statuses and helpers.

The kernel compiles the library's plain-Python helpers (quaternion, orientation error,
joint-limit checks and clip, velocity scale, singularity certificate, platform step):
compiled, they give the same bits as run by Python; its base map gives the bits of
``RobotModel.map_inputs``. Its eq. 17 is tested against the numpy reference solver in
test_fastpath.py, here on the embedded robot (every robot: test_any_robot.py).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from _rotations import random_rotations

from mmteleop.control import _advance as advance_kernel
from mmteleop.control import _kernel as kernel
from mmteleop.control import _layout as layout
from mmteleop.control._compile import kernels
from mmteleop.control.controller import (
    ControllerSettings,
    Gains,
    SingularityDamping,
    WeightedController,
)
from mmteleop.control.limits import (
    JointLimits,
    VelocityLimits,
    clip_joint_velocity,
    joint_clearance,
    joint_step_within,
    velocity_scale,
)
from mmteleop.control.reference import ReferenceController
from mmteleop.control.settings import certified_regular
from mmteleop.model import N_INPUTS, EEKinematics, MobileManipulator, platform_step
from mmteleop.quaternion import (
    orientation_error,
    orientation_error_parts,
    quat_from_entries,
    quat_from_matrix,
)
from mmteleop.sim.simulation import Simulation, home_configuration
from mmteleop.weighting import activations


@pytest.fixture(scope="module")
def mm() -> MobileManipulator:
    return MobileManipulator()


def same_bits(a: object, b: object) -> bool:
    """The same float64 values, bit for bit (shape, signs of zeros and NaNs included)."""
    x = np.asarray(a, dtype=float)
    y = np.asarray(b, dtype=float)
    return x.shape == y.shape and x.tobytes() == y.tobytes()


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


def random_configuration(rng: np.random.Generator, mm: MobileManipulator, i: int) -> np.ndarray:
    q = home_configuration()
    q[:3] = rng.uniform(-3, 3, 3)
    if i % 3 == 0:
        q[3:] = rng.uniform(mm.joint_lower, mm.joint_upper)
    elif i % 3 == 1:
        q[3:] = rng.normal(scale=0.02, size=8)  # near the stretched, singular arm
    return q


def kernel_solve(ctrl: WeightedController, kin: EEKinematics, e_p: np.ndarray,
                 e_v: np.ndarray, s: np.ndarray, z: np.ndarray | None = None) -> np.ndarray:
    """The kernel's eq. 17 (``kernels().solve``) with ``ctrl``'s gains and dampings."""
    st = ctrl.settings
    prm = np.array((st.damping_p, st.damping_o, st.damping_null, 0.0 if z is None else 1.0))
    res = kernels().solve(kin.J_p, kin.J_o, kin.R_world_ee, ctrl.gains.kp * e_p,
                                 ctrl.gains.ko * e_v, s,
                                 np.zeros(N_INPUTS) if z is None else z, prm)
    assert res[10] == 1.0
    return res[:10]


def test_frozen_inputs_stay_exactly_frozen(mm: MobileManipulator) -> None:
    """s_i = 0 is an infinite weight (eqs. 15-16): that input gets exactly 0."""
    ctrl = WeightedController(model=mm)
    rng = np.random.default_rng(2)
    for i in range(200):
        kin = mm.kinematics(random_configuration(rng, mm, i))
        s = random_activations(rng)
        eta = kernel_solve(ctrl, kin, rng.normal(size=3), rng.normal(size=3), s,
                           rng.normal(size=N_INPUTS) if i % 2 else None)
        assert np.all(eta[s == 0.0] == 0.0)


def test_secondary_task_does_not_disturb_the_primary(mm: MobileManipulator) -> None:
    """Nearly undamped and at full rank, J_p eta = K_p e_p whatever e_v and z* ask."""
    tiny = ControllerSettings(damping_p=1e-7, damping_o=1e-7, damping_null=1e-7)
    ctrl = WeightedController(Gains(kp=2.0, ko=1.5), tiny, mm)
    rng = np.random.default_rng(3)
    for _ in range(100):
        q = home_configuration()
        q[3:] += rng.uniform(-0.4, 0.4, 8)
        kin = mm.kinematics(q)
        e_p = rng.normal(size=3) * 0.2
        s = activations(float(rng.uniform(0.2, 0.8)))  # both sections on: full rank
        primary_only = kernel_solve(ctrl, kin, e_p, np.zeros(3), s)
        full = kernel_solve(ctrl, kin, e_p, rng.normal(size=3), s, rng.normal(size=N_INPUTS))
        np.testing.assert_allclose(kin.J_p @ full, 2.0 * e_p, atol=1e-8)
        np.testing.assert_allclose(kin.J_p @ (full - primary_only), 0.0, atol=1e-8)


def packed(ctrl: WeightedController, eps: float) -> np.ndarray:
    return ctrl.packed_config(eps, True)


def call_kernel(ctrl: WeightedController, kin: EEKinematics, target: np.ndarray,
                quat: np.ndarray, q: np.ndarray, eps: float) -> np.ndarray:
    return kernels().control_step(kin.J_p, kin.J_o, kin.R_world_ee, kin.p_world_ee,
                                         target, quat, q, packed(ctrl, eps))


def test_control_step_errors_are_eqs_18_to_20(mm: MobileManipulator) -> None:
    ctrl = WeightedController(model=mm)
    rng = np.random.default_rng(4)
    for i in range(300):
        q = random_configuration(rng, mm, i)
        kin = mm.kinematics(q)
        target = rng.normal(size=3)
        quat = rng.normal(size=4)
        quat /= np.linalg.norm(quat)
        out = call_kernel(ctrl, kin, target, quat, q, 0.5)
        q_ee = quat_from_matrix(kin.R_world_ee)
        e_r, e_v = orientation_error(q_ee, quat)
        np.testing.assert_allclose(out[layout.OUT_Q_EE:layout.OUT_Q_EE + 4], q_ee, atol=1e-15)
        np.testing.assert_allclose(out[layout.OUT_E_V:layout.OUT_E_V + 3], e_v, atol=1e-15)
        assert out[layout.OUT_E_R] == pytest.approx(e_r, abs=1e-15)
        np.testing.assert_array_equal(out[layout.OUT_E_P:layout.OUT_E_P + 3],
                                      target - kin.p_world_ee)
        # the same helpers as the numpy side: the same bits
        assert same_bits(out[layout.OUT_Q_EE:layout.OUT_Q_EE + 4], q_ee)
        assert same_bits(out[layout.OUT_E_R:layout.OUT_E_R + 1], [e_r])
        assert same_bits(out[layout.OUT_E_V:layout.OUT_E_V + 3], e_v)


def test_control_step_status_follows_the_python_checks(mm: MobileManipulator) -> None:
    """NEAR_SINGULAR iff the certificate fails; a joint in its margin is faded by the
    kernel itself (the activations it returns are below s(eps) there, never above)."""
    limits = JointLimits.from_model(mm)
    sing = SingularityDamping()
    ctrl = WeightedController(settings=ControllerSettings(joint_limits=limits,
                                                          singularity=sing), model=mm)
    rng = np.random.default_rng(5)
    seen, faded = set(), 0
    s_eps = activations(0.6)
    for i in range(600):
        q = random_configuration(rng, mm, i)
        if i % 4 == 3:  # close to a limit
            q[3:] = np.where(rng.random(8) < 0.3, mm.joint_upper - rng.uniform(0, 0.1, 8), q[3:])
        kin = mm.kinematics(q)
        target = kin.p_world_ee + rng.normal(size=3) * 0.3
        out = call_kernel(ctrl, kin, target, np.array([0.0, 1.0, 0.0, 0.0]), q, 0.6)
        status = int(out[layout.OUT_STATUS])
        seen.add(status)
        regular = sing.damping(kin.J_p, 1e-3) == 1e-3 and np.linalg.svd(
            kin.J_p[:, 2:], compute_uv=False).min() > sing.sigma_0
        if not regular:
            assert status == layout.STATUS_NEAR_SINGULAR
            continue
        assert status == layout.STATUS_OK
        used = out[layout.OUT_ETA + 10:]
        assert np.all(used <= s_eps)
        faded += bool(np.any(used < s_eps))
    assert seen == {layout.STATUS_OK, layout.STATUS_NEAR_SINGULAR} and faded > 20


def test_control_step_velocity_saturation_is_the_references(mm: MobileManipulator) -> None:
    """The kernel's saturation in the null space agrees with the numpy reference's, and
    leaves ``eta`` bit for bit alone wherever it is within the limits."""
    limits = VelocityLimits(v_x=0.2, omega=0.3, arm=(0.5,) * 8)
    settings = ControllerSettings(velocity_limits=limits)
    ctrl = WeightedController(settings=settings, model=mm)
    ref = ReferenceController(settings=settings, model=mm)
    free = WeightedController(model=mm)
    rng = np.random.default_rng(6)
    scaled = 0
    for i in range(300):
        q = random_configuration(rng, mm, i)
        kin = mm.kinematics(q)
        target = kin.p_world_ee + rng.normal(size=3) * rng.choice([0.01, 1.0])
        quat = np.array([0.0, 1.0, 0.0, 0.0])
        out = ctrl.compute(q, target, quat, 0.5, kin=kin)
        raw = free.compute(q, target, quat, 0.5, kin=kin).eta
        if limits.scale(raw) == 1.0:
            assert out.velocity_scale == 1.0
            np.testing.assert_array_equal(out.eta, raw)
        else:
            expected = ref.compute(q, target, quat, 0.5, kin=kin)
            np.testing.assert_allclose(out.eta, expected.eta, rtol=0, atol=1e-9)
            assert out.velocity_scale == pytest.approx(expected.velocity_scale, abs=1e-9)
            scaled += 1
        assert np.all(np.abs(out.eta) <= limits.as_array() * (1 + 1e-15))
    assert 30 < scaled < 270


def test_control_step_reports_what_it_does_not_cover(mm: MobileManipulator) -> None:
    """Damping 0, NaN, wrong lengths: STATUS_FALLBACK, never a read out of bounds."""
    ctrl = WeightedController(model=mm)
    q = home_configuration()
    kin = mm.kinematics(q)
    target = kin.p_world_ee + 0.1
    quat = np.array([0.0, 1.0, 0.0, 0.0])
    ks = kernels()
    cfg = packed(ctrl, 0.5)

    def status(**kw: np.ndarray) -> int:
        args = {"J_p": kin.J_p, "J_o": kin.J_o, "R": kin.R_world_ee, "p": kin.p_world_ee,
                "target": target, "quat": quat, "q": q, "cfg": cfg, **kw}
        return int(ks.control_step(*args.values())[layout.OUT_STATUS])

    assert status() == layout.STATUS_OK
    nan_target = target.copy()
    nan_target[1] = math.nan
    assert status(target=nan_target) == layout.STATUS_FALLBACK
    J_nan = kin.J_p.copy()
    J_nan[2, 4] = math.nan
    assert status(J_p=J_nan) == layout.STATUS_FALLBACK
    assert status(J_p=kin.J_p[:, :5]) == layout.STATUS_FALLBACK
    assert status(target=target[:2]) == layout.STATUS_FALLBACK
    assert status(quat=quat[:3]) == layout.STATUS_FALLBACK
    assert status(q=q[:8]) == layout.STATUS_FALLBACK
    assert status(cfg=cfg[:10]) == layout.STATUS_FALLBACK
    assert status(cfg=cfg[:-1]) == layout.STATUS_FALLBACK
    undamped = WeightedController(settings=ControllerSettings(damping_null=0.0), model=mm)
    assert status(cfg=packed(undamped, 0.5)) == layout.STATUS_FALLBACK
    with pytest.raises(TypeError):
        ks.control_step(kin.J_p.astype(np.float32), kin.J_o, kin.R_world_ee, kin.p_world_ee,
                        target, quat, q, cfg)


def test_packed_config_is_cached_and_follows_changes(mm: MobileManipulator) -> None:
    ctrl = WeightedController(model=mm)
    cfg = ctrl.packed_config(0.3)
    assert ctrl.packed_config(0.3) is cfg and not cfg.flags.writeable
    np.testing.assert_array_equal(cfg[layout.CFG_HEAD:layout.CFG_HEAD + 10], activations(0.3))
    assert ctrl.packed_config(0.4) is not cfg
    ctrl.gains = Gains(kp=3.0)
    assert ctrl.packed_config(0.4)[layout.CFG_KP] == 3.0
    assert ctrl.packed_config(0.4, with_q=False)[layout.CFG_MARGIN] < 0.0


def test_advance_is_the_numpy_clip_and_integrate_bit_for_bit(mm: MobileManipulator) -> None:
    """The simulation's clip + integration kernel against numpy's clip and integrate."""
    sim = Simulation(model=mm)
    limits = sim.joint_limits
    lo, hi = limits.lower_array, limits.upper_array
    advance = kernels().advance
    packed_limits = sim._robot
    rng = np.random.default_rng(11)
    clipped = 0
    for i in range(5000):
        q = np.concatenate([rng.uniform(-5, 5, 3), rng.uniform(lo - 0.05, hi + 0.05)])
        if i % 3 == 0:  # exactly at (or an ulp around) a limit
            q[3:] = np.where(rng.random(8) < 0.5, lo, hi) + rng.choice([0.0, 1e-9, -1e-9], 8)
        eta = rng.normal(size=N_INPUTS) * rng.choice([0.01, 1.0, 100.0])
        if i % 50 == 0:
            eta[rng.integers(N_INPUTS)] = math.nan
        if i % 7 == 0:
            eta[2 + rng.integers(8)] = -0.0
        dt = float(rng.choice([1e-3, 0.01, 0.1]))
        v_y = float(rng.normal())
        expected_eta = eta
        q_next = q[3:] + eta[2:] * dt
        within = not (np.any(q_next > hi) or np.any(q_next < lo))  # numpy's forms
        assert limits.step_within(q[3:], eta[2:], dt) == within
        if not within:
            clipped += 1
            dq = np.clip(eta[2:], np.minimum(0.0, (lo - q[3:]) / dt),
                         np.maximum(0.0, (hi - q[3:]) / dt))
            assert dq.tobytes() == limits.clip_velocity(q[3:], eta[2:], dt).tobytes()
            expected_eta = np.concatenate([eta[:2], dq])
        got = advance(q, eta, v_y, dt, packed_limits)
        assert got[:11].tobytes() == mm.integrate(q, expected_eta, dt, v_y).tobytes()
        assert got[11:22].tobytes() == q.tobytes()  # the base and the joints before the step
        assert got[22:].tobytes() == expected_eta[2:].tobytes()
    assert clipped > 1000
    assert np.all(np.isnan(advance(q[:5], eta, 0.0, 0.001, packed_limits)))



# ------------------------------------------------------------- the compiled helpers


def test_compiled_quaternion_is_the_python_one_bit_for_bit() -> None:
    """Every branch (trace > 0, each largest diagonal entry), compiled and not."""
    for R in random_rotations(np.random.default_rng(4)):
        entries = R.ravel().tolist()
        assert same_bits(kernel._quat_from_entries(*entries), quat_from_entries(*entries)), R
        assert same_bits(quat_from_matrix(R), quat_from_entries(*entries)), R


def test_compiled_orientation_error_is_the_python_one_bit_for_bit() -> None:
    rng = np.random.default_rng(5)
    for _ in range(4000):
        q1, q2 = rng.normal(size=4), rng.normal(size=4)
        q1, q2 = q1 / np.linalg.norm(q1), q2 / np.linalg.norm(q2)
        if rng.random() < 0.1:
            q2 = -q1  # e_r = -1 exactly: the flip
        parts = (*q1.tolist(), *q2.tolist())
        expected = orientation_error_parts(*parts)
        assert same_bits(kernel._orientation_error(*parts), expected)
        e_r, e_v = orientation_error(q1, q2)
        assert same_bits(np.r_[e_r, e_v], expected)


def test_compiled_limit_helpers_are_the_python_ones_bit_for_bit() -> None:
    rng = np.random.default_rng(7)
    specials = [0.0, -0.0, math.nan, math.inf, -math.inf, 1e-300]
    for _ in range(5000):
        lo, hi = sorted(rng.uniform(-3, 3, 2))
        qi = float(rng.choice([lo, hi, rng.uniform(lo - 0.1, hi + 0.1)]))
        dq = float(rng.choice([rng.normal() * 100.0, *specials]))
        dt = float(rng.choice([1e-3, 0.01, 0.1]))
        args = (qi, dq, dt, lo, hi)
        assert same_bits(advance_kernel._clip_joint_velocity(*args), clip_joint_velocity(*args))
        assert advance_kernel._joint_step_within(*args) == joint_step_within(*args)
        assert same_bits(kernel._joint_clearance(qi, dq, lo, hi),
                         joint_clearance(qi, dq, lo, hi))
    limits = VelocityLimits().as_array()
    for _ in range(500):
        eta = rng.normal(size=N_INPUTS) * rng.choice([0.1, 1.0, 10.0])
        if rng.random() < 0.05:
            eta[rng.integers(N_INPUTS)] = math.nan
        assert same_bits(kernel._velocity_scale(eta, limits),
                         velocity_scale(eta.tolist(), limits.tolist()))


def test_compiled_certificate_and_model_helpers_are_the_python_ones() -> None:
    rng = np.random.default_rng(8)
    for _ in range(2000):
        J_a = rng.normal(size=(3, 8)) * rng.choice([0.01, 0.1, 1.0])
        (m00, m01, m02), (_, m11, m12), (_, _, m22) = (J_a @ J_a.T).tolist()
        c = float(rng.choice([1e-4, 1e-2, 1.0]))
        assert kernel._certified_regular(m00, m01, m02, m11, m12, m22, c) == (
            certified_regular(m00, m01, m02, m11, m12, m22, c))
        pose = rng.normal(size=8) * rng.choice([0.1, 10.0])
        step = advance_kernel._platform_step
        assert same_bits(step(*pose.tolist()), platform_step(*pose.tolist()))
    mm = MobileManipulator()
    cfg = WeightedController(model=mm).packed_config(0.5)
    for _ in range(500):
        J_q = rng.normal(size=(6, 11))
        q = home_configuration()
        q[2] = float(rng.normal() * 3.0)
        assert same_bits(kernel._map(J_q, q, cfg), mm.map_inputs(J_q, q))
