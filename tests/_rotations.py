"""Rotations for the quaternion tests: every branch of the matrix-to-quaternion algorithm."""

from __future__ import annotations

import numpy as np
import pinocchio as pin


def random_rotations(rng: np.random.Generator) -> list[np.ndarray]:
    """The identity, the three half-turns about the axes and 4000 random rotations
    (angles up to and at pi, a fifth of them not quite orthonormal)."""
    rotations = [np.eye(3), np.diag([1.0, -1.0, -1.0]), np.diag([-1.0, 1.0, -1.0]),
                 np.diag([-1.0, -1.0, 1.0])]
    for _ in range(4000):
        axis = rng.normal(size=3)
        angle = float(rng.choice([rng.uniform(0, np.pi), rng.uniform(2.5, np.pi), np.pi]))
        R = pin.exp3(axis / np.linalg.norm(axis) * angle)
        if rng.random() < 0.2:
            R = R + rng.normal(scale=1e-9, size=(3, 3))  # not quite orthonormal
        rotations.append(R)
    return rotations
