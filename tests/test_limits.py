"""Joint position limits, velocity limits, singularities and slip (issue 4)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mmteleop.control.controller import (
    ControllerSettings,
    SingularityDamping,
    TertiaryObjective,
    WeightedController,
)
from mmteleop.control.limits import JointLimits, VelocityLimits, smoothstep
from mmteleop.model import N_INPUTS, MobileManipulator
from mmteleop.quaternion import quat_from_matrix
from mmteleop.robot.urdf import ARM_POSITION_LIMITS, ARM_POSITION_LIMITS_DEG
from mmteleop.sim.scenario import (
    PAPER_ORIENTATION,
    SCENARIOS,
    limits_scenario,
    paper_scenario,
    run_scenario,
)
from mmteleop.sim.simulation import (
    Command,
    Simulation,
    SlipModel,
    SlipParams,
    home_configuration,
)
from mmteleop.state import StepState, state_json_schema

DT = 0.001
LIMITS = JointLimits()
VEL = VelocityLimits()


@pytest.fixture(scope="module")
def mm() -> MobileManipulator:
    return MobileManipulator()


def arrays(states: list[StepState]) -> dict[str, np.ndarray]:
    return {
        "t": np.array([s.t for s in states]),
        "q": np.array([s.q for s in states]),
        "eta": np.array([[s.v_x, s.omega, *s.dq] for s in states]),
        "e_p": np.array([s.e_p for s in states]),
        "e_o": np.array([s.e_o for s in states]),
        "scale": np.array([s.velocity_scale for s in states]),
    }


def inside(q: np.ndarray) -> np.ndarray:
    """Distance of each joint to its nearest limit [rad] (negative: violated)."""
    return np.minimum(q - LIMITS.lower_array, LIMITS.upper_array - q)


# --- the limits themselves --------------------------------------------------------------


def test_limits_are_the_urdf_ones_and_realistic(mm: MobileManipulator) -> None:
    np.testing.assert_allclose(mm.joint_lower, [lo for lo, _ in ARM_POSITION_LIMITS])
    np.testing.assert_allclose(mm.joint_upper, [hi for _, hi in ARM_POSITION_LIMITS])
    from_urdf = JointLimits.from_model(mm)
    np.testing.assert_allclose(from_urdf.lower, LIMITS.lower, atol=1e-10)
    np.testing.assert_allclose(from_urdf.upper, LIMITS.upper, atol=1e-10)
    assert ARM_POSITION_LIMITS_DEG[0] == (-170.0, 170.0)
    for lo, hi in ARM_POSITION_LIMITS_DEG:
        assert lo == -hi and 120.0 <= hi <= 270.0
    assert inside(home_configuration()[3:]).min() > 1.0


@pytest.fixture(scope="module")
def paper_default() -> list[StepState]:
    return run_scenario(paper_scenario(), dt=DT)


def test_paper_scenario_stays_well_inside_the_limits_and_is_unchanged(
        paper_default: list[StepState]) -> None:
    run = arrays(paper_default)
    clearance = inside(run["q"]).min()
    print(f"paper scenario: closest approach to a joint limit {clearance:.3f} rad")
    assert clearance > 0.4 > LIMITS.margin
    # the limit machinery (on by default in Simulation) never acted: same run as with the
    # plain eq. 17 controller
    plain = arrays(run_scenario(paper_scenario(), dt=DT,
                                sim=Simulation(controller=WeightedController())))
    for key in ("q", "eta", "e_p", "e_o"):
        np.testing.assert_array_equal(run[key], plain[key])
    assert np.all(run["scale"] == 1.0)
    assert {s.eps_source for s in paper_default} == {"scripted"}


def test_factors_and_clip() -> None:
    q = LIMITS.middle.copy()
    dq = np.ones(8)
    np.testing.assert_array_equal(LIMITS.factors(q, dq), 1.0)
    up = LIMITS.upper_array
    for d, expected in ((0.0, 0.0), (LIMITS.margin / 2, 0.5), (LIMITS.margin, 1.0), (-0.1, 0.0)):
        g = LIMITS.factors(up - d, dq)
        np.testing.assert_allclose(g, expected, atol=1e-12)
        np.testing.assert_array_equal(LIMITS.factors(up - d, -dq), 1.0)  # moving away
    np.testing.assert_array_equal(LIMITS.factors(up, np.zeros(8)), 1.0)
    xs = np.linspace(0, 1, 101)
    assert np.all(np.diff(smoothstep(xs)) >= 0) and smoothstep(0.5) == 0.5
    # the clip stops at the limit, never pushes, lets a joint come back
    out = LIMITS.clip_velocity(up - 1e-4, dq, 0.01)
    np.testing.assert_allclose(out, 1e-2)
    np.testing.assert_array_equal(LIMITS.clip_velocity(up + 0.1, dq, 0.01), 0.0)
    np.testing.assert_array_equal(LIMITS.clip_velocity(up + 0.1, -dq, 0.01), -dq)
    with pytest.raises(ValueError):
        JointLimits(margin=0.0)
    with pytest.raises(ValueError):
        JointLimits(lower=LIMITS.upper, upper=LIMITS.lower)


@pytest.mark.parametrize("target", [
    (-0.45, 0.10, 0.60),   # behind: the yaw joint turns the short way into its limit
    (0.05, -0.35, 0.10),   # down at the foot of the column
    (0.10, 0.20, 1.60),    # straight up, out of reach
    (-0.30, -0.40, 0.90),  # behind on the right, high
])
def test_targets_beyond_the_limits_never_violate_them(target: tuple[float, float, float]) -> None:
    sim = Simulation()
    cmd = Command(p_world_target=np.array(target), q_world_target=np.array(PAPER_ORIENTATION),
                  eps=1.0)
    q = np.array([sim.step(0.002, cmd).q for _ in range(3000)])
    closest = inside(q).min(axis=0)
    assert closest.min() >= 0.0, closest
    assert np.all(np.isfinite(q))


def test_the_clip_is_the_last_resort_even_without_fading() -> None:
    """A controller that ignores the limits: the simulation's clip still holds them."""
    sim = Simulation(controller=WeightedController())
    cmd = Command(p_world_target=np.array([-0.45, 0.10, 0.60]),
                  q_world_target=np.array(PAPER_ORIENTATION), eps=1.0)
    q = np.array([sim.step(0.002, cmd).q for _ in range(3000)])
    assert inside(q).min() >= -1e-12
    assert inside(q).min() < 1e-6  # it did hit a limit


