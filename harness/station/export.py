"""What a firmware takes from a passport of a 3-D assembly: its ``assembly`` block read strictly
into a value (:func:`read_compensation`), the compensation of codes with each reading's standard
uncertainty, and the texts a firmware build includes — a JSON document
(:func:`compensation_json`) and a C99 header (:func:`c_header`).

The codes CSV of ``harness compensate`` (:func:`parse_codes`): a header row with one column per
axis of the passport's ``axes_order``, named by axis, in any order; every other column is carried
through to the output unchanged, as leading columns in the order of the input. Codes are
integer ADC codes (int32); a missing axis column, a code that is not an integer or not finite
and a row with more or fewer cells than the header are one line naming the line and column.
The output (:func:`render_csv`, :func:`render_json`) adds :data:`OUTPUT_COLUMNS`.

Pure: nothing here reads or writes a file (``harness compensate`` and ``harness export`` do);
every problem of a block is one :class:`~harness.core.errors.InputError` line naming the field.

The model is the block's: f̂ = M·N + o (m/s²) with M (3×n, m/s² per code) and o (3, m/s²), N the
codes in ``axes_order``. The standard uncertainty of one compensated reading is
sqrt(diag(Σ_noise + M·diag([f̂ᵀ,1]·Σ_i·[f̂ᵀ,1]ᵀ)·Mᵀ)): the noise of one reading's codes plus the
first-order share of the passport's own parameter errors evaluated at f = f̂
(:meth:`harness.core.compensation.Compensation.parameter_covariance_mps2`).
"""

from __future__ import annotations

import csv
import io
import json
import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from harness.core.compensation import Compensation
from harness.core.errors import HarnessError, InputError

FloatArray = npt.NDArray[np.float64]

#: The ``schema`` of the JSON export.
JSON_SCHEMA = "accel-passport/compensation/1"
#: |M·W − I| (dimensionless) and |o + M·c| / (|M|·|c|) above which the block's matrix is not the
#: inverse of its own axes' model (a column order that differs from ``axes_order``, an edited
#: number): JSON carries every float exactly, so an honest block is at ~1e-15.
CONSISTENCY_RTOL = 1.0e-6
#: The output's columns after the carried ones: f̂ per cube axis, then its standard uncertainty.
VECTOR_COLUMNS: tuple[str, ...] = ("ax_mps2", "ay_mps2", "az_mps2")
UNCERTAINTY_COLUMNS: tuple[str, ...] = tuple(f"{c}_u" for c in VECTOR_COLUMNS)
OUTPUT_COLUMNS: tuple[str, ...] = VECTOR_COLUMNS + UNCERTAINTY_COLUMNS
_INTEGER = re.compile(r"[+-]?[0-9]+")
_INT32_MIN, _INT32_MAX = -(2**31), 2**31 - 1
#: The include guard of the C header.
C_GUARD = "ACCEL_PASSPORT_COMPENSATION_H"
#: A 3-D assembly's codes stand for at least three axes.
MIN_AXES = 3


class PassportRefused(HarnessError):
    """A passport that was read but is not to be used: its seal does not hold, or its verdict
    is not PASS (exit code 1, as a FAIL or a broken seal anywhere in the harness)."""

    exit_code = 1


