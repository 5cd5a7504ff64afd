"""The compiled eq. 17 (mmteleop.control._kernel) against the numpy reference and closed forms.

The kernel re-associates eq. 17 (no 10x10 projector, Cholesky for the 3x3 systems), so
it equals :meth:`WeightedController.solve_reference` to rounding, not bit for bit. The
tolerances below are ~50x the worst difference seen over thousands of random cases.
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from dataclasses import replace

import numpy as np
import pytest

from mmteleop.control import _kernel as kernel
from mmteleop.control.controller import (
    ControllerSettings,
    Gains,
    SingularityDamping,
    TertiaryObjective,
    WeightedController,
)
from mmteleop.control.limits import JointLimits, VelocityLimits
from mmteleop.model import N_INPUTS, EEKinematics, MobileManipulator
from mmteleop.quaternion import orientation_error, quat_from_matrix
from mmteleop.sim.scenario import SCENARIOS, Scenario, run_scenario
from mmteleop.sim.simulation import Simulation, home_configuration
from mmteleop.state import StepState
from mmteleop.weighting import activations

ATOL = 1e-12
"""|eta| is O(1); the kernel and the reference differ by ~2e-14 at worst."""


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


def random_configuration(rng: np.random.Generator, mm: MobileManipulator, i: int) -> np.ndarray:
    q = home_configuration()
    q[:3] = rng.uniform(-3, 3, 3)
    if i % 3 == 0:
        q[3:] = rng.uniform(mm.arm_lower, mm.arm_upper)
    elif i % 3 == 1:
        q[3:] = rng.normal(scale=0.02, size=8)  # near the stretched, singular arm
    return q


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
def test_solve_matches_solve_reference(mm: MobileManipulator, name: str) -> None:
    """Random configurations (incl. near-singular arms), errors, activations, z*."""
    ctrl = WeightedController(Gains(kp=1.5, ko=2.0), SETTINGS[name], mm)
    rng = np.random.default_rng(1)
    worst = 0.0
    for i in range(300):
        kin = mm.kinematics(random_configuration(rng, mm, i))
        e_p = rng.normal(size=3) * rng.choice([1e-4, 0.3, 3.0])
        e_v = rng.normal(size=3) * 0.3
        s = random_activations(rng)
        z = rng.normal(size=N_INPUTS) if i % 2 else None
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the undamped reference may warn
            expected = ctrl.solve_reference(kin, e_p, e_v, s, z)
            got = ctrl.solve(kin, e_p, e_v, s, z)
        scale = max(1.0, float(np.abs(expected).max()))
        worst = max(worst, float(np.abs(got - expected).max()) / scale)
        if name.startswith("undamped"):  # not the kernel's: the reference itself
            assert got.tobytes() == expected.tobytes()
    assert worst <= ATOL, worst


def test_frozen_inputs_stay_exactly_frozen(mm: MobileManipulator) -> None:
    """s_i = 0 is an infinite weight (eqs. 15-16): that input gets exactly 0."""
    ctrl = WeightedController(model=mm)
    rng = np.random.default_rng(2)
    for i in range(200):
        kin = mm.kinematics(random_configuration(rng, mm, i))
        s = random_activations(rng)
        eta = ctrl.solve(kin, rng.normal(size=3), rng.normal(size=3), s,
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
        primary_only = ctrl.solve(kin, e_p, np.zeros(3), s)
        full = ctrl.solve(kin, e_p, rng.normal(size=3), s, rng.normal(size=N_INPUTS))
        np.testing.assert_allclose(kin.J_p @ full, 2.0 * e_p, atol=1e-8)
        np.testing.assert_allclose(kin.J_p @ (full - primary_only), 0.0, atol=1e-8)


def packed(ctrl: WeightedController, eps: float) -> np.ndarray:
    return ctrl.packed_config(eps, True)


def call_kernel(ctrl: WeightedController, kin: EEKinematics, target: np.ndarray,
                quat: np.ndarray, q: np.ndarray, eps: float) -> np.ndarray:
    return kernel.kernels().control_step(kin.J_p, kin.J_o, kin.R_world_ee, kin.p_world_ee,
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
        np.testing.assert_allclose(out[kernel.OUT_Q_EE:kernel.OUT_Q_EE + 4], q_ee, atol=1e-15)
        np.testing.assert_allclose(out[kernel.OUT_E_V:kernel.OUT_E_V + 3], e_v, atol=1e-15)
        assert out[kernel.OUT_E_R] == pytest.approx(e_r, abs=1e-15)
        np.testing.assert_array_equal(out[kernel.OUT_E_P:kernel.OUT_E_P + 3],
                                      target - kin.p_world_ee)


def test_control_step_status_follows_the_python_checks(mm: MobileManipulator) -> None:
    """NEAR_SINGULAR iff the certificate fails, NEAR_LIMIT iff a joint is in its margin."""
    limits = JointLimits.from_model(mm)
    sing = SingularityDamping()
    ctrl = WeightedController(settings=ControllerSettings(joint_limits=limits,
                                                          singularity=sing), model=mm)
    rng = np.random.default_rng(5)
    seen = set()
    for i in range(600):
        q = random_configuration(rng, mm, i)
        if i % 4 == 3:  # close to a limit
            q[3:] = np.where(rng.random(8) < 0.3, mm.arm_upper - rng.uniform(0, 0.1, 8), q[3:])
        kin = mm.kinematics(q)
        target = kin.p_world_ee + rng.normal(size=3) * 0.3
        out = call_kernel(ctrl, kin, target, np.array([0.0, 1.0, 0.0, 0.0]), q, 0.6)
        status = int(out[kernel.OUT_STATUS])
        seen.add(status)
        regular = sing.damping(kin.J_p, 1e-3) == 1e-3 and np.linalg.svd(
            kin.J_p[:, 2:], compute_uv=False).min() > sing.sigma_0
        if not regular:
            assert status == kernel.STATUS_NEAR_SINGULAR
            continue
        assert status != kernel.STATUS_NEAR_SINGULAR
        eta = out[:10]
        clear = limits.clear_of_margins(q[3:], eta[2:])
        assert (status == kernel.STATUS_NEAR_LIMIT) == (not clear)
    assert seen == {kernel.STATUS_OK, kernel.STATUS_NEAR_SINGULAR, kernel.STATUS_NEAR_LIMIT}


def test_control_step_velocity_scale_is_velocity_limits_scale(mm: MobileManipulator) -> None:
    limits = VelocityLimits(v_x=0.2, omega=0.3, arm=(0.5,) * 8)
    ctrl = WeightedController(settings=ControllerSettings(velocity_limits=limits), model=mm)
    free = WeightedController(model=mm)
    rng = np.random.default_rng(6)
    scaled = 0
    for i in range(300):
        q = random_configuration(rng, mm, i)
        kin = mm.kinematics(q)
        target = kin.p_world_ee + rng.normal(size=3) * rng.choice([0.01, 1.0])
        quat = np.array([0.0, 1.0, 0.0, 0.0])
        out = ctrl.compute(kin, target, quat, 0.5, q=q)
        raw = free.compute(kin, target, quat, 0.5, q=q).eta
        assert out.velocity_scale == limits.scale(raw)
        np.testing.assert_array_equal(out.eta, raw * out.velocity_scale
                                      if out.velocity_scale < 1.0 else raw)
        assert np.all(np.abs(out.eta) <= limits.as_array() * (1 + 1e-15))
        scaled += out.velocity_scale < 1.0
    assert 30 < scaled < 270


def test_control_step_leaves_what_it_does_not_cover_to_the_reference(
    mm: MobileManipulator,
) -> None:
    """Damping 0, NaN, wrong lengths: STATUS_FALLBACK, never a read out of bounds."""
    ctrl = WeightedController(model=mm)
    q = home_configuration()
    kin = mm.kinematics(q)
    target = kin.p_world_ee + 0.1
    quat = np.array([0.0, 1.0, 0.0, 0.0])
    ks = kernel.kernels()
    cfg = packed(ctrl, 0.5)

    def status(**kw: np.ndarray) -> int:
        args = {"J_p": kin.J_p, "J_o": kin.J_o, "R": kin.R_world_ee, "p": kin.p_world_ee,
                "target": target, "quat": quat, "q": q, "cfg": cfg, **kw}
        return int(ks.control_step(*args.values())[kernel.OUT_STATUS])

    assert status() == kernel.STATUS_OK
    nan_target = target.copy()
    nan_target[1] = math.nan
    assert status(target=nan_target) == kernel.STATUS_FALLBACK
    J_nan = kin.J_p.copy()
    J_nan[2, 4] = math.nan
    assert status(J_p=J_nan) == kernel.STATUS_FALLBACK
    assert status(J_p=kin.J_p[:, :5]) == kernel.STATUS_FALLBACK
    assert status(target=target[:2]) == kernel.STATUS_FALLBACK
    assert status(quat=quat[:3]) == kernel.STATUS_FALLBACK
    assert status(q=q[:8]) == kernel.STATUS_FALLBACK
    assert status(cfg=cfg[:10]) == kernel.STATUS_FALLBACK
    undamped = WeightedController(settings=SETTINGS["undamped null"], model=mm)
    assert status(cfg=packed(undamped, 0.5)) == kernel.STATUS_FALLBACK
    with pytest.raises(TypeError):
        ks.control_step(kin.J_p.astype(np.float32), kin.J_o, kin.R_world_ee, kin.p_world_ee,
                        target, quat, q, cfg)
    # compute() takes the reference for what the kernel leaves, with its very result
    reference = WeightedController(model=mm, use_kernel=False)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        a = ctrl.compute(kin, nan_target, quat, 0.5)
        b = reference.compute(kin, nan_target, quat, 0.5)
    assert a.eta.tobytes() == b.eta.tobytes()
    # a hand-made EEKinematics with another dtype, lists and integer arrays: still right
    hand_made = EEKinematics(kin.p_world_ee.astype(np.float32), kin.R_world_ee, kin.J_p, kin.J_o)
    a = ctrl.compute(hand_made, target, quat, 0.5)
    b = reference.compute(hand_made, target, quat, 0.5)
    np.testing.assert_allclose(a.eta, b.eta, rtol=0, atol=ATOL)
    for tgt in ([1, 2, 3], np.array([1, 2, 3])):
        a = ctrl.compute(kin, tgt, quat, 0.5)  # type: ignore[arg-type]
        b = reference.compute(kin, tgt, quat, 0.5)  # type: ignore[arg-type]
        np.testing.assert_allclose(a.eta, b.eta, rtol=0, atol=ATOL)
    with pytest.raises(ValueError):  # as numpy's broadcasting in the reference
        ctrl.compute(kin, target[:2], quat, 0.5)


def test_compute_with_every_option_matches_the_reference(mm: MobileManipulator) -> None:
    """Joint-limit fading, singularity damping, velocity limits, z*: kernel vs numpy."""
    settings = ControllerSettings(
        joint_limits=JointLimits.from_model(mm), singularity=SingularityDamping(),
        velocity_limits=VelocityLimits(v_x=0.2, omega=0.2, arm=(0.3,) * 8),
        tertiary=TertiaryObjective(k_centre=0.5, k_manip=0.2),
    )
    rng = np.random.default_rng(10)
    lo, hi = mm.arm_lower, mm.arm_upper
    for tertiary in (True, False):
        s = settings if tertiary else replace(settings, tertiary=TertiaryObjective())
        fast = WeightedController(settings=s, model=mm)
        ref = WeightedController(settings=s, model=mm, use_kernel=False)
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
            for name in a._fields:
                x, y = getattr(a, name), getattr(b, name)
                if x is None:
                    assert y is None
                    continue
                np.testing.assert_allclose(x, y, rtol=0, atol=ATOL, err_msg=name)


def short(scenario: Scenario, seconds: float) -> Scenario:
    """The first ``seconds`` of a scenario, plus each later segment's first ``seconds``."""
    segments = tuple(replace(seg, t_start=i * seconds) for i, seg in enumerate(scenario.segments))
    return replace(scenario, segments=segments, duration=seconds * len(segments))


