"""The state ring of the exchange (:mod:`~mmteleop.runtime.exchange`): every step's
:class:`~mmteleop.state.StepState` as a fixed-width row of float64, one seqlocked row per
step, written by the loop's process, read by the page's.

This module must not import viser.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from mmteleop.runtime.fence import FENCES_NEEDED, load_fence
from mmteleop.runtime.history import HistorySnapshot
from mmteleop.state import StepState

EPS_SOURCE_CODES = ("manual", "scripted", "reach", "manipulability")
"""``StepState.eps_source`` as a number in the ring (its index here; -1: another name,
read back as ``"manual"``)."""

_SCALARS = ("t", "eps", "v_x", "omega", "v_y", "velocity_scale")
_VECTORS = (("p_world_target", 3), ("q_world_target", 4), ("p_world_ee", 3),
            ("q_world_ee", 4), ("e_p", 3), ("e_o", 3), ("base", 3))


def state_width(n_joints: int) -> int:
    """Float64 words of one packed state: 6 scalars, the source code, 23 vector
    entries, ``q`` and ``dq``."""
    return len(_SCALARS) + 1 + sum(n for _, n in _VECTORS) + 2 * int(n_joints)


def pack_state(s: StepState, out: np.ndarray) -> None:
    """Write ``s`` into the row ``out`` (shape ``(state_width(n),)``)."""
    out[0] = s.t
    out[1] = s.eps
    out[2] = s.v_x
    out[3] = s.omega
    out[4] = s.v_y
    out[5] = s.velocity_scale
    try:
        out[6] = EPS_SOURCE_CODES.index(s.eps_source)
    except ValueError:
        out[6] = -1.0
    i = 7
    for name, n in _VECTORS:
        out[i:i + n] = getattr(s, name)
        i += n
    m = len(s.q)
    out[i:i + m] = s.q
    out[i + m:i + 2 * m] = s.dq


def unpack_state(row: np.ndarray, n_joints: int) -> StepState:
    """Inverse of :func:`pack_state` (a copy: ``row`` may be reused at once)."""
    row = np.array(row, dtype=float)
    code = int(row[6])
    kwargs: dict[str, Any] = {name: float(row[k]) for k, name in enumerate(_SCALARS)}
    kwargs["eps_source"] = EPS_SOURCE_CODES[code] if 0 <= code < len(EPS_SOURCE_CODES) \
        else "manual"
    i = 7
    for name, n in _VECTORS:
        kwargs[name] = row[i:i + n]
        i += n
    kwargs["q"] = row[i:i + n_joints]
    kwargs["dq"] = row[i + n_joints:i + 2 * n_joints]
    return StepState(**kwargs)


def history_from_rows(rows: np.ndarray, n_joints: int) -> HistorySnapshot:
    """The :class:`~mmteleop.runtime.history.HistorySnapshot` of packed rows (n, width)."""
    col: dict[str, slice] = {name: slice(k, k + 1) for k, name in enumerate(_SCALARS)}
    i = 7
    for name, n in _VECTORS:
        col[name] = slice(i, i + n)
        i += n
    col["dq"] = slice(i + n_joints, i + 2 * n_joints)
    rows = np.asarray(rows, dtype=float).reshape(-1, state_width(n_joints))

    def vec(name: str) -> np.ndarray:
        return rows[:, col[name]].copy()

    def scalar(name: str) -> np.ndarray:
        return rows[:, col[name].start].copy()

    return HistorySnapshot(
        t=scalar("t"), eps=scalar("eps"), e_p=vec("e_p"), e_o=vec("e_o"),
        v_x=scalar("v_x"), omega=scalar("omega"), v_y=scalar("v_y"), dq=vec("dq"),
        base=vec("base"), p_world_ee=vec("p_world_ee"),
        p_world_target=vec("p_world_target"))


class StateRing:
    """Every step's state, the newest ``slots`` of them, one seqlocked row per step.

    Step ``n`` (counted from 0) lives in row ``n % slots``; its sequence word is
    ``2n + 1`` while being written and ``2n + 2`` once written. Single writer (the
    loop), any number of readers.

    Args:
        seq: Sequence words, (slots,).
        rows: Packed states, (slots, width).
        n_joints: Joints per state.
    """

    def __init__(self, seq: np.ndarray, rows: np.ndarray, n_joints: int,
                 fences: bool = FENCES_NEEDED) -> None:
        self.seq, self.rows, self.n_joints = seq, rows, int(n_joints)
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
        pack_state(state, self.rows[i])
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
        return None if row is None else unpack_state(row, self.n_joints)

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
