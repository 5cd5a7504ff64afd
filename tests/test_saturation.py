"""Saturation in the null space (:mod:`mmteleop.control.saturation`), against independent truth.

* the solution is the optimum of its bounded least-squares problem: never worse than
  SciPy's ``lsq_linear`` (BVLS, an independent solver), and it meets the KKT conditions;
* within the limits ``eta*`` comes back bit for bit; inactive inputs stay exactly 0;
* the command is continuous in its data (no chatter from a change of held set);
* the compiled function is its Python source run as Python, bit for bit.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from mmteleop.control import saturation
from mmteleop.control.saturation import W_EFFORT, W_SCALE, W_SECONDARY, saturate, velocity_box

scipy_optimize = pytest.importorskip("scipy.optimize")

_saturate_python = saturate.py_func
_box_python = velocity_box.py_func


def problem(rng: np.random.Generator, n: int | None = None):  # noqa: ANN201
    """A random saturation problem ``(J_p, J_o, s, lo, hi, eta*)``; some inputs inactive."""
    n = int(rng.integers(4, 20)) if n is None else n
    J_p = rng.normal(size=(3, n)) * 0.5
    J_o = rng.normal(size=(3, n))
    s = rng.uniform(0.05, 1.0, n)
    s[rng.random(n) < 0.2] = 0.0
    s[rng.integers(n)] = 1.0
    vmax = rng.uniform(0.01, 2.0, n)
    eta = rng.normal(size=n) * rng.uniform(0.5, 5.0)
    eta[s == 0.0] = 0.0
    return J_p, J_o, s, -vmax, vmax, eta


def least_squares_form(J_p, J_o, s, lo, hi, eta):  # noqa: ANN001, ANN201
    """``(M, b, lower, upper)`` of the module's problem ``min |M x - b|^2`` (its docstring)."""
    active = np.flatnonzero(s > 0.0)
    vp, vh = J_p @ eta, J_o @ eta
    worst = max(float(np.max(np.where(eta > 0, eta / hi, np.where(eta < 0, eta / lo, 0.0)))), 1.0)
    c0 = max(1.0 / worst, saturation._FLOOR_C)
    a_p, a_o, a_w = 1.0, W_SECONDARY, W_EFFORT * c0**2
    rho = W_SCALE * c0**2 * (vp @ vp + a_o * (vh @ vh)) + saturation._FLOOR_V
    rows = [math.sqrt(a_p) * np.c_[J_p[:, active], -vp],
            math.sqrt(a_o) * np.c_[J_o[:, active], -vh]]
    effort = np.zeros((active.size, active.size + 1))
    for j, k in enumerate(active):
        effort[j, j], effort[j, -1] = 1.0, -eta[k]
        effort[j] *= math.sqrt(a_w / s[k])
    scale = np.zeros((1, active.size + 1))
    scale[0, -1] = math.sqrt(rho)
    M = np.vstack([*rows, effort, scale])
    b = np.zeros(M.shape[0])
    b[-1] = math.sqrt(rho)
    return M, b, np.r_[lo[active], 0.0], np.r_[hi[active], 1.0], active


def test_the_solution_is_the_bounded_least_squares_optimum() -> None:
    """Never worse than SciPy's BVLS on the same problem, and the KKT conditions hold."""
    rng = np.random.default_rng(0)
    saturated = 0
    for _ in range(200):
        J_p, J_o, s, lo, hi, eta0 = problem(rng)
        eta = eta0.copy()
        c = saturate(J_p, J_o, s, lo, hi, eta)
        M, b, lower, upper, active = least_squares_form(J_p, J_o, s, lo, hi, eta0)
        ours = np.r_[eta[active], c]
        theirs = scipy_optimize.lsq_linear(M, b, bounds=(lower, upper), method="bvls",
                                           tol=1e-15, max_iter=2000).x
        f = lambda x: float(np.sum((M @ x - b) ** 2))  # noqa: E731
        assert f(ours) <= f(theirs) * (1 + 1e-9) + 1e-15
        # KKT of min |Mx - b|^2 on a box: the gradient pushes only against held bounds
        grad = M.T @ (M @ ours - b)
        tol = 1e-9 * (1.0 + np.abs(M.T @ M).max())
        free = (ours > lower + 1e-12) & (ours < upper - 1e-12)
        assert np.all(np.abs(grad[free]) < tol)
        assert np.all(grad[ours <= lower + 1e-12] > -tol)
        assert np.all(grad[ours >= upper - 1e-12] < tol)
        assert np.all(eta >= lo) and np.all(eta <= hi) and 0.0 <= c <= 1.0
        saturated += bool(np.any((eta <= lo) | (eta >= hi)))
    assert saturated > 150  # the limits really were in play