@pytest.mark.parametrize("name", ["paper", "auto-reach", "limits"])
def test_scenarios_run_as_with_the_reference_controller(name: str) -> None:
    """The whole closed loop (fading, velocity limits, eps policy), kernel vs numpy.

    The loop amplifies rounding (one ulp of eta per step moves the limits scenario's
    dq by ~1e-11 at a joint-limit fade-in), so whole runs agree to 1e-9, not 1e-12.
    """
    scenario = short(SCENARIOS[name](), 0.4)
    fast = run_scenario(scenario, dt=0.001, sim=Simulation())
    sim = Simulation()
    sim.controller = WeightedController(sim.controller.gains, sim.controller.settings,
                                        sim.model, use_kernel=False)
    ref = run_scenario(scenario, dt=0.001, sim=sim)
    assert len(fast) == len(ref)
    for a, b in zip(fast, ref, strict=True):
        for f in dataclasses.fields(StepState):
            x, y = getattr(a, f.name), getattr(b, f.name)
            if isinstance(x, str):
                assert x == y
            else:
                np.testing.assert_allclose(x, y, rtol=0, atol=1e-9, err_msg=f"{f.name} {a.t}")


def test_packed_config_is_cached_and_follows_changes(mm: MobileManipulator) -> None:
    ctrl = WeightedController(model=mm)
    cfg = ctrl.packed_config(0.3)
    assert ctrl.packed_config(0.3) is cfg and not cfg.flags.writeable
    np.testing.assert_array_equal(cfg[kernel.CFG_S:kernel.CFG_S + 10], activations(0.3))
    assert ctrl.packed_config(0.4) is not cfg
    ctrl.gains = Gains(kp=3.0)
    assert ctrl.packed_config(0.4)[kernel.CFG_KP] == 3.0
    assert ctrl.packed_config(0.4, with_q=False)[kernel.CFG_MARGIN] < 0.0


def test_advance_is_the_numpy_clip_and_integrate_bit_for_bit(mm: MobileManipulator) -> None:
    """The simulation's clip + integration kernel against JointLimits and integrate."""
    sim = Simulation(model=mm)
    limits = sim.joint_limits
    lo, hi = limits.lower_array, limits.upper_array
    advance = kernel.kernels().advance
    packed_limits = sim._advance_limits()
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
        if not limits.step_within(q[3:], eta[2:], dt):
            clipped += 1
            expected_eta = np.concatenate([eta[:2], limits.clip_velocity(q[3:], eta[2:], dt)])
        got = advance(q, eta, v_y, dt, packed_limits)
        assert got[:11].tobytes() == mm.integrate(q, expected_eta, v_y, dt).tobytes()
        assert got[11:22].tobytes() == q.tobytes()
        assert got[22:].tobytes() == expected_eta[2:].tobytes()
    assert clipped > 1000
    assert np.all(np.isnan(advance(q[:5], eta, 0.0, 0.001, packed_limits)))
