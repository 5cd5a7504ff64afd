"""The field table of the recorded state: one entry per field, everything else derived.

:class:`~mmteleop.state.StepState`'s class body *is* the table: each attribute is
declared with :func:`number`, :func:`vector` or :func:`text`, which record its size,
unit, doc, CSV columns and whether the page's history keeps it. :func:`table` reads
them back as a tuple of :class:`Field`, and :func:`layout` derives from it, once per
state class:

* the JSON encoding (key order, the fast batch encoder's groups, the JSON Schema:
  :mod:`mmteleop.state`);
* the shared ring's row (:mod:`mmteleop.runtime.state_ring`: :meth:`StateLayout.row`);
* the history's columns (:mod:`mmteleop.runtime.history`);
* the CSV columns (:mod:`mmteleop.io.export`: :meth:`StateLayout.csv_columns`).

Adding a recorded field is one attribute in ``StepState`` (docs/architecture.md,
"Adding a recorded field"). A subclass of ``StepState`` that declares more fields the
same way gets them everywhere too (the tests add one so).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from operator import attrgetter
from typing import Any, Literal, TypeVar

import numpy as np

_KEY = "mmteleop.field"
_C = TypeVar("_C", bound="StateColumns")
Kind = Literal["number", "vector", "string"]
_KIND_RANK = {"number": 0, "vector": 1, "string": 2}


@dataclass(frozen=True)
class Field:
    """One recorded field of the state.

    Attributes:
        name: The attribute, the JSON key.
        kind: ``"number"`` (a float), ``"vector"`` (a float64 array) or ``"string"``.
        size: A vector's length; None: one entry per section joint of the robot
            (its ``n_q`` arm joints, 8 for the embedded robot). 1 for the others.
        unit: SI unit of the values (``""``: none).
        doc: One line on what it is.
        csv: The CSV columns: names (one per entry), a prefix (a per-joint vector:
            ``prefix1 .. prefixN``) or None (not in the CSV).
        history: Whether the page's windowed history keeps it (plots, trails).
        optional: Added after the first recordings: a message may lack it (read as
            ``default``); the JSON writes the required fields first.
        codes: A string field's values as numbers in the ring (the index; another
            value is read back as ``default``).
        default: The value of a missing optional field (a vector's: its default).
    """

    name: str
    kind: Kind
    size: int | None
    unit: str
    doc: str
    csv: tuple[str, ...] | str | None
    history: bool
    optional: bool
    codes: tuple[str, ...]
    default: Any

    def width(self, n_joints: int) -> int:
        """Entries of this field for a robot of ``n_joints`` section joints."""
        return int(n_joints) if self.size is None else self.size

    def text_of(self, code: int) -> str:
        """A string field's value for its ring number ``code`` (another: ``default``)."""
        return self.codes[code] if 0 <= code < len(self.codes) else self.default

    def csv_columns(self, n_joints: int) -> tuple[str, ...]:
        """This field's CSV columns (empty if it has none)."""
        if self.csv is None:
            return ()
        if isinstance(self.csv, str):
            return tuple(f"{self.csv}{i}" for i in range(1, self.width(n_joints) + 1))
        return self.csv


def _declare(initial: Any, factory: Any, **spec: Any) -> Any:
    meta = {_KEY: spec}
    if factory is not None:
        return dataclasses.field(default_factory=factory, metadata=meta)
    return dataclasses.field(default=initial, metadata=meta)


def number(default: float, unit: str, doc: str, *, csv: str | None = None,
           history: bool = False, optional: bool = False) -> Any:
    """A float field (CSV: one column, named ``csv``; None: none)."""
    return _declare(float(default), None, kind="number", size=1, unit=unit, doc=doc,
                    csv=None if csv is None else (csv,), history=history,
                    optional=optional, codes=(), default=float(default))


def vector(size: int | None, unit: str, doc: str, *, default: Sequence[float] | None = None,
           csv: tuple[str, ...] | str | None = None, history: bool = False,
           optional: bool = False) -> Any:
    """A float64 array field of ``size`` entries (None: one per section joint, 8 by
    default); ``default``: its entries (zeros if None)."""
    n = 8 if size is None else int(size)
    values = tuple(float(v) for v in default) if default is not None else (0.0,) * n
    if size is not None and len(values) != size:
        raise ValueError(f"a vector of {size} needs {size} default values")
    if isinstance(csv, tuple) and size is not None and len(csv) != size:
        raise ValueError(f"a vector of {size} needs {size} CSV columns")
    return _declare(None, lambda: np.array(values, dtype=float), kind="vector", size=size,
                    unit=unit, doc=doc, csv=csv, history=history, optional=optional,
                    codes=(), default=values)


def text(default: str, doc: str, *, codes: tuple[str, ...], optional: bool = False) -> Any:
    """A string field; ``codes``: its usual values (their index is its ring number)."""
    return _declare(str(default), None, kind="string", size=1, unit="", doc=doc, csv=None,
                    history=False, optional=optional, codes=tuple(codes),
                    default=str(default))


_TABLES: dict[type, tuple[Field, ...]] = {}
_LAYOUTS: dict[type, StateLayout] = {}


def table(cls: type) -> tuple[Field, ...]:
    """The fields of a state class, in declaration order (a dataclass whose recorded
    attributes are declared with :func:`number`, :func:`vector` or :func:`text`).

    Raises:
        TypeError: an attribute of ``cls`` is not so declared.
    """
    known = _TABLES.get(cls)
    if known is not None:
        return known
    out = []
    for f in dataclasses.fields(cls):
        spec = f.metadata.get(_KEY)
        if spec is None:
            raise TypeError(f"{cls.__name__}.{f.name} is not declared with number(), "
                            "vector() or text() (mmteleop.state_fields)")
        out.append(Field(name=f.name, **spec))
    return _TABLES.setdefault(cls, tuple(out))


@dataclass(frozen=True)
class RowLayout:
    """Where each field lives in a ring row of float64 (:mod:`~mmteleop.runtime.state_ring`).

    Attributes:
        n_joints: Section joints of the robot.
        width: Float64 words of one row.
        slots: ``(field, slice of the row)`` in the row's order (:meth:`StateLayout.row`).
    """

    n_joints: int
    width: int
    slots: tuple[tuple[Field, slice], ...]

    def __post_init__(self) -> None:
        # what pack() runs: the numbers in one assignment, the string codes, then the
        # vectors in one concatenate (the row holds them in that order: row())
        numbers = [f.name for f, _ in self.slots if f.kind == "number"]
        get = attrgetter(*numbers) if len(numbers) > 1 else (
            lambda s: (attrgetter(numbers[0])(s),))
        strings = tuple((attrgetter(f.name), sl.start, f.codes)
                        for f, sl in self.slots if f.kind == "string")
        vectors = tuple(attrgetter(f.name) for f, _ in self.slots if f.kind == "vector")
        start = len(numbers) + len(strings)
        object.__setattr__(self, "_plan", (len(numbers), get, strings, start, vectors))

    def column(self, name: str) -> slice:
        """The slice of field ``name`` in a row."""
        for f, sl in self.slots:
            if f.name == name:
                return sl
        raise KeyError(name)

    def pack(self, state: Any, out: np.ndarray) -> None:
        """Write ``state``'s fields into the row ``out``, (width,)."""
        n, get_numbers, strings, start, vectors = self._plan  # type: ignore[attr-defined]
        out[:n] = get_numbers(state)
        for get, i, codes in strings:
            value = get(state)
            out[i] = codes.index(value) if value in codes else -1.0
        np.concatenate([get(state) for get in vectors], out=out[start:])

    def unpack(self, row: np.ndarray) -> dict[str, Any]:
        """The fields of a row (copies), as keyword arguments of the state class."""
        row = np.array(row, dtype=float)
        out: dict[str, Any] = {}
        for f, sl in self.slots:
            if f.kind == "vector":
                out[f.name] = row[sl]
            elif f.kind == "number":
                out[f.name] = float(row[sl.start])
            else:
                code = int(row[sl.start])
                out[f.name] = f.text_of(code)
        return out


@dataclass(frozen=True)
class StateLayout:
    """What a state class's table implies (see the module's docstring).

    Attributes:
        fields: The table, in declaration order (the CSV's order).
        json_order: The JSON keys' order: required fields before optional ones, and in
            each, numbers, vectors, strings, each in table order.
        history: The fields the history keeps, in table order.
    """

    fields: tuple[Field, ...]
    json_order: tuple[Field, ...]
    history: tuple[Field, ...]
    _rows: dict[int, RowLayout] = dataclasses.field(default_factory=dict, compare=False,
                                                    repr=False)

    def row(self, n_joints: int) -> RowLayout:
        """The ring row for a robot of ``n_joints`` section joints: the numbers, the
        strings' codes, then the vectors, each in table order."""
        known = self._rows.get(n_joints)
        if known is not None:
            return known
        slots = []
        i = 0
        for f in sorted(self.fields, key=lambda f: ("number", "string", "vector").index(
                f.kind)):
            n = f.width(n_joints) if f.kind == "vector" else 1
            slots.append((f, slice(i, i + n)))
            i += n
        return self._rows.setdefault(n_joints, RowLayout(int(n_joints), i, tuple(slots)))

    def csv_columns(self, n_joints: int) -> tuple[str, ...]:
        """The CSV header for a robot of ``n_joints`` section joints."""
        return tuple(c for f in self.fields for c in f.csv_columns(n_joints))

    def csv_row(self, state: Any) -> list[float]:
        """The numbers of one CSV row, in :meth:`csv_columns` order."""
        values: list[float] = []
        for f in self.fields:
            if f.csv is None:
                continue
            value = getattr(state, f.name)
            if f.kind == "vector":
                values.extend(value)
            else:
                values.append(value)
        return values

    def numeric(self) -> tuple[Field, ...]:
        """The number and vector fields, in table order."""
        return tuple(f for f in self.fields if f.kind != "string")


def layout(cls: type) -> StateLayout:
    """The :class:`StateLayout` of a state class (computed once per class)."""
    known = _LAYOUTS.get(cls)
    if known is not None:
        return known
    fields = table(cls)
    order = sorted(range(len(fields)),
                   key=lambda k: (fields[k].optional, _KIND_RANK[fields[k].kind], k))
    return _LAYOUTS.setdefault(cls, StateLayout(
        fields=fields, json_order=tuple(fields[k] for k in order),
        history=tuple(f for f in fields if f.history)))


def columns_of(states: Sequence[Any], fields: Sequence[Field]) -> dict[str, np.ndarray]:
    """The values of ``fields`` over ``states``, stacked: (n,) or (n, size) float64."""
    return {f.name: np.array(list(map(attrgetter(f.name), states)), dtype=float)
            for f in fields}


def table_doc(fields: Sequence[Field]) -> str:
    """Google-style ``Attributes:`` lines of a table (for the state class's docstring)."""
    lines = ["", "Attributes:"]
    for f in fields:
        shape = "" if f.kind != "vector" else (
            ", (n_joints,)" if f.size is None else f", ({f.size},)")
        unit = f" [{f.unit}]" if f.unit else ""
        lines.append(f"    {f.name}: {f.doc}{unit}{shape}.")
    return "\n".join(lines) + "\n"


@dataclass(frozen=True)
class StateColumns:
    """Recorded fields over many steps, one array per field: ``cols.e_p`` is (n, 3).

    Attributes:
        columns: Field name -> its values, (n,) for a number, (n, size) for a vector.
    """

    columns: dict[str, np.ndarray]

    def __getattr__(self, name: str) -> np.ndarray:
        if name.startswith("__") or name == "columns":
            raise AttributeError(name)
        try:
            return self.columns[name]
        except KeyError:
            raise AttributeError(f"{type(self).__name__} has no column {name!r}") from None

    def __len__(self) -> int:
        first = next(iter(self.columns.values()), None)
        return 0 if first is None else int(first.shape[0])

    def sliced(self: _C, sl: slice) -> _C:
        """The same columns, rows ``sl`` only (the same class)."""
        return type(self)({k: v[sl] for k, v in self.columns.items()})

    def replaced(self: _C, **columns: np.ndarray) -> _C:
        """The same, with some columns replaced (the same class)."""
        return type(self)({**self.columns, **columns})
