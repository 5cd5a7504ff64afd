"""Weighted (damped) right pseudo-inverse of eqs. 15-16.

:func:`weighted_pinv` is the reference. :func:`weighted_pinv_shared` is the controller's
hot path: the same operations on the same operands (so the same result bit for bit), but
it takes ``J S`` and ``J S J^T`` from the caller (eq. 17 needs two pseudo-inverses of
``J_p`` with the same ``s``) and skips numpy's per-call wrappers.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.linalg import _umath_linalg

_EYE3 = np.eye(3)
_EYE3.flags.writeable = False
_damping_eye: dict[float, np.ndarray] = {}
"""``lambda^2 I`` (3, 3) by ``lambda``: the matrix :func:`weighted_pinv` adds, built once."""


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


def _lambda2_eye(damping: float) -> np.ndarray:
    """``(damping * damping) * np.eye(3)``, as :func:`weighted_pinv` forms it, cached."""
    out = _damping_eye.get(damping)
    if out is None:
        if len(_damping_eye) > 64:  # a variable damping (SingularityDamping): don't grow
            _damping_eye.clear()
        out = (damping * damping) * _EYE3
        out.flags.writeable = False
        _damping_eye[damping] = out
    return out


def weighted_pinv_shared(JS: np.ndarray, A: np.ndarray, damping: float) -> np.ndarray:
    """:func:`weighted_pinv` of a 3-row ``J`` from ``JS = J * s`` and ``A = JS @ J.T``.

    Bit for bit :func:`weighted_pinv` (eqs. 15-16): the same ``A + lambda^2 I``, solved
    by the same LAPACK routine (numpy's ``solve`` gufunc, called directly: its Python
    wrapper costs more than the 3x3 solve). Used only when that is safe without the
    wrapper's error handling: ``damping > 0`` (``A + lambda^2 I`` is then positive
    definite) and ``A`` finite; otherwise, and if the solve produces a non-finite
    value, :func:`weighted_pinv`'s own code decides (LU, or the least-squares limit).

    Args:
        JS: ``J diag(s)``, shape (3, n).
        A: ``J diag(s) J^T``, shape (3, 3).
        damping: ``lambda`` >= 0.

    Returns:
        The pseudo-inverse ``S J^T (A + lambda^2 I)^{-1}``, shape (n, 3).
    """
    if damping > 0.0:
        M = A + _lambda2_eye(damping)
        if math.isfinite(sum(M.ravel().tolist())):
            X = _umath_linalg.solve(M, JS, signature="dd->d")
            if math.isfinite(sum(X.ravel().tolist())):
                return X.T
    else:
        M = A
    try:
        return np.linalg.solve(M, JS).T
    except np.linalg.LinAlgError:  # undamped and rank-deficient: least-squares limit
        return (np.linalg.pinv(M) @ JS).T
