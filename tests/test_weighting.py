"""W(eps) of eqs. 9-11 and the normalised section activations."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mmteleop.weighting import (
    WeightParams,
    activations,
    clamp_eps,
    section_activation,
    weights,
)

EPS = np.linspace(0.0, 1.0, 101)


def test_cost_functions_have_the_papers_shape() -> None:
    p = WeightParams()
    f1 = np.array([p.f1(e) for e in EPS])
    f2 = np.array([p.f2(e) for e in EPS])
    assert np.all(np.diff(f1) < 0) and np.all(np.diff(f2) > 0)
    # eq. 10: f_1 large at 0, unity at 1; eq. 11: about unity at 0, large at 1
    assert f1[0] == pytest.approx(1 / p.b2) and f1[-1] == pytest.approx(1.0)
    assert f2[0] == pytest.approx(p.a1 * math.exp(p.a3) + 1) and f2[0] < 1.05
    assert f2[-1] > 50


def test_section_3_assignment_large_weight_freezes() -> None:
    """eps = 0: the arm has the large weight (frozen); eps = 1: the platform has it."""
    w0, w1 = weights(0.0), weights(1.0)
    assert np.all(w0[2:] > 50 * w0[:2].max())
    assert np.all(w1[:2] > 50 * w1[2:].max())


def test_activations_are_exact_at_extremes_and_continuous() -> None:
    assert section_activation(0.0) == (1.0, 0.0)
    assert section_activation(1.0) == (0.0, 1.0)
    acts = np.array([section_activation(e) for e in EPS])
    assert np.all(np.diff(acts[:, 0]) < 0) and np.all(np.diff(acts[:, 1]) > 0)
    # continuous: no jump larger than the grid would allow for a smooth function
    assert np.max(np.abs(np.diff(acts, axis=0))) < 0.05
    s = activations(0.6)
    assert np.all(s[:2] == s[0]) and np.all(s[2:] == s[2])


def test_activation_is_the_affinely_rescaled_inverse_weight() -> None:
    p = WeightParams()
    for e in (0.1, 0.4, 0.6, 0.9):
        platform, arm = section_activation(e, p)
        inv = 1 / weights(e, p)
        inv0, inv1 = 1 / weights(0.0, p), 1 / weights(1.0, p)
        assert platform == pytest.approx((inv[0] - inv1[0]) / (inv0[0] - inv1[0]))
        assert arm == pytest.approx((inv[2] - inv0[2]) / (inv1[2] - inv0[2]))


def test_literal_mode_never_switches_a_section_off() -> None:
    p = WeightParams(normalise=False)
    platform, arm = section_activation(0.0, p)
    assert platform == pytest.approx(1 / p.f2(0.0)) and arm == pytest.approx(p.b2) and arm > 0


@pytest.mark.parametrize(
    "kwargs", [{"b2": 0.0}, {"a1": -1.0}, {"b1": -0.5}, {"a2": float("nan")},
               {"platform_inputs": (0, 1, 2)}]
)
def test_bad_constants_are_rejected(kwargs: dict) -> None:
    with pytest.raises(ValueError):
        WeightParams(**kwargs)


def test_eps_is_clamped_and_nan_rejected() -> None:
    assert clamp_eps(-3) == 0.0 and clamp_eps(7) == 1.0 and clamp_eps(0.25) == 0.25
    for bad in (float("nan"), float("inf")):
        with pytest.raises(ValueError, match="finite"):
            clamp_eps(bad)


def test_section_shares_sum_to_one_and_follow_the_activations() -> None:
    from mmteleop.weighting import section_shares

    assert section_shares(0.0) == (1.0, 0.0)
    assert section_shares(1.0) == (0.0, 1.0)
    for e in EPS:
        share = section_shares(e)
        act = section_activation(e)
        assert sum(share) == pytest.approx(1.0)
        assert share[0] * act[1] == pytest.approx(share[1] * act[0])  # same ratio
    # The numbers issue 16 found on the page at eps = 0.6: 28 % and 60 % -> 32 / 68.
    assert tuple(round(100 * a) for a in section_activation(0.6)) == (28, 60)
    assert tuple(round(100 * s) for s in section_shares(0.6)) == (32, 68)
    from mmteleop.weighting import activation_shares

    assert activation_shares((0.0, 0.0)) == (0.5, 0.5)
    platform = [section_shares(e)[0] for e in EPS]
    assert all(a >= b for a, b in zip(platform, platform[1:]))  # monotone in eps
