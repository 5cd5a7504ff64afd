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
from _robots import SHIPPED, holonomic_arm_description, random_configuration

from mmteleop.control.controller import WeightedController
from mmteleop.control.limits import VelocityLimits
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
    np.testing.assert_allclose(free.eta * limited.velocity_scale, limited.eta, rtol=1e-12)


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
