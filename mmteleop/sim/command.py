"""What the operator (or a scenario) asks of the robot for one step: :class:`Command`.

A value of its own module, without the simulation's kernels, so that the page's process
(which reads the loop's command from the exchange) loads neither Pinocchio nor numba
(issue 23).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["Command"]


@dataclass(frozen=True)
class Command:
    """What the operator (or a scenario) asks of the robot for one control step.

    Attributes:
        p_world_target: Desired operating-end position ``x_rd`` [m], shape (3,).
        q_world_target: Desired orientation, unit quaternion wxyz, shape (4,).
        eps: Weighting variable in [0, 1]: 0 platform, 1 arm. Ignored while the
            simulation has an ``eps`` policy (which may read it as ``eps_command``).
        v_y: Lateral slip velocity to inject this step (a disturbance, eq. 4) [m/s];
            added to the simulation's :class:`SlipModel`, if any.
        eps_source: Where ``eps`` came from (recorded as ``StepState.eps_source``).
    """

    p_world_target: np.ndarray
    q_world_target: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0, 0.0]))
    eps: float = 0.0
    v_y: float = 0.0
    eps_source: str = "manual"