def test_limits_scenario() -> None:
    assert SCENARIOS["limits"] is limits_scenario
    run = arrays(run_scenario(limits_scenario(), dt=DT))
    closest = inside(run["q"]).min(axis=0)
    print(f"limits scenario: closest approach per joint {np.round(closest, 4)}")
    assert closest.min() >= 0.0
    assert np.sum(closest < LIMITS.margin) >= 4  # the limits really were in play
    assert np.all(np.abs(run["eta"]) <= VEL.as_array() * (1 + 1e-12))
    # it works its way off the limits and reaches the last (home) target
    assert np.linalg.norm(run["e_p"][-1]) < 5e-3


# --- velocity limits ----------------------------------------------------------------------


def test_velocity_saturation_keeps_the_direction_and_beats_uniform_scaling(
    mm: MobileManipulator,
) -> None:
    """A far target: held inputs at their limits, the end effector's direction kept, and
    never slower than scaling every input by one factor (docs/beyond-the-paper.md, 4)."""
    kin = mm.kinematics(home_configuration())
    quat = quat_from_matrix(kin.R_world_ee)
    target = kin.p_world_ee + np.array([2.0, -1.0, 0.3])
    free = WeightedController().compute(None, target, quat, 0.5, kin=kin)
    limited = WeightedController(settings=ControllerSettings(velocity_limits=VEL)).compute(
        None, target, quat, 0.5, kin=kin)
    assert 0.0 < limited.velocity_scale < 1.0
    assert np.all(np.abs(limited.eta) <= VEL.as_array())
    assert np.max(np.abs(limited.eta) / VEL.as_array()) == pytest.approx(1.0)
    v_free, v_lim = kin.J_p @ free.eta, kin.J_p @ limited.eta
    cos = v_free @ v_lim / np.linalg.norm(v_free) / np.linalg.norm(v_lim)
    assert cos > 0.999
    uniform = VEL.scale(free.eta) * free.eta
    assert np.linalg.norm(v_lim) > 1.2 * np.linalg.norm(kin.J_p @ uniform)
    assert VEL.scale(np.full(10, np.nan)) == 0.0
    with pytest.raises(ValueError):
        VelocityLimits(v_x=0.0)


