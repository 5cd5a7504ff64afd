"""The Pinocchio model against an independent transcription of Table 1 and eq. 5."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pinocchio as pin
import pytest

from mmteleop.exceptions import ParamsError
from mmteleop.model import (
    N_INPUTS,
    EEKinematics,
    MobileManipulator,
    platform_matrix_A,
    platform_matrix_S,
)
from mmteleop.robot.params import default_params
from mmteleop.sim.simulation import home_configuration


def _dh(theta: float, d: float, a: float, alpha: float) -> np.ndarray:
    ct, st, ca, sa = math.cos(theta), math.sin(theta), math.cos(alpha), math.sin(alpha)
    return np.array(
        [[ct, -st * ca, st * sa, a * ct], [st, ct * ca, -ct * sa, a * st], [0, sa, ca, d],
         [0, 0, 0, 1.0]]
    )


def table1_pose(q: np.ndarray) -> np.ndarray:
    """Operating-end pose by a plain product of the paper's Table 1 (standard DH)."""
    p = default_params()
    x, y, phi = q[:3]
    q1, q2, q3, q4, q5, q6, q7, q8 = q[3:]
    pi = math.pi
    rows = [  # theta, d, a, alpha -- copied from Table 1, row 1 with phi + q1
        (phi + q1, p.h, 0.0, pi / 2),
        (q2 + pi / 2, 0.0, p.l_T, 0.0),
        (q3 + pi / 2, p.l_b, 0.0, pi / 2),
        (q4 + pi / 2 + math.atan(30 / 264), 0.0, p.l_1a, 0.0),
        (q5 + 3 * pi / 4 - math.atan(30 / 258), 0.0, -p.l_1b, pi / 2),
        (q6, p.l_2, 0.0, -pi / 2),
        (q7, 0.0, 0.0, pi / 2),
        (q8, p.l_3, 0.0, 0.0),
        (0.0, 0.0, 0.0, pi / 2),
        (pi / 2, 0.0, 0.0, 0.0),
    ]
    T = np.eye(4)
    T[:3, 3] = [x, y, 0.0]  # O_r on the ground plane; its heading phi enters via row 1
    for row in rows:
        T = T @ _dh(*row)
    return T


@pytest.fixture(scope="module")
def mm() -> MobileManipulator:
    return MobileManipulator()


def random_q(rng: np.random.Generator) -> np.ndarray:
    return np.concatenate([rng.uniform(-2, 2, 2), rng.uniform(-np.pi, np.pi, 1),
                           rng.uniform(-2.5, 2.5, 8)])


def test_pose_equals_table1_product(mm: MobileManipulator) -> None:
    rng = np.random.default_rng(1)
    for _ in range(50):
        q = random_q(rng)
        T = table1_pose(q)
        p, R = mm.ee_pose(q)
        np.testing.assert_allclose(p, T[:3, 3], atol=1e-12)
        np.testing.assert_allclose(R, T[:3, :3], atol=1e-12)
        kin = mm.kinematics(q)
        np.testing.assert_allclose(kin.p_world_ee, T[:3, 3], atol=1e-12)


def _input_step(q: np.ndarray, i: int, h: float, a: float) -> np.ndarray:
    """q + h * T(q) e_i with T = blockdiag(S(q_M), I) from eq. 5, written out again here."""
    dq = np.zeros(11)
    phi = q[2]
    if i == 0:  # v_x
        dq[:3] = [math.cos(phi), math.sin(phi), 0.0]
    elif i == 1:  # omega
        dq[:3] = [-a * math.sin(phi), a * math.cos(phi), 1.0]
    else:
        dq[i + 1] = 1.0
    return q + h * dq


