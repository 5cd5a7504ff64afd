"""The compiled fast path against the numpy reference solver (mmteleop.control.reference).

:class:`WeightedController` runs eq. 17 in the compiled kernel
(mmteleop.control._kernel), which re-associates it (no 10x10 projector, Cholesky for
the 3x3 systems); :mod:`mmteleop.control.reference` is eq. 17 as written, in numpy. The
two agree to rounding, not bit for bit: the tolerances below are ~50x the worst
difference seen over thousands of random cases. What the kernel does not cover, the
controller leaves to the reference, with its very result.
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from dataclasses import replace

import numpy as np
import pytest

from mmteleop.control._compile import kernels
from mmteleop.control.controller import (
    ControllerSettings,
    Gains,
    SingularityDamping,
    TertiaryObjective,
    WeightedController,
)
from mmteleop.control.limits import JointLimits, VelocityLimits
from mmteleop.control.reference import ReferenceController, solve_reference
from mmteleop.model import N_INPUTS, EEKinematics, MobileManipulator
from mmteleop.sim.scenario import SCENARIOS, Scenario, run_scenario
from mmteleop.sim.simulation import Simulation, home_configuration
from mmteleop.state import StepState
from mmteleop.weighting import activations

ATOL = 1e-12
"""|eta| is O(1); the kernel and the reference differ by ~2e-14 at worst."""
ATOL_SATURATED = 1e-10
"""Where velocity saturation acted (its solve conditions eq. 17's rounding up to ~1e-12)."""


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
        q[3:] = rng.uniform(mm.joint_lower, mm.joint_upper)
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


def damping_null(settings: ControllerSettings, J_p: np.ndarray) -> float:
    """``lambda_N`` of ``settings`` at ``J_p`` (raised near singularities if configured)."""
    if settings.singularity is None:
        return settings.damping_null
    return settings.singularity.damping(J_p, settings.damping_null)


@pytest.mark.parametrize("name", list(SETTINGS))
def test_kernel_solve_matches_solve_reference(mm: MobileManipulator, name: str) -> None:
    """Random configurations (incl. near-singular arms), errors, activations, z*."""
    gains, settings = Gains(kp=1.5, ko=2.0), SETTINGS[name]
    solve = kernels().solve
    rng = np.random.default_rng(1)
    worst = 0.0
    for i in range(300):
        kin = mm.kinematics(random_configuration(rng, mm, i))
        e_p = rng.normal(size=3) * rng.choice([1e-4, 0.3, 3.0])
        e_v = rng.normal(size=3) * 0.3
        s = random_activations(rng)
        z = rng.normal(size=N_INPUTS) if i % 2 else None
        lam_n = damping_null(settings, kin.J_p)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the undamped reference may warn
            expected = solve_reference(
                kin.J_p, kin.R_world_ee.T @ kin.J_o, gains.kp * e_p, gains.ko * e_v, s,
                settings.damping_p, settings.damping_o, lam_n, z,
            )
        prm = np.array((settings.damping_p, settings.damping_o, lam_n,
                        0.0 if z is None else 1.0))
        got = solve(kin.J_p, kin.J_o, kin.R_world_ee, gains.kp * e_p, gains.ko * e_v, s,
                    np.zeros(N_INPUTS) if z is None else z, prm)
        if name.startswith("undamped"):  # not the kernel's: the reference's
            assert got[10] == 0.0
            continue
        assert got[10] == 1.0
        scale = max(1.0, float(np.abs(expected).max()))
        worst = max(worst, float(np.abs(got[:10] - expected).max()) / scale)
    assert worst <= ATOL, worst


def test_compute_leaves_what_the_kernel_does_not_cover_to_the_reference(
    mm: MobileManipulator,
) -> None:
    """NaN, undamped, other dtypes, lists: the reference's result (bit for bit where the
    kernel is not involved at all)."""
    ctrl = WeightedController(model=mm)
    q = home_configuration()
    kin = mm.kinematics(q)
    target = kin.p_world_ee + 0.1
    quat = np.array([0.0, 1.0, 0.0, 0.0])
    nan_target = target.copy()
    nan_target[1] = math.nan
    # compute() takes the reference for what the kernel leaves, with its very result
    reference = ReferenceController(model=mm)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        a = ctrl.compute(None, nan_target, quat, 0.5, kin=kin)
        b = reference.compute(None, nan_target, quat, 0.5, kin=kin)
    assert a.eta.tobytes() == b.eta.tobytes()
    # a hand-made EEKinematics with another dtype, lists and integer arrays: still right
    hand_made = EEKinematics(kin.p_world_ee.astype(np.float32), kin.R_world_ee, kin.J_p, kin.J_o)
    a = ctrl.compute(None, target, quat, 0.5, kin=hand_made)
    b = reference.compute(None, target, quat, 0.5, kin=hand_made)
    np.testing.assert_allclose(a.eta, b.eta, rtol=0, atol=ATOL)
    for tgt in ([1, 2, 3], np.array([1, 2, 3])):
        a = ctrl.compute(None, tgt, quat, 0.5, kin=kin)  # type: ignore[arg-type]
        b = reference.compute(None, tgt, quat, 0.5, kin=kin)  # type: ignore[arg-type]
        np.testing.assert_allclose(a.eta, b.eta, rtol=0, atol=ATOL)
    with pytest.raises(ValueError):  # as numpy's broadcasting in the reference
        ctrl.compute(None, target[:2], quat, 0.5, kin=kin)
    undamped = SETTINGS["undamped"]
    for q_arg, kin_arg in ((q, kin), (q, None), (None, kin)):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            a = WeightedController(settings=undamped, model=mm).compute(
                q_arg, target, quat, 0.5, kin=kin_arg)
            b = ReferenceController(settings=undamped, model=mm).compute(
                q_arg, target, quat, 0.5, kin=kin_arg)
        for name in a._fields:
            if getattr(a, name) is not None:
                assert np.asarray(getattr(a, name)).tobytes() == np.asarray(
                    getattr(b, name)).tobytes(), name


def test_compute_needs_q_or_kin(mm: MobileManipulator) -> None:
    kin = mm.kinematics(home_configuration())
    quat = np.array([0.0, 1.0, 0.0, 0.0])
    for ctrl in (WeightedController(model=mm), ReferenceController(model=mm)):
        with pytest.raises(ValueError):
            ctrl.compute(None, kin.p_world_ee, quat, 0.5)
    for ctrl in (WeightedController(), ReferenceController()):  # no model
        with pytest.raises(ValueError):
            ctrl.compute(home_configuration(), kin.p_world_ee, quat, 0.5)
        assert ctrl.compute(None, kin.p_world_ee, quat, 0.5, kin=kin).eta.shape == (10,)


def test_compute_with_every_option_matches_the_reference(mm: MobileManipulator) -> None:
    """Joint-limit fading, singularity damping, velocity limits, z*: kernel vs numpy."""
    settings = ControllerSettings(
        joint_limits=JointLimits.from_model(mm), singularity=SingularityDamping(),
        velocity_limits=VelocityLimits(v_x=0.2, omega=0.2, arm=(0.3,) * 8),
        tertiary=TertiaryObjective(k_centre=0.5, k_manip=0.2),
    )
    rng = np.random.default_rng(10)
    lo, hi = mm.joint_lower, mm.joint_upper
    for tertiary in (True, False):
        s = settings if tertiary else replace(settings, tertiary=TertiaryObjective())
        fast = WeightedController(settings=s, model=mm)
        ref = ReferenceController(settings=s, model=mm)
        for _ in range(150):
            q = home_configuration()
            q[3:] = np.where(rng.random(8) < 0.5, lo + rng.uniform(0, 0.25, 8),
                             hi - rng.uniform(0, 0.25, 8))
            kin = mm.kinematics(q)
            target = kin.p_world_ee + rng.normal(size=3)
            quat = rng.normal(size=4)
            quat /= np.linalg.norm(quat)
            eps = float(rng.uniform())
            a = fast.compute(q, target, quat, eps, kin=kin)
            b = ref.compute(q, target, quat, eps, kin=kin)
            c = fast.compute(q, target, quat, eps)  # kinematics by the kernel
            for name in a._fields:
                x, y = getattr(a, name), getattr(b, name)
                if x is None:
                    assert y is None
                    continue
                # saturation's bounded least squares amplifies eq. 17's rounding: the
                # two agree to ~1e-12 there (tests/test_saturation.py holds its math)
                atol = ATOL_SATURATED if a.velocity_scale < 1.0 else ATOL
                np.testing.assert_allclose(x, y, rtol=0, atol=atol, err_msg=name)
                np.testing.assert_allclose(getattr(c, name), y, rtol=0, atol=atol, err_msg=name)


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
    sim.controller = ReferenceController(sim.controller.gains, sim.controller.settings,
                                         sim.model)
    ref = run_scenario(scenario, dt=0.001, sim=sim)
    assert len(fast) == len(ref)
    for a, b in zip(fast, ref, strict=True):
        for f in dataclasses.fields(StepState):
            x, y = getattr(a, f.name), getattr(b, f.name)
            if isinstance(x, str):
                assert x == y
            else:
                np.testing.assert_allclose(x, y, rtol=0, atol=1e-9, err_msg=f"{f.name} {a.t}")


def same_bits(a: object, b: object) -> bool:
    """The same float64 values, bit for bit (shape, signs of zeros and NaNs included)."""
    x = np.asarray(a, dtype=float)
    y = np.asarray(b, dtype=float)
    return x.shape == y.shape and x.tobytes() == y.tobytes()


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
