"""The ghosts' dashed lines over the live charts (:data:`mmteleop_app.plots.Overlay`):
per ghost ``|e_p|``, ``|e_v|``, the platform's ``v_x`` and the arm's ``|qdot|``, in the
ghost's colour, sampled at the robot's history times."""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
import viser.uplot

from mmteleop.runtime import HistorySnapshot

from .ghost_scene import ghost_hex
from .plots import PLOTS

DASH = (6.0, 4.0)
"""uPlot dash pattern of the ghosts' lines [px on, px off]."""

_QUANTITIES: tuple[tuple[str, Callable[[HistorySnapshot], np.ndarray]] | None, ...] = (
    ("|e_p|", lambda s: np.linalg.norm(s.e_p, axis=1)),
    ("|e_v|", lambda s: np.linalg.norm(s.e_o, axis=1)),
    ("v_x", lambda s: s.v_x),
    ("|q̇|", lambda s: np.linalg.norm(s.dq, axis=1)),
    None,  # eps: the ghosts share the robot's
)
assert len(_QUANTITIES) == len(PLOTS)


def _at(t: np.ndarray, snap: HistorySnapshot, y: np.ndarray) -> np.ndarray:
    """``y`` (sampled at ``snap.t``) at the times ``t``; zeros without samples."""
    if len(snap) == 0:
        return np.zeros_like(t)
    return np.interp(t, snap.t, y)


def ghost_overlay(ghosts: Callable[[], Sequence[tuple[str, HistorySnapshot]]]) -> Callable[
        [HistorySnapshot], list[list[tuple[viser.uplot.Series, np.ndarray]]]]:
    """The :data:`~mmteleop_app.plots.Overlay` of ghosts given as ``(name, history)``
    (the live loop's, or recordings' in a replay), read at each call."""

    def overlay(snap: HistorySnapshot) -> list[list[tuple[viser.uplot.Series, np.ndarray]]]:
        out: list[list[tuple[viser.uplot.Series, np.ndarray]]] = [[] for _ in PLOTS]
        for slot, (name, hist) in enumerate(ghosts()):
            color = ghost_hex(slot)
            for k, quantity in enumerate(_QUANTITIES):
                if quantity is None:
                    continue
                label, extract = quantity
                series = viser.uplot.Series(label=f"{label} {name}", stroke=color, width=1.5,
                                            dash=DASH)
                out[k].append((series, _at(snap.t, hist, extract(hist))))
        return out

    return overlay


def overlay_labels(series: Sequence[viser.uplot.Series]) -> list[str]:
    """The labels of the dashed series among ``series`` (for tests and the page)."""
    return [str(s.get("label")) for s in series if s.get("dash")]
