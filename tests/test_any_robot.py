"""Eq. 17 for every shipped robot and a generated one: the claims of issue 12.

* at eps = 0 every non-first section's inputs are exactly 0, at eps = 1 every
  non-last section's, over a run of random reachable targets;
* the position task converges at interior eps;
* undamped, the secondary task never disturbs the primary (to 1e-9);
* the compiled step agrees with the numpy reference (eq. 17 as written).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from _robots import HAS_ERD, SHIPPED, holonomic_arm_description, random_configuration

from mmteleop.control.controller import WeightedController
from mmteleop.control.limits import JointLimits, VelocityLimits
from mmteleop.control.reference import solve_reference
from mmteleop.control.settings import ControllerSettings, Gains
from mmteleop.model import RobotModel
from mmteleop.quaternion import quat_from_matrix
from mmteleop.robot.shipped import robot_description

UNDAMPED = ControllerSettings(damping_p=0.0, damping_o=0.0, damping_null=0.0)
DT = 0.01


def controller(model: RobotModel, gains: Gains | None = None,
               settings: ControllerSettings | None = None,
               velocity_limits: bool = True) -> WeightedController:
    """The weighted controller of ``model``, with its description's velocity limits."""
    settings = settings or ControllerSettings()
    if velocity_limits:
        settings = replace(settings, velocity_limits=VelocityLimits.from_model(model))
    return WeightedController(gains, settings, model)


@pytest.fixture(scope="module", params=[*SHIPPED, "generated"])
def model(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> RobotModel:
    if request.param == "generated":
        return RobotModel(holonomic_arm_description(tmp_path_factory.mktemp("gen")))
    return RobotModel(robot_description(request.param))


def _near_target(  # noqa: ANN202
    model: RobotModel, rng: np.random.Generator, spread: float = 0.25, base: bool = True
):
    """A reachable target: the pose at a configuration near home (base moved or not)."""
    q0 = model.home_configuration()
    lo = np.where(np.isfinite(model.joint_lower), model.joint_lower, -np.inf)
    hi = np.where(np.isfinite(model.joint_upper), model.joint_upper, np.inf)
    joints = model.joint_positions(q0) + rng.uniform(-spread, spread, lo.shape)
    q = model.with_joint_positions(q0, np.clip(joints, lo + 0.05, hi - 0.05))
    if model.n_base and base:
        x, y, phi = model.base_pose(q0)
        model.set_base_pose(q, x + rng.uniform(-0.3, 0.3), y + rng.uniform(-0.3, 0.3),
                            phi + rng.uniform(-0.3, 0.3))
    p, R = model.ee_pose(q)
    return p, quat_from_matrix(R)


def _run(model: RobotModel, ctrl: WeightedController, eps: float, p, quat, steps: int):  # noqa: ANN001, ANN202
    q = model.home_configuration()
    etas, out = [], None
    for _ in range(steps):
        out = ctrl.compute(q, p, quat, eps)
        etas.append(out.eta)
        q = model.integrate(q, out.eta, DT)
    return np.array(etas), out, q


def _slices(model: RobotModel) -> list[slice]:
    sizes = model.description.section_sizes
    edges = np.concatenate([[0], np.cumsum(sizes)])
    return [slice(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:])]


@pytest.mark.parametrize("eps", [0.0, 1.0])
def test_extremes_freeze_every_other_section_exactly(model: RobotModel, eps: float) -> None:
    ctrl = controller(model)
    rng = np.random.default_rng(11)
    parts = _slices(model)
    keep = parts[0] if eps == 0.0 else parts[-1]
    for _ in range(4):
        p, quat = _near_target(model, rng)
        etas, _, _ = _run(model, ctrl, eps, p, quat, 100)
        moving = np.zeros(model.n_inputs, dtype=bool)
        moving[keep] = True
        assert np.all(etas[:, ~moving] == 0.0)  # exactly, not approximately
        assert np.max(np.abs(etas[:, moving])) > 0.0  # and the kept section does work


