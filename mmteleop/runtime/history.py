"""The windowed history of step states: a ring buffer that other threads can read.

The control thread pushes a (decimated) :class:`~mmteleop.state.StepState` per sample;
plots, trails and :func:`~mmteleop.runtime.reach.reach_check` read a
:class:`HistorySnapshot`, a time-ordered copy.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np

from mmteleop.state import StepState


@dataclass(frozen=True)
class HistorySnapshot:
    """A copy of the windowed history, oldest sample first (``n`` samples).

    Attributes:
        t: Simulated time [s], (n,).
        eps: Weighting variable, (n,).
        e_p: Position errors, (n, 3).
        e_o: Orientation errors ``e_v``, (n, 3).
        v_x: Platform forward velocity, (n,).
        omega: Platform yaw rate, (n,).
        v_y: Injected slip, (n,).
        dq: Arm joint velocities, (n, 8) (a described robot's section joints: (n, m)).
        base: Platform pose ``(x, y, phi)``, (n, 3).
        p_world_ee: Operating-end position, (n, 3).
        p_world_target: Target position, (n, 3).
    """

    t: np.ndarray
    eps: np.ndarray
    e_p: np.ndarray
    e_o: np.ndarray
    v_x: np.ndarray
    omega: np.ndarray
    v_y: np.ndarray
    dq: np.ndarray
    base: np.ndarray
    p_world_ee: np.ndarray
    p_world_target: np.ndarray

    def __len__(self) -> int:
        return int(self.t.shape[0])

    @classmethod
    def from_states(cls, states: list[StepState]) -> HistorySnapshot:
        """Build a snapshot from a list of states (e.g. a recording)."""
        buf = History(max(1, len(states)), len(states[0].dq) if states else 8)
        for s in states:
            buf.push(s)
        return buf.snapshot()


class History:
    """Preallocated ring buffer of step states, readable from other threads.

    Args:
        capacity: Number of samples kept (older ones are overwritten).
    """

    _SHAPES: dict[str, tuple[int, ...]] = {
        "t": (),
        "eps": (),
        "e_p": (3,),
        "e_o": (3,),
        "v_x": (),
        "omega": (),
        "v_y": (),
        "dq": (8,),
        "base": (3,),
        "p_world_ee": (3,),
        "p_world_target": (3,),
    }

    def __init__(self, capacity: int, n_joints: int = 8) -> None:
        if capacity < 1:
            raise ValueError("history capacity must be >= 1")
        self.capacity = int(capacity)
        shapes = dict(self._SHAPES, dq=(int(n_joints),))  # a described robot's joints
        self._arrays = {k: np.zeros((self.capacity, *s)) for k, s in shapes.items()}
        self._head = 0  # next write index
        self._count = 0
        self._lock = threading.Lock()

    def push(self, s: StepState) -> None:
        """Append one state (overwrites the oldest when full)."""
        with self._lock:
            i = self._head
            a = self._arrays
            a["t"][i] = s.t
            a["eps"][i] = s.eps
            a["e_p"][i] = s.e_p
            a["e_o"][i] = s.e_o
            a["v_x"][i] = s.v_x
            a["omega"][i] = s.omega
            a["v_y"][i] = s.v_y
            a["dq"][i] = s.dq
            a["base"][i] = s.base
            a["p_world_ee"][i] = s.p_world_ee
            a["p_world_target"][i] = s.p_world_target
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
            return HistorySnapshot(**{k: v[idx] for k, v in self._arrays.items()})
