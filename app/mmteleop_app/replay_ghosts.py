"""Ghosts in a replay: other recordings of the same scenario (e.g. ``mmteleop compare``'s
``DIR/NAME.mcap``) drawn as ghost robots on the replay's timeline."""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np

from mmteleop.io import Recording
from mmteleop.io.metadata import RunMetadata
from mmteleop.runtime import HistorySnapshot
from mmteleop.state import StepState

from .ghost_scene import GHOST_RGB

MAX_REPLAY_GHOSTS = len(GHOST_RGB)
"""Most ghost recordings a replay shows."""
_PLOT_RATE = 20.0


def _session_time(t: np.ndarray, dt: float | None) -> np.ndarray:
    from .replay import session_time

    return session_time(t, dt)


def ghost_name(recording: Recording, fallback: str) -> str:
    """The controller a recording was made with (its ``"controller"`` metadata), else
    ``fallback`` (e.g. the file's stem)."""
    meta = recording.metadata.get("controller")
    if isinstance(meta, dict) and isinstance(meta.get("name"), str) and meta["name"]:
        return str(meta["name"])
    return fallback


@dataclasses.dataclass(frozen=True)
class ReplayGhost:
    """One ghost recording on the replay's session time.

    Attributes:
        name: Its label (the controller's name).
        states: Its states.
        t: Their session times [s] (as the replay's own, :func:`session_time`).
        snap: Its history, decimated to about 20 Hz, on session time.
    """

    name: str
    states: list[StepState]
    t: np.ndarray
    snap: HistorySnapshot

    @classmethod
    def from_recording(cls, recording: Recording, name: str) -> ReplayGhost:
        """Raises ValueError if the recording holds no states."""
        states = list(recording.states)
        if not states:
            raise ValueError(f"ghost {name}: the recording holds no states")
        dt = RunMetadata.from_metadata(dict(recording.metadata)).dt
        t = _session_time(np.array([s.t for s in states]), dt)
        duration = float(t[-1])
        rate = (len(states) - 1) / duration if duration > 0 else 1.0
        dec = max(1, round(rate / _PLOT_RATE))
        snap = HistorySnapshot.from_states(states[::dec]).replaced(t=t[::dec])
        return cls(name, states, t, snap)

    def state_at(self, t: float) -> StepState:
        """Its state at session time ``t`` (its last one after its end)."""
        i = int(np.searchsorted(self.t, t + 1e-9, side="right")) - 1
        return self.states[min(len(self.states) - 1, max(0, i))]

    def window(self, t0: float, t1: float) -> HistorySnapshot:
        """Its history between session times ``t0`` and ``t1``."""
        ts = self.snap.t
        lo = int(np.searchsorted(ts, t0, side="left"))
        hi = max(lo + 1, int(np.searchsorted(ts, t1, side="right")))
        return self.snap.sliced(slice(lo, hi))


def load_ghosts(recordings: Sequence[tuple[str, Recording]]) -> list[ReplayGhost]:
    """The ghosts of ``(fallback name, recording)`` pairs, at most
    :data:`MAX_REPLAY_GHOSTS`.

    Raises:
        ValueError: too many, or one holds no states.
    """
    if len(recordings) > MAX_REPLAY_GHOSTS:
        raise ValueError(f"at most {MAX_REPLAY_GHOSTS} ghost recordings")
    return [ReplayGhost.from_recording(rec, ghost_name(rec, fallback))
            for fallback, rec in recordings]
