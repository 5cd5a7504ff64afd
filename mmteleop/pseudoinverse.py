"""Weighted (damped) right pseudo-inverse of eqs. 15-16.

The numpy reference solver of eq. 17 (:mod:`mmteleop.control.reference`) is built on it;
the controller's hot path is the compiled :mod:`mmteleop.control._kernel`.
"""

from __future__ import annotations

import numpy as np


def weighted_pinv(J: np.ndarray, s: np.ndarray, damping: float = 0.0) -> np.ndarray:
    """Weighted damped right pseudo-inverse ``S J^T (J S J^T + lambda^2 I)^{-1}``.

    With ``S = W^{-1}`` and ``damping = 0`` this is eq. 15/16 exactly: for a full-row-rank
    ``J S J^T``, ``J^+ xdot`` is the solution of ``J eta = xdot`` with the least
    ``eta^T W eta``. With ``damping > 0`` it minimises
    ``|J eta - xdot|^2 + lambda^2 eta^T W eta`` over ``eta`` in the range of ``S``:
    bounded near singularities, and an input with activation ``s_i = 0`` (an infinite
    weight) gets exactly zero, even where the task needs it and nothing else can do it.

    Args:
        J: Task Jacobian, shape (m, n).
        s: Activations, the diagonal of ``W^{-1}``, all >= 0, shape (n,).
        damping: ``lambda`` >= 0, in the task's units.

    Returns:
        The pseudo-inverse, shape (n, m).
    """
    JS = J * s  # J @ diag(s)
    A = JS @ J.T
    if damping > 0.0:
        A = A + (damping * damping) * np.eye(J.shape[0])
    # A is symmetric positive (semi)definite; solve A X = J S for X = (J^+)^T.
    try:
        return np.linalg.solve(A, JS).T
    except np.linalg.LinAlgError:  # undamped and rank-deficient: least-squares limit
        return (np.linalg.pinv(A) @ JS).T
