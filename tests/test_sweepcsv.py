"""The sweep CSV readers: the vectorised reader of plain files and the csv-module reader give the
same table, value for value, and the same error, message for message; numbers are converted as
float() and int() convert them; the table groups rows by axis and run."""

from __future__ import annotations

import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from harness.core.errors import InputError
from harness.core.sweepcsv import read_sweep, read_sweep_strict
from harness.core.sweepfast import read_plain
from harness.core.sweeptable import FLOATS, INTS, LABELS, OPTIONAL, SweepTable


def examples(share: float) -> int:
    """A share of the active profile's example count (as in test_hostile_input)."""
    return max(5, round(settings().max_examples * share))


@pytest.fixture(scope="module")
def scratch() -> Iterator[Path]:
    with tempfile.TemporaryDirectory(prefix="sweepcsv-") as folder:
        yield Path(folder)


def outcome(read: Callable[[], SweepTable | None]) -> tuple[str, object]:
    """What a reader gave: ("table", its columns) or ("error", the message); never None."""
    try:
        table = read()
    except InputError as exc:
        return "error", str(exc)
    assert isinstance(table, SweepTable)
    return "table", columns(table)


def columns(t: SweepTable) -> dict[str, object]:
    """Every column as comparable values: floats by their bits, so -0.0 differs from 0.0."""
    def bits(a: np.ndarray | None) -> object:
        if a is None:
            return None
        return (str(a.dtype), a.view(np.int64).tolist() if a.dtype == np.float64 else a.tolist())
    return {"source": t.source, "columns": t.columns, "angle_deg": bits(t.angle_deg),
            "code": bits(t.code), "run": bits(t.run), "phase_deg": bits(t.phase_deg),
            "t_s": bits(t.t_s), "code_std": bits(t.code_std), "n": bits(t.n),
            "axis": (t.axis.names, t.axis.index.tolist()),
            "mounting": (t.mounting.names, t.mounting.index.tolist())}


# ---------------------------------------------------------------------------------------------
# strategies: plain texts (ASCII, no quotes) that a sweep writer or a careless hand would make

def _fixed(value: float, decimals: int) -> str:
    return f"{value:.{decimals}f}"


TRICKY = st.sampled_from([
    "nan", "inf", "-inf", "Infinity", "1_000", "0x10", " 7 ", "\t1.5", "1.5 ", "1e", "--1",
    "1.2.3", "1-2", "+", "-", ".", "+.5", "-.5", "5.", "-0", "+0", "-0.000", "", " ", "00012",
    "9" * 15, "9" * 16, "9" * 20, "0." + "1" * 8, "1" * 8 + ".5", "12345678.87654321",
    "123456789.1", "2147483647", "2147483648", "-2147483648", "-2147483649", "1" * 65,
    "1e308", "1e309", "-1e-400", "4.9e-324", "1E5", "1e+05", "+-1", "e5", ".e1", "1,5"])
NUMBER = st.one_of(
    st.floats(allow_nan=False, allow_infinity=False).map(repr),
    st.builds(_fixed, st.floats(-1e9, 1e9), st.integers(0, 9)),
    st.integers(-10**12, 10**12).map(str),
    st.from_regex(r"[+-]?[0-9]{0,18}(\.[0-9]{0,10})?([eE][+-]?[0-9]{1,3})?", fullmatch=True),
    TRICKY,
)
INTEGER = st.one_of(st.integers(-5, 10**6).map(str), st.integers(-2**40, 2**40).map(str),
                    TRICKY)
LABEL = st.sampled_from(["X", "Y", "Z", "A", "B", "C", "D", "axis-1", "X ", " Y", "", " ",
                         "\x01", "a\x7fb", "x" * 64, "x" * 65, "12", "-"])