def test_paper_claims_hold_with_velocity_limits() -> None:
    """Velocity limits are opt-in; switched on, the paper scenario still does what it should."""
    sim = Simulation()
    sim.set_velocity_limits(VEL)
    run = arrays(run_scenario(paper_scenario(), dt=DT, sim=sim))
    t, e_p, e_o, eta = run["t"], run["e_p"], run["e_o"], run["eta"]
    limited = t[run["scale"] < 1.0]
    print(f"paper with velocity limits: scaled on {limited.size} steps, "
          f"t in [{limited.min():.3f}, {limited.max():.3f}] s, min scale {run['scale'].min():.3f}")
    assert np.all(np.abs(eta) <= VEL.as_array() * (1 + 1e-12))

    def at(time: float) -> int:
        return int(round(time / DT))

    w = slice(0, at(5))
    assert np.all(np.abs(e_p[at(5) - 1, :2]) < 0.1 * np.abs(e_p[0, :2]))
    assert np.all(np.abs(e_p[w, 2] - e_p[0, 2]) <= 0.15 * abs(e_p[0, 2]))
    dq_max = np.abs(eta[:, 2:]).max()
    plat_max = np.abs(eta[:, :2]).max(axis=0)
    assert np.abs(eta[w, 2:]).max() < 0.05 * dq_max
    assert np.all(np.abs(eta[at(5.3):at(10), :2]).max(axis=0) < 0.05 * plat_max)
    assert np.linalg.norm(e_p[at(10) - 1]) < 5e-3
    assert np.linalg.norm(e_o[at(10) - 1]) < 0.05
    assert np.abs(eta[at(10):at(12.3), 2:]).max() < 0.05 * dq_max
    assert eta[at(12.3):at(15), 0].min() < 0.0
    for time in (20, 30):
        assert np.linalg.norm(e_p[at(time) - 1]) < 5e-3
    assert np.linalg.norm(e_o[-1]) < 0.01
    # and the limits are restored after the run
    assert sim.controller.settings.velocity_limits == VEL


# --- singularities ------------------------------------------------------------------------


def singular_run(target: tuple[float, float, float], eps: float,
                 limits: VelocityLimits | None, singularity: SingularityDamping | None,
                 ) -> tuple[dict[str, np.ndarray], float]:
    sim = Simulation()
    sim.controller.settings = replace(sim.controller.settings, velocity_limits=limits,
                                      singularity=singularity)
    _, quat = sim.ee_pose()
    cmd = Command(p_world_target=np.array(target), q_world_target=quat, eps=eps)
    run = arrays([sim.step(DT, cmd) for _ in range(6000)])
    J_a = sim.model.kinematics(sim.q).J_p[:, 2:]
    return run, float(np.linalg.svd(J_a, compute_uv=False).min())


