"""An observable out-of-reach criterion on the windowed history."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from mmteleop.runtime.history import HistorySnapshot


@dataclass(frozen=True)
class ReachCheck:
    """Whether the target looks out of reach (see :func:`reach_check`).

    Attributes:
        out_of_reach: The criterion holds.
        error: ``|e_p|`` at the newest sample [m].
        progress: How much ``|e_p|`` shrank over the window [m] (negative: it grew).
        window: Simulated time the criterion looked back [s].
    """

    out_of_reach: bool
    error: float
    progress: float
    window: float


def reach_check(
    snap: HistorySnapshot,
    *,
    window: float = 2.0,
    min_error: float = 0.02,
    min_progress: float = 0.005,
) -> ReachCheck:
    """Is the target out of reach? A deliberately simple, observable criterion.

    The target counts as *out of reach* when, over the last ``window`` seconds of
    simulated time, (1) the target did not move, (2) the position error is still at
    least ``min_error`` and (3) it shrank by less than ``min_progress``. That is: the
    controller has stopped making progress towards a target it has not reached —
    beyond the arm's reach (stretched arm, singularity damping), at a joint limit, or
    unreachable with the current ``eps`` (e.g. a height change with the platform alone).
    It needs no model of the workspace, so it also holds for targets the controller
    merely approaches very slowly; it cannot see targets inside the robot's own body
    (the controller does not model collisions and reaches them).

    Args:
        snap: The windowed history (oldest first).
        window: Look-back [s].
        min_error: Smallest error that counts as "not reached" [m].
        min_progress: Smallest decrease of the error over the window that counts as
            progress [m].
    """
    n = len(snap)
    if n < 2 or not float(snap.t[-1]) - float(snap.t[0]) >= window:
        err = float(np.linalg.norm(snap.e_p[-1])) if n else 0.0
        return ReachCheck(False, err, 0.0, window)
    first = int(np.searchsorted(snap.t, float(snap.t[-1]) - window, side="left"))
    errs = np.linalg.norm(snap.e_p[first:], axis=1)
    targets = snap.p_world_target[first:]
    still = bool(np.all(np.abs(targets - targets[-1]) < 1e-9))
    err = float(errs[-1])
    progress = float(errs[0] - errs[-1])
    out = still and err >= min_error and progress < min_progress and bool(np.all(np.isfinite(errs)))
    return ReachCheck(out, err, progress, window)
