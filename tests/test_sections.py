"""W(eps) for k sections: extremes, continuity, the k = 2 identity, tables."""

from __future__ import annotations

import numpy as np
import pytest

from mmteleop.sections import (
    ActivationTable,
    SectionWeighting,
    input_activations,
    section_activations,
)
from mmteleop.weighting import WeightParams, activations, section_activation

EPS = np.linspace(0.0, 1.0, 2001)


@pytest.mark.parametrize("k", [2, 3, 4, 7])
@pytest.mark.parametrize("rule", ["sequential", "bumps"])
def test_extremes_deactivate_every_other_section_exactly(k: int, rule: str) -> None:
    s0, s1 = section_activations(0.0, k, rule=rule), section_activations(1.0, k, rule=rule)
    assert s0[0] == 1.0 and np.all(s0[1:] == 0.0)
    assert s1[-1] == 1.0 and np.all(s1[:-1] == 0.0)


@pytest.mark.parametrize("k", [3, 4, 7])
def test_sequential_nodes_move_one_section_only(k: int) -> None:
    for i in range(k):
        s = section_activations(i / (k - 1), k)
        expected = np.zeros(k)
        expected[i] = 1.0
        np.testing.assert_allclose(s, expected, atol=1e-12)


@pytest.mark.parametrize("k", [2, 3, 5])
@pytest.mark.parametrize("rule", ["sequential", "bumps"])
def test_continuous_and_bounded(k: int, rule: str) -> None:
    acts = np.array([section_activations(e, k, rule=rule) for e in EPS])
    assert np.all(acts >= 0.0) and np.all(acts <= 1.0)
    # the steepest part of the paper's f_2 hand-over has slope ~ 1.9 * (k-1)
    step = EPS[1] - EPS[0]
    assert np.max(np.abs(np.diff(acts, axis=0))) < 3.0 * (k - 1) * step
    # no two non-neighbouring sections are ever active together (sequential, bumps)
    for row in acts:
        on = np.flatnonzero(row > 0.0)
        assert on.size <= 2 and (on.size < 2 or on[1] - on[0] == 1)


def test_continuous_across_the_nodes_from_both_sides() -> None:
    k = 4
    for i in range(1, k - 1):
        node = i / (k - 1)
        left = section_activations(np.nextafter(node, 0.0), k)
        right = section_activations(np.nextafter(node, 1.0), k)
        np.testing.assert_allclose(left, right, atol=1e-9)


def test_k2_is_todays_rule_bit_for_bit() -> None:
    for p in (WeightParams(), WeightParams(a2=5.0, b1=0.5, b2=0.5)):
        for e in np.concatenate([EPS, [0.4, 0.6, 1e-300, 1 - 1e-16]]):
            s = section_activations(float(e), 2, p)
            ref = section_activation(float(e), p)
            assert s[0] == ref[0] and s[1] == ref[1]  # exact, not approx
            s_in = SectionWeighting((2, 8), params=p).inputs(float(e))
            assert np.array_equal(s_in, activations(float(e), p))


def test_interval_hand_over_uses_the_papers_shape() -> None:
    """On interval i the pair (i, i+1) follows (s_platform(t), s_arm(t)), t local."""
    k = 3
    for t in (0.1, 0.4, 0.6, 0.9):
        s = section_activations((1 + t) / 2, k)
        ref = section_activation(t)
        assert s[0] == 0.0
        assert s[1] == pytest.approx(ref[0], abs=1e-12)
        assert s[2] == pytest.approx(ref[1], abs=1e-12)


def test_tables_override_one_section() -> None:
    table = ActivationTable.from_points([[0, 0.2], [0.5, 1.0], [1, 0.0]])
    w = SectionWeighting((2, 1, 7), tables=(None, table, None))
    assert w.sections(0.25)[1] == pytest.approx(0.6)
    assert w.sections(0.0)[0] == 1.0
    assert w.inputs(0.25).shape == (10,)
    two = SectionWeighting((2, 8), tables=(None, ActivationTable.from_points([[0, 0.3], [1, 0.3]])))
    assert np.array_equal(two.sections(0.0), [1.0, 0.3])  # k = 2 takes tables too


@pytest.mark.parametrize(
    "points",
    [[[0, 1]], [[0.1, 1], [1, 0]], [[0, 1], [0.5, 2.0], [1, 0]], [[0, 1], [0, 0], [1, 0]]],
)
def test_bad_tables_are_rejected(points: list[list[float]]) -> None:
    with pytest.raises(ValueError):
        ActivationTable.from_points(points)


def test_bad_arguments() -> None:
    with pytest.raises(ValueError, match="k >= 2"):
        section_activations(0.5, 1)
    with pytest.raises(ValueError, match="unknown weighting rule"):
        section_activations(0.5, 3, rule="nope")
    with pytest.raises(ValueError):
        SectionWeighting((2,))
    np.testing.assert_array_equal(input_activations(np.array([1.0, 0.5]), (2, 3)),
                                  [1, 1, 0.5, 0.5, 0.5])
