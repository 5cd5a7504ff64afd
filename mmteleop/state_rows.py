"""States as rows of float64: packed to bytes one at a time, read back many at a time.

A state's row is :meth:`~mmteleop.state_fields.StateLayout.row`'s layout, the shared
state ring's: the numbers, the strings' codes, then the vectors, each exact (float64).
:class:`RowPacker` packs one state into the row's bytes, cheaply, for a recorder in a
process of its own (:mod:`mmteleop.io.recorder_process`); :class:`RowBlock` holds
many such rows and hands them to the recorder's encoder as they are
(:func:`~mmteleop.state.encode_json_batch` takes the columns straight from the rows,
without building a state per row), and to the recorder's other channels as light
:class:`RowState` views.
"""

from __future__ import annotations

import struct
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from itertools import chain
from operator import attrgetter
from typing import Any, overload

import numpy as np

from mmteleop.state_fields import RowLayout, layout

_F8 = np.dtype(np.float64)
_SHAPE = attrgetter("shape")
_DTYPE = attrgetter("dtype")


def _tuple_getter(names: Sequence[str]) -> Any:
    """An attrgetter that always returns a tuple (of no, one or more attributes)."""
    if not names:
        return lambda s: ()
    if len(names) == 1:
        get = attrgetter(names[0])
        return lambda s: (get(s),)
    return attrgetter(*names)


def joints_of(state: Any, state_class: type) -> int | None:
    """The section joints of ``state``: the length of its first per-joint vector (8 if
    the class has none), or None if that field is not a 1-D array."""
    for f in layout(state_class).fields:
        if f.kind == "vector" and f.size is None:
            value = getattr(state, f.name, None)
            if isinstance(value, np.ndarray) and value.ndim == 1:
                return len(value)
            return None
    return 8


@dataclass(frozen=True)
class RowPacker:
    """Packs a state of ``state_class`` with ``n_joints`` section joints into its row's
    bytes (native byte order), or says it cannot hold it exactly (None).

    Attributes:
        row: The row's layout.
    """

    row: RowLayout
    _numbers: Any
    _strings: tuple[tuple[Any, tuple[str, ...]], ...]
    _vectors: Any
    _shapes: tuple[tuple[int], ...]
    _head: struct.Struct

    @classmethod
    def of(cls, state_class: type, n_joints: int) -> RowPacker:
        """The packer of ``state_class``'s rows for ``n_joints`` section joints."""
        row = layout(state_class).row(n_joints)
        numbers = [f.name for f, _ in row.slots if f.kind == "number"]
        strings = tuple((attrgetter(f.name), f.codes) for f, _ in row.slots
                        if f.kind == "string")
        vectors = [(f.name, sl.stop - sl.start) for f, sl in row.slots if f.kind == "vector"]
        return cls(row, _tuple_getter(numbers), strings,
                   _tuple_getter([name for name, _ in vectors]),
                   tuple((size,) for _, size in vectors),
                   struct.Struct(f"={len(numbers) + len(strings)}d"))

    def pack(self, state: Any) -> bytes | None:
        """The row of ``state`` (``row.width`` float64), or None: a string outside its
        field's codes, a vector that is not a float64 array of its length, a number
        that is none."""
        try:
            codes = []
            for get, known in self._strings:
                value = get(state)
                if type(value) is not str or value not in known:
                    return None
                codes.append(known.index(value))
            vectors = self._vectors(state)
            for value, shape in zip(vectors, self._shapes, strict=True):
                if value.dtype != _F8 or value.shape != shape:  # a list has no dtype
                    return None
            # the arrays' own buffers, joined (a non-contiguous one: BufferError)
            return b"".join((self._head.pack(*self._numbers(state), *codes), *vectors))
        except (TypeError, ValueError, struct.error, AttributeError, OverflowError,
                BufferError):
            return None

    def pack_many(self, states: Sequence[Any]) -> bytes | None:
        """The rows of ``states`` joined: ``b"".join(map(pack, states))``, at about half
        the cost a state (the checks and copies done once for the block); None if any
        state's row is (then pack them one by one)."""
        n = len(states)
        try:
            codes = []
            for get, known in self._strings:
                column = [known.index(v) if type(v) is str and v in known else None
                          for v in map(get, states)]
                if None in column:
                    return None
                codes.append(column)
            vectors = list(chain.from_iterable(map(self._vectors, states)))
            if (tuple(map(_SHAPE, vectors)) != self._shapes * n
                    or any(d != _F8 for d in set(map(_DTYPE, vectors)))):
                return None
            heads = self._head.size // 8  # the numbers, then the strings' codes
            numbers = heads - len(codes)
            rows = np.empty((n, self.row.width), dtype=_F8)
            flat = struct.pack(f"={n * numbers}d",
                               *chain.from_iterable(map(self._numbers, states)))
            rows[:, :numbers] = np.frombuffer(flat, dtype=_F8).reshape(n, numbers)
            for k, column in enumerate(codes):
                rows[:, numbers + k] = column
            rows[:, heads:] = np.frombuffer(b"".join(vectors), dtype=_F8).reshape(n, -1)
            return rows.tobytes()
        except (TypeError, ValueError, struct.error, AttributeError, OverflowError,
                BufferError):
            return None