@dataclass(frozen=True, eq=False)
class PassportCompensation:
    """The compensation a passport's ``assembly`` block describes, with the passport's identity.

    ``compensation`` holds the block's numbers as stored (:class:`harness.core.compensation.
    Compensation`: the matrix (3×n), offset (3) and noise covariance ((m/s²)²) of its
    ``compensation``, and its axes' models w (n×3, codes per m/s²), c (n, codes), noise (n,
    codes) and (w, c) covariances, in ``axes_order``); ``g_mps2`` the local gravity the passport
    used; ``passport_sha256`` the seal's digest of the passport."""

    unit: str
    lot: str
    attempt: int
    product: str
    verdict: str
    passport_sha256: str
    assembly_name: str
    axes_order: tuple[str, ...]
    g_mps2: float
    compensation: Compensation

    @property
    def n_axes(self) -> int:
        return len(self.axes_order)

    @property
    def matrix_mps2_per_code(self) -> FloatArray:
        return self.compensation.matrix_mps2_per_code

    @property
    def offset_mps2(self) -> FloatArray:
        return self.compensation.offset_mps2

    @property
    def noise_covariance_mps2(self) -> FloatArray:
        return self.compensation.noise_covariance_mps2

    def apply(self, codes: npt.ArrayLike) -> FloatArray:
        """f̂ (m, 3) in m/s² from codes (m, n) in ``axes_order``."""
        n = np.atleast_2d(np.asarray(codes, dtype=np.float64))
        if n.ndim != 2:
            raise InputError(f"codes: expected rows of {self.n_axes} (axes "
                             f"{', '.join(self.axes_order)}), got shape {n.shape}")
        return self.compensation.apply(n)

    def standard_uncertainty_mps2(self, f_mps2: npt.ArrayLike) -> FloatArray:
        """Standard uncertainty (m, 3) in m/s² of one compensated reading per row of f̂ (m, 3):
        the noise covariance's diagonal plus the parameter covariance's at f = f̂."""
        var = self.compensation.variances_mps2(f_mps2)
        return np.asarray(np.sqrt(np.maximum(var, 0.0)), dtype=np.float64)


# ---------------------------------------------------------------------------------------------
# Reading the block


def _is_number(v: object) -> bool:
    return not isinstance(v, bool) and isinstance(v, (int, float)) and math.isfinite(v)


def _numbers(where: str, value: object, shape: tuple[int, ...]) -> FloatArray:
    """A JSON number, list or list of rows of ``shape`` as floats; InputError naming ``where``."""
    want = " × ".join(str(s) for s in shape) if shape else "one"

    def flat(v: object, dims: tuple[int, ...]) -> list[float]:
        if not dims:
            if not _is_number(v):
                raise InputError(f"{where}: expected {want} finite number(s), found {v!r:.40}")
            return [float(v)]  # type: ignore[arg-type]
        if not isinstance(v, list) or len(v) != dims[0]:
            raise InputError(f"{where}: expected {want} numbers (a list of {dims[0]}"
                             f"{' rows' if len(dims) > 1 else ''}), found {_kind(v)}")
        return [x for item in v for x in flat(item, dims[1:])]

    return np.array(flat(value, shape), dtype=np.float64).reshape(shape)


def _kind(v: object) -> str:
    if isinstance(v, list):
        return f"a list of {len(v)}"
    return {dict: "an object", str: "a string", type(None): "null", bool: "a boolean"}.get(
        type(v), "a number")


def _table(where: str, value: object) -> Mapping[str, Any]:
    if not isinstance(value, dict):
        raise InputError(f"{where}: expected an object, found {_kind(value)}")
    return value


def _text(where: str, value: object) -> str:
    if not isinstance(value, str) or not value:
        raise InputError(f"{where}: expected a non-empty string, found {_kind(value)}")
    return value


NO_BLOCK = ("has no assembly block (a per-axis passport of a two-axis unit cannot give a "
            "vector)")