def test_within_the_limits_eta_comes_back_untouched() -> None:
    rng = np.random.default_rng(1)
    for _ in range(100):
        J_p, J_o, s, lo, hi, eta0 = problem(rng)
        eta0 = np.clip(eta0, lo, hi) * rng.uniform(0.0, 1.0)
        eta = eta0.copy()
        assert saturate(J_p, J_o, s, lo, hi, eta) == 1.0
        assert eta.tobytes() == eta0.tobytes()


def test_inactive_inputs_stay_exactly_still_and_the_held_ones_at_their_limits() -> None:
    rng = np.random.default_rng(2)
    for _ in range(200):
        J_p, J_o, s, lo, hi, eta0 = problem(rng)
        eta = eta0.copy()
        saturate(J_p, J_o, s, lo, hi, eta)
        assert np.all(eta[s == 0.0] == 0.0)  # exactly, not approximately
        assert np.all(np.abs(eta) <= hi)


def test_the_other_inputs_take_up_what_a_held_input_cannot_do() -> None:
    """One slow input (a torso): the task keeps its speed, not the slow input's pace."""
    J_p = np.array([[1.0, 0.0, 0.0, 0.5], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.7]])
    J_o = np.zeros((3, 4))
    s = np.ones(4)
    vmax = np.array([1.0, 1.0, 1.0, 0.013])
    eta = np.array([0.0, 0.0, 0.05, 0.07])  # asks the slow input for 5x its limit
    uniform = eta * 0.013 / 0.07
    c = saturate(J_p, J_o, s, -vmax, vmax, ours := eta.copy())
    assert ours[3] == pytest.approx(0.013)  # held at its limit
    assert c > 0.95  # the others took up the rest (a little speed buys less effort)
    np.testing.assert_allclose(J_p @ ours, J_p @ eta, rtol=0.05)
    assert np.linalg.norm(J_p @ ours) > 4.0 * np.linalg.norm(J_p @ uniform)


def test_what_nobody_can_do_is_scaled_down_in_the_same_direction() -> None:
    J_p = np.eye(3)[:, :2].copy()
    J_p = np.c_[J_p, np.zeros(3)]
    J_o = np.zeros((3, 3))
    vmax = np.array([0.1, 0.1, 1.0])
    eta = np.array([1.0, 0.5, 0.0])
    c = saturate(J_p, J_o, np.ones(3), -vmax, vmax, out := eta.copy())
    v = J_p @ out
    assert c < 0.2
    cos = v @ (J_p @ eta) / np.linalg.norm(v) / np.linalg.norm(J_p @ eta)
    assert cos > 0.99  # bent by far less than clipping each input would (0.95)


def test_a_non_finite_eta_stops_every_input() -> None:
    rng = np.random.default_rng(3)
    J_p, J_o, s, lo, hi, eta = problem(rng, n=10)
    eta[4] = math.nan
    assert saturate(J_p, J_o, s, lo, hi, eta) == 0.0
    assert np.all(eta == 0.0)


def test_the_command_is_continuous_in_its_data() -> None:
    """Along a smooth path of (J, eta*), the command moves by at most a small multiple of
    the data's own step: no jump when the held set changes (SNS's chatter).

    Paths with ``eta*`` up to 10x the limits (``c0 >= 0.1``; the scenarios' deepest is
    0.07-0.14). The problem stays continuous deeper down, but its conditioning, and so
    the command's rate of change, grows like ``1 / c0`` (docs/beyond-the-paper.md, 4).
    """
    rng = np.random.default_rng(4)
    for _ in range(10):
        J_p, J_o, s, lo, hi, eta0 = problem(rng, n=10)
        eta0 = np.clip(eta0, 4.0 * lo, 4.0 * hi)
        deta = np.clip(rng.normal(size=10) * 3.0, 5.0 * lo, 5.0 * hi)
        dJ = rng.normal(size=J_p.shape) * 0.3
        deta[s == 0.0] = 0.0
        prev, worst, data_step = None, 0.0, 0.0
        for t in np.linspace(0.0, 1.0, 2001):
            eta = eta0 + t * deta
            saturate(J_p + t * dJ, J_o, s, lo, hi, eta)
            if prev is not None:
                worst = max(worst, float(np.abs(eta - prev).max()))
            prev = eta.copy()
            data_step = float(np.abs(deta).max()) / 2000
        assert worst < 50 * data_step, (worst, data_step)