def test_position_converges_at_interior_eps(model: RobotModel) -> None:
    """Without velocity limits (PR2's torso is limited to 13 mm/s by its URDF)."""
    ctrl = controller(model, Gains(kp=2.0, ko=1.0), velocity_limits=False)
    rng = np.random.default_rng(5)
    k = len(model.description.section_sizes)
    eps = 0.6 if k == 2 else 0.8  # k = 3: torso and arm share the work
    for _ in range(3):
        p, quat = _near_target(model, rng, spread=0.15, base=k == 2)
        etas, out, _ = _run(model, ctrl, eps, p, quat, 600)
        assert np.linalg.norm(out.e_p) < 2e-3, np.linalg.norm(out.e_p)
        # more than one section did work
        active = [np.max(np.abs(etas[:, sl])) > 1e-6 for sl in _slices(model)]
        assert sum(active) >= 2


def test_secondary_never_disturbs_the_primary_undamped(model: RobotModel) -> None:
    rng = np.random.default_rng(3)
    full = controller(model, Gains(kp=1.3, ko=2.0), UNDAMPED, velocity_limits=False)
    primary = controller(model, Gains(kp=1.3, ko=0.0), UNDAMPED, velocity_limits=False)
    checked = 0
    for eps in (0.3, 0.6, 0.7, 0.9):
        for _ in range(5):
            q = random_configuration(model, rng)
            p, quat = _near_target(model, rng)
            kin = model.kinematics(q)
            out = full.compute(q, p, quat, eps)
            # the claim needs a secondary task with room: >= 6 active inputs (3 for the
            # position, 3 for the orientation); with fewer, undamped eq. 16 is singular
            if np.count_nonzero(out.activation) < 6:
                continue
            checked += 1
            np.testing.assert_allclose(kin.J_p @ out.eta, 1.3 * out.e_p, atol=1e-9)
            eta_p = primary.compute(q, p, quat, eps).eta
            np.testing.assert_allclose(kin.J_p @ (out.eta - eta_p), 0.0, atol=1e-9)
    assert checked >= 10


def test_compiled_step_agrees_with_the_numpy_reference(model: RobotModel) -> None:
    ctrl = controller(model, velocity_limits=False)
    st = ctrl.settings
    rng = np.random.default_rng(9)
    for eps in (0.0, 0.35, 0.8, 1.0):
        q = random_configuration(model, rng)
        p, quat = _near_target(model, rng)
        out = ctrl.compute(q, p, quat, eps)
        kin = model.kinematics(q)
        ref = solve_reference(kin.J_p, kin.R_world_ee.T @ kin.J_o, ctrl.gains.kp * out.e_p,
                              ctrl.gains.ko * out.e_v, ctrl.activations(eps), st.damping_p,
                              st.damping_o, st.damping_null)
        np.testing.assert_allclose(out.eta, ref, rtol=1e-9, atol=1e-11)
        np.testing.assert_allclose(out.p_world_ee, kin.p_world_ee, atol=1e-14)


def test_velocity_limits_scale_every_input(model: RobotModel) -> None:
    ctrl = controller(model, Gains(kp=50.0, ko=50.0))
    p, quat = _near_target(model, np.random.default_rng(2), spread=0.5)
    out = ctrl.compute(model.home_configuration(), p + 1.0, quat, 0.7)
    assert out.velocity_scale < 1.0
    assert np.all(np.abs(out.eta) <= model.velocity_limits * (1 + 1e-12))


def test_velocity_limits_can_be_switched(model: RobotModel) -> None:
    ctrl = controller(model, Gains(kp=50.0, ko=50.0))
    p, quat = _near_target(model, np.random.default_rng(2), spread=0.5)
    q = model.home_configuration()
    limited = ctrl.compute(q, p + 1.0, quat, 0.7)
    ctrl.settings = replace(ctrl.settings, velocity_limits=None)
    free = ctrl.compute(q, p + 1.0, quat, 0.7)
    assert limited.velocity_scale < 1.0 and free.velocity_scale == 1.0
    assert np.all(np.abs(limited.eta) <= model.velocity_limits * (1 + 1e-12))
    assert np.any(np.abs(limited.eta) >= model.velocity_limits * (1 - 1e-9))  # held
    kin = model.kinematics(q)
    v_free, v_lim = kin.J_p @ free.eta, kin.J_p @ limited.eta
    assert v_free @ v_lim / np.linalg.norm(v_free) / np.linalg.norm(v_lim) > 0.99
    uniform = VelocityLimits.from_model(model).scale(free.eta)
    assert np.linalg.norm(v_lim) >= uniform * np.linalg.norm(v_free) * (1 - 1e-9)


