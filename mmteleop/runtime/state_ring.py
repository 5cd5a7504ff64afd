"""The state ring of the exchange (:mod:`~mmteleop.runtime.exchange`): every step's
:class:`~mmteleop.state.StepState` as a fixed-width row of float64, one seqlocked row per
step, written by the loop's process, read by the page's.

This module must not import viser.
"""

from __future__ import annotations

import math

import numpy as np

from mmteleop.runtime.fence import FENCES_NEEDED, load_fence
from mmteleop.runtime.history import HistorySnapshot
from mmteleop.state import StepState
from mmteleop.state_fields import RowLayout, layout


def state_width(n_joints: int, state_class: type[StepState] = StepState) -> int:
    """Float64 words of one packed state: one per number (a string field's code too),
    each vector's entries (``q``, ``dq``: ``n_joints`` each); from the field table
    (:mod:`mmteleop.state_fields`)."""
    return layout(state_class).row(int(n_joints)).width


def _row_layout(width: int, state_class: type[StepState]) -> RowLayout:
    """The row layout of a row of ``width`` words (the joints follow from it)."""
    fields = layout(state_class).fields
    fixed = sum(f.width(0) for f in fields if f.kind == "vector") + sum(
        1 for f in fields if f.kind != "vector")
    per_joint = sum(1 for f in fields if f.kind == "vector" and f.size is None)
    return layout(state_class).row((width - fixed) // max(1, per_joint))


def pack_state(s: StepState, out: np.ndarray) -> None:
    """Write ``s`` into the row ``out`` (shape ``(state_width(n),)``; a string field as
    its index in the field's codes, -1 for another value)."""
    _row_layout(out.shape[0], type(s)).pack(s, out)


def unpack_state(row: np.ndarray, n_joints: int,
                 state_class: type[StepState] = StepState) -> StepState:
    """Inverse of :func:`pack_state` (a copy: ``row`` may be reused at once; a string
    field's unknown code reads back as its default)."""
    return state_class(**layout(state_class).row(int(n_joints)).unpack(row))


def history_from_rows(rows: np.ndarray, n_joints: int,
                      state_class: type[StepState] = StepState) -> HistorySnapshot:
    """The :class:`~mmteleop.runtime.history.HistorySnapshot` of packed rows (n, width):
    the fields the table marks for the history."""
    row = layout(state_class).row(int(n_joints))
    rows = np.asarray(rows, dtype=float).reshape(-1, row.width)
    slots = {f.name: sl for f, sl in row.slots}  # (the row's order is not the table's)
    columns = {}
    for f in layout(state_class).history:
        sl = slots[f.name]
        columns[f.name] = rows[:, sl].copy() if f.kind == "vector" else rows[:, sl.start].copy()
    return HistorySnapshot(columns)


class StateRing:
    """Every step's state, the newest ``slots`` of them, one seqlocked row per step.

    Step ``n`` (counted from 0) lives in row ``n % slots``; its sequence word is
    ``2n + 1`` while being written and ``2n + 2`` once written. Single writer (the
    loop), any number of readers.

    Args:
        seq: Sequence words, (slots,).
        rows: Packed states, (slots, width).
        n_joints: Joints per state.
        fences: Fence the seqlock's steps (:mod:`~mmteleop.runtime.fence`).
        state_class: The class of the states (its field table gives the row).
    """

    def __init__(self, seq: np.ndarray, rows: np.ndarray, n_joints: int,
                 fences: bool = FENCES_NEEDED,
                 state_class: type[StepState] = StepState) -> None:
        self.seq, self.rows, self.n_joints = seq, rows, int(n_joints)
        self.state_class = state_class
        self.layout = layout(state_class).row(self.n_joints)
        self.slots = int(seq.shape[0])
        self.head = np.zeros(1, dtype=np.int64)  # the segment puts its header word here
        self._fence = load_fence() if fences else None
        """Called between a seqlock's steps where the machine may reorder them
        (:mod:`~mmteleop.runtime.fence`); None on x86."""

    @property
    def count(self) -> int:
        """Steps published so far (the newest is step ``count - 1``)."""
        return int(self.head[0])

    def write(self, n: int, state: StepState) -> None:
        """Publish step ``n`` (the writer's count, from 0; one call per step)."""
        i = n % self.slots
        f = self._fence
        self.seq[i] = 2 * n + 1
        if f is not None:
            f()
        self.layout.pack(state, self.rows[i])
        if f is not None:
            f()
        self.seq[i] = 2 * n + 2
        if f is not None:
            f()
        self.head[0] = n + 1

    def read_row(self, n: int) -> np.ndarray | None:
        """A copy of step ``n``'s row, or None if it is not (or no longer) in the ring
        or was being rewritten while copied."""
        if n < 0:
            return None
        i = n % self.slots
        want = 2 * n + 2
        f = self._fence
        if f is not None:
            f()  # after the caller's read of the head
        if self.seq[i] != want:
            return None
        if f is not None:
            f()
        row = self.rows[i].copy()
        if f is not None:
            f()
        return row if self.seq[i] == want else None

    def read(self, n: int) -> StepState | None:
        """Step ``n``'s state (see :meth:`read_row`)."""
        row = self.read_row(n)
        return None if row is None else self.state_class(**self.layout.unpack(row))

    def read_many(self, steps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Copies of the rows of ``steps`` (ints): ``(rows, ok)``, ``ok[k]`` False where
        step ``steps[k]`` was not whole in the ring (see :meth:`read_row`)."""
        steps = np.asarray(steps, dtype=np.int64)
        idx = steps % self.slots
        want = 2 * steps + 2
        f = self._fence
        if f is not None:
            f()
        before = self.seq[idx] == want
        if f is not None:
            f()
        rows = self.rows[idx]  # fancy indexing: a copy
        if f is not None:
            f()
        ok = before & (self.seq[idx] == want) & (steps >= 0)
        return rows, ok


def ring_slots_for(rate: float, history_seconds: float) -> int:
    """Ring slots that keep ``history_seconds`` (plus a second) of steps at ``rate``
    [Hz], rounded up to a power of two, at least 1024."""
    need = max(1024, math.ceil((history_seconds + 1.0) * rate))
    return 1 << (need - 1).bit_length()
