"""The weighting matrix ``W(eps)`` of eqs. 9-11 and the section activations derived from it.

Sections: the platform (inputs ``v_x, omega``) and the arm (``qdot_1 .. qdot_8``).
``eps = 0`` gives the work to the platform, ``eps = 1`` to the arm (Section 3).

Two departures from the paper's text, both documented in docs/paper-departures.md:

* **Assignment (eq. 9).** Eq. 9 puts the decreasing ``f_1`` on the platform. With the
  pseudo-inverse of eq. 15 a *large* weight freezes an input, so read literally the
  platform would be frozen at ``eps = 0``, the opposite of Section 3. We follow
  Section 3: the arm gets ``f_1`` (large at ``eps = 0``), the platform ``f_2`` (large
  at ``eps = 1``).
* **Normalised activations.** A finite weight never switches a section off: whatever
  the task needs and only that section can do (the Z error at ``eps = 0``), an exact
  weighted pseudo-inverse still does with it. We therefore use the *activation*
  ``s_i(eps) in [0, 1]``, the inverse weight rescaled affinely so that it is exactly 1
  at the extreme where the section is fully on and exactly 0 at the other extreme:

  ``s_i(eps) = (1/w_i(eps) - 1/w_i^off) / (1/w_i^on - 1/w_i^off)``

  and use ``diag(s)`` in place of ``W^{-1}`` in a damped form of eqs. 15-16
  (see :mod:`mmteleop.pseudoinverse`). It keeps the paper's functions' shape and is
  continuous in ``eps``; ``s_i = 0`` is an infinite weight.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from mmteleop.robot.joints import ARM_INPUTS, N_INPUTS, PLATFORM_INPUTS


@dataclass(frozen=True)
class WeightParams:
    """Constants of the cost functions of eqs. 10-11 and how the sections use them.

    ``f_1(eps) = 1 / (b_1 eps + b_2)`` (eq. 10) is decreasing: ``f_1(0) = 1/b_2`` large,
    ``f_1(1) = 1 / (b_1 + b_2)`` = 1 by default. ``f_2(eps) = a_1 exp(a_2 eps + a_3) + 1``
    (eq. 11) is increasing: about 1 at ``eps = 0`` and large at ``eps = 1``. The defaults
    give both a range of 1 to 100.

    Attributes:
        b1: Slope of ``1/f_1`` (eq. 10).
        b2: Offset of ``1/f_1`` (eq. 10), > 0.
        a1: Scale of the exponential of ``f_2`` (eq. 11), > 0.
        a2: Rate of the exponential of ``f_2`` (eq. 11).
        a3: Offset in the exponent of ``f_2`` (eq. 11).
        platform_inputs: Indices of ``eta`` that form the platform section.
        arm_inputs: Indices of ``eta`` that form the arm section.
        normalise: If True (default) use the normalised activations described in the
            module docstring; if False use ``s_i = 1/w_i`` as in eq. 15 literally
            (sections are never fully off; kept to show why we normalise).
    """

    b1: float = 0.99
    b2: float = 0.01
    a1: float = 0.01
    a2: float = math.log(9900.0)
    a3: float = 0.0
    platform_inputs: tuple[int, ...] = tuple(range(N_INPUTS))[PLATFORM_INPUTS]
    arm_inputs: tuple[int, ...] = tuple(range(N_INPUTS))[ARM_INPUTS]
    normalise: bool = True

    def __post_init__(self) -> None:
        values = (self.b1, self.b2, self.a1, self.a2, self.a3)
        if not all(math.isfinite(v) for v in values):
            raise ValueError("weight constants must be finite")
        if self.b2 <= 0.0 or self.b1 + self.b2 <= 0.0:
            raise ValueError("f_1 needs b2 > 0 and b1 + b2 > 0 so that it stays positive")
        if self.a1 <= 0.0:
            raise ValueError("f_2 needs a1 > 0")
        if self.f1(0.0) <= self.f1(1.0) or self.f2(1.0) <= self.f2(0.0):
            raise ValueError("f_1 must decrease and f_2 increase on [0, 1] (b1 > 0, a2 > 0)")
        both = set(self.platform_inputs) | set(self.arm_inputs)
        if set(self.platform_inputs) & set(self.arm_inputs) or not both <= set(range(N_INPUTS)):
            raise ValueError("platform and arm sections must be disjoint input indices 0..9")

    def f1(self, eps: float) -> float:
        """Eq. 10: ``1 / (b_1 eps + b_2)``, decreasing (the arm's weight)."""
        return 1.0 / (self.b1 * eps + self.b2)

    def f2(self, eps: float) -> float:
        """Eq. 11: ``a_1 exp(a_2 eps + a_3) + 1``, increasing (the platform's weight)."""
        return self.a1 * math.exp(self.a2 * eps + self.a3) + 1.0


def clamp_eps(eps: float) -> float:
    """``eps`` clamped to [0, 1].

    Raises:
        ValueError: ``eps`` is not a finite number.
    """
    eps = float(eps)
    if not math.isfinite(eps):
        raise ValueError(f"eps must be a finite number, got {eps!r}")
    return min(1.0, max(0.0, eps))


def weights(eps: float, params: WeightParams | None = None) -> np.ndarray:
    """Diagonal of ``W(eps)`` (eq. 9, with the Section-3 assignment), shape (10,)."""
    p = params or WeightParams()
    eps = clamp_eps(eps)
    w = np.ones(N_INPUTS)
    w[list(p.platform_inputs)] = p.f2(eps)
    w[list(p.arm_inputs)] = p.f1(eps)
    return w


def section_activation(eps: float, params: WeightParams | None = None) -> tuple[float, float]:
    """Activations ``(platform, arm)`` in [0, 1]: 1 fully active, 0 frozen."""
    p = params or WeightParams()
    eps = clamp_eps(eps)
    if not p.normalise:
        return 1.0 / p.f2(eps), 1.0 / p.f1(eps)
    platform = (1.0 / p.f2(eps) - 1.0 / p.f2(1.0)) / (1.0 / p.f2(0.0) - 1.0 / p.f2(1.0))
    arm = (1.0 / p.f1(eps) - 1.0 / p.f1(0.0)) / (1.0 / p.f1(1.0) - 1.0 / p.f1(0.0))
    return min(1.0, max(0.0, platform)), min(1.0, max(0.0, arm))


def activations(eps: float, params: WeightParams | None = None) -> np.ndarray:
    """Per-input activations ``s(eps)``, used as ``W^{-1}`` in eqs. 15-16, shape (10,).

    Inputs in neither section keep activation 1.
    """
    p = params or WeightParams()
    platform, arm = section_activation(eps, p)
    s = np.ones(N_INPUTS)
    s[list(p.platform_inputs)] = platform
    s[list(p.arm_inputs)] = arm
    return s


def activation_shares(activation: Sequence[float]) -> tuple[float, ...]:
    """Activations (``(platform, arm)``, or one per section of a described robot) as
    shares of their sum (equal shares if all are 0)."""
    total = sum(activation)
    if total <= 0.0:  # all frozen: not with the paper's functions
        return tuple(1.0 / len(activation) for _ in activation)
    return tuple(a / total for a in activation)


def shares_percent(activations: Sequence[float]) -> list[int]:
    """Each section's share of the motion [%]: its activation over the sum of all,
    rounded so that they add up to 100 (largest remainders; equal shares if all are 0)."""
    a = [max(0.0, float(x)) for x in activations]
    raw = [100.0 * share for share in activation_shares(a)]
    out = [int(r) for r in raw]
    for i in sorted(range(len(a)), key=lambda i: out[i] - raw[i])[: 100 - sum(out)]:
        out[i] += 1
    return out


def section_shares(eps: float, params: WeightParams | None = None) -> tuple[float, float]:
    """Each section's share of the motion, ``(platform, arm)``, summing to 1.

    The share is a section's activation (:func:`section_activation`) divided by the sum
    of both: what a user can read as "how the work is split" (the activations alone
    do not add up: 0.28 and 0.60 at ``eps = 0.6`` with the default constants).
    """
    platform, arm = activation_shares(section_activation(eps, params))
    return platform, arm