def test_a_descriptions_activation_table_drives_the_controller(tmp_path) -> None:  # noqa: ANN001
    """``activation = [[eps, s], ...]`` of a section replaces the rule for that section."""
    from _robots import write_holonomic_arm

    toml = write_holonomic_arm(tmp_path)
    text = toml.read_text(encoding="utf-8").replace(
        'name = "arm"\n', 'name = "arm"\nactivation = [[0, 0.25], [1, 0.25]]\n')
    toml.write_text(text, encoding="utf-8")
    model = RobotModel(robot_description(str(toml)))
    ctrl = controller(model)
    s = ctrl.activations(0.0)
    assert np.all(s[:3] == 1.0) and np.all(s[3:] == 0.25)  # the arm moves even at eps = 0
    p, quat = _near_target(model, np.random.default_rng(4))
    etas, _, _ = _run(model, ctrl, 0.0, p, quat, 20)
    assert np.max(np.abs(etas[:, 3:])) > 0.0
    # The page draws the same activations, from the metadata alone (issue 23).
    from mmteleop.io.recorded_robot import published_robot

    drawn = published_robot(_sim(model).metadata())
    assert drawn.weighting is not None and drawn.section_names == ("platform", "arm")
    for eps in (0.0, 0.4, 1.0):
        np.testing.assert_array_equal(drawn.weighting.sections(eps),
                                      ctrl.weighting().sections(eps))


# ------------------------------------------------ every feature, on every robot (issue 22)


def _sim(model: RobotModel, **kw):  # noqa: ANN003, ANN202
    from mmteleop.sim.simulation import Simulation

    return Simulation(model, **kw)


@pytest.mark.parametrize("eps", [0.0, 1.0])
def test_extremes_stay_exact_with_every_feature_on(model: RobotModel, eps: float) -> None:
    """Velocity limits, joint-limit fading and singularity damping on (the served
    configuration): the other sections' inputs are still exactly 0 at eps = 0 and 1."""
    from mmteleop.sim.simulation import Command

    sim = _sim(model)
    sim.set_velocity_limits(True)
    parts = _slices(model)
    keep = parts[0] if eps == 0.0 else parts[-1]
    rng = np.random.default_rng(21)
    for _ in range(3):
        sim.reset()
        p, quat = _near_target(model, rng, spread=0.6)
        states = [sim.step(DT, Command(p, quat, eps)) for _ in range(150)]
        eta = np.array([[*_base_inputs(model, s), *s.dq] for s in states])
        moving = np.zeros(model.n_inputs, dtype=bool)
        moving[keep] = True
        assert np.all(eta[:, ~moving] == 0.0)
        assert np.max(np.abs(eta[:, moving])) > 0.0
        assert np.all(np.abs(eta) <= model.velocity_limits * (1 + 1e-12))


def _base_inputs(model: RobotModel, s) -> list[float]:  # noqa: ANN001
    """The base inputs of a state, in input order."""
    return [s.v_x, s.v_y, s.omega][:model.n_base] if model.n_base == 3 else (
        [s.v_x, s.omega] if model.n_base == 2 else [])