class RowBlock(Sequence[Any]):
    """Rows of states, (n, width) float64, as a sequence of :class:`RowState` views.

    Args:
        rows: The rows (not copied).
        row: Their layout.
        state_class: The states' class.
    """

    def __init__(self, rows: np.ndarray, row: RowLayout, state_class: type) -> None:
        if rows.ndim != 2 or rows.shape[1] != row.width:
            raise ValueError(f"rows of width {row.width} needed, got shape {rows.shape}")
        self.rows = rows
        self.row = row
        self.state_class = state_class
        self._slots = {f.name: (f, sl) for f, sl in row.slots}

    @classmethod
    def from_bytes(cls, data: bytes, state_class: type, n_joints: int) -> RowBlock:
        """The rows packed by :class:`RowPacker` and joined."""
        row = layout(state_class).row(n_joints)
        return cls(np.frombuffer(data, dtype=_F8).reshape(-1, row.width), row, state_class)

    def __len__(self) -> int:
        return int(self.rows.shape[0])

    @overload
    def __getitem__(self, i: int) -> RowState: ...
    @overload
    def __getitem__(self, i: slice) -> RowBlock: ...
    def __getitem__(self, i: int | slice) -> RowState | RowBlock:
        if isinstance(i, slice):
            return RowBlock(self.rows[i], self.row, self.state_class)
        n = len(self)
        k = i + n if i < 0 else i
        if not 0 <= k < n:
            raise IndexError(i)
        return RowState(self, k)

    def __iter__(self) -> Iterator[RowState]:
        return (RowState(self, k) for k in range(len(self)))

    def state(self, i: int) -> Any:
        """Row ``i`` as a full state of ``state_class``."""
        return self.state_class(**self.row.unpack(self.rows[i]))

    def value(self, i: int, name: str) -> Any:
        """Field ``name`` of row ``i``: a float, a string or an array (a copy)."""
        f, sl = self._slots[name]
        if f.kind == "vector":
            return self.rows[i, sl].copy()
        value = float(self.rows[i, sl.start])
        if f.kind == "number":
            return value
        return f.text_of(int(value))


class RowState:
    """A read-only view of one row of a :class:`RowBlock`: ``view.q`` is the field."""

    __slots__ = ("_block", "_i")

    def __init__(self, block: RowBlock, i: int) -> None:
        self._block = block
        self._i = i

    def __getattr__(self, name: str) -> Any:
        try:
            return self._block.value(self._i, name)
        except KeyError:
            raise AttributeError(name) from None