@st.composite
def plain_sweep(draw: st.DrawFn) -> bytes:
    """A mostly valid plain sweep: columns keep a number of decimals (as writers do) with some
    cells drawn from anything, some blank or ragged lines, \\n or \\r\\n endings."""
    header = draw(st.permutations(["angle_deg", "code", *draw(
        st.lists(st.sampled_from(OPTIONAL), unique=True))]))
    decimals = {name: draw(st.integers(0, 9)) for name in header}
    labels = {name: draw(st.lists(st.sampled_from(["X", "Y", "A", "B", "Z"]), min_size=1,
                                  max_size=3)) for name in header if name in LABELS}
    messy = draw(st.sampled_from([0.0, 0.0, 0.01, 0.3]))  # share of cells drawn from anything
    ragged = draw(st.sampled_from([0, 0, 40, 400]))  # one line in that many is ragged or blank
    lines = [",".join(header)]
    for i in range(draw(st.integers(0, 60))):
        cells = []
        for name in header:
            if draw(st.floats(0, 1)) < messy:
                cells.append(draw(LABEL if name in LABELS else INTEGER if name in INTS
                                  else NUMBER))
            elif name in LABELS:
                cells.append(labels[name][i * len(labels[name]) // 61])
            elif name in INTS:
                cells.append(str(draw(st.integers(1, 4 if name == "run" else 64))))
            else:
                value = draw(st.floats(-2e4, 2e4) if name == "code" else st.floats(0.001, 90))
                cells.append(_fixed(value, decimals[name]))
        kind = draw(st.integers(0, ragged)) if ragged else 3
        if kind == 0:
            cells = cells[:-1]
        elif kind == 1:
            cells.append("1")
        elif kind == 2:
            lines.append(draw(st.sampled_from(["", " ", ",,", " , \t"])))
        lines.append(",".join(cells))
    eol = draw(st.sampled_from(["\n", "\r\n"]))
    text = eol.join(lines) + (eol if draw(st.booleans()) else "")
    return (b"\xef\xbb\xbf" if draw(st.integers(0, 9)) == 0 else b"") + text.encode("ascii")


@st.composite
def any_sweep(draw: st.DrawFn) -> bytes:
    """A plain sweep with one edit that may make it not plain: a quote, a lone \\r, a non-ASCII
    or non-UTF-8 byte, a NUL, anywhere."""
    data = draw(plain_sweep())
    edit = draw(st.sampled_from([b'"', b'"1,2"', b"\r", b"\xc3\xa9", b"\xff", b"\x00",
                                 b"\xe2\x80\xa8", b"\xef\xbb\xbf"]))
    at = draw(st.integers(0, len(data)))
    return data[:at] + edit + data[at:]


def is_plain(data: bytes) -> bool:
    body = data.removeprefix(b"\xef\xbb\xbf")
    return (body.isascii() and b'"' not in body and b"\x00" not in body
            and body.count(b"\r") == body.count(b"\r\n"))


def fuzz(share: float) -> settings:
    """@settings for a reader property: its share of the profile's examples."""
    return settings(max_examples=examples(share), deadline=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                           HealthCheck.function_scoped_fixture])


@fuzz(3.0)
@given(data=plain_sweep(), block=st.sampled_from([8, 33, 97, 256, 4096, 1 << 20]))
def test_plain_files_read_as_the_csv_module_reads_them(scratch: Path, data: bytes,
                                                       block: int) -> None:
    path = scratch / "plain.csv"
    path.write_bytes(data)
    assert is_plain(data)
    strict = outcome(lambda: read_sweep_strict(path))
    # a plain file is never handed on (outcome refuses None): a table or an error
    assert outcome(lambda: read_plain(path, str(path), block_bytes=block)) == strict


@fuzz(2.0)
@given(data=any_sweep(), block=st.sampled_from([16, 64, 1 << 20]))
def test_any_file_reads_as_the_csv_module_reads_it(scratch: Path, data: bytes,
                                                   block: int) -> None:
    """Also when the file is not plain only after its first problem (the csv-module reader
    reports undecodable bytes and NUL before any other problem)."""
    path = scratch / "any.csv"
    path.write_bytes(data)
    strict = outcome(lambda: read_sweep_strict(path))

    def vectorised_or_handed_on() -> SweepTable:
        table = read_plain(path, str(path), block_bytes=block)
        if table is None:
            assert not is_plain(data) or len(data) > 131072
            return read_sweep_strict(path)
        return table

    assert outcome(vectorised_or_handed_on) == strict
    assert outcome(lambda: read_sweep(path)) == strict


@fuzz(3.0)
@given(values=st.lists(st.one_of(st.floats(allow_nan=False, allow_infinity=False).map(repr),
                                 st.builds(_fixed, st.floats(-1e8, 1e8), st.integers(0, 8)),
                                 st.from_regex(r"[+-]?[0-9]{1,9}\.[0-9]{0,9}", fullmatch=True),
                                 st.from_regex(r"[+-]?[0-9]{1,16}", fullmatch=True)),
                       min_size=1, max_size=40))
def test_numbers_are_what_float_makes_of_them(scratch: Path, values: list[str]) -> None:
    path = scratch / "numbers.csv"
    path.write_text("angle_deg,code\n" + "".join(f"{i},{v}\n" for i, v in enumerate(values)))
    table = read_plain(path, str(path))
    assert table is not None
    expected = np.array([float(v) for v in values])
    assert table.code.view(np.int64).tolist() == expected.view(np.int64).tolist()


def test_every_digit_split_of_a_number_is_exact(scratch: Path) -> None:
    """Each count of digits before (0…9) and after (0…9) the dot, both signs: the digit-word
    path, its two-word case and the hand-over to numpy's cast."""
    rng = np.random.default_rng(7)
    cells = []
    for before in range(10):
        for after in range(10):
            for sign in ("", "-", "+"):
                whole = "".join(rng.choice(list("0123456789"), before))
                frac = "".join(rng.choice(list("0123456789"), after))
                if before + after:
                    cells.append(f"{sign}{whole}.{frac}" if after or before % 2 else
                                 f"{sign}{whole}")
    path = scratch / "digits.csv"
    path.write_text("angle_deg,code\n" + "".join(f"{c},{c}\n" for c in cells))
    table = read_plain(path, str(path))
    assert table is not None
    expected = np.array([float(c) for c in cells])
    assert table.code.view(np.int64).tolist() == expected.view(np.int64).tolist()


def test_a_large_plain_sweep_is_read_vectorised_and_grouped(scratch: Path) -> None:
    rows = []
    for axis in ("X", "Y"):
        for run in (2, 1):
            rows += [f"{axis},{run},{a}.5,{1000 * run + a}.25,16" for a in range(200)]
    path = scratch / "large.csv"
    path.write_text("axis,run,angle_deg,code,n\r\n" + "\r\n".join(rows) + "\r\n")
    table = read_plain(path, str(path), block_bytes=1000)
    assert table is not None
    assert table.n_rows == 800 and table.axes() == ["X", "Y"]
    runs = table.runs("Y")
    assert list(runs) == [1, 2]  # ascending run labels, whatever the file's order
    assert runs[1].tolist() == list(range(600, 800))
    assert table.code[runs[1]][:2].tolist() == [1000.25, 1001.25]
    assert table.mounting.at(runs[1]) == "A" and table.phase_deg is None
    assert table.n is not None and set(table.n.tolist()) == {16}


@pytest.mark.parametrize(("text", "expect"), [
    (b"", "empty file, expected a header row"),
    (b"\xef\xbb\xbf", "empty file, expected a header row"),
    (b"angle_deg,code\r\n", "no data rows"),
    (b"angle_deg,code\n\n , \n", "no data rows"),
    (b"angle_deg,code,run\n1,2,2147483648\n", "line 2, column run: '2147483648' is out of range"),
    (b"angle_deg,code,n\n1,2,1\n1,2,0\n", "line 3, column n: must be at least 1"),
    (b"angle_deg,code\n1,2\n1,2,\n", "line 3: 3 cells, header has 2"),
    (b"angle_deg,code\n1,2\n1,1.5e\n", "line 3, column code: '1.5e' is not a number"),
    (b"angle_deg,axis,code\n1,X,2\n1,\x01,2\n", "line 3, column axis: expected a non-empty"),
    # the first problem in the file wins, also over a later quote or a later bad byte
    (b'angle_deg,code\n1,x\n"2",3\n', "line 2, column code: 'x' is not a number"),
    (b"angle_deg,code\n1,x\n2,\xff\n", "line 3: not UTF-8 text (byte 0xff)"),
    (b"angle_deg,code\n1,x\n2,\x00\n", "line 3: contains a NUL byte"),
    (b"angle_deg,code\n1,x\n2\r3\n", "line 2, column code: 'x' is not a number"),
])
def test_errors_name_the_first_problem(scratch: Path, text: bytes, expect: str) -> None:
    path = scratch / "error.csv"
    path.write_bytes(text)
    for read in (read_sweep, read_sweep_strict):
        with pytest.raises(InputError) as info:
            read(path)
        assert str(info.value).startswith(f"{path}: {expect}"), info.value


def test_columns_absent_from_the_file_take_the_contract_defaults(scratch: Path) -> None:
    path = scratch / "defaults.csv"
    path.write_text("code,angle_deg\n1.5,0\n2.5,30\n")
    table = read_sweep(path)
    assert table.run.tolist() == [1, 1]
    assert table.axes() == ["X"] and table.mounting.names == ("A",)
    assert table.t_s is None and table.code_std is None and table.n is None
    assert table.code.tolist() == [1.5, 2.5] and table.angle_deg.tolist() == [0.0, 30.0]
    assert not table.code.flags.writeable
    assert set(FLOATS | INTS | LABELS) == set(OPTIONAL) | {"angle_deg", "code"}
