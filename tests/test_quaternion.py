"""Quaternion error of eqs. 20-21."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
from _rotations import random_rotations

from mmteleop.quaternion import (
    matrix_from_quat,
    orientation_error,
    quat_from_matrix,
    quat_from_rpy,
    quat_multiply,
    quat_multiply_floats,
    rpy_from_quat,
    skew,
)


def random_quat(rng: np.random.Generator) -> np.ndarray:
    q = rng.normal(size=4)
    return q / np.linalg.norm(q)


def test_skew_is_cross_product() -> None:
    rng = np.random.default_rng(0)
    v, u = rng.normal(size=3), rng.normal(size=3)
    np.testing.assert_allclose(skew(v) @ u, np.cross(v, u))


def test_matrix_quaternion_round_trip() -> None:
    rng = np.random.default_rng(1)
    for _ in range(100):
        q = random_quat(rng)
        R = matrix_from_quat(q)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        q2 = quat_from_matrix(R)
        assert q2[0] >= 0
        assert min(np.linalg.norm(q2 - q), np.linalg.norm(q2 + q)) < 1e-10
        # Against Pinocchio's own conversion (xyzw storage).
        x, y, z, w = pin.Quaternion(R).coeffs()
        assert min(np.linalg.norm(q2 - [w, x, y, z]), np.linalg.norm(q2 + [w, x, y, z])) < 1e-10


def test_error_is_zero_at_target_and_unit_norm() -> None:
    rng = np.random.default_rng(2)
    for _ in range(100):
        q, qd = random_quat(rng), random_quat(rng)
        e_r, e_v = orientation_error(q, q)
        assert e_r == np.float64(1.0) or abs(e_r - 1) < 1e-12
        np.testing.assert_allclose(e_v, 0.0, atol=1e-12)
        e_r, e_v = orientation_error(q, qd)
        assert abs(e_r**2 + e_v @ e_v - 1.0) < 1e-12
        assert e_r >= 0.0


def test_error_is_sign_invariant() -> None:
    rng = np.random.default_rng(3)
    for _ in range(100):
        q, qd = random_quat(rng), random_quat(rng)
        ref = orientation_error(q, qd)
        for a, b in ((-q, qd), (q, -qd), (-q, -qd)):
            e_r, e_v = orientation_error(a, b)
            assert abs(e_r - ref[0]) < 1e-12
            np.testing.assert_allclose(e_v, ref[1], atol=1e-12)


def test_error_is_the_rotation_to_the_target_in_the_end_effector_frame() -> None:
    """e_v = sin(theta/2) * axis, with the axis in the current (body) frame: q_d = q * exp."""
    rng = np.random.default_rng(4)
    for _ in range(50):
        q = random_quat(rng)
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        theta = rng.uniform(0.0, 3.0)
        dq = np.concatenate([[np.cos(theta / 2)], np.sin(theta / 2) * axis])
        qd = quat_multiply(q, dq)  # body-frame rotation applied after q
        e_r, e_v = orientation_error(q, qd)
        np.testing.assert_allclose(e_v, np.sin(theta / 2) * axis, atol=1e-12)
        assert abs(e_r - np.cos(theta / 2)) < 1e-12
        # and R_d = R exp(theta axis^) in matrix form
        np.testing.assert_allclose(
            matrix_from_quat(qd), matrix_from_quat(q) @ pin.exp3(theta * axis), atol=1e-12
        )


def test_shorter_rotation_is_taken() -> None:
    q = np.array([1.0, 0, 0, 0])
    theta = 1.5 * np.pi  # 270 deg about z == -90 deg about z
    qd = np.array([np.cos(theta / 2), 0, 0, np.sin(theta / 2)])
    e_r, e_v = orientation_error(q, qd)
    assert e_r > 0
    np.testing.assert_allclose(e_v, [0, 0, -np.sin(np.pi / 4)], atol=1e-12)


def test_quat_multiply_floats_is_the_hamilton_product() -> None:
    """Against the rotation matrices (independent of either implementation)."""
    rng = np.random.default_rng(11)
    for _ in range(50):
        a, b = random_quat(rng), random_quat(rng)
        ab = np.array(quat_multiply_floats(tuple(a), tuple(b)))
        np.testing.assert_allclose(matrix_from_quat(ab),
                                   matrix_from_quat(a) @ matrix_from_quat(b), atol=1e-12)
        np.testing.assert_allclose(ab, quat_multiply(a, b), atol=1e-15)


def test_quaternion_is_pinocchios_on_every_branch() -> None:
    """Every branch (trace > 0, each largest diagonal entry): Eigen's to rounding."""
    for R in random_rotations(np.random.default_rng(4)):
        quat = quat_from_matrix(R)
        x, y, z, w = pin.Quaternion(R).coeffs()
        eigen = np.array([w, x, y, z]) / np.linalg.norm([w, x, y, z])
        np.testing.assert_allclose(quat, eigen if eigen[0] >= 0 else -eigen, atol=5e-16)


