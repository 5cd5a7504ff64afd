"""The weighted pseudo-inverse of eqs. 15-16 against closed forms."""

from __future__ import annotations

import numpy as np

from mmteleop.pseudoinverse import weighted_pinv


def kkt_min_w_norm(J: np.ndarray, w: np.ndarray, xdot: np.ndarray) -> np.ndarray:
    """argmin eta^T W eta s.t. J eta = xdot, by the KKT system (independent of eq. 15)."""
    n, m = J.shape[1], J.shape[0]
    K = np.block([[2 * np.diag(w), J.T], [J, np.zeros((m, m))]])
    rhs = np.concatenate([np.zeros(n), xdot])
    return np.linalg.solve(K, rhs)[:n]


def test_undamped_is_the_minimum_W_norm_solution() -> None:
    rng = np.random.default_rng(0)
    for _ in range(50):
        J = rng.normal(size=(3, 10))
        w = rng.uniform(0.1, 100.0, 10)
        xdot = rng.normal(size=3)
        eta = weighted_pinv(J, 1 / w) @ xdot
        np.testing.assert_allclose(J @ eta, xdot, atol=1e-10)
        np.testing.assert_allclose(eta, kkt_min_w_norm(J, w, xdot), atol=1e-9)
        # any other solution has a larger W-norm
        null = np.linalg.svd(J)[2][3:].T
        other = eta + null @ rng.normal(size=7)
        assert other @ (w * other) > eta @ (w * eta)


def test_undamped_equals_eq15_formula() -> None:
    rng = np.random.default_rng(1)
    J = rng.normal(size=(3, 10))
    w = rng.uniform(0.5, 5.0, 10)
    Winv = np.diag(1 / w)
    eq15 = Winv @ J.T @ np.linalg.inv(J @ Winv @ J.T)
    np.testing.assert_allclose(weighted_pinv(J, 1 / w), eq15, atol=1e-12)


def test_damped_minimises_the_regularised_cost() -> None:
    rng = np.random.default_rng(2)
    J = rng.normal(size=(3, 10))
    s = rng.uniform(0.1, 1.0, 10)
    lam = 0.3
    xdot = rng.normal(size=3)
    eta = weighted_pinv(J, s, lam) @ xdot
    # normal equations of |J eta - xdot|^2 + lam^2 eta^T S^-1 eta
    lhs = (J.T @ J + lam**2 * np.diag(1 / s)) @ eta
    np.testing.assert_allclose(lhs, J.T @ xdot, atol=1e-10)


def test_zero_activation_gives_exactly_zero_even_when_only_it_could_help() -> None:
    J = np.zeros((3, 4))
    J[:2, :2] = np.eye(2)  # inputs 0, 1: XY only
    J[2, 2:] = 1.0  # inputs 2, 3: the only ones that reach Z
    s = np.array([1.0, 1.0, 0.0, 0.0])
    eta = weighted_pinv(J, s, 0.1) @ np.array([0.1, -0.2, 1.0])
    assert np.all(eta[2:] == 0.0)
    assert np.all(np.isfinite(eta))
    # undamped and rank-deficient: still finite (least-squares limit)
    eta0 = weighted_pinv(J, s, 0.0) @ np.array([0.1, -0.2, 1.0])
    assert np.all(np.isfinite(eta0)) and np.all(eta0[2:] == 0.0)


def test_damping_bounds_the_solution_at_a_singularity() -> None:
    J = np.array([[1.0, 0.0], [1.0, 1e-9]])  # nearly rank one
    lam = 0.1
    xdot = np.array([0.0, 1.0])
    eta = weighted_pinv(J, np.ones(2), lam) @ xdot
    assert np.linalg.norm(eta) <= np.linalg.norm(xdot) / (2 * lam) + 1e-12