def test_jacobians_match_finite_differences(mm: MobileManipulator) -> None:
    """J_p and J_o (world frame, input space) against central differences of Table 1."""
    rng = np.random.default_rng(2)
    a = default_params().a
    h = 1e-6
    for _ in range(20):
        q = random_q(rng)
        kin = mm.kinematics(q)
        J_p_fd = np.zeros((3, 10))
        J_o_fd = np.zeros((3, 10))
        for i in range(10):
            Tp = table1_pose(_input_step(q, i, h, a))
            Tm = table1_pose(_input_step(q, i, -h, a))
            J_p_fd[:, i] = (Tp[:3, 3] - Tm[:3, 3]) / (2 * h)
            # omega_world^ = dR/dt R^T; log of the relative rotation over 2h.
            J_o_fd[:, i] = pin.log3(Tp[:3, :3] @ Tm[:3, :3].T) / (2 * h)
        np.testing.assert_allclose(kin.J_p, J_p_fd, atol=1e-7)
        np.testing.assert_allclose(kin.J_o, J_o_fd, atol=1e-7)


def test_platform_columns_do_not_move_the_end_effector_vertically(mm: MobileManipulator) -> None:
    kin = mm.kinematics(random_q(np.random.default_rng(3)))
    np.testing.assert_allclose(kin.J_p[2, :2], 0.0, atol=1e-14)


def test_S_and_A_of_eqs_5_6() -> None:
    phi, a = 0.7, 0.2
    S = platform_matrix_S(phi, a)
    np.testing.assert_allclose(S, [[math.cos(phi), -a * math.sin(phi)],
                                   [math.sin(phi), a * math.cos(phi)], [0, 1]])
    A = platform_matrix_A(phi)
    np.testing.assert_allclose(A, [-math.sin(phi), math.cos(phi), 0.0])
    # The slip direction is perpendicular to the heading.
    assert abs(A @ S[:, 0]) < 1e-15


def test_integrate_matches_eq4_for_small_steps(mm: MobileManipulator) -> None:
    q = random_q(np.random.default_rng(4))
    eta = np.array([0.4, 0.3, *np.linspace(-1, 1, 8)])
    v_y, dt = 0.05, 1e-4
    q_next = mm.integrate(q, eta, dt, v_y)
    qdot = np.concatenate([platform_matrix_S(q[2], mm.a) @ eta[:2]
                           + platform_matrix_A(q[2]) * v_y, eta[2:]])
    np.testing.assert_allclose((q_next - q) / dt, qdot, atol=1e-4)


def test_integrate_is_exact_for_a_pure_rotation(mm: MobileManipulator) -> None:
    """omega alone turns O_r on a circle of radius a about the axle centre (eq. 5)."""
    q = np.zeros(11)
    omega, dt, n = 1.0, 1e-3, 1000
    for _ in range(n):
        q = mm.integrate(q, np.array([0.0, omega, *np.zeros(8)]), dt)
    a = mm.a
    phi = omega * dt * n
    axle = np.array([-a, 0.0])
    expected = axle + a * np.array([math.cos(phi), math.sin(phi)])
    np.testing.assert_allclose(q[:2], expected, atol=1e-6)
    assert q[2] == pytest.approx(phi)


def test_bad_urdf_is_rejected(tmp_path) -> None:
    bad = tmp_path / "bad.urdf"
    bad.write_text('<robot name="x"><link name="a"/></robot>')
    with pytest.raises(ParamsError, match=r"embedded\.toml: key 'frame'"):
        MobileManipulator(bad)


def same_bits(a: object, b: object) -> bool:
    """The same float64 values, bit for bit (shape, signs of zeros and NaNs included)."""
    x = np.asarray(a, dtype=float)
    y = np.asarray(b, dtype=float)
    return x.shape == y.shape and x.tobytes() == y.tobytes()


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
        assert same_bits(mm.integrate(q, eta, dt, v_y), integrate_reference(mm, q, eta, v_y, dt))


def test_kinematics_never_aliases_an_earlier_result(mm: MobileManipulator) -> None:
    q = home_configuration()
    first = mm.kinematics(q)
    kept = {f.name: getattr(first, f.name).copy() for f in dataclasses.fields(EEKinematics)}
    mm.kinematics(q + 0.3)
    for name, value in kept.items():
        assert same_bits(getattr(first, name), value)
