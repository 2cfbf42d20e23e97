"""The ``harness fit`` sweep CSV contract (docs/design.md): its columns, the checks of a header and
of one row's cells, and the table of a whole file held as column arrays.

Both readers (:mod:`harness.core.sweepcsv`, the csv module's, and :mod:`harness.core.sweepfast`, the
vectorised one for plain files) raise their errors through the functions here, so that they
word every problem the same way."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from harness.core.errors import InputError

REQUIRED: tuple[str, ...] = ("angle_deg", "code")
OPTIONAL: tuple[str, ...] = ("run", "mounting", "axis", "phase_deg", "t_s", "code_std", "n")
FLOATS = frozenset({"angle_deg", "code", "phase_deg", "t_s", "code_std"})
INTS = frozenset({"run", "n"})
LABELS = frozenset({"mounting", "axis"})
#: Longest field accepted; a longer cell is corrupt input, not a sweep.
MAX_TEXT = 64
#: Runs are numbered from 1 throughout the project: a file without a run column is run 1.
DEFAULT_RUN = 1
DEFAULT_LABEL = {"mounting": "A", "axis": "X"}
_INT_MIN, _INT_MAX = -(2**31), 2**31 - 1

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int32]
IndexArray = npt.NDArray[np.int32]
Value = float | int | str


@dataclass(frozen=True, eq=False)
class LabelColumn:
    """A text column as its distinct labels (in order of first appearance) and each row's
    index into them."""

    names: tuple[str, ...]
    index: IndexArray

    def at(self, rows: npt.NDArray[np.intp]) -> str | list[str]:
        """The labels of ``rows``: one string when they all share it, else one per row."""
        picked = self.index[rows]
        if picked.size and np.all(picked == picked[0]):
            return self.names[int(picked[0])]
        return [self.names[i] for i in picked.tolist()]


@dataclass(frozen=True, eq=False)
class SweepTable:
    """All data rows of a sweep file (file order, blank lines skipped) as read-only columns.

    Columns the file lacks hold their contract default (``run`` 1, ``axis`` X, ``mounting`` A)
    or are None (``phase_deg``, meaning 0; ``t_s``, ``code_std``, ``n``)."""

    source: str
    columns: tuple[str, ...]
    angle_deg: FloatArray
    code: FloatArray
    run: IntArray
    axis: LabelColumn
    mounting: LabelColumn
    phase_deg: FloatArray | None
    t_s: FloatArray | None
    code_std: FloatArray | None
    n: IntArray | None

    @property
    def n_rows(self) -> int:
        return int(self.code.shape[0])

    def axes(self) -> list[str]:
        """Axis labels in order of first appearance."""
        return list(self.axis.names)

    def runs(self, axis: str) -> dict[int, npt.NDArray[np.intp]]:
        """Run label → the row indices of that axis and run (file order), by ascending run."""
        rows = np.flatnonzero(self.axis.index == self.axis.names.index(axis))
        labels = self.run[rows]
        order = np.argsort(labels, kind="stable")
        rows, labels = rows[order], labels[order]
        cuts = np.flatnonzero(np.diff(labels)) + 1
        return {int(labels[start]): part
                for start, part in zip([0, *cuts.tolist()], np.split(rows, cuts), strict=True)}


def check_header(cells: Sequence[str], source: str) -> tuple[str, ...]:
    """The header's column names (stripped); raises InputError for an unknown, repeated or
    missing column."""
    header = [h.strip() for h in cells]
    for name in header:
        if name not in REQUIRED and name not in OPTIONAL:
            raise InputError(f"{source}: unknown column {name!r}; expected "
                             f"{', '.join(REQUIRED + OPTIONAL)}")
    if len(set(header)) != len(header):
        dup = next(h for h in header if header.count(h) > 1)
        raise InputError(f"{source}: column {dup!r} appears twice")
    for name in REQUIRED:
        if name not in header:
            raise InputError(f"{source}: missing required column {name!r}")
    return tuple(header)


def is_blank(cells: Sequence[str]) -> bool:
    """A record with no cells or only empty ones: skipped, not a row."""
    return not cells or all(not c.strip() for c in cells)


def _number(source: str, line: int, column: str, text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise InputError(f"{source}: line {line}, column {column}: {text!r} is not a number"
                         ) from None
    if not math.isfinite(value):
        raise InputError(f"{source}: line {line}, column {column}: {text!r} is not finite")
    return value


def _integer(source: str, line: int, column: str, text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise InputError(f"{source}: line {line}, column {column}: {text!r} is not an integer"
                         ) from None
    if not _INT_MIN <= value <= _INT_MAX:  # the table holds 32-bit integers
        raise InputError(f"{source}: line {line}, column {column}: {text!r} is out of range")
    return value


def convert_cell(source: str, line: int, column: str, text: str) -> Value:
    """One stripped cell as its column's type; raises InputError naming line and column."""
    if len(text) > MAX_TEXT:
        raise InputError(f"{source}: line {line}, column {column}: longer than {MAX_TEXT}")
    if column in FLOATS:
        return _number(source, line, column, text)
    if column in INTS:
        return _integer(source, line, column, text)
    if not text or not text.isprintable():
        raise InputError(f"{source}: line {line}, column {column}: expected a non-empty "
                         "printable label")
    return text