def test_joint_limit_fading_keeps_every_joint_inside(model: RobotModel) -> None:
    """A target that a joint could reach only beyond its upper limit (eps = 1): the
    joint comes into its margin, is slowed down by the fading, and no joint ever ends a
    step beyond a limit; the other joints do what they can."""
    from mmteleop.sim.simulation import Command

    home = model.home_configuration()
    lo, hi = model.joint_lower, model.joint_upper
    bounded = np.flatnonzero(np.isfinite(lo) & np.isfinite(hi) & (hi - lo > 1.0))
    j = int(bounded[-1])  # a joint of the last section, the one eps = 1 moves
    joints = model.joint_positions(home)
    joints[j] = hi[j] - 0.25  # just outside the 0.2 margin
    start = model.with_joint_positions(home, joints)
    joints[j] = hi[j] + 0.3
    p_goal, R_goal = model.ee_pose(model.with_joint_positions(home, joints))
    sim = _sim(model, q0=start)
    margin = sim.joint_limits.margin
    came_near = False
    for _ in range(1500):
        s = sim.step(DT, Command(p_goal, quat_from_matrix(R_goal), 1.0))
        assert np.all(s.q >= lo - 1e-9) and np.all(s.q <= hi + 1e-9)
        came_near |= bool(hi[j] - s.q[j] < margin)
    assert came_near  # the joint reached its margin: the fading was at work


def test_tertiary_objective_centres_the_joints_without_disturbing_the_task(
        model: RobotModel) -> None:
    """Joint centring (z* of eq. 14): the joints move towards the middle of their
    ranges in the null space; undamped, the position task is the same to 1e-9."""
    from mmteleop.control.settings import TertiaryObjective

    jl = JointLimits.from_model(model)
    plain = controller(model, Gains(kp=1.3, ko=1.0), UNDAMPED, velocity_limits=False)
    centred = controller(model, Gains(kp=1.3, ko=1.0),
                         replace(UNDAMPED, tertiary=TertiaryObjective(k_centre=1.0),
                                 joint_limits=None), velocity_limits=False)
    rng = np.random.default_rng(8)
    checked = 0
    for _ in range(10):
        q = random_configuration(model, rng)
        p, quat = _near_target(model, rng)
        a, b = plain.compute(q, p, quat, 0.7), centred.compute(q, p, quat, 0.7)
        if np.count_nonzero(a.activation) < 7:  # room for a tertiary task
            continue
        checked += 1
        kin = model.kinematics(q)
        np.testing.assert_allclose(kin.J_p @ b.eta, kin.J_p @ a.eta, atol=1e-9)
        z = centred.tertiary_gradient(q)
        joints = model.joint_positions(q)
        b_ok = jl.bounded
        # z* points every bounded joint towards the middle of its range
        assert np.all(np.sign(z[model.n_base:][b_ok]) == -np.sign(
            (joints - jl.middle)[b_ok]))
        # and the tertiary term moves along it (a positive projection)
        assert float((b.eta - a.eta) @ z) > 0.0
    assert checked >= 5


def test_singularity_damping_engages_only_near_a_singularity(model: RobotModel) -> None:
    """lambda_N stays the base value at home and rises when the joints' Jacobian loses
    rank (its columns scaled towards 0); the kernel and numpy agree where it does."""
    from mmteleop.control.reference import ReferenceController
    from mmteleop.control.settings import SingularityDamping

    sing = SingularityDamping()
    kin = model.kinematics(model.home_configuration())
    nb = model.n_base
    assert sing.damping(kin.J_p, 1e-3, nb) == 1e-3
    squeezed = kin.J_p.copy()
    squeezed[:, nb:] *= 0.01
    assert sing.damping(squeezed, 1e-3, nb) > 1e-3
    settings = ControllerSettings(singularity=sing)
    fast, ref = controller(model, settings=settings), ReferenceController(
        settings=replace(settings, velocity_limits=VelocityLimits.from_model(model)),
        model=model)
    from mmteleop.model import EEKinematics

    near = EEKinematics(kin.p_world_ee, kin.R_world_ee, squeezed, kin.J_o)
    p, quat = kin.p_world_ee + 0.1, quat_from_matrix(kin.R_world_ee)
    a = fast.compute(None, p, quat, 0.6, kin=near)
    b = ref.compute(None, p, quat, 0.6, kin=near)
    np.testing.assert_allclose(a.eta, b.eta, rtol=1e-9, atol=1e-12)


