"""Reading the ``harness fit`` sweep CSV (docs/design.md contract) into a :class:`SweepTable`.

Plain files (ASCII, no quotes, lines ended by ``\\n`` or ``\\r\\n``) are read by the vectorised
reader of :mod:`harness.core.sweepfast`; any other file by the csv module here. Both give the same
table and the same one-line errors."""

from __future__ import annotations

import csv
import io
from pathlib import Path

import numpy as np
import numpy.typing as npt

from harness.core.errors import InputError
from harness.core.sweepfast import read_plain
from harness.core.sweeptable import (
    FLOATS,
    LABELS,
    OPTIONAL,
    REQUIRED,
    SweepTable,
    TableBuilder,
    Value,
    check_header,
    check_row,
    is_blank,
)

__all__ = ["OPTIONAL", "REQUIRED", "SweepTable", "parse_sweep", "read_sweep", "read_sweep_strict"]


def parse_sweep(text: str, source: str = "<sweep>") -> SweepTable:
    """Parse CSV text with the csv module; raises InputError naming the line and column of the
    first problem.

    Quoting is strict: text after a closing quote (``"1"2``) or a quote left open to the end
    of the file is an error, not silently joined cells. A record's line is the physical line it
    starts on, also when a quoted cell spans lines."""
    reader = csv.reader(io.StringIO(text, newline=""), strict=True)
    try:
        first = next(reader)
    except StopIteration:
        raise InputError(f"{source}: empty file, expected a header row") from None
    except csv.Error as exc:
        raise InputError(f"{source}: line 1: {exc}") from None
    header = check_header(first, source)
    rows: list[tuple[Value, ...]] = []
    line = reader.line_num + 1  # where the next record starts
    try:
        for cells in reader:
            if not is_blank(cells):
                rows.append(check_row(source, line, header, cells))
            line = reader.line_num + 1
    except csv.Error as exc:
        raise InputError(f"{source}: line {line}: {exc}") from None
    builder = TableBuilder(source, header, len(rows))
    block: dict[str, npt.NDArray[np.generic]] = {}
    for j, name in enumerate(header):
        column = [r[j] for r in rows]
        if name in LABELS:
            block[name] = np.array([builder.label_index(name, str(c)) for c in column],
                                   dtype=np.int32)
        else:
            block[name] = np.array(column, dtype=np.float64 if name in FLOATS else np.int32)
    builder.extend(block)
    return builder.table()


def _line_of(text: str, index: int) -> int:
    """The 1-based physical line of ``text[index]``, counted as the CSV reader counts lines
    (ended by \\n, \\r\\n or \\r)."""
    return len(io.StringIO(text[:index] + "x", newline="").readlines())


def read_sweep(path: Path) -> SweepTable:
    """Read a sweep CSV file (UTF-8, optional BOM): vectorised when it is plain, else with the
    csv module (:func:`read_sweep_strict`); the same table or the same error either way."""
    try:
        table = read_plain(path, str(path))
    except OSError as exc:
        raise _unreadable(path, exc) from None
    return table if table is not None else read_sweep_strict(path)


def _unreadable(path: Path, exc: OSError) -> InputError:
    if isinstance(exc, FileNotFoundError):
        return InputError(f"{path}: no such file")
    return InputError(f"{path}: cannot read ({exc.__class__.__name__}: {exc})")


def read_sweep_strict(path: Path) -> SweepTable:
    """Read a sweep CSV file (UTF-8, optional BOM) with the csv module."""
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise _unreadable(path, exc) from None
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:  # exc.object: the bytes after a BOM
        good = exc.object[:exc.start].decode("utf-8", "replace")
        raise InputError(f"{path}: line {_line_of(good, len(good))}: not UTF-8 text "
                         f"(byte 0x{exc.object[exc.start]:02x})") from None
    nul = text.find("\x00")
    if nul >= 0:
        raise InputError(f"{path}: line {_line_of(text, nul)}: contains a NUL byte, expected "
                         "CSV text")
    return parse_sweep(text, str(path))
