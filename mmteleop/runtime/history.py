"""The windowed history of step states: a ring buffer that other threads can read.

The control thread pushes a (decimated) :class:`~mmteleop.state.StepState` per sample;
plots, trails and :func:`~mmteleop.runtime.reach.reach_check` read a
:class:`HistorySnapshot`, a time-ordered copy. Its columns are the fields the state's
field table marks ``history=True`` (:mod:`mmteleop.state_fields`).
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np

from mmteleop.state import StepState
from mmteleop.state_fields import StateColumns, layout


@dataclass(frozen=True)
class HistorySnapshot(StateColumns):
    """A copy of the windowed history, oldest sample first (``n`` samples).

    One column per history field of the table, as attributes: for
    :class:`~mmteleop.state.StepState` ``t``, ``eps`` (n,), ``p_world_target``,
    ``p_world_ee``, ``e_p``, ``e_o``, ``base`` (n, 3), ``v_x``, ``omega``, ``v_y`` (n,)
    and ``dq`` (n, 8) (a described robot's section joints: (n, m)); units as in the
    state.
    """

    @classmethod
    def from_states(cls, states: list[StepState]) -> HistorySnapshot:
        """Build a snapshot from a list of states (e.g. a recording)."""
        buf = History(max(1, len(states)), len(states[0].dq) if states else 8,
                      type(states[0]) if states else StepState)
        for s in states:
            buf.push(s)
        return buf.snapshot()


class History:
    """Preallocated ring buffer of step states, readable from other threads.

    Args:
        capacity: Number of samples kept (older ones are overwritten).
        n_joints: Section joints of the robot (the length of its per-joint fields).
        state_class: The class of the states (its field table gives the columns).
    """

    def __init__(self, capacity: int, n_joints: int = 8,
                 state_class: type[StepState] = StepState) -> None:
        if capacity < 1:
            raise ValueError("history capacity must be >= 1")
        self.capacity = int(capacity)
        fields = layout(state_class).history
        self._arrays = {f.name: np.zeros((self.capacity, f.width(n_joints))
                                         if f.kind == "vector" else (self.capacity,))
                        for f in fields}
        self._columns = tuple(self._arrays.items())
        self._head = 0  # next write index
        self._count = 0
        self._lock = threading.Lock()

    def push(self, s: StepState) -> None:
        """Append one state (overwrites the oldest when full)."""
        with self._lock:
            i = self._head
            for name, array in self._columns:
                array[i] = getattr(s, name)
            self._head = (i + 1) % self.capacity
            self._count = min(self._count + 1, self.capacity)

    def clear(self) -> None:
        """Forget all samples."""
        with self._lock:
            self._head = 0
            self._count = 0

    def __len__(self) -> int:
        return self._count

    def snapshot(self) -> HistorySnapshot:
        """Copy of the buffer in time order."""
        with self._lock:
            n, head = self._count, self._head
            start = (head - n) % self.capacity
            idx = (start + np.arange(n)) % self.capacity
            return HistorySnapshot({k: v[idx] for k, v in self._arrays.items()})
