"""Vectorised reading of plain sweep CSV files: ASCII, no quote characters, no NUL, lines ended
by ``\\n`` or ``\\r\\n``, no line longer than the csv module's field size limit.

For such a file every record is one physical line and every cell is the text between two
commas, so lines and cells are found with numpy and converted a column block at a time
(:mod:`harness.core.sweepnumbers`). Cells the vectorised paths do not take (other characters,
blanks, long) are converted one by one with the functions the csv-module reader uses. The first
row any check refuses is handed to :func:`harness.core.sweeptable.check_row`, which raises the error
the csv-module reader would.

The file is read in blocks of whole lines into preallocated columns, so memory stays near the
size of the table."""

from __future__ import annotations

import codecs
import csv
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np
import numpy.typing as npt

from harness.core.errors import InputError
from harness.core.sweepnumbers import FLOAT_DIGITS, PAD, WORD_DIGITS, Digits, cast
from harness.core.sweeptable import (
    FLOATS,
    LABELS,
    MAX_TEXT,
    SweepTable,
    TableBuilder,
    Value,
    check_header,
    check_row,
    convert_cell,
    is_blank,
)

BLOCK_BYTES = 1 << 18
_BOM = b"\xef\xbb\xbf"
_NL, _CR, _COMMA, _DOT, _PLUS, _MINUS, _ZERO = (ord(c) for c in "\n\r,.+-0")
#: Integer cells with more characters are converted one by one (their range is checked there).
_INT_CHARS_FAST = 9
#: Column blocks with a wider cell are converted one cell at a time.
_WIDE = 256

Bytes = npt.NDArray[np.uint8]
Index = npt.NDArray[np.intp]
Mask = npt.NDArray[np.bool_]
Column = npt.NDArray[Any]


def _table(chars: bytes) -> Mask:
    """A byte lookup table: True for ``chars`` and for 0, the padding of a cell matrix."""
    out = np.zeros(256, dtype=bool)
    out[list(chars)] = True
    out[0] = True
    return out


#: What str.strip() removes from ASCII text, and the comma: a line made only of these is blank.
_BLANK = _table(b" \t\n\x0b\x0c\r\x1c\x1d\x1e\x1f,")
#: Characters numpy's cast is given (blanks: the same as float() and int() strip).
_FLOAT_CHARS = _table(b"0123456789+-.eE \t")
_INT_CHARS = _table(b"0123456789+- \t")


class _NotPlain(Exception):
    """The file is not plain: the csv module's reader must read it."""


class _Blocks:
    """A binary file as chunks of whole lines (the last chunk may lack its newline)."""

    def __init__(self, fh: BinaryIO, block_bytes: int) -> None:
        self._fh = fh
        self._block_bytes = block_bytes
        self._carry = b""

    def __iter__(self) -> Iterator[bytes]:
        while True:
            block = self._fh.read(self._block_bytes)
            if not block:
                if self._carry:
                    chunk, self._carry = self._carry, b""
                    yield chunk
                return
            data = self._carry + block
            cut = data.rfind(b"\n") + 1
            self._carry = data[cut:]
            if cut:
                yield data[:cut]
            elif len(self._carry) > csv.field_size_limit():
                raise _NotPlain  # one line longer than any cell the csv module accepts

    def rest_is_text(self) -> bool:
        """Whether the bytes not yet read are UTF-8 without NUL: only then is an error found
        so far the file's first (the csv-module reader reports those two problems first)."""
        decoder = codecs.getincrementaldecoder("utf-8")()
        try:
            for block in (self._carry, *iter(lambda: self._fh.read(self._block_bytes), b"")):
                if b"\x00" in block:
                    return False
                decoder.decode(block)
            decoder.decode(b"", final=True)
        except UnicodeDecodeError:
            return False
        return True


def read_plain(path: Path, source: str, *, block_bytes: int = BLOCK_BYTES
               ) -> SweepTable | None:
    """The table of a plain sweep file, or None when the file is not plain. Raises InputError
    exactly as :func:`harness.core.sweepcsv.read_sweep_strict` would for the same file. The file is
    read ``block_bytes`` at a time."""
    with path.open("rb") as fh:
        if fh.read(len(_BOM)) != _BOM:
            fh.seek(0)
        blocks = _Blocks(fh, block_bytes)
        try:
            return _read(blocks, source, os.fstat(fh.fileno()).st_size)
        except _NotPlain:
            return None
        except InputError:
            if blocks.rest_is_text():
                raise
            return None