def read_compensation(doc: Any, source: str) -> PassportCompensation:
    """The compensation of a parsed passport (its digest already checked by the caller); one
    InputError line naming ``source`` and the field for anything missing or malformed, and for a
    matrix that does not invert its own axes' model (see :data:`CONSISTENCY_RTOL`)."""
    if not isinstance(doc, dict):
        raise InputError(f"{source}: not a passport (expected a JSON object)")
    if "assembly" not in doc:
        raise InputError(f"{source}: {NO_BLOCK}")
    top = {k: doc.get(k) for k in ("unit", "lot", "product", "verdict")}
    for key, value in top.items():
        _text(f"{source}: {key}", value)
    attempt = doc.get("attempt")
    if isinstance(attempt, bool) or not isinstance(attempt, int) or attempt < 1:
        raise InputError(f"{source}: attempt: expected an integer ≥ 1, found {attempt!r:.40}")
    seal = _table(f"{source}: seal", doc.get("seal"))
    sha = _text(f"{source}: seal.sha256", seal.get("sha256"))

    where = f"{source}: assembly"
    block = _table(where, doc["assembly"])
    name = _text(f"{where}.name", block.get("name"))
    order = block.get("axes_order")
    if not isinstance(order, list) or not all(isinstance(a, str) and a for a in order):
        raise InputError(f"{where}.axes_order: expected a list of axis names")
    if len(set(order)) != len(order):
        dup = next(a for a in order if order.count(a) > 1)
        raise InputError(f"{where}.axes_order: axis {dup!r} appears twice")
    n = len(order)
    if n < MIN_AXES:
        raise InputError(f"{where}.axes_order: expected at least {MIN_AXES} axes for a vector, "
                         f"found {n}")
    g = _numbers(f"{where}.g_mps2", block.get("g_mps2"), ())
    if not g > 0:
        raise InputError(f"{where}.g_mps2: expected a positive gravity in m/s²")
    comp = _table(f"{where}.compensation", block.get("compensation"))
    m = _numbers(f"{where}.compensation.matrix", comp.get("matrix"), (3, n))
    o = _numbers(f"{where}.compensation.offset_mps2", comp.get("offset_mps2"), (3,))
    noise_cov = _numbers(f"{where}.compensation.noise_covariance_mps2",
                         comp.get("noise_covariance_mps2"), (3, 3))
    if not np.all(np.diag(noise_cov) >= 0):
        raise InputError(f"{where}.compensation.noise_covariance_mps2: expected a covariance "
                         "(variances ≥ 0 on the diagonal)")
    axes = _table(f"{where}.axes", block.get("axes"))
    w = np.empty((n, 3))
    c = np.empty(n)
    sig = np.empty(n)
    covs: list[FloatArray] = []
    for i, axis in enumerate(order):
        at = f"{where}.axes[{json.dumps(axis, ensure_ascii=False)}]"
        if axis not in axes:
            raise InputError(f"{at}: missing (axes_order names it)")
        a = _table(at, axes[axis])
        w[i] = _numbers(f"{at}.w_code_per_mps2", a.get("w_code_per_mps2"), (3,))
        c[i] = _numbers(f"{at}.c_code", a.get("c_code"), ())
        sig[i] = _numbers(f"{at}.noise_code_std", a.get("noise_code_std"), ())
        if not sig[i] > 0:
            raise InputError(f"{at}.noise_code_std: expected a noise > 0 codes")
        cov = _numbers(f"{at}.parameter_covariance", a.get("parameter_covariance"), (4, 4))
        if not np.all(np.diag(cov) >= 0):
            raise InputError(f"{at}.parameter_covariance: expected a covariance (variances "
                             "≥ 0 on the diagonal)")
        covs.append(cov)
    _check_consistent(where, m, o, w, c)
    return PassportCompensation(
        unit=str(top["unit"]), lot=str(top["lot"]), attempt=attempt,
        product=str(top["product"]), verdict=str(top["verdict"]), passport_sha256=sha,
        assembly_name=name, axes_order=tuple(order), g_mps2=float(g),
        compensation=Compensation(axes=tuple(order), matrix_mps2_per_code=m, offset_mps2=o,
                                  noise_covariance_mps2=noise_cov, w=w, c=c,
                                  noise_code_std=sig, parameter_covariances=tuple(covs)))


def _check_consistent(where: str, m: FloatArray, o: FloatArray, w: FloatArray, c: FloatArray
                      ) -> None:
    # any left inverse of the axes' model satisfies M·W = I and o = −M·c, whatever its weights:
    # a block that does not was edited or written with its columns in another order
    worst = float(np.max(np.abs(m @ w - np.eye(3))))
    if not worst <= CONSISTENCY_RTOL:
        raise InputError(f"{where}.compensation.matrix: does not invert the axes' "
                         f"w_code_per_mps2 (|M·W − I| = {worst:.3g}); are its columns in "
                         "axes_order?")
    scale = np.abs(m) @ np.abs(c)
    off = np.abs(o + m @ c)
    if not np.all(off <= CONSISTENCY_RTOL * np.maximum(scale, 1e-12)):
        raise InputError(f"{where}.compensation.offset_mps2: is not −matrix·c_code of the axes "
                         f"(off by up to {float(np.max(off)):.3g} m/s²)")