def check_ranges(source: str, line: int, header: Sequence[str], values: Sequence[Value]
                 ) -> None:
    """The checks that need a converted value: code_std > 0, n >= 1, run >= 0."""
    cell = dict(zip(header, values, strict=True))
    std = cell.get("code_std")
    if isinstance(std, float) and std <= 0:
        raise InputError(f"{source}: line {line}, column code_std: must be positive")
    count = cell.get("n")
    if isinstance(count, int) and count < 1:
        raise InputError(f"{source}: line {line}, column n: must be at least 1")
    run = cell.get("run")
    if isinstance(run, int) and run < 0:
        raise InputError(f"{source}: line {line}, column run: must be >= 0")


def check_row(source: str, line: int, header: Sequence[str], cells: Sequence[str]
              ) -> tuple[Value, ...]:
    """A non-blank record's values in header order; raises InputError for its first problem
    (cell count, then each cell in header order, then the ranges)."""
    if len(cells) != len(header):
        raise InputError(f"{source}: line {line}: {len(cells)} cells, header has {len(header)}")
    values = tuple(convert_cell(source, line, name, c.strip())
                   for name, c in zip(header, cells, strict=True))
    check_ranges(source, line, header, values)
    return values


class TableBuilder:
    """Collects a file's columns block by block into preallocated arrays and makes the table
    (used by both readers).

    ``capacity`` bounds the rows: the arrays are allocated for it but only the pages rows are
    written to are ever touched, so a generous bound costs address space, not memory, and the
    table's columns are views of them (no copy at the end)."""

    def __init__(self, source: str, header: tuple[str, ...], capacity: int) -> None:
        self.source = source
        self.header = header
        self._columns: dict[str, npt.NDArray[Any]] = {
            name: np.empty(capacity, dtype=np.float64 if name in FLOATS else np.int32)
            for name in header}
        self._labels: dict[str, dict[str, int]] = {name: {} for name in header
                                                   if name in LABELS}
        self._rows = 0

    def label_index(self, column: str, text: str) -> int:
        """The index of label ``text`` in ``column``, added on its first appearance."""
        known = self._labels[column]
        return known.setdefault(text, len(known))

    def extend(self, block: Mapping[str, npt.NDArray[Any]]) -> None:
        """Append one block of rows: every column (floats, 32-bit integers or label indices)."""
        n = self._rows + len(block[self.header[0]])
        for name, values in block.items():
            self._columns[name][self._rows:n] = values
        self._rows = n

    def _column(self, name: str) -> npt.NDArray[Any] | None:
        if name not in self._columns:
            return None
        out = self._columns[name][:self._rows]
        out.setflags(write=False)
        return out

    def table(self) -> SweepTable:
        """The table; raises InputError when the file had no data rows."""
        n = self._rows
        if n == 0:
            raise InputError(f"{self.source}: no data rows")

        def labels(name: str) -> LabelColumn:
            index = self._column(name)
            if index is None:  # a read-only view: no memory for a constant column
                return LabelColumn((DEFAULT_LABEL[name],), np.broadcast_to(np.int32(0), (n,)))
            return LabelColumn(tuple(self._labels[name]), index)

        run = self._column("run")
        return SweepTable(
            source=self.source, columns=self.header,
            angle_deg=self._column("angle_deg"),  # type: ignore[arg-type]
            code=self._column("code"),  # type: ignore[arg-type]
            run=np.broadcast_to(np.int32(DEFAULT_RUN), (n,)) if run is None else run,
            axis=labels("axis"), mounting=labels("mounting"),
            phase_deg=self._column("phase_deg"), t_s=self._column("t_s"),
            code_std=self._column("code_std"), n=self._column("n"))
