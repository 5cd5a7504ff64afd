"""The literal readings of eq. 17 that :mod:`mmteleop.weighting` departs from (numpy).

Each is :class:`~mmteleop.control.reference.ReferenceController` (eq. 17 in numpy)
with other activations ``s`` (the diagonal of ``W^{-1}``, eqs. 15-16) and undamped
pseudo-inverses (``lambda_p = lambda_o = lambda_N = 0``, no singularity damping):

* :class:`ExactPinvController` -- the paper's weights (eqs. 10-11, with the Section-3
  assignment of departure 1) in the exact weighted pseudo-inverse
  ``W^{-1} J^T (J W^{-1} J^T)^{-1}`` (eq. 15): ``s_i = 1/w_i``, never 0, so a section
  is never switched off (departure 2 of docs/paper-departures.md);
* :class:`LiteralController` -- eq. 17 as printed: also eq. 9's assignment, ``f_1``
  (eq. 10) on the platform and ``f_2`` (eq. 11) on the arm (departure 1);
* :class:`UnweightedController` -- plain Moore-Penrose pseudo-inverses (``W = I``),
  ``eps`` ignored: what the weighting adds.

The joint-limit fading and velocity limits of the settings still apply (the
simulation's own safety), as for the default controller.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from mmteleop.control.reference import ReferenceController
from mmteleop.control.settings import ControllerSettings, Gains
from mmteleop.model import RobotModel
from mmteleop.weighting import clamp_eps

__all__ = [
    "ExactPinvController",
    "LiteralController",
    "UnweightedController",
    "exact_settings",
]


def exact_settings(settings: ControllerSettings | None = None) -> ControllerSettings:
    """``settings`` with exact pseudo-inverses: every damping 0, the paper's ``s = 1/w``.

    Joint limits, velocity limits and the tertiary objective are kept; the
    singularity damping is dropped (it would raise ``lambda_N`` above 0).
    """
    base = settings or ControllerSettings()
    return replace(
        base, damping_p=0.0, damping_o=0.0, damping_null=0.0, singularity=None,
        weights=replace(base.weights, normalise=False),
    )


class _ExactBase(ReferenceController):
    """:class:`ReferenceController` on :func:`exact_settings`, whatever it is given."""

    def __init__(
        self,
        gains: Gains | None = None,
        settings: ControllerSettings | None = None,
        model: RobotModel | None = None,
    ) -> None:
        super().__init__(gains, exact_settings(settings), model)

    def _n_inputs(self) -> int:
        """The robot's number of inputs (the embedded robot's 10 without a model)."""
        return 10 if self.model is None else self.model.n_inputs


class ExactPinvController(_ExactBase):
    """Eq. 17 with the exact weighted pseudo-inverse of eq. 15 and ``s_i = 1/w_i(eps)``.

    Per step the minimum-``W``-norm solution of the two stacked tasks (where they
    are compatible): at ``eps = 0`` the arm's weight is 100, not infinite, so the arm
    still does what only it can do (the Z error is driven to 0).
    """


class LiteralController(_ExactBase):
    """Eq. 17 exactly as printed: eq. 9 (``f_1`` platform, ``f_2`` arm), eq. 15 exact.

    ``s_platform = 1/f_1(eps)``, ``s_arm = 1/f_2(eps)`` (eqs. 9-11): at ``eps = 0`` the
    platform has the large weight and the arm does the work, the opposite of Section 3.
    """

    def activations(self, eps: float) -> np.ndarray:
        """``1 / diag(W(eps))`` of eq. 9 read literally, shape (n,), read-only.

        Eq. 9 splits the robot into the platform (``alpha`` inputs: ``f_1``) and the
        manipulator (``beta`` inputs: ``f_2``); for a described robot the first section
        is the platform and every other section the manipulator.
        """
        eps = clamp_eps(eps)
        w = self.settings.weights
        first = self.model.description.section_sizes[0] if self.model is not None else 2
        s = np.full(self._n_inputs(), 1.0 / w.f2(eps))
        s[:first] = 1.0 / w.f1(eps)
        s.flags.writeable = False
        return s


class UnweightedController(_ExactBase):
    """Eq. 17 with plain Moore-Penrose pseudo-inverses (``W = I``); ``eps`` is ignored."""

    def activations(self, eps: float) -> np.ndarray:
        """All ones, whatever ``eps``, shape (n,), read-only."""
        clamp_eps(eps)  # still reject a non-finite eps
        ones = np.ones(self._n_inputs())
        ones.flags.writeable = False
        return ones