# ---------------------------------------------------------------------------------------------
# The codes CSV of ``harness compensate``


@dataclass(frozen=True, eq=False)
class CodesTable:
    """The rows of a codes CSV: the carried columns' names and cell texts, and the codes
    (m, n) in the passport's ``axes_order``."""

    carried: tuple[str, ...]
    carried_cells: tuple[tuple[str, ...], ...]
    codes: npt.NDArray[np.int64]


def _code(source: str, line: int, column: str, text: str) -> int:
    cell = text.strip()
    where = f"{source}: line {line}, column {column}"
    if _INTEGER.fullmatch(cell):
        # a digit string longer than any int32 is out of range without being converted (Python
        # refuses to convert one of thousands of digits)
        value = int(cell) if len(cell) <= 12 else _INT32_MAX + 1
        if not _INT32_MIN <= value <= _INT32_MAX:
            raise InputError(f"{where}: {cell:.40} is outside the int32 range of an ADC code")
        return value
    try:
        number = float(cell)
    except ValueError:
        number = 0.0
    if not math.isfinite(number):
        raise InputError(f"{where}: {cell!r:.40} is not finite; expected an integer ADC code")
    raise InputError(f"{where}: {cell!r:.40} is not an integer; expected an integer ADC code")


def parse_codes(text: str, axes: Sequence[str], source: str = "<codes>") -> CodesTable:
    """Parse a codes CSV (see the module's docstring) for the axes ``axes``; blank lines are
    skipped; InputError naming ``source``, the line and the column of the first problem."""
    reader = csv.reader(io.StringIO(text, newline=""), strict=True)
    try:
        header = [h.strip() for h in next(reader)]
    except StopIteration:
        raise InputError(f"{source}: empty file, expected a header row") from None
    except csv.Error as exc:
        raise InputError(f"{source}: line 1: {exc}") from None
    for j, name in enumerate(header):
        if not name:
            raise InputError(f"{source}: line 1: column {j + 1} has no name")
        if header.count(name) > 1:
            raise InputError(f"{source}: line 1: column {name!r} appears twice")
    missing = [a for a in axes if a not in header]
    if missing:
        raise InputError(f"{source}: line 1: missing column {missing[0]!r} (one column per "
                         f"axis of the passport: {', '.join(axes)})")
    carried = [j for j, name in enumerate(header) if name not in axes]
    clash = [header[j] for j in carried if header[j] in OUTPUT_COLUMNS]
    if clash:
        raise InputError(f"{source}: line 1: column {clash[0]!r} is an output column's name")
    index = [header.index(a) for a in axes]
    cells_out: list[tuple[str, ...]] = []
    codes: list[list[int]] = []
    line = reader.line_num + 1  # where the next record starts
    try:
        for cells in reader:
            if cells and any(c.strip() for c in cells):
                if len(cells) != len(header):
                    raise InputError(f"{source}: line {line}: {len(cells)} cells, header has "
                                     f"{len(header)}")
                codes.append([_code(source, line, header[j], cells[j]) for j in index])
                cells_out.append(tuple(cells[j] for j in carried))
            line = reader.line_num + 1
    except csv.Error as exc:
        raise InputError(f"{source}: line {line}: {exc}") from None
    return CodesTable(
        carried=tuple(header[j] for j in carried), carried_cells=tuple(cells_out),
        codes=np.array(codes, dtype=np.int64).reshape(len(codes), len(axes)))


def compensate_table(pc: PassportCompensation, table: CodesTable
                     ) -> tuple[FloatArray, FloatArray]:
    """f̂ (m, 3) and its standard uncertainty (m, 3), both in m/s², of every row."""
    f = pc.apply(table.codes.astype(np.float64))
    return f, pc.standard_uncertainty_mps2(f)


