"""URDF text helpers: roll-pitch-yaw exact everywhere, numbers stable as text."""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest

from mmteleop.robot._xml import fmt, origin_xml, rpy_from_matrix


def _rot(axis: str, angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    if axis == "x":
        return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    if axis == "y":
        return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def _from_rpy(r: float, p: float, y: float) -> np.ndarray:
    return _rot("z", y) @ _rot("y", p) @ _rot("x", r)


def test_fmt_is_stable_text() -> None:
    assert fmt(-0.0) == "0"
    assert fmt(-1e-300 * 1e-300) == "0"
    assert fmt(0.1 + 0.2) == "0.3"
    assert fmt(1.0) == "1"
    assert float(fmt(math.pi)) == pytest.approx(math.pi, abs=1e-11)


def test_origin_xml_round_trips_a_transform() -> None:
    T = np.eye(4)
    T[:3, :3] = _from_rpy(0.1, -0.2, 0.3)
    T[:3, 3] = [1.0, -2.5, 0.25]
    assert origin_xml(T) == '<origin xyz="1 -2.5 0.25" rpy="0.1 -0.2 0.3"/>'


def test_rpy_from_matrix_round_trips_random_rotations() -> None:
    rng = np.random.default_rng(20240521)
    for _ in range(500):
        r, y = rng.uniform(-math.pi, math.pi, size=2)
        p = rng.uniform(-math.pi / 2, math.pi / 2)
        R = _from_rpy(r, p, y)
        rpy = rpy_from_matrix(R)
        np.testing.assert_allclose(_from_rpy(*rpy), R, atol=1e-9)
        if abs(p) < math.pi / 2 - 1e-3:  # away from gimbal lock the angles are unique
            np.testing.assert_allclose(rpy, (r, p, y), atol=1e-9)


@pytest.mark.parametrize("pitch", [math.pi / 2, -math.pi / 2])
def test_rpy_from_matrix_at_gimbal_lock(pitch: float) -> None:
    rng = np.random.default_rng(7)
    for r, y in rng.uniform(-math.pi, math.pi, size=(50, 2)):
        R = _from_rpy(r, pitch, y)
        np.testing.assert_allclose(_from_rpy(*rpy_from_matrix(R)), R, atol=1e-9)


def test_rpy_from_matrix_of_random_quaternions() -> None:
    rng = np.random.default_rng(3)
    for quat in rng.normal(size=(200, 4)):
        R = pin.Quaternion(*(quat / np.linalg.norm(quat))).toRotationMatrix()
        np.testing.assert_allclose(_from_rpy(*rpy_from_matrix(R)), R, atol=1e-9)