def test_velocity_box_narrows_towards_a_near_limit_only() -> None:
    vmax = np.array([1.0, 2.0, 2.0, 2.0])
    lower, upper = np.array([-1.0, -1.0, -math.inf]), np.array([1.0, 1.0, math.inf])
    margin = np.array([0.2, 0.2, 0.2])
    q = np.array([0.95, 0.0, 5.0])  # joint 1 in its upper margin, joint 2 clear, 3 unbounded
    lo, hi = np.empty(4), np.empty(4)
    velocity_box(vmax, 1, q, lower, upper, margin, np.zeros(4), lo, hi)
    x = 0.05 / 0.2
    assert hi[1] == pytest.approx(2.0 * x * x * (3 - 2 * x)) and lo[1] == -2.0
    np.testing.assert_array_equal(np.r_[lo[[0, 2, 3]], hi[[0, 2, 3]]],
                                  np.r_[-vmax[[0, 2, 3]], vmax[[0, 2, 3]]])
    # what eq. 17 already asks stays feasible: the box never holds eta* back by itself
    eta = np.array([0.0, 1.5, 0.0, 0.0])
    velocity_box(vmax, 1, q, lower, upper, margin, eta, lo, hi)
    assert hi[1] == 1.5
    # at the limit: nothing more towards it
    velocity_box(vmax, 1, np.array([1.0, 0.0, 0.0]), lower, upper, margin, np.zeros(4), lo, hi)
    assert hi[1] == 0.0 and lo[1] == -2.0


def test_the_compiled_functions_are_the_python_ones() -> None:
    rng = np.random.default_rng(5)
    for _ in range(300):
        J_p, J_o, s, lo, hi, eta0 = problem(rng)
        a, b = eta0.copy(), eta0.copy()
        ca = _saturate_python(J_p, J_o, s, lo, hi, a)
        cb = saturate(J_p, J_o, s, lo, hi, b)
        assert a.tobytes() == b.tobytes() and ca == cb
        m = J_p.shape[1] - 2
        q = rng.uniform(-1.2, 1.2, m)
        args = (hi, 2, q, -np.ones(m), np.ones(m), np.full(m, 0.2), eta0)
        out_a, out_b = (np.empty(m + 2), np.empty(m + 2)), (np.empty(m + 2), np.empty(m + 2))
        _box_python(*args, *out_a)
        velocity_box(*args, *out_b)
        assert all(x.tobytes() == y.tobytes() for x, y in zip(out_a, out_b))


def test_the_scratch_of_work_sizes_suffices_and_its_contents_do_not_matter(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The whole solver run as Python (numpy checks every index, numba does not) on
    scratch of exactly :func:`work_sizes`, poisoned: the same bits as fresh scratch."""
    rng = np.random.default_rng(6)
    cases = []
    for n in (1, 2, 3, 5, 8, 13, 21, 34):
        for _ in range(5):
            J_p, J_o, s, lo, hi, eta0 = problem(rng, n)
            s[:] = np.where(rng.random(n) < 0.1, s, np.maximum(s, 0.05))  # mostly active
            fresh = eta0.copy()
            c = saturate(J_p, J_o, s, lo, hi, fresh)  # compiled, before the patches below
            cases.append(((J_p, J_o, s, lo, hi, eta0), fresh, c))
    assert sum(c < 1.0 for _, _, c in cases) > 20  # the solver really ran
    for name in ("_worst_ratio", "_normal_matrix", "_cholesky_solve", "_free_optimum",
                 "_step_towards", "_to_release", "_box_least_squares", "saturate_in"):
        monkeypatch.setattr(saturation, name, getattr(saturation, name).py_func)
    for (J_p, J_o, s, lo, hi, eta0), fresh, c in cases:
        nw, ni = saturation.work_sizes.py_func(eta0.shape[0])
        work, iwork = np.full(nw, np.nan), rng.integers(-5, 5, ni)
        ours = eta0.copy()
        assert saturation.saturate_in(J_p, J_o, s, lo, hi, ours, work, iwork) == c
        assert ours.tobytes() == fresh.tobytes()