def render_csv(table: CodesTable, f: npt.NDArray[np.float64], u: npt.NDArray[np.float64]) -> str:
    """The output CSV: the carried columns unchanged, then :data:`OUTPUT_COLUMNS` (floats in
    their shortest exact form)."""
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow([*table.carried, *OUTPUT_COLUMNS])
    for cells, fr, ur in zip(table.carried_cells, f.tolist(), u.tolist(), strict=True):
        writer.writerow([*cells, *(repr(x) for x in fr), *(repr(x) for x in ur)])
    return str(out.getvalue())


def render_json(table: CodesTable, f: npt.NDArray[np.float64], u: npt.NDArray[np.float64]
                ) -> str:
    """The output as a JSON list of objects: the carried columns as strings, then
    :data:`OUTPUT_COLUMNS` as numbers."""
    rows = [{**dict(zip(table.carried, cells, strict=True)),
             **dict(zip(OUTPUT_COLUMNS, [*fr, *ur], strict=True))}
            for cells, fr, ur in zip(table.carried_cells, f.tolist(), u.tolist(), strict=True)]
    return json.dumps(rows, indent=2, ensure_ascii=False, allow_nan=False) + "\n"


# ---------------------------------------------------------------------------------------------
# JSON


def _rows(a: FloatArray) -> list[Any]:
    return [float(x) for x in a] if a.ndim == 1 else [_rows(r) for r in a]


def compensation_document(pc: PassportCompensation) -> dict[str, Any]:
    """The JSON export as a dict (schema :data:`JSON_SCHEMA`)."""
    return {
        "schema": JSON_SCHEMA, "unit": pc.unit, "lot": pc.lot, "attempt": pc.attempt,
        "product": pc.product, "passport_sha256": pc.passport_sha256,
        "axes_order": list(pc.axes_order), "matrix": _rows(pc.matrix_mps2_per_code),
        "offset_mps2": _rows(pc.offset_mps2),
        "noise_covariance_mps2": _rows(pc.noise_covariance_mps2), "g_mps2": pc.g_mps2,
    }


def compensation_json(pc: PassportCompensation) -> str:
    """The JSON export as text (indented, one trailing newline; floats exactly as stored)."""
    return json.dumps(compensation_document(pc), indent=2, ensure_ascii=False,
                      allow_nan=False) + "\n"


# ---------------------------------------------------------------------------------------------
# C header


def c_string_literal(text: str) -> str:
    """``text`` as a C99 string literal of its UTF-8 bytes: printable ASCII as itself, except
    the quote, the backslash and ``?`` (trigraphs are on in C99), everything else as a
    three-digit octal escape (a hex escape would swallow a following hex digit)."""
    out = ['"']
    for byte in text.encode("utf-8"):
        ch = chr(byte)
        if ch in '"\\?':
            out.append("\\" + ch)
        elif 0x20 <= byte < 0x7F:
            out.append(ch)
        else:
            out.append(f"\\{byte:03o}")
    out.append('"')
    return "".join(out)


def _comment_text(text: str) -> str:
    """Free text for inside a C block comment: quoted and escaped as a string literal, with
    ``*/`` and ``/*`` broken so the text can neither end the comment nor trip -Wcomment."""
    s = c_string_literal(text)
    return s.replace("*/", "*\\057").replace("/*", "\\057*")


def c_float(value: float) -> str:
    """A float32 literal that reads back as the float32 nearest ``value``: the value is rounded
    to float32 first, then written with 9 significant digits (enough to round-trip any float32),
    so the C compiler's own decimal conversion cannot round it a second time differently."""
    f32 = np.float32(value)
    if not np.isfinite(f32):
        raise InputError(f"{value!r} does not fit a float32")
    text = f"{float(f32):.9g}"
    if not any(ch in text for ch in ".e"):
        text += ".0"  # "1f" is not a C literal, "1.0f" is
    return text + "f"