@pytest.mark.parametrize("target, eps", [
    ((0.3, 0.0, 5.0), 1.0),   # far above the robot: unreachable, the arm stretches up
    ((0.3, 0.0, 5.0), 0.5),
    ((3.0, 0.0, 0.6), 1.0),   # 3 m ahead with the platform frozen: full stretch
])
def test_singular_configurations_stay_bounded(target: tuple[float, float, float],
                                              eps: float) -> None:
    """Stretched at a singularity, eta is finite, within the limits and does not chatter."""
    report = []
    for limits in (None, VEL):
        run, sigma = singular_run(target, eps, limits, SingularityDamping())
        eta = run["eta"]
        assert np.all(np.isfinite(eta)) and np.all(np.isfinite(run["q"]))
        # really near a singular configuration (home: 0.12); the damping stops the
        # arm a little short of the singularity itself
        assert sigma < SingularityDamping().sigma_0
        if limits is not None:
            assert np.all(np.abs(eta) <= VEL.as_array() * (1 + 1e-12))
        # last 3 s, stretched: smooth (chattering would flip eta by 2 |eta| every step)
        settled = np.abs(np.diff(eta[3000:], axis=0)).max()
        assert settled < 1e-2
        report.append(f"max |eta| {np.abs(eta).max():.2f} (t = {eta.argmax() // 10 * DT:.3f} s),"
                      f" last 3 s: max |eta| {np.abs(eta[3000:]).max():.4f},"
                      f" max step change {settled:.1e}")
    print(f"singular {target} eps={eps}, sigma_min={sigma:.4f}: free {report[0]}; "
          f"limited {report[1]}")


def test_without_singularity_damping_the_stretched_arm_chatters() -> None:
    """Why SingularityDamping is on in Simulation: the nearly exact projector chatters."""
    run, _ = singular_run((0.3, 0.0, 5.0), 1.0, VEL, None)
    tail = run["eta"][-100:]
    flips = np.sum(np.diff(np.sign(tail), axis=0) != 0)
    print(f"no singularity damping: last 3 s max |eta| {np.abs(run['eta'][3000:]).max():.3f},"
          f" sign flips in the last 100 steps {flips}")
    assert np.abs(run["eta"][3000:]).max() > 1.0 and flips > 100


# --- property test ------------------------------------------------------------------------

ARM_Q = st.tuples(*(st.floats(lo, hi) for lo, hi in ARM_POSITION_LIMITS))
COORD = st.floats(-3.0, 3.0)


@settings(max_examples=150, deadline=None)
@given(
    base=st.tuples(COORD, COORD, st.floats(-np.pi, np.pi)),
    arm=ARM_Q,
    target=st.tuples(COORD, COORD, st.floats(-1.0, 3.0)),
    quat=st.tuples(*(st.floats(-1.0, 1.0) for _ in range(4))).filter(
        lambda v: float(np.linalg.norm(v)) > 0.1),
    eps=st.floats(0.0, 1.0),
    tertiary=st.booleans(),
)
def test_eta_is_finite_and_within_the_velocity_limits(
        mm: MobileManipulator, base: tuple[float, float, float], arm: tuple[float, ...],
        target: tuple[float, float, float], quat: tuple[float, ...], eps: float,
        tertiary: bool) -> None:
    q = np.array([*base, *arm])
    kin = mm.kinematics(q)
    objective = TertiaryObjective(k_centre=1.0, k_manip=5.0) if tertiary else TertiaryObjective()
    ctrl = WeightedController(
        settings=ControllerSettings(joint_limits=LIMITS, velocity_limits=VEL,
                                    tertiary=objective, singularity=SingularityDamping()),
        model=mm)
    quat_a = np.array(quat) / np.linalg.norm(quat)
    out = ctrl.compute(q, np.array(target), quat_a, eps, kin=kin)
    assert np.all(np.isfinite(out.eta))
    assert np.all(np.abs(out.eta) <= VEL.as_array() * (1 + 1e-12))
    assert 0.0 < out.velocity_scale <= 1.0
    # a joint at a limit never moves further out
    assert np.all(LIMITS.factors(q[3:], out.eta[2:])[out.eta[2:] != 0] > 0)


# --- slip ---------------------------------------------------------------------------------


def slip_run(params: SlipParams, eps: float) -> dict[str, np.ndarray]:
    sim = Simulation(slip=SlipModel(params))
    cmd = Command(p_world_target=np.array([1.45, 0.55, 0.60]),
                  q_world_target=np.array(PAPER_ORIENTATION), eps=eps)
    states = [sim.step(0.002, cmd) for _ in range(10000)]  # 20 s
    run = arrays(states)
    run["v_y"] = np.array([s.v_y for s in states])
    return run


