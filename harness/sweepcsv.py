"""Reading the ``harness fit`` sweep CSV (DESIGN.md contract) into per-axis, per-run rows."""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from harness.errors import InputError

REQUIRED: tuple[str, ...] = ("angle_deg", "code")
OPTIONAL: tuple[str, ...] = ("run", "mounting", "axis", "phase_deg", "t_s", "code_std", "n")
_FLOATS = frozenset({"angle_deg", "code", "phase_deg", "t_s", "code_std"})
_INTS = frozenset({"run", "n"})
#: Longest field accepted; a longer cell is corrupt input, not a sweep.
_MAX_TEXT = 64


@dataclass(frozen=True)
class SweepRow:
    """One CSV row, converted; ``line`` is its 1-based line number in the file."""

    line: int
    angle_deg: float
    code: float
    run: int
    mounting: str
    axis: str
    phase_deg: float
    t_s: float | None
    code_std: float | None
    n: int | None


@dataclass(frozen=True)
class SweepTable:
    """All rows of a sweep file and which optional columns it had."""

    source: str
    rows: tuple[SweepRow, ...]
    columns: tuple[str, ...]

    def axes(self) -> list[str]:
        return list(dict.fromkeys(r.axis for r in self.rows))

    def runs(self, axis: str) -> dict[int, list[SweepRow]]:
        out: dict[int, list[SweepRow]] = {}
        for r in self.rows:
            if r.axis == axis:
                out.setdefault(r.run, []).append(r)
        return dict(sorted(out.items()))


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
        return int(text)
    except ValueError:
        raise InputError(f"{source}: line {line}, column {column}: {text!r} is not an integer"
                         ) from None


def parse_sweep(lines: Iterable[str], source: str = "<sweep>") -> SweepTable:
    """Parse CSV text; raises InputError naming the line and column of the first problem.

    Quoting is strict: text after a closing quote (``"1"2``) or a quote left open to the end
    of the file is an error, not silently joined cells. A record's line is the physical line it
    starts on, also when a quoted cell spans lines."""
    reader = csv.reader(lines, strict=True)
    try:
        header = next(reader)
    except StopIteration:
        raise InputError(f"{source}: empty file, expected a header row") from None
    except csv.Error as exc:
        raise InputError(f"{source}: line 1: {exc}") from None
    header = [h.strip() for h in header]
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
    rows: list[SweepRow] = []
    line = reader.line_num + 1  # where the next record starts
    try:
        for cells in reader:
            if not cells or all(not c.strip() for c in cells):
                line = reader.line_num + 1
                continue
            if len(cells) != len(header):
                raise InputError(f"{source}: line {line}: {len(cells)} cells, header has "
                                 f"{len(header)}")
            rows.append(_row(source, line, dict(zip(header, (c.strip() for c in cells),
                                                     strict=True))))
            line = reader.line_num + 1
    except csv.Error as exc:
        raise InputError(f"{source}: line {line}: {exc}") from None
    if not rows:
        raise InputError(f"{source}: no data rows")
    return SweepTable(source, tuple(rows), tuple(header))


def _row(source: str, line: int, cell: dict[str, str]) -> SweepRow:
    values: dict[str, object] = {}
    for name, text in cell.items():
        if len(text) > _MAX_TEXT:
            raise InputError(f"{source}: line {line}, column {name}: longer than {_MAX_TEXT}")
        if name in _FLOATS:
            values[name] = _number(source, line, name, text)
        elif name in _INTS:
            values[name] = _integer(source, line, name, text)
        else:
            if not text or not text.isprintable():
                raise InputError(f"{source}: line {line}, column {name}: expected a non-empty "
                                 "printable label")
            values[name] = text
    std = values.get("code_std")
    if isinstance(std, float) and std <= 0:
        raise InputError(f"{source}: line {line}, column code_std: must be positive")
    count = values.get("n")
    if isinstance(count, int) and count < 1:
        raise InputError(f"{source}: line {line}, column n: must be at least 1")
    run = values.get("run", 0)
    if isinstance(run, int) and run < 0:
        raise InputError(f"{source}: line {line}, column run: must be >= 0")
    return SweepRow(
        line=line, angle_deg=float(values["angle_deg"]),  # type: ignore[arg-type]
        code=float(values["code"]),  # type: ignore[arg-type]
        run=int(run),  # type: ignore[call-overload]
        mounting=str(values.get("mounting", "A")), axis=str(values.get("axis", "X")),
        phase_deg=float(values.get("phase_deg", 0.0)),  # type: ignore[arg-type]
        t_s=values.get("t_s"),  # type: ignore[arg-type]
        code_std=values.get("code_std"),  # type: ignore[arg-type]
        n=values.get("n"),  # type: ignore[arg-type]
    )


def _line_of(text: str, index: int) -> int:
    """The 1-based physical line of ``text[index]``, counted as the CSV reader counts lines
    (ended by \\n, \\r\\n or \\r)."""
    return len(io.StringIO(text[:index] + "x", newline="").readlines())


def read_sweep(path: Path) -> SweepTable:
    """Read a sweep CSV file (UTF-8, optional BOM)."""
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise InputError(f"{path}: no such file") from None
    except OSError as exc:
        raise InputError(f"{path}: cannot read ({exc.__class__.__name__}: {exc})") from None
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
    return parse_sweep(io.StringIO(text, newline=""), str(path))