def _c_array(values: Sequence[str], indent: str) -> str:
    return "{" + ", ".join(values) + "}" if len(values) <= 4 else (
        "{\n" + ",\n".join(indent + "    " + v for v in values) + "\n" + indent + "}")


def c_header(pc: PassportCompensation) -> str:
    """A C99 header with the passport's compensation: ``PASSPORT_N_AXES``, the axis names, the
    matrix (m/s² per code) and offset (m/s²) as float32 arrays, and
    ``passport_compensate(codes, a_mps2)`` computing a = M·N + o in float arithmetic (a loop, no
    allocation, no libm). Every identifier is fixed; passport text (axis names, product) only
    ever appears escaped, inside string literals or comments."""
    n = pc.n_axes
    names = ", ".join(c_string_literal(a) for a in pc.axes_order)
    matrix_rows = ",\n".join(
        "    " + _c_array([c_float(x) for x in row], "    ") for row in pc.matrix_mps2_per_code)
    offset = _c_array([c_float(x) for x in pc.offset_mps2], "")
    lines = [
        "/* Compensation coefficients from an accelerometer passport.",
        f" * unit {_comment_text(pc.unit)}, lot {_comment_text(pc.lot)}, attempt {pc.attempt}, "
        f"product {_comment_text(pc.product)}",
        f" * assembly {_comment_text(pc.assembly_name)}, axes "
        + ", ".join(_comment_text(a) for a in pc.axes_order),
        f" * passport sha256 {pc.passport_sha256 if _is_hex(pc.passport_sha256) else '?'}",
        " * a_mps2 = PASSPORT_MATRIX_MPS2_PER_CODE * codes + PASSPORT_OFFSET_MPS2: the specific",
        " * force in m/s^2 in the cube frame from one reading of raw ADC codes, in the order of",
        " * PASSPORT_AXIS_NAMES. Generated by `harness export --format c-header`; do not edit. */",
        f"#ifndef {C_GUARD}",
        f"#define {C_GUARD}",
        "",
        "#include <stdint.h>",
        "",
        f"#define PASSPORT_N_AXES {n}",
        f"#define PASSPORT_G_MPS2 {c_float(pc.g_mps2)}",
        "",
        "/* The axes in the order of the codes (UTF-8). */",
        f"static const char *const PASSPORT_AXIS_NAMES[PASSPORT_N_AXES] = {{{names}}};",
        "",
        "/* m/s^2 per code, 3 rows (x, y, z of the cube frame) of PASSPORT_N_AXES columns. */",
        "static const float PASSPORT_MATRIX_MPS2_PER_CODE[3][PASSPORT_N_AXES] = {",
        matrix_rows,
        "};",
        "",
        "/* m/s^2 */",
        f"static const float PASSPORT_OFFSET_MPS2[3] = {offset};",
        "",
        "/* The name of axis i (0 <= i < PASSPORT_N_AXES), else a null pointer. */",
        "static inline const char *passport_axis_name(int i)",
        "{",
        "    return (i >= 0 && i < PASSPORT_N_AXES) ? PASSPORT_AXIS_NAMES[i] : (const char *)0;",
        "}",
        "",
        "/* a_mps2 = M * codes + o, in float arithmetic. */",
        "static inline void passport_compensate(const int32_t codes[PASSPORT_N_AXES], "
        "float a_mps2[3])",
        "{",
        "    int k;",
        "    int i;",
        "    for (k = 0; k < 3; ++k) {",
        "        float acc = PASSPORT_OFFSET_MPS2[k];",
        "        for (i = 0; i < PASSPORT_N_AXES; ++i) {",
        "            acc += PASSPORT_MATRIX_MPS2_PER_CODE[k][i] * (float)codes[i];",
        "        }",
        "        a_mps2[k] = acc;",
        "    }",
        "}",
        "",
        f"#endif /* {C_GUARD} */",
    ]
    return "\n".join(lines) + "\n"


def _is_hex(text: str) -> bool:
    return len(text) == 64 and all(ch in "0123456789abcdef" for ch in text)