def test_constant_slip_leaves_the_p_controller_error() -> None:
    """Constant v_y = 5 cm/s: the loop converges to the P-control error v_y / K_p."""
    run = slip_run(SlipParams(constant=0.05), eps=0.4)
    e = np.linalg.norm(run["e_p"], axis=1)
    steady = e[-2500:]  # last 5 s
    print(f"constant slip 0.05 m/s, eps 0.4: steady |e_p| = {1000 * steady.mean():.2f} mm "
          f"(v_y / K_p = {1000 * 0.05 / 1.5:.2f} mm), from {e[0]:.3f} m")
    assert np.all(run["v_y"] == 0.05)
    assert np.ptp(steady) < 1e-4  # converged
    assert steady.mean() == pytest.approx(0.05 / 1.5, rel=0.1)


def test_random_walk_slip_is_seeded_and_the_error_stays_small() -> None:
    params = SlipParams(sigma=0.05, tau=1.0, seed=3)
    run = slip_run(params, eps=0.4)
    again = slip_run(params, eps=0.4)
    np.testing.assert_array_equal(run["v_y"], again["v_y"])
    other = slip_run(replace(params, seed=4), eps=0.4)
    assert not np.array_equal(run["v_y"], other["v_y"])
    e = np.linalg.norm(run["e_p"], axis=1)
    steady = e[-2500:]
    print(f"random-walk slip (sigma 0.05, tau 1 s, max |v_y| {np.abs(run['v_y']).max():.3f}):"
          f" steady |e_p| mean {1000 * steady.mean():.2f} mm, max {1000 * steady.max():.2f} mm")
    assert steady.mean() < 0.015 and steady.max() < 0.04
    assert np.abs(run["v_y"]).max() <= params.v_max


def test_slip_model_validation_and_reset() -> None:
    model = SlipModel(SlipParams(sigma=0.1, seed=1))
    first = [model.sample(0.01) for _ in range(5)]
    model.reset()
    assert [model.sample(0.01) for _ in range(5)] == first
    with pytest.raises(ValueError):
        SlipParams(tau=0.0)


# --- the state message ----------------------------------------------------------------------


def test_state_carries_velocity_scale_and_eps_source() -> None:
    state = StepState(t=1.0, velocity_scale=0.25, eps_source="reach")
    data = state.to_json_dict()
    assert data["velocity_scale"] == 0.25 and data["eps_source"] == "reach"
    back = StepState.from_json_dict(data)
    assert back.velocity_scale == 0.25 and back.eps_source == "reach"
    old = {k: v for k, v in data.items() if k not in ("velocity_scale", "eps_source")}
    legacy = StepState.from_json_dict(old)
    assert legacy.velocity_scale == 1.0 and legacy.eps_source == "manual"
    schema = state_json_schema()
    assert schema["properties"]["eps_source"] == {"type": "string"}
    assert schema["properties"]["velocity_scale"] == {"type": "number"}
    assert set(data) == set(schema["properties"])
    with pytest.raises(ValueError):
        StepState.from_json_dict({**data, "eps_source": 3})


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
        if rng.random() < 0.5:  # the clip against numpy's form, bit for bit
            clipped = np.clip(dq, np.minimum(0.0, (lo - q) / dt), np.maximum(0.0, (hi - q) / dt))
            assert clipped.tobytes() == limits.clip_velocity(q, dq, dt).tobytes()


def test_velocity_limits_scale_unchanged() -> None:
    limits = VelocityLimits()
    rng = np.random.default_rng(9)
    for _ in range(500):
        eta = rng.normal(size=N_INPUTS) * rng.choice([0.1, 1.0, 10.0])
        ratio = np.abs(eta) / limits.as_array()
        worst = float(np.max(ratio))
        assert limits.scale(eta) == (1.0 if worst <= 1.0 else 1.0 / worst)
    assert limits.scale(np.full(N_INPUTS, np.nan)) == 0.0
