"""``W(eps)`` for a robot of ``k >= 2`` sections: which section does the work at each ``eps``.

The paper (eqs. 9-11) has two sections, the platform and the arm; :mod:`mmteleop.weighting`
turns its weights into *activations* ``s in [0, 1]`` (1: fully on, 0: an infinite weight,
the section frozen; docs/paper-departures.md, departure 2). This module extends that to
``k`` sections ordered from the base to the tip:

* ``eps = 0``: only the first section moves; ``eps = 1``: only the last (every other
  activation exactly 0: the paper's true deactivation);
* continuous in ``eps`` in between;
* ``k = 2``: exactly :func:`mmteleop.weighting.section_activation` (the same floats).

**The default rule, ``"sequential"`` (a hand-over along the chain).** ``[0, 1]`` is cut
into ``k - 1`` equal intervals; on interval ``i`` (``eps`` from ``i/(k-1)`` to
``(i+1)/(k-1)``) the work passes from section ``i`` to section ``i + 1`` by the paper's
own two-section rule on the local variable ``t = (k-1) eps - i``: section ``i`` gets the
platform's activation ``s_platform(t)`` (eq. 11), section ``i + 1`` the arm's
``s_arm(t)`` (eq. 10), every other section 0. At the nodes ``eps = i/(k-1)`` only section
``i`` moves. At most two neighbouring sections move at once, so the operator always
knows which part of the robot answers. Why this and not a partition of unity of
overlapping bumps: see docs/robots.md.

**The alternative rule, ``"bumps"``:** hat functions ``s_i = max(0, 1 - |(k-1) eps - i|)``
(a partition of unity; for ``k = 2`` this is ``(1 - eps, eps)``, *not* the paper's rule).

**Per-section functions:** :class:`ActivationTable`, a piecewise-linear table of
``(eps, s)`` points for one section (a description's ``activation = [[0, 1], ...]``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from mmteleop.weighting import WeightParams, clamp_eps, section_activation

if TYPE_CHECKING:
    from mmteleop.robot.description import RobotDescription

__all__ = [
    "RULES",
    "ActivationTable",
    "SectionWeighting",
    "input_activations",
    "section_activations",
]

RULES = ("sequential", "bumps")
"""The built-in rules for ``k`` sections (``"sequential"`` is the default)."""


@dataclass(frozen=True)
class ActivationTable:
    """A section's activation as a piecewise-linear function of ``eps``.

    Attributes:
        eps: Breakpoints, strictly increasing, the first 0 and the last 1.
        s: Activations at the breakpoints, each in [0, 1].
    """

    eps: tuple[float, ...]
    s: tuple[float, ...]

    def __post_init__(self) -> None:
        e, s = self.eps, self.s
        if len(e) < 2 or len(e) != len(s):
            raise ValueError("an activation table needs >= 2 (eps, s) points")
        if not all(math.isfinite(v) for v in (*e, *s)):
            raise ValueError("an activation table's values must be finite")
        if e[0] != 0.0 or e[-1] != 1.0 or any(b <= a for a, b in zip(e, e[1:])):
            raise ValueError("an activation table's eps must rise strictly from 0 to 1")
        if not all(0.0 <= v <= 1.0 for v in s):
            raise ValueError("an activation table's s values must lie in [0, 1]")

    @classmethod
    def from_points(cls, points: Sequence[Sequence[float]]) -> ActivationTable:
        """From ``[[eps_0, s_0], [eps_1, s_1], ...]`` (a TOML array of pairs)."""
        if any(len(p) != 2 for p in points):
            raise ValueError("an activation table is a list of [eps, s] pairs")
        return cls(tuple(float(p[0]) for p in points), tuple(float(p[1]) for p in points))

    def __call__(self, eps: float) -> float:
        """The activation at ``eps`` (clamped to [0, 1]), linear between breakpoints."""
        return float(np.interp(clamp_eps(eps), self.eps, self.s))


def _sequential(eps: float, k: int, params: WeightParams) -> np.ndarray:
    s = np.zeros(k)
    if eps >= 1.0:
        s[k - 1] = 1.0
        return s
    x = (k - 1) * eps
    i = min(int(math.floor(x)), k - 2)
    t = x - i  # in [0, 1)
    s[i], s[i + 1] = section_activation(t, params)
    return s


def _bumps(eps: float, k: int) -> np.ndarray:
    x = (k - 1) * eps
    return np.array([max(0.0, 1.0 - abs(x - i)) for i in range(k)])


def section_activations(
    eps: float,
    k: int,
    params: WeightParams | None = None,
    rule: str = "sequential",
    tables: Sequence[ActivationTable | None] | None = None,
) -> np.ndarray:
    """Activations of the ``k`` sections at ``eps``, base first, shape (k,).

    Args:
        eps: Weighting variable (clamped to [0, 1]).
        k: Number of sections, >= 2.
        params: The constants of eqs. 10-11 (the hand-over's shape); default
            :class:`~mmteleop.weighting.WeightParams`.
        rule: ``"sequential"`` (default) or ``"bumps"`` (module docstring).
        tables: Optional per-section :class:`ActivationTable` (None: the rule's value).

    Raises:
        ValueError: ``k < 2``, an unknown rule, ``tables`` of the wrong length or a
            non-finite ``eps``.
    """
    if k < 2:
        raise ValueError(f"W(eps) needs k >= 2 sections, got {k}")
    p = params or WeightParams()
    eps = clamp_eps(eps)
    if rule == "sequential":
        # k = 2: the paper's rule, the same floats
        s = np.array(section_activation(eps, p)) if k == 2 else _sequential(eps, k, p)
    elif rule == "bumps":
        s = _bumps(eps, k)
    else:
        raise ValueError(f"unknown weighting rule {rule!r}; expected one of {list(RULES)}")
    if tables is not None:
        if len(tables) != k:
            raise ValueError(f"expected {k} activation tables (or None), got {len(tables)}")
        for i, table in enumerate(tables):
            if table is not None:
                s[i] = table(eps)
    return s


def input_activations(section_s: np.ndarray, sizes: Sequence[int]) -> np.ndarray:
    """Per-input activations ``s(eps)`` (the diagonal of ``W^{-1}``), shape (sum(sizes),).

    Args:
        section_s: One activation per section, shape (k,).
        sizes: Number of inputs of each section, in the same order.
    """
    return np.repeat(np.asarray(section_s, dtype=float), np.asarray(sizes, dtype=int))


@dataclass(frozen=True)
class SectionWeighting:
    """How a robot's ``k`` sections share the work: the rule, the sizes, the tables.

    Attributes:
        sizes: Number of inputs of each section, base first (k >= 2 entries, each >= 1).
        rule: ``"sequential"`` or ``"bumps"``.
        params: Constants of eqs. 10-11.
        tables: Per-section tables (None entries: the rule's value), or None.
    """

    sizes: tuple[int, ...]
    rule: str = "sequential"
    params: WeightParams = WeightParams()
    tables: tuple[ActivationTable | None, ...] | None = None

    def __post_init__(self) -> None:
        if len(self.sizes) < 2 or any(n < 1 for n in self.sizes):
            raise ValueError(f"need >= 2 sections of >= 1 input each, got sizes {self.sizes}")
        if self.rule not in RULES:
            raise ValueError(f"unknown weighting rule {self.rule!r}; expected one of {list(RULES)}")
        if self.tables is not None and len(self.tables) != len(self.sizes):
            raise ValueError("one activation table (or None) per section")

    @classmethod
    def for_description(
        cls, description: RobotDescription, params: WeightParams | None = None
    ) -> SectionWeighting:
        """A robot's ``W(eps)``: its sections, its rule and its activation tables.

        For the embedded robot (two sections, no tables) this is the paper's rule of
        :mod:`mmteleop.weighting`, the same floats.
        """
        tables = tuple(
            None if s.activation is None else ActivationTable.from_points(s.activation)
            for s in description.all_sections
        )
        return cls(
            sizes=description.section_sizes, rule=description.rule,
            params=params or WeightParams(),
            tables=tables if any(t is not None for t in tables) else None,
        )

    @property
    def k(self) -> int:
        """Number of sections."""
        return len(self.sizes)

    def sections(self, eps: float) -> np.ndarray:
        """:func:`section_activations` for this robot, shape (k,)."""
        return section_activations(eps, self.k, self.params, self.rule, self.tables)

    def inputs(self, eps: float) -> np.ndarray:
        """Per-input activations, shape (sum(sizes),)."""
        return input_activations(self.sections(eps), self.sizes)