def test_reach_policy_moves_eps_on_every_robot(model: RobotModel) -> None:
    """The reach policy (radii from the robot's home reach): a far target gives eps -> 0
    (the first section drives), the home pose eps -> 1 (the last section works)."""
    from mmteleop.control.policies import make_eps_policy
    from mmteleop.sim.simulation import Command

    sim = _sim(model)
    sim.set_eps_policy(make_eps_policy("reach", sim.home_reach), eps0=1.0)
    p0, quat = sim.ee_pose()
    x, y, phi = model.base_pose(sim.q0)
    far = p0 + np.array([3.0 * np.cos(phi), 3.0 * np.sin(phi), 0.0])
    states = [sim.step(DT, Command(far, quat, 0.5)) for _ in range(100)]
    assert states[-1].eps == 0.0 and {s.eps_source for s in states} == {"reach"}
    sim.reset()
    sim.set_eps_policy(make_eps_policy("reach", sim.home_reach), eps0=0.0)
    states = [sim.step(DT, Command(p0, quat, 0.5)) for _ in range(100)]
    assert states[-1].eps == 1.0


def test_slip_disturbs_the_base_and_the_controller_rejects_it(model: RobotModel) -> None:
    """A wheeled or holonomic base slips sideways (eq. 4's v_y); the closed loop brings
    the tool back to its target. A fixed base cannot slip (a one-line error)."""
    from mmteleop.sim.simulation import Command, SlipModel, SlipParams

    sim = _sim(model)
    if not sim.has_slip:
        with pytest.raises(ValueError, match="fixed base"):
            sim.set_slip(SlipModel(SlipParams(constant=0.05)))
        return
    sim.set_slip(SlipModel(SlipParams(constant=0.05, sigma=0.02, seed=3)))
    p0, quat = sim.ee_pose()
    states = [sim.step(DT, Command(p0, quat, 0.0)) for _ in range(800)]
    assert all(s.v_y != 0.0 for s in states)
    drift = 800 * DT * 0.05  # where the slip alone would have taken the tool [m]
    assert max(np.linalg.norm(s.e_p) for s in states[:100]) > 1e-4  # it was disturbed
    # and rejected by the base's inputs: a proportional loop leaves v_y / K_p (0.033 m)
    assert np.linalg.norm(states[-1].e_p) < 0.15 * drift


@pytest.mark.skipif(not HAS_ERD, reason='needs the robots extra: pip install -e ".[robots]"')
def test_pr2_torso_at_its_limit_does_not_set_the_whole_bodys_pace() -> None:
    """Issue 22, item 3: a target 25 cm up needs the torso (13 mm/s, its URDF's limit).

    With uniform scaling the end effector crawled at the torso's pace (13.5 mm/s at
    eps = 0.6). Saturation in the null space holds the torso at its limit and lets the
    arm take up the rest.
    """
    from mmteleop.sim.simulation import Command, Simulation

    sim = Simulation.for_robot("pr2")
    sim.set_velocity_limits(True)
    start = sim.reset()
    k_torso = sim.model.description.input_names.index("torso_lift_joint")
    vmax = sim.model.velocity_limits[k_torso]
    assert vmax == pytest.approx(0.013)
    target = np.asarray(start.p_world_ee) + np.array([0.0, 0.0, 0.25])
    cmd = Command(p_world_target=target, q_world_target=np.asarray(start.q_world_ee), eps=0.6)
    states = [sim.step(0.002, cmd) for _ in range(500)]
    p = np.array([s.p_world_ee for s in states])
    speed = np.linalg.norm(np.diff(p, axis=0), axis=1) / 0.002
    dz_torso = np.array([s.dq[k_torso - sim.model.n_base] for s in states])
    assert np.median(speed) > 3.0 * vmax  # well above what the torso alone allows
    assert np.median(np.abs(dz_torso)) == pytest.approx(vmax, rel=1e-9)  # held at its limit
    assert np.linalg.norm(target - p[-1]) < 0.2  # it got on (uniform scaling: 237 mm left)