def _check_plain(chunk: bytes) -> None:
    if (not chunk.isascii() or b'"' in chunk or b"\x00" in chunk
            or chunk.count(b"\r") != chunk.count(b"\r\n")):
        raise _NotPlain


def _read(blocks: _Blocks, source: str, size: int) -> SweepTable:
    builder: TableBuilder | None = None
    lines_before = 0
    for chunk in blocks:
        _check_plain(chunk)
        if builder is None:
            end = chunk.find(b"\n") + 1 or len(chunk)
            if end > csv.field_size_limit():
                raise _NotPlain
            first = next(csv.reader([chunk[:end].decode("ascii")]))
            header = check_header(first, source)
            # a row kept is at least one character per cell, the commas and a newline
            builder = TableBuilder(source, header, size // (2 * len(header)) + 1)
            chunk = chunk[end:]
            lines_before = 1
        lines_before += _read_lines(chunk, lines_before, builder)
    if builder is None:
        raise InputError(f"{source}: empty file, expected a header row")
    return builder.table()



class _Chunk:
    """One chunk of whole lines with zero bytes around it: positions are offsets into
    ``data``."""

    def __init__(self, chunk: bytes) -> None:
        self.data = bytes(PAD) + chunk + bytes(PAD)
        self.b: Bytes = np.frombuffer(self.data, dtype=np.uint8)
        self.digits = Digits(self.data)

    def text(self, start: int, end: int) -> str:
        return self.data[start:end].decode("ascii")


def _read_lines(chunk: bytes, lines_before: int, builder: TableBuilder) -> int:
    """Add the rows of ``chunk`` (whole lines, the first being line ``lines_before + 1``) to
    ``builder``; returns the number of lines."""
    if not chunk:
        return 0
    c = _Chunk(chunk)
    b = c.b
    newlines = np.flatnonzero(b == _NL)
    starts = np.concatenate(([PAD], newlines + 1))
    ends = np.concatenate((newlines, [b.size - PAD]))
    if chunk.endswith(b"\n"):
        starts, ends = starts[:-1], ends[:-1]
    n_lines = starts.size
    if int((ends - starts).max()) > csv.field_size_limit():
        raise _NotPlain
    ends = ends - ((ends > starts) & (b[ends - 1] == _CR))  # a \r\n ending
    blank = np.zeros(n_lines, dtype=bool)
    # a line starting with a cell's text is not blank; the few others are looked at in turn
    for i in np.flatnonzero((ends == starts) | _BLANK[b[starts]]).tolist():
        blank[i] = is_blank(c.text(starts[i], ends[i]).split(","))
    header = builder.header
    commas = np.flatnonzero(b == _COMMA)
    stop, rows, start, end = _cells(starts, ends, blank, commas, len(header))
    values: dict[str, Column] = {}
    bad = np.zeros(rows.size, dtype=bool)
    for j, name in enumerate(header):
        if name in LABELS:
            values[name], refused = _labels(c, start[j], end[j], name, builder)
            bad |= refused
    layout = _layout(c, header, start, end, newlines.size)
    for j, name in enumerate(header):
        if name not in LABELS:
            values[name], refused = _numbers(c, start[j], end[j], name,
                                             None if layout is None else layout[j])
            bad |= refused
    if "code_std" in values:
        bad |= ~(values["code_std"] > 0)
    if "n" in values:
        bad |= values["n"] < 1
    if "run" in values:
        bad |= values["run"] < 0
    refused_rows = rows[bad]
    if refused_rows.size or stop < n_lines:
        i = int(refused_rows[0]) if refused_rows.size else stop
        check_row(builder.source, lines_before + i + 1, header,
                  c.text(starts[i], ends[i]).split(","))
        raise _NotPlain  # the checks above and check_row disagree: the csv reader decides
    builder.extend(values)
    return n_lines


def _cells(starts: Index, ends: Index, blank: Mask, commas: Index, width: int
           ) -> tuple[int, Index, list[Index], list[Index]]:
    """Where the cells are: the first line (index) with the wrong number of cells (the number
    of lines if none), the lines before it that are rows, and per column the start and end of
    each row's cell."""
    n_lines = starts.size
    if not blank.any() and commas.size == n_lines * (width - 1):
        # as many commas as the lines need: each line has its own when every line's share
        # lies inside it
        inner = commas.reshape(n_lines, width - 1)
        if np.all(inner[:, 0] >= starts) and np.all(inner[:, -1] < ends):
            return (n_lines, np.arange(n_lines), [starts, *(inner[:, j] + 1 for j in
                                                            range(width - 1))],
                    [*(inner[:, j].copy() for j in range(width - 1)), ends])
    first_comma = np.searchsorted(commas, starts)
    wrong = ~blank & (np.searchsorted(commas, ends) - first_comma != width - 1)
    stop = int(np.argmax(wrong)) if wrong.any() else n_lines
    rows = np.flatnonzero(~blank[:stop])
    inner = commas[first_comma[rows][:, None] + np.arange(width - 1)]
    return (stop, rows, [starts[rows], *(inner[:, j] + 1 for j in range(width - 1))],
            [*(inner[:, j].copy() for j in range(width - 1)), ends[rows]])


#: Per number cell: where its dot is (its end when it has none), whether it has one, whether
#: its first character is a sign.
Layout = tuple[Index, Mask, Mask]


def _layout(c: _Chunk, header: tuple[str, ...], start: list[Index], end: list[Index],
            newlines: int) -> dict[int, Layout] | None:
    """The layout of every number cell (by column index) when each is made of digits, at most
    one dot (floats only) and a leading sign; None when any is not, or may not be.

    The whole chunk is checked at once, by counting: outside the label cells every byte is a
    digit, a dot, a sign, a comma, one of the ``newlines``, a \\r or padding; there are as
    many dots as cells in which one was found, and as many signs as cells that start with one.
    So no cell has another character, a second dot or a sign elsewhere."""
    work = c.b.copy()
    for j, name in enumerate(header):  # label cells may hold anything: make them digits
        if name in LABELS:
            s, length = start[j], end[j] - start[j]
            for k in range(int(length.max(initial=0))):
                work[s[length > k] + k] = _ZERO

    def count(mask: Mask) -> int:
        return int(np.count_nonzero(mask))

    # allowed: 43…57 (+ , - . / and the digits) but for /, and below 43 only \n, \r and 0
    if (count(work > ord("9")) or count(work == ord("/"))
            or count(work < _PLUS) != newlines + c.data.count(b"\r") + 2 * PAD):
        return None
    dots = count(work == _DOT)
    signs = count(work == _PLUS) + count(work == _MINUS)
    out: dict[int, Layout] = {}
    for j, name in enumerate(header):
        if name in LABELS:
            continue
        first = c.b[start[j]]
        signed = (first == _PLUS) | (first == _MINUS)
        signs -= count(signed)
        dot, has_dot = (_dots(c, work, start[j], end[j]) if name in FLOATS
                        else (end[j], np.zeros(start[j].size, dtype=bool)))
        dots -= count(has_dot)
        out[j] = (dot, has_dot, signed)
    return out if signs == 0 and dots == 0 else None


def _dots(c: _Chunk, work: Bytes, start: Index, end: Index) -> tuple[Index, Mask]:
    """Each cell's first dot (its end when it has none) and whether it has one."""
    if not start.size:
        return end, np.zeros(0, dtype=bool)
    # a column usually keeps its number of decimals: try the first cell's on every cell
    text = c.text(int(start[0]), int(end[0]))
    decimals = len(text) - text.index(".") if "." in text else 0
    at = end - decimals
    has_dot = (at >= start) & (c.b[at] == _DOT)
    dot = np.where(has_dot, at, end)
    rest = np.flatnonzero(~has_dot)
    if rest.size:  # the others: the first dot at or after the cell's start, if inside it
        dots = np.flatnonzero(work == _DOT)
        i = np.searchsorted(dots, start[rest])
        candidate = dots[np.minimum(i, max(dots.size - 1, 0))] if dots.size else end[rest]
        inside = (i < dots.size) & (candidate < end[rest])
        dot[rest[inside]] = candidate[inside]
        has_dot[rest[inside]] = True
    return dot, has_dot


def _numbers(c: _Chunk, start: Index, end: Index, name: str, layout: Layout | None
             ) -> tuple[Column, Mask]:
    """A number column's block and which of its cells are refused."""
    is_float = name in FLOATS
    dtype = np.float64 if is_float else np.int64
    out = np.zeros(start.size, dtype=dtype)
    simple = np.zeros(start.size, dtype=bool)
    if layout is not None:
        dot, has_dot, signed = layout
        before = dot - start - signed
        after = np.where(has_dot, end - dot - 1, 0)
        simple = (before + after >= 1) & (before + after <= (FLOAT_DIGITS if is_float
                                                             else WORD_DIGITS))
        simple &= (before <= WORD_DIGITS) & (after <= WORD_DIGITS)
        before, after = np.where(simple, before, 0), np.where(simple, after, 0)
        negative = c.b[start] == _MINUS
        if is_float:
            out[:] = c.digits.floats(negative, dot, end, before, after)
        else:
            out[:] = c.digits.integers(negative, end, before)
    bad = np.zeros(start.size, dtype=bool)
    rest = np.flatnonzero(~simple)
    if rest.size:
        bad[rest] = _cast_or_one(c, start[rest], end[rest], name, out, rest)
    if is_float:
        bad |= ~np.isfinite(out)  # such as 1e999
    return out, bad


def _cast_or_one(c: _Chunk, start: Index, end: Index, name: str, out: Column, where: Index
                 ) -> Mask:
    """Convert cells with numpy's cast where it takes them, else one by one; their values go
    to ``out[where]``; returns which are refused."""
    is_float = name in FLOATS
    length = end - start
    width = max(1, int(length.max()))
    fast = np.zeros(start.size, dtype=bool)
    if width <= _WIDE:
        cells = _matrix(c.b, start, length, width)
        fast = ((_FLOAT_CHARS if is_float else _INT_CHARS)[cells].all(axis=1) & (length > 0)
                & (length <= (MAX_TEXT if is_float else _INT_CHARS_FAST)))
        try:
            out[where[fast]] = cast(cells[fast], np.float64 if is_float else np.int64)
        except ValueError:  # such as "1e" or "+": each cell is converted alone below
            fast[:] = False
    bad = np.zeros(start.size, dtype=bool)
    for i in np.flatnonzero(~fast).tolist():
        value = _one(name, c.text(int(start[i]), int(end[i])).strip())
        if value is None:
            bad[i] = True
        else:
            out[where[i]] = value
    return bad


def _matrix(b: Bytes, start: Index, length: Index, width: int) -> Bytes:
    """The cells as rows of a (cells, width) byte matrix, padded with zeros."""
    offsets = np.arange(width)
    inside = offsets < length[:, None]
    out: Bytes = b[np.where(inside, start[:, None] + offsets, 0)]
    out[~inside] = 0
    return out


def _one(name: str, text: str) -> Value | None:
    """One cell converted by the csv-module reader's rules, None when refused (the error's
    wording comes later, from check_row on the whole row)."""
    try:
        return convert_cell("", 0, name, text)
    except InputError:
        return None


def _labels(c: _Chunk, start: Index, end: Index, name: str, builder: TableBuilder
            ) -> tuple[Column, Mask]:
    """A label column's block as label indices, and which of its cells are refused."""
    length = end - start
    width = max(1, int(length.max(initial=0)))
    out = np.zeros(start.size, dtype=np.int32)
    bad = np.zeros(start.size, dtype=bool)
    if width > _WIDE:
        for i in range(start.size):
            value = _one(name, c.text(int(start[i]), int(end[i])).strip())
            if value is None:
                bad[i] = True
            else:
                out[i] = builder.label_index(name, str(value))
        return out, bad
    cells = _matrix(c.b, start, length, width)
    # labels come in long runs: only the first row of each run is looked up
    change = np.ones(start.size, dtype=bool)
    change[1:] = (cells[1:] != cells[:-1]).any(axis=1)
    keys = np.ascontiguousarray(cells[change]).view(f"S{width}").ravel()
    distinct, first, inverse = np.unique(keys, return_index=True, return_inverse=True)
    index = np.zeros(distinct.size, dtype=np.int32)
    refused = np.zeros(distinct.size, dtype=bool)
    for k in np.argsort(first).tolist():  # in order of first appearance
        value = _one(name, bytes(distinct[k]).decode("ascii").strip())
        if value is None:
            refused[k] = True
        else:
            index[k] = builder.label_index(name, str(value))
    segment = np.cumsum(change) - 1
    return index[inverse][segment], refused[inverse][segment]