def test_orientation_error_is_the_numpy_formula() -> None:
    """``e_v`` bit for bit as numpy computes it, ``e_r`` to the rounding of a 3-term dot."""
    rng = np.random.default_rng(5)
    for _ in range(4000):
        q1, q2 = rng.normal(size=4), rng.normal(size=4)
        q1, q2 = q1 / np.linalg.norm(q1), q2 / np.linalg.norm(q2)
        if rng.random() < 0.1:
            q2 = -q1  # e_r = -1 exactly: the flip
        e_r, e_v = orientation_error(q1, q2)
        r, v, rd, vd = q1[0], q1[1:], q2[0], q2[1:]
        e_r_np, e_v_np = r * rd + v @ vd, r * vd - rd * v - np.cross(v, vd)
        flipped = bool(e_r_np < 0.0)
        if flipped:
            e_r_np, e_v_np = -e_r_np, -e_v_np
        assert abs(e_r - e_r_np) <= 4e-16
        if flipped == bool(r * rd + (v[0] * vd[0] + v[1] * vd[1] + v[2] * vd[2]) < 0.0):
            assert e_v.tobytes() == e_v_np.tobytes()
        else:  # e_r is ~0: the two sums round to opposite signs
            assert abs(e_r) <= 4e-16


def _scipy_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Independent truth: scipy's intrinsic ZYX (yaw about z, then pitch about the new y,
    then roll about the newest x)."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_euler("ZYX", [yaw, pitch, roll]).as_matrix()


def test_roll_pitch_yaw_is_intrinsic_zyx() -> None:
    rng = np.random.default_rng(3)
    for _ in range(500):
        rpy = (rng.uniform(-np.pi, np.pi), rng.uniform(-np.pi / 2, np.pi / 2),
               rng.uniform(-np.pi, np.pi))
        q = quat_from_rpy(*rpy)
        assert q[0] >= 0.0 and abs(np.linalg.norm(q) - 1.0) < 1e-12
        np.testing.assert_allclose(matrix_from_quat(q), _scipy_matrix(*rpy), atol=1e-12)
        # And back: the same angles (away from pitch = ±90°, where they are not unique).
        np.testing.assert_allclose(rpy_from_quat(q), rpy, atol=1e-9)
    # A plain turn about each world axis is that angle alone.
    np.testing.assert_allclose(quat_from_rpy(0.3, 0.0, 0.0),
                               [np.cos(0.15), np.sin(0.15), 0.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(rpy_from_quat(quat_from_rpy(0.0, 0.0, -2.0)), (0.0, 0.0, -2.0),
                               atol=1e-12)


def test_roll_pitch_yaw_of_any_rotation_gives_it_back() -> None:
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(4)
    # The half-turns and random rotations (some not quite orthonormal), and gimbal lock:
    # pitch exactly ±90° with roll and yaw mixed.
    rotations = random_rotations(rng)[:1000]
    rotations += [_scipy_matrix(0.7, s * np.pi / 2, -1.1) for s in (1, -1)]
    for R in rotations:
        roll, pitch, yaw = rpy_from_quat(quat_from_matrix(R))
        assert -np.pi <= roll <= np.pi and -np.pi / 2 <= pitch <= np.pi / 2
        assert -np.pi <= yaw <= np.pi
        np.testing.assert_allclose(_scipy_matrix(roll, pitch, yaw), R, atol=1e-7)
        if abs(abs(pitch) - np.pi / 2) > 1e-3:  # scipy's angles where they are unique
            want = Rotation.from_matrix(R).as_euler("ZYX")
            turns = np.array((yaw, pitch, roll)) - want  # ±pi and -pi are one angle
            np.testing.assert_allclose(np.angle(np.exp(1j * turns)), 0.0, atol=1e-7)
