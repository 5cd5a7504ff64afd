"""Any robot from its description: Jacobians in input space against central differences."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from _robots import SHIPPED, holonomic_arm_description, random_configuration

from mmteleop.exceptions import ParamsError
from mmteleop.model import MobileManipulator, RobotModel, base_matrix
from mmteleop.robot.shipped import robot_description


@pytest.fixture(scope="module", params=SHIPPED)
def model(request: pytest.FixtureRequest) -> RobotModel:
    return RobotModel(robot_description(request.param))


def _fd_jacobian(model: RobotModel, q: np.ndarray, h: float = 1e-6) -> np.ndarray:
    """Central differences of the forward kinematics along each input (through B(phi))."""
    J = np.empty((6, model.n_inputs))
    for i in range(model.n_inputs):
        e = np.zeros(model.n_inputs)
        e[i] = 1.0
        p_plus, R_plus = model.ee_pose(model.integrate(q, e, h))
        p_minus, R_minus = model.ee_pose(model.integrate(q, e, -h))
        J[:3, i] = (p_plus - p_minus) / (2 * h)
        J[3:, i] = pin.log3(R_plus @ R_minus.T) / (2 * h)
    return J


def test_jacobian_matches_central_differences(model: RobotModel) -> None:
    rng = np.random.default_rng(7)
    for _ in range(5):
        q = random_configuration(model, rng)
        kin = model.kinematics(q)
        J_fd = _fd_jacobian(model, q)
        np.testing.assert_allclose(kin.J_p, J_fd[:3], atol=2e-6)
        np.testing.assert_allclose(kin.J_o, J_fd[3:], atol=2e-6)
        p, R = model.ee_pose(q)
        np.testing.assert_allclose(kin.p_world_ee, p, atol=1e-12)
    # each joint input moves its own joint (by name) and nothing else
    q = model.home_configuration()
    for i in range(model.n_base, model.n_inputs):
        e = np.zeros(model.n_inputs)
        e[i] = 1.0
        dq = model.joint_positions(model.integrate(q, e, 1e-3)) - model.joint_positions(q)
        expected = np.zeros(model.n_inputs - model.n_base)
        expected[i - model.n_base] = 1e-3
        np.testing.assert_allclose(dq, expected, atol=1e-12)


def test_generated_holonomic_arm_jacobian(tmp_path) -> None:  # noqa: ANN001
    model = RobotModel(holonomic_arm_description(tmp_path))
    assert model.n_inputs == 3 + 6 and model.description.section_sizes == (3, 6)
    q = random_configuration(model, np.random.default_rng(3))
    J_fd = _fd_jacobian(model, q)
    kin = model.kinematics(q)
    np.testing.assert_allclose(np.vstack([kin.J_p, kin.J_o]), J_fd, atol=2e-6)


def test_embedded_description_is_the_embedded_model() -> None:
    """The generic path on the embedded robot gives MobileManipulator's Jacobians."""
    generic = RobotModel(robot_description("embedded"))
    mm = MobileManipulator()
    rng = np.random.default_rng(1)
    for _ in range(3):
        q = random_configuration(generic, rng)
        a, b = generic.kinematics(q), mm.kinematics(q)
        np.testing.assert_allclose(a.J_p, b.J_p, atol=1e-14)
        np.testing.assert_allclose(a.J_o, b.J_o, atol=1e-14)
        np.testing.assert_allclose(a.p_world_ee, b.p_world_ee, atol=1e-14)


def test_locked_joints_are_gone_and_home_is_kept() -> None:
    try:
        desc = robot_description("pr2")
    except ParamsError as exc:
        pytest.skip(str(exc))
    model = RobotModel(desc)
    names = set(model.model.names)
    assert "l_elbow_flex_joint" not in names and "r_elbow_flex_joint" in names
    q = model.home_configuration()
    np.testing.assert_allclose(model.joint_positions(q),
                               [desc.home_map[j] for j in desc.joints], atol=1e-12)


def test_base_matrix_shapes_and_holonomic_rotation() -> None:
    assert base_matrix("fixed", 0.3, 0.0).shape == (3, 0)
    B = base_matrix("holonomic", np.pi / 2, 0.0)
    np.testing.assert_allclose(B @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=1e-15)
    S = base_matrix("skid-steer", 0.4, 0.2)
    np.testing.assert_allclose(S[:, 1], [-0.2 * np.sin(0.4), 0.2 * np.cos(0.4), 1.0])
