"""Hostile and broken input, end to end through the command line.

- ``harness fit`` on random CSV texts (headers, cells, quotes, newlines in quotes, NUL, BOM,
  non-UTF-8 bytes, huge numbers, many columns, ragged rows): exit 0 with output, or exit 2 with
  one line naming the file (and the line, where there is one) — never a traceback; and valid
  sweeps with one corruption injected: the message names the corrupted line.
- ``harness replay`` on a real signed journal after random edits (truncation, deleted,
  reordered and duplicated lines, byte and number edits, a consistently re-hashed line,
  appended garbage): the original passport's content and digest, an INCOMPLETE passport for a
  prefix of whole lines that ends at a signature, or exit 1 naming the first bad line (or the
  records left unsigned) — never a passport from a journal that does not verify.
- Unit serials and lot names: exactly ``[A-Za-z0-9][A-Za-z0-9_-]{0,31}`` (ASCII) is accepted;
  anything else is refused before anything touches the disk.
- A signed simulated lot: it verifies file by file and as a lot; malformed passports (not
  JSON, not UTF-8, deep nesting, huge integers, truncated) through ``harness verify`` and
  ``harness report`` are one line and exit 2, byte edits exit 1 or 2; hostile trusted-key and
  private-key files are refused in one line naming the file; the private key appears in no
  output and no file but its own. (Forgeries by whoever lacks the key: tests/test_attacks.py.)

Example counts are shares of the active Hypothesis profile's (tests/conftest.py: ``default``
60, ``robustness`` 5000), so the robustness profile scales them too. Under ``default``:
CSV 60 random texts + 60 corrupted sweeps; journals 30 for each of the 8 kinds of edit; names
120 for check_name, 9 refused lots and 6 refused serials end to end; 30 passport byte edits.
"""

from __future__ import annotations

import base64
import contextlib
import io
import json
import re
import shutil
import string
import warnings
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from harness.cli import main
from harness.core.errors import InputError
from harness.core.model import predict_codes
from harness.core.sweepcsv import OPTIONAL, REQUIRED
from harness.station.accept import unit_paths
from harness.station.canonical import canonical_bytes, sha256_hex
from harness.station.config import check_name
from harness.station.journal import JournalError, channel_stats, read_journal
from harness.station.keys import TrustStore
from harness.station.verify import verify_journal

ROOT = Path(__file__).resolve().parent.parent
K0 = 0.0015


def examples(share: float) -> int:
    """A share of the active profile's example count (60 by default, 5000 under robustness)."""
    return max(5, round(settings().max_examples * share))


def fuzz(share: float = 1.0) -> Callable[[Any], Any]:
    """@settings for a CLI fuzz test: its example count; capsys/tmp fixtures are reused (every
    example reads and so clears the captured output)."""
    return settings(max_examples=examples(share), deadline=None,
                    suppress_health_check=[HealthCheck.function_scoped_fixture,
                                           HealthCheck.too_slow, HealthCheck.data_too_large])


class Fixture(dict[str, Any]):
    """A module fixture's values, shown briefly in Hypothesis's reports (not the whole journal)."""

    def __repr__(self) -> str:
        return f"<{', '.join(self)}>"


def run_cli(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    capsys.readouterr()
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def one_line(err: str) -> str:
    assert err.endswith("\n") and err.count("\n") == 1, repr(err)
    assert "Traceback" not in err
    return err


# =============================================================================================
# harness fit: random CSV texts

KNOWN = REQUIRED + OPTIONAL
UNKNOWN = ("colour", "Angle_deg", "angle", "codes", "", " ", "angle deg", "\ufeffcode",
           "code\x00", "ångle_deg", "run,", '"code"', "t_s\n", "x" * 70, "CODE")
NUMBERS = st.one_of(
    st.integers(-10**6, 10**6).map(str),
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.floats(-1e4, 1e4).map(lambda f: f"{f:.3f}"),
    st.sampled_from(["nan", "NaN", "-nan", "inf", "-inf", "Infinity", "1e308", "-1e308", "1e309",
                     "1e-400", "4.9e-324", "9" * 64, "9" * 65, "0x10", "1_000", "+5", "-0",
                     ".5", "5.", "1e", "--1", "\u0661\u0662", "1\u00a0", " 7 ", "0", "1", "3"]),
)
LABELS = st.sampled_from(["A", "B", "C", "D", "E", "X", "Y", "Z", "", " ", "\x01", "\x7f", "é",
                          "a\u200bb", "X Y", "\u2028"])
WEIRD = st.one_of(
    st.sampled_from(['"', '""', '"a,b"', '"1\n2"', '"1"2', '1"2', "\x00", "\ufeff", ",", "\r",
                     "\n", "\r\n", "a" * 70, "\u2028", "\\", "'", '"\n', "\t"]),
    st.text(max_size=8),
)
CELLS = st.one_of(NUMBERS, NUMBERS, LABELS, WEIRD)
BAD_BYTES = st.sampled_from([b"\xff", b"\xfe", b"\xc3", b"\xc3\x28", b"\x80", b"\xed\xa0\x80",
                             b"\xf4\x90\x80\x80", b"\x00", b"\xef\xbb\xbf"])


@st.composite
def random_csv(draw: st.DrawFn) -> bytes:
    """Any CSV-ish bytes: mostly the known columns so that some texts get far into the fit."""
    header = draw(st.lists(st.one_of(st.sampled_from(KNOWN), st.sampled_from(KNOWN),
                                     st.sampled_from(UNKNOWN)), max_size=9))
    if draw(st.booleans()):  # usually with the required columns
        header = ["angle_deg", "code", *header]
    if draw(st.integers(0, 9)) == 0:  # many columns
        header = header + [f"c{i}" for i in range(draw(st.integers(10, 600)))]
    width = len(header)
    rows = draw(st.lists(
        st.lists(CELLS, min_size=max(0, width - 1) if draw(st.booleans()) else 0,
                 max_size=width + 2), max_size=30))
    if rows and draw(st.integers(0, 9)) == 0:  # a very wide row
        rows[0] = rows[0] + ["1"] * draw(st.integers(100, 5000))
    eol = draw(st.sampled_from(["\n", "\r\n", "\r"]))
    text = eol.join([",".join(header), *(",".join(r) for r in rows)])
    if draw(st.booleans()):
        text += eol
    data = text.encode("utf-8")
    if draw(st.booleans()):
        data = b"\xef\xbb\xbf" + data
    for _ in range(draw(st.integers(0, 2)) if draw(st.integers(0, 3)) == 0 else 0):
        at = draw(st.integers(0, len(data)))
        data = data[:at] + draw(BAD_BYTES) + data[at:]
    return data


@st.composite
def numeric_csv(draw: st.DrawFn) -> bytes:
    """Well-formed sweeps with arbitrary (finite, huge, tiny, repeated) numbers in every column:
    they reach the estimator."""
    finite = st.one_of(st.floats(allow_nan=False, allow_infinity=False),
                       st.floats(-1e5, 1e5), st.sampled_from([0.0, 1.0, 90.0, 1e300, -1e300,
                                                              5e-324, 1e-300]))
    positive = st.one_of(st.floats(min_value=5e-324, max_value=1e308),
                         st.sampled_from([1e-300, 1.0, 1e300]))
    optional = draw(st.lists(st.sampled_from(["run", "t_s", "code_std", "n", "phase_deg"]),
                             unique=True))
    header = ["angle_deg", "code", *optional]
    n = draw(st.integers(1, 25))
    rows = []
    for i in range(n):
        cells = {"angle_deg": draw(st.one_of(finite, st.just(float(i * 7 % 91)))),
                 "code": draw(st.one_of(finite, st.integers(-32768, 32767).map(float))),
                 "run": draw(st.integers(0, 2)), "t_s": draw(finite), "code_std": draw(positive),
                 "n": draw(st.integers(1, 10**6)), "phase_deg": draw(finite)}
        rows.append(",".join(repr(cells[c]) if isinstance(cells[c], float) else str(cells[c])
                             for c in header))
    return ("\n".join([",".join(header), *rows]) + "\n").encode()


@pytest.fixture(scope="module")
def scratch(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("hostile")


def check_fit_outcome(code: int, out: str, err: str, path: Path) -> None:
    """Exit 0 with output, or exit 2 with one line naming the file; nothing else."""
    assert code in (0, 2), (code, err)
    if code == 0:
        assert out.strip() and err == ""
    else:
        assert out == ""
        one_line(err)
        assert err.startswith("harness fit: ")
        assert str(path) in err, err


@fuzz(1.0)
@given(data=st.one_of(random_csv(), numeric_csv()), options=st.sampled_from(
    [(), ("--json",), ("--method", "paper"), ("--json", "--traces")]))
def test_fit_on_random_csv_is_a_result_or_one_line(
        scratch: Path, capsys: pytest.CaptureFixture[str], data: bytes,
        options: tuple[str, ...]) -> None:
    path = scratch / "random.csv"
    path.write_bytes(data)
    with warnings.catch_warnings(record=True) as caught:  # outside pytest: lines on stderr
        warnings.simplefilter("always")
        code, out, err = run_cli(capsys, "fit", str(path), "--k0", str(K0), *options)
    check_fit_outcome(code, out, err, path)
    assert not caught, [str(w.message) for w in caught]
    if code == 0 and "--json" in options:
        json.loads(out)  # strict JSON: no NaN or Infinity


def test_fit_errors_that_name_no_line_name_the_file(scratch: Path,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    for text in (b"", b"\xef\xbb\xbf", b"colour\n1\n", b"angle_deg,code,angle_deg\n1,2,3\n",
                 b"angle_deg,code\n", b"angle_deg,code\n1,2\n1,3\n1,4\n1,5\n",
                 b"angle_deg,code\n0,0\n45,0\n90,0\n"):
        path = scratch / "file-level.csv"
        path.write_bytes(text)
        code, out, err = run_cli(capsys, "fit", str(path), "--k0", str(K0))
        assert code == 2, text
        check_fit_outcome(code, out, err, path)
    folder = scratch / "a-folder.csv"
    folder.mkdir(exist_ok=True)
    code, out, err = run_cli(capsys, "fit", str(folder), "--k0", str(K0))
    assert code == 2
    check_fit_outcome(code, out, err, folder)


@pytest.mark.parametrize(("data", "expect"), [
    # found by the fuzzing above (each was a traceback, a silent misreading or a wrong line)
    (b'angle_deg,code\n0,1\n1,"2"3\n', "line 3: ',' expected after '\"'"),  # was read as 23
    (b'angle_deg,code\n0,1\n1,"2\n2,3\n3,4\n', "line 3: unexpected end of data"),  # was line 5
    (b"angle_deg,code\n0,1\r\n1,2\x00\n", "line 3: contains a NUL byte"),
    (b"\xef\xbb\xbfangle_deg,code\r\n0,1\r\n1,\xff\r\n", "line 3: not UTF-8 text (byte 0xff)"),
    (b"angle_deg,code\n0,1\n0,2\n0,3\n", "run 1: design has 1 distinct angle"),  # named no file
    (b"angle_deg,code,code_std\n0,1,1e-200\n30,2,1\n60,3,1\n90,1,1\n", "cannot be fitted"),
    (b"angle_deg,code\n0,1e200\n30,2e200\n60,3e200\n90,1e200\n", "cannot be fitted"),
    (b"angle_deg,code\n0,1e150\n30,2e150\n60,3e150\n90,1e150\n", "cannot be fitted"),
])
def test_fit_regressions(scratch: Path, capsys: pytest.CaptureFixture[str], data: bytes,
                         expect: str) -> None:
    path = scratch / "regression.csv"
    path.write_bytes(data)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        code, out, err = run_cli(capsys, "fit", str(path), "--k0", str(K0))
    assert code == 2 and out == "" and not caught, [str(w.message) for w in caught]
    assert one_line(err).startswith(f"harness fit: {path}: ") and expect in err, err


# ---------------------------------------------------------------------------------------------
# harness fit: a valid sweep with one corruption


@st.composite
def valid_sweep(draw: st.DrawFn) -> tuple[list[str], list[dict[str, str]]]:
    """A clean sweep: header (any column order) and rows as text cells."""
    optional = draw(st.lists(st.sampled_from(OPTIONAL), unique=True))
    header = draw(st.permutations(["angle_deg", "code", *optional]))
    n = draw(st.integers(5, 19))
    angles = np.linspace(0.0, 90.0, n)
    runs = draw(st.integers(1, 2)) if "run" in header else 1
    axes = draw(st.sampled_from([["X"], ["X", "Y"]])) if "axis" in header else ["X"]
    rows = []
    for axis in axes:
        for run in range(runs):
            codes = predict_codes(angles, bias_mps2=0.1, scale_mps2_per_code=K0,
                                  misalignment_deg=0.3)
            noise = np.random.default_rng([run, len(axis)]).normal(0.0, 0.5, n)
            for i, (a, c) in enumerate(zip(angles, codes + noise, strict=True)):
                rows.append({"angle_deg": repr(float(a)), "code": repr(float(c)),
                             "run": str(run), "mounting": "A", "axis": axis, "phase_deg": "0.0",
                             "t_s": repr(3.5 * i), "code_std": "0.5", "n": "16"})
    return list(header), [{k: r[k] for k in header} for r in rows]


NUMERIC_COLUMNS = ("angle_deg", "code", "phase_deg", "t_s", "code_std")
NOT_NUMBERS = ("abc", "nan", "inf", "-Infinity", "", "1e999", "1,5", "0x10", "1.2.3", "١e٢x",
               "9" * 65)


@st.composite
def corruption(draw: st.DrawFn, header: list[str], row: dict[str, str]
               ) -> tuple[str, list[str] | None, str]:
    """One corruption of a row: (kind, new cells or None for a raw edit, expected text)."""
    cells = [row[c] for c in header]
    column = draw(st.sampled_from(header))
    j = header.index(column)
    kinds = ["extra", "missing", "quote-open", "quote-junk", "nul", "not-utf8", "long"]
    if column in NUMERIC_COLUMNS:
        kinds.append("number")
    if column in ("run", "n"):
        kinds.append("integer")
    if column in ("code_std", "n", "run"):
        kinds.append("range")
    if column in ("axis", "mounting"):
        kinds.append("label")
    kind = draw(st.sampled_from(kinds))
    new = list(cells)
    if kind == "extra":
        new.insert(draw(st.integers(0, len(new))), draw(st.sampled_from(["1", "", "x"])))
        return kind, new, f"{len(new)} cells, header has {len(header)}"
    if kind == "missing":
        del new[j]
        return kind, new, f"{len(new)} cells, header has {len(header)}"
    if kind == "number":
        new[j] = draw(st.sampled_from(NOT_NUMBERS))
        if new[j] == "1,5":
            return kind, new, "cells, header has"
        return kind, new, f"column {column}"
    if kind == "integer":
        new[j] = draw(st.sampled_from(["1.5", "x", "", "1e3", "nan"]))
        return kind, new, f"column {column}: "
    if kind == "range":
        new[j] = {"code_std": draw(st.sampled_from(["0", "-0.5", "-0"])),
                  "n": draw(st.sampled_from(["0", "-3"])), "run": "-1"}[column]
        return kind, new, f"column {column}: "
    if kind == "label":
        new[j] = draw(st.sampled_from(["", " ", "\x01", "a\x7fb", "\u2028"]))
        return kind, new, f"column {column}: "
    if kind == "long":
        new[j] = "1" * 65
        return kind, new, f"column {column}: longer than"
    return kind, None, ""  # an edit of the line's text, made by the caller


def render(cells: list[str]) -> str:
    return ",".join(cells)


@fuzz(1.0)
@given(st.data())
def test_one_corruption_in_a_valid_sweep_names_its_line(
        scratch: Path, capsys: pytest.CaptureFixture[str], data: st.DataObject) -> None:
    header, rows = data.draw(valid_sweep(), label="sweep")
    eol = data.draw(st.sampled_from(["\n", "\r\n"]), label="eol")
    blank = data.draw(st.sets(st.integers(0, len(rows) - 1), max_size=3), label="blank lines")
    bom = data.draw(st.booleans(), label="bom")
    path = scratch / "corrupt.csv"
    # the clean sweep fits (only sometimes checked: a fit costs more than a parse)
    lines = [render(header)]
    numbers: list[int] = []  # physical line of each row
    for i, r in enumerate(rows):
        if i in blank:
            lines.append("")
        lines.append(render([r[c] for c in header]))
        numbers.append(len(lines))

    if data.draw(st.integers(0, 4), label="check clean") == 0:
        path.write_bytes((b"\xef\xbb\xbf" if bom else b"") + (eol.join(lines) + eol).encode())
        code, out, err = run_cli(capsys, "fit", str(path), "--k0", str(K0))
        assert code == 0, err
    k = data.draw(st.integers(0, len(rows) - 1), label="row")
    line = numbers[k]
    kind, new, expect = data.draw(corruption(header, rows[k]), label="corruption")
    bad = [x.encode() for x in lines]
    text = lines[line - 1]
    if new is not None:
        bad[line - 1] = render(new).encode()
    elif kind == "quote-open":  # an unterminated quote swallows the rest of the file
        at = data.draw(st.sampled_from([0, *(i + 1 for i, ch in enumerate(text) if ch == ",")]))
        bad[line - 1] = (text[:at] + '"' + text[at:]).encode()
    elif kind == "quote-junk":  # "1"2: text after a closing quote
        cells = text.split(",")
        j = data.draw(st.integers(0, len(cells) - 1))
        cells[j] = f'"{cells[j][:1]}"{cells[j][1:] or cells[j]}'
        bad[line - 1] = ",".join(cells).encode()
    elif kind == "nul":
        at = data.draw(st.integers(0, len(text)))
        bad[line - 1] = (text[:at] + "\x00" + text[at:]).encode()
        expect = "NUL"
    else:  # not-utf8
        raw = text.encode()
        at = data.draw(st.integers(0, len(raw)))
        junk = data.draw(BAD_BYTES.filter(lambda b: b not in (b"\x00", b"\xef\xbb\xbf")))
        bad[line - 1] = raw[:at] + junk + raw[at:]
        expect = "UTF-8"
    path.write_bytes((b"\xef\xbb\xbf" if bom else b"") + eol.encode().join(bad)
                     + eol.encode())
    code, out, err = run_cli(capsys, "fit", str(path), "--k0", str(K0))
    assert code == 2, (kind, bad[line - 1], out)
    one_line(err)
    assert out == ""
    named = re.search(r": line (\d+)", err)
    assert named is not None and int(named.group(1)) == line, (kind, line, err)
    assert str(path) in err and expect in err, (kind, expect, err)


# =============================================================================================
# harness replay: a real journal, edited


@pytest.fixture(scope="module")
def real(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """One simulated acceptance (a few seconds): its signed journal and passport. Edited copies
    are replayed in a reports root of their own that holds the simulated station's public key
    only, so the journal's signatures are checked and the replay prints an unsigned passport."""
    reports = tmp_path_factory.mktemp("reports")
    code = main(["accept", "--sim", "--sim-units", "1", "--reports-dir", str(reports),
                 "--lot", "H"])
    assert code == 0
    folder = reports / "H"
    journal = (folder / "SIM-0001.journal.jsonl").read_bytes()
    passport = (folder / "SIM-0001.passport.json").read_bytes()
    lines = journal.splitlines(keepends=True)
    assert b"".join(lines) == journal and all(x.endswith(b"\n") for x in lines)
    assert json.loads(passport)["verdict"] == "PASS"
    sigs = frozenset(i for i, x in enumerate(lines) if json.loads(x)["type"] == "sig")
    assert len(lines) - 1 in sigs and 0 not in sigs
    root = tmp_path_factory.mktemp("replay")
    (root / ".sim-station-key").mkdir()
    shutil.copy(reports / ".sim-station-key" / "sim.pub.json", root / ".sim-station-key")
    (root / "H").mkdir()
    return Fixture(journal=journal, lines=lines, passport=passport, sigs=sigs,
                   work=root / "H" / "SIM-0001.journal.jsonl")


def replay(capsys: pytest.CaptureFixture[str], real: dict[str, Any], data: bytes
           ) -> tuple[int, str, str]:
    """Replay ``data``; whatever the verdict, a journal that does not verify gives no passport."""
    path: Path = real["work"]
    path.write_bytes(data)
    code, out, err = run_cli(capsys, "replay", str(path))
    refused = f"harness replay: journal does not verify: {path}: FAILED: "
    try:
        read_journal(path)
    except JournalError as exc:
        assert code == 1 and out == "", "a passport from a journal that does not verify"
        assert err.startswith(f"{refused}line {exc.line}: "), err
    else:
        if verify_journal(path, TrustStore()).code == 0:
            assert code == 0 and out.startswith("{"), err
        else:  # it reads, but a signature is missing or does not verify
            assert code == 1 and out == "" and err.startswith(f"{refused}signature: "), err
    return code, out, err


def body(doc: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in doc.items() if k != "seal"}


def expect_original(real: dict[str, Any], code: int, out: str, err: str) -> None:
    """The same passport: its content and digest, unsigned (no private key beside the copy)."""
    assert code == 0 and err == "", err
    doc, sealed = json.loads(out), json.loads(real["passport"])
    assert body(doc) == body(sealed)
    assert doc["seal"] == {"algorithm": "none", "sha256": sealed["seal"]["sha256"]}
    assert out.encode() == canonical_bytes(doc) + b"\n"


def records_in(real: dict[str, Any], lines: int) -> int:
    """How many records (signature lines apart) the first ``lines`` lines hold."""
    return sum(1 for i in range(lines) if i not in real["sigs"])


def expect_incomplete(real: dict[str, Any], code: int, out: str, err: str, lines: int) -> None:
    """A prefix of whole lines ending at a signature is an interrupted run: a passport, but
    never PASS."""
    assert lines - 1 in real["sigs"]
    assert code == 0 and err == "", err
    doc = json.loads(out)
    assert doc["verdict"] == "INCOMPLETE"
    assert doc["traceability"]["journal_records"] == records_in(real, lines)
    assert doc["traceability"]["journal_sha256"] == sha256_hex(real["work"].read_bytes())


def expect_unsigned(real: dict[str, Any], code: int, out: str, err: str, records: int) -> None:
    """A prefix that ends before the signature of its last records: refused, naming them."""
    assert code == 1 and out == "", out[:200]
    assert one_line(err).startswith(
        f"harness replay: journal does not verify: {real['work']}: FAILED: signature: the last "
        f"{records} records are not signed"), err


def expect_prefix(real: dict[str, Any], code: int, out: str, err: str, lines: int) -> None:
    if lines - 1 in real["sigs"]:
        expect_incomplete(real, code, out, err, lines)
    elif lines == 1:  # the start record alone
        assert code == 1 and out == ""
        assert one_line(err).endswith(": FAILED: signature: the journal has no signature\n")
    else:  # every record is followed by its signature: one record unsigned
        expect_unsigned(real, code, out, err, 1)


def expect_refused(real: dict[str, Any], code: int, out: str, err: str, line: int,
                   what: str = "") -> None:
    assert code == 1 and out == "", (line, out[:200])
    one_line(err)
    assert err.startswith(f"harness replay: journal does not verify: {real['work']}: FAILED: "
                          "line "), err
    named = re.search(r": line (\d+): ", err)
    assert named is not None and int(named.group(1)) == line, (line, err)
    assert what in err, (what, err)


def expect_lines(real: dict[str, Any], new: list[bytes], code: int, out: str, err: str) -> None:
    """The oracle for any sequence of the journal's own lines: the full journal replays to the
    original passport, a prefix to an INCOMPLETE one (or is refused as unsigned, when it ends
    before a signature); anything else is refused at the first line that differs from the
    original."""
    old: list[bytes] = real["lines"]
    if new == old:
        expect_original(real, code, out, err)
    elif new and new == old[:len(new)]:
        expect_prefix(real, code, out, err, len(new))
    elif not new:
        expect_refused(real, code, out, err, 1, "empty journal")
    else:
        first = next(i for i, x in enumerate(new) if i >= len(old) or x != old[i])
        expect_refused(real, code, out, err, first + 1)


def test_the_unedited_journal_replays_to_the_sealed_passport(
        real: dict[str, Any], capsys: pytest.CaptureFixture[str]) -> None:
    expect_original(real, *replay(capsys, real, real["journal"]))


@fuzz(0.5)
@given(st.data())
def test_truncated_at_any_byte(real: dict[str, Any], capsys: pytest.CaptureFixture[str],
                               data: st.DataObject) -> None:
    full: bytes = real["journal"]
    ends = [i + 1 for i, b in enumerate(full) if b == 0x0A]
    cut = data.draw(st.one_of(st.integers(0, len(full)), st.sampled_from(ends),
                              st.sampled_from(ends).map(lambda e: e - 1)), label="cut")
    code, out, err = replay(capsys, real, full[:cut])
    whole = full[:cut].count(b"\n")
    if cut == 0:
        expect_refused(real, code, out, err, 1, "empty journal")
    elif cut == len(full):
        expect_original(real, code, out, err)
    elif full[cut - 1] == 0x0A:
        expect_prefix(real, code, out, err, whole)
    else:  # the last line torn: replay does not guess
        expect_refused(real, code, out, err, whole + 1, "incomplete (no newline)")


@fuzz(0.5)
@given(st.data())
def test_a_deleted_line(real: dict[str, Any], capsys: pytest.CaptureFixture[str],
                        data: st.DataObject) -> None:
    lines: list[bytes] = real["lines"]
    n = len(lines)
    k = data.draw(st.one_of(st.integers(0, n - 1), st.sampled_from([0, 1, n - 2, n - 1])))
    new = lines[:k] + lines[k + 1:]
    expect_lines(real, new, *replay(capsys, real, b"".join(new)))


@fuzz(0.5)
@given(st.data())
def test_reordered_lines(real: dict[str, Any], capsys: pytest.CaptureFixture[str],
                         data: st.DataObject) -> None:
    lines: list[bytes] = real["lines"]
    n = len(lines)
    a = data.draw(st.integers(0, n - 2), label="from")
    b = data.draw(st.integers(a + 2, min(n, a + 12)), label="to")
    order = data.draw(st.permutations(range(a, b)), label="order")
    assume(list(order) != list(range(a, b)))
    new = lines[:a] + [lines[i] for i in order] + lines[b:]
    expect_lines(real, new, *replay(capsys, real, b"".join(new)))


@fuzz(0.5)
@given(st.data())
def test_a_duplicated_line(real: dict[str, Any], capsys: pytest.CaptureFixture[str],
                           data: st.DataObject) -> None:
    lines: list[bytes] = real["lines"]
    n = len(lines)
    k = data.draw(st.one_of(st.integers(0, n - 1), st.sampled_from([0, n - 1])), label="line")
    at = data.draw(st.one_of(st.integers(0, n), st.just(k + 1), st.just(n)), label="at")
    new = [*lines[:at], lines[k], *lines[at:]]
    expect_lines(real, new, *replay(capsys, real, b"".join(new)))


def expect_edited_line(real: dict[str, Any], k: int, code: int, out: str, err: str, *,
                       rehashed: bool = False) -> None:
    """Line ``k`` (0-based) replaced: refused at that line or — when the edited line is itself
    well-formed — at the next one, whose ``prev`` no longer matches. The last line (the last
    signature) has no successor: an edit that leaves it well-formed is refused because the
    signature no longer verifies. No edit anywhere gives a passport."""
    n = len(real["lines"])
    assert code == 1 and out == "", f"an edit of line {k + 1} of {n} went unnoticed"
    named = re.search(r": FAILED: (signature: )?line (\d+)", err)
    assert named is not None, err
    if named.group(1):
        assert k == n - 1 and int(named.group(2)) == n, (k, err)
        assert "does not verify" in err or "signed by key" in err, err
        return
    named = re.search(r": line (\d+): ", err)
    assert named is not None, err
    if rehashed or int(named.group(1)) == k + 2:
        expect_refused(real, code, out, err, k + 2, "hash chain broken")
    else:
        expect_refused(real, code, out, err, k + 1)


def line_choice(n: int) -> st.SearchStrategy[int]:
    return st.one_of(st.integers(0, n - 1), st.sampled_from([0, 1, 2, n - 2, n - 1]))


@fuzz(0.5)
@given(st.data())
def test_a_byte_edited_inside_a_line(real: dict[str, Any], capsys: pytest.CaptureFixture[str],
                                     data: st.DataObject) -> None:
    lines: list[bytes] = real["lines"]
    k = data.draw(line_choice(len(lines)), label="line")
    pos = data.draw(st.integers(0, len(lines[k]) - 2), label="pos")  # not the newline
    new = data.draw(st.one_of(st.integers(0, 255), st.sampled_from(list(b'0123456789"{}:,\n'))
                              ).filter(lambda b: b != lines[k][pos]), label="byte")
    edited = lines[k][:pos] + bytes([new]) + lines[k][pos + 1:]
    journal = b"".join([*lines[:k], edited, *lines[k + 1:]])
    expect_edited_line(real, k, *replay(capsys, real, journal))


NUMBER = re.compile(rb"-?\d+(?:\.\d+)?(?:[eE][-+]?\d+)?")
OTHER_NUMBERS = st.one_of(
    st.integers(-10**9, 10**9).map(lambda i: str(i).encode()),
    st.floats(allow_nan=False, allow_infinity=False).map(lambda f: json.dumps(f).encode()),
    st.sampled_from([b"1e2", b"01", b"-0", b"1.50", b"NaN", b"Infinity", b"-Infinity",
                     b"1e999", b"9" * 5000, b"true", b"null", b'"1"']))


@fuzz(0.5)
@given(st.data())
def test_a_number_replaced_in_the_text(real: dict[str, Any], capsys: pytest.CaptureFixture[str],
                                       data: st.DataObject) -> None:
    lines: list[bytes] = real["lines"]
    k = data.draw(line_choice(len(lines)), label="line")
    spans = [m.span() for m in NUMBER.finditer(lines[k])]
    a, b = data.draw(st.sampled_from(spans), label="number")
    new = data.draw(OTHER_NUMBERS.filter(lambda x: x != lines[k][a:b]), label="by")
    edited = lines[k][:a] + new + lines[k][b:]
    journal = b"".join([*lines[:k], edited, *lines[k + 1:]])
    expect_edited_line(real, k, *replay(capsys, real, journal))


def numeric_leaves(obj: Any, path: tuple[Any, ...] = ()) -> Iterator[tuple[Any, ...]]:
    """Numbers a forger may edit: not the chain's, nor a channel's statistics (recomputed from
    its codes after the edit, as a careful forger would)."""
    if isinstance(obj, dict):
        for key, v in obj.items():
            if not (path == () and key in ("seq", "prev")) and not (
                    len(path) == 2 and path[0] == "channels" and key in ("mean", "std", "n")):
                yield from numeric_leaves(v, (*path, key))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            yield from numeric_leaves(v, (*path, i))
    elif isinstance(obj, int | float) and not isinstance(obj, bool):
        yield path


@fuzz(0.5)
@given(st.data())
def test_a_modified_line_rehashed_consistently_breaks_the_next_link(
        real: dict[str, Any], capsys: pytest.CaptureFixture[str], data: st.DataObject) -> None:
    """The forger edits a sample and writes the line in canonical form with its own seq and prev:
    the line itself verifies, the next line's prev does not."""
    lines: list[bytes] = real["lines"]
    records = [i for i in range(len(lines)) if i not in real["sigs"]]  # a sig has no numbers
    k = data.draw(st.one_of(st.sampled_from(records), st.sampled_from([0, records[-1]])),
                  label="line")
    rec = json.loads(lines[k])
    leaf = data.draw(st.sampled_from(list(numeric_leaves(rec))), label="leaf")
    holder = rec
    for step in leaf[:-1]:
        holder = holder[step]
    old = holder[leaf[-1]]
    # an ADC code stays an integer (anything else is refused on its own line, not the next)
    values = st.integers(-32768, 32767) if "codes" in leaf else st.one_of(
        st.integers(-10**6, 10**6), st.floats(-1e6, 1e6, allow_nan=False))
    holder[leaf[-1]] = data.draw(values.filter(
        lambda v: v != old or type(v) is not type(old)), label="value")
    for ch in (rec.get("channels") or {}).values() if rec["type"] == "position" else ():
        ch["mean"], ch["std"] = channel_stats(ch["codes"])
    edited = canonical_bytes(rec) + b"\n"
    assume(edited != lines[k])
    journal = b"".join([*lines[:k], edited, *lines[k + 1:]])
    expect_edited_line(real, k, *replay(capsys, real, journal), rehashed=True)


def test_a_fully_rechained_journal_fails_at_its_first_signature_after_the_edit(
        real: dict[str, Any], capsys: pytest.CaptureFixture[str]) -> None:
    """The chain is an integrity check, not a signature: whoever rewrites every line after an
    edit (codes shifted, means recomputed, every prev rechained) gets a journal that reads, but
    the signature after the edited record no longer verifies. (The forgeries proper are
    tests/test_attacks.py's.)"""
    prev = "0" * 64
    out_lines = []
    edited_at = None
    for i, line in enumerate(real["lines"]):
        rec = json.loads(line)
        if rec["type"] == "position" and rec["index"] == 0:
            ch = rec["channels"]["X"]
            ch["codes"] = [c + 100 for c in ch["codes"]]  # shifts the bias of every run
            ch["mean"], ch["std"] = channel_stats(ch["codes"])
            edited_at = i + 1 if edited_at is None else edited_at
        rec["prev"] = prev
        raw = canonical_bytes(rec)
        prev = sha256_hex(raw)
        out_lines.append(raw + b"\n")
    assert edited_at is not None
    work: Path = real["work"]
    work.write_bytes(b"".join(out_lines))
    read_journal(work)  # the chain and means hold
    code, out, err = replay(capsys, real, b"".join(out_lines))
    assert code == 1 and out == ""
    assert f"FAILED: signature: line {edited_at + 1} does not verify" in one_line(err), err


GARBAGE = st.one_of(
    st.binary(min_size=1, max_size=200),
    st.sampled_from([b"\n", b"\n\n", b"{}\n", b"[]\n", b"null\n", b"\x00", b"\xff\xfe\n", b" \n",
                     b'{"type":"event"}\n', b"\r\n"]),
)


@fuzz(0.5)
@given(st.data())
def test_garbage_appended(real: dict[str, Any], capsys: pytest.CaptureFixture[str],
                          data: st.DataObject) -> None:
    lines: list[bytes] = real["lines"]
    garbage = data.draw(st.one_of(GARBAGE, st.sampled_from(lines).map(bytes)), label="garbage")
    code, out, err = replay(capsys, real, real["journal"] + garbage)
    expect_refused(real, code, out, err, len(lines) + 1)


def test_garbage_with_a_newline_after_the_end_names_the_line_after_it(
        real: dict[str, Any], capsys: pytest.CaptureFixture[str]) -> None:
    # found by the fuzzing above: the torn-tail check ran first and named the last line
    n = len(real["lines"])
    code, out, err = replay(capsys, real, real["journal"] + b"x\ny")
    expect_refused(real, code, out, err, n + 1, "not JSON")
    first = next(i for i, x in enumerate(real["lines"]) if b'"type":"position"' in x)
    edited = real["lines"][first].replace(b'"index":0', b'"index":7')
    assert edited != real["lines"][first]
    code, out, err = replay(capsys, real, b"".join([*real["lines"][:first], edited,
                                                    *real["lines"][first + 1:]]) + b"torn")
    expect_refused(real, code, out, err, first + 2, "hash chain broken")


def test_replay_of_files_that_are_not_journals(real: dict[str, Any],
                                               capsys: pytest.CaptureFixture[str]) -> None:
    for data in (b"\x00" * 100, b"\xef\xbb\xbf" + real["journal"], b"\xff\xfe\n",
                 real["journal"].replace(b"\n", b"\r\n"), b"[" * 100000 + b"\n",
                 b'{"seq":0,"n":1' + b"0" * 5000 + b"}\n"):
        code, out, err = replay(capsys, real, data)
        expect_refused(real, code, out, err, 1)
    work: Path = real["work"]
    work.write_bytes(real["passport"])  # a passport is named as such: exit 2
    code, out, err = run_cli(capsys, "replay", str(work))
    assert code == 2 and out == "" and "a passport, not a journal" in one_line(err)
    missing = work.parent / "missing.jsonl"
    code, out, err = run_cli(capsys, "replay", str(missing))
    assert code == 2 and out == "" and "UNREADABLE: " in one_line(err)
    assert "no such file" in err
    code, out, err = run_cli(capsys, "replay", str(work.parent))
    assert code == 2 and out == "" and "UNREADABLE: " in one_line(err)
    assert "cannot read" in err


# =============================================================================================
# Unit serials and lot names

NAME_CHARS = frozenset(string.ascii_letters + string.digits + "-_")
FRAGMENTS = ["/", "\\", "..", ".", "\x00", "\n", "\r", "\t", "\x1b[2J", "\x7f", "\x85", " ",
             "\u00a0", "\u0410", "\u0405", "\u039f", "\u0131", "\uff10", "\uff0f", "\u2215",
             "\u212a", "\u200b", "\u202e", "\ufeff", "-", "_", "SN", "0001", "A", "z9", "~",
             "$HOME", ":", "*", "?", "%2e%2e", "C:", "\U0001d7ce", "é", "e\u0301", "ǅ", "²"]
NAMES = st.one_of(
    st.text(max_size=40),
    st.from_regex(r"[A-Za-z0-9][A-Za-z0-9_-]{0,31}", fullmatch=True),
    st.from_regex(r"[A-Za-z0-9][A-Za-z0-9_-]{30,40}", fullmatch=True),
    st.lists(st.sampled_from(FRAGMENTS), min_size=1, max_size=8).map("".join),
)


def acceptable(name: str) -> bool:
    """The contract, written out independently of the implementation's regex."""
    return (1 <= len(name) <= 32 and name[0] in NAME_CHARS and name[0] not in "-_"
            and all(c in NAME_CHARS for c in name))


@settings(max_examples=examples(2.0))
@given(name=NAMES, kind=st.sampled_from(["unit serial", "lot"]))
def test_names_match_the_strict_pattern_exactly(name: str, kind: str) -> None:
    reports = Path("/nonexistent-reports-root")
    try:
        assert check_name(kind, name) == name
    except InputError as exc:
        assert not acceptable(name), name
        msg = str(exc)
        assert msg.startswith(f"{kind} ") and msg.isprintable() and "\n" not in msg
    else:
        assert acceptable(name), name
    try:
        paths = unit_paths(reports, name if kind == "lot" else "L1",
                           name if kind == "unit serial" else "SN1")
    except InputError:
        assert not acceptable(name)
    else:  # inside the reports folder, under exactly the given names
        assert acceptable(name)
        assert paths.folder.parent == reports.resolve()
        assert paths.journal.parent == paths.folder
        assert paths.journal.name.endswith(".journal.jsonl")
    assert not reports.exists()


def snapshot(folder: Path) -> list[str]:
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))


@fuzz(0.15)
@given(lot=NAMES.filter(lambda n: not acceptable(n)))
def test_a_refused_lot_touches_no_disk(scratch: Path, capsys: pytest.CaptureFixture[str],
                                       lot: str) -> None:
    outer = scratch / "lots"
    reports = outer / "reports"
    reports.mkdir(parents=True, exist_ok=True)
    before = snapshot(scratch)
    code, out, err = run_cli(capsys, "accept", "--sim", "--sim-units", "1", "--reports-dir",
                             str(reports), f"--lot={lot}")
    assert code == 2
    assert "lot " in out + err
    assert snapshot(scratch) == before  # nothing in the reports folder, nothing beside it


@fuzz(0.1)
@given(unit=NAMES.filter(lambda n: not acceptable(n)))
def test_a_refused_serial_touches_no_disk(scratch: Path, capsys: pytest.CaptureFixture[str],
                                          unit: str) -> None:
    """On a real station file (the example, no hardware needed: the serial is refused first)."""
    reports = scratch / "serials"
    reports.mkdir(exist_ok=True)
    before = snapshot(scratch)
    code, out, err = run_cli(capsys, "accept", "--station",
                             str(ROOT / "tests" / "data" / "station_example.toml"),
                             f"--unit={unit}", "--reports-dir", str(reports), "--lot", "L1")
    assert code == 2
    if unit:  # an empty --unit= is no serial at all: refused as "no unit", not named
        assert "unit serial " in out + err
    assert snapshot(scratch) == before


def test_a_refused_serial_is_one_clean_line(scratch: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    reports = scratch / "clean-line"
    reports.mkdir(exist_ok=True)
    code, out, err = run_cli(capsys, "accept", "--station",
                             str(ROOT / "tests" / "data" / "station_example.toml"),
                             "--unit=a\x1b[31mRED\nSN9  PASS", "--reports-dir", str(reports))
    assert code == 2
    assert "\x1b" not in out + err and "\nSN9  PASS" not in out + err
    assert "Traceback" not in out + err and "InputError" not in out + err


# =============================================================================================
# A signed simulated lot


@contextlib.contextmanager
def captured() -> Iterator[io.StringIO]:
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf), contextlib.redirect_stderr(buf):
        yield buf


@pytest.fixture(scope="module")
def signed(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """A signed simulated acceptance (a journaled retry too): everything it wrote and said."""
    reports = tmp_path_factory.mktemp("signed")
    with captured() as buf:
        code = main(["accept", "--sim", "--sim-units", "1", "--reports-dir", str(reports),
                     "--lot", "K1", "--sim-fault", "adc-nack@1:5"])
    output = buf.getvalue()
    assert code == 0, output
    folder = reports / "K1"
    passport = folder / "SIM-0001.passport.json"
    keys = reports / ".sim-station-key"
    assert json.loads(passport.read_bytes())["seal"]["algorithm"] == "ed25519"
    return Fixture(reports=reports, folder=folder, passport=passport, output=output,
                   journal=folder / "SIM-0001.journal.jsonl", private=keys / "sim.key",
                   pub=keys / "sim.pub.json")


def private_forms(path: Path) -> list[bytes]:
    """The private key as raw bytes, hex, base64, and the base64 body of its PEM."""
    from cryptography.hazmat.primitives import serialization

    pem = path.read_bytes()
    key = serialization.load_pem_private_key(pem, password=None)
    raw = key.private_bytes(serialization.Encoding.Raw, serialization.PrivateFormat.Raw,
                            serialization.NoEncryption())
    body = b"".join(x for x in pem.splitlines() if not x.startswith(b"-----"))
    return [raw, raw.hex().encode(), raw.hex().upper().encode(), base64.b64encode(raw),
            base64.b64encode(raw).rstrip(b"="), body]


def assert_no_private_key(signed: dict[str, Any], blob: bytes, where: str) -> None:
    for form in private_forms(signed["private"]):
        assert form not in blob, (where, form)


def test_the_private_key_appears_nowhere_but_in_its_own_file(signed: dict[str, Any]) -> None:
    assert "SIM-0001" in signed["output"]  # the captured output is the run's
    assert_no_private_key(signed, signed["output"].encode(), "output")
    files = [p for p in signed["reports"].rglob("*") if p.is_file() and p != signed["private"]]
    assert {p.suffix for p in files} >= {".json", ".jsonl", ".html"}
    for p in files:
        assert_no_private_key(signed, p.read_bytes(), str(p))
    assert signed["private"].stat().st_mode & 0o077 == 0


def verify(capsys: pytest.CaptureFixture[str], signed: dict[str, Any], *argv: str
           ) -> tuple[int, str, str]:
    code, out, err = run_cli(capsys, "verify", *argv)
    assert_no_private_key(signed, (out + err).encode(), "verify output")
    assert "Traceback" not in out + err
    return code, out, err


def test_the_signed_lot_verifies_file_by_file_and_as_a_lot(
        signed: dict[str, Any], capsys: pytest.CaptureFixture[str]) -> None:
    code, out, err = verify(capsys, signed, str(signed["folder"]))
    assert code == 0 and err == "", out
    lines = out.splitlines()
    assert [line.split(": ok: ")[0] for line in lines] == [
        str(signed["journal"]), str(signed["passport"]),
        str(signed["folder"] / "lot.manifest.jsonl")], out
    assert all(": ok: " in line for line in lines)
    code, out, _ = verify(capsys, signed, str(signed["passport"]), "--trusted-keys",
                          str(signed["pub"]))
    assert code == 0 and out.startswith(f"{signed['passport']}: ok: PASS, signed by ")


def passport_bytes(signed: dict[str, Any]) -> bytes:
    data: bytes = signed["passport"].read_bytes()
    return data


HOSTILE_PASSPORTS: list[tuple[str, Callable[[bytes], bytes]]] = [
    ("empty", lambda p: b""),
    ("not-json", lambda p: b"{not json\n"),
    ("utf16-bom", lambda p: b"\xff\xfe{}"),
    ("utf8-bom", lambda p: b"\xef\xbb\xbf" + p),
    ("non-utf8-in-a-string", lambda p: p.replace(b'"sim"', b'"s\xffm"', 1)),
    ("lone-continuation-byte", lambda p: p[:100] + b"\x80" + p[100:]),
    ("truncated", lambda p: p[:len(p) // 2]),
    ("deep-arrays", lambda p: b"[" * 100000),
    ("deep-objects", lambda p: b'{"a":' * 100000),
    ("huge-integer", lambda p: b'{"seal":{},"n":1' + b"0" * 5000 + b"}\n"),
    ("huge-integer-inside", lambda p: p.replace(b'"attempt":1', b'"attempt":1' + b"0" * 5000)),
    ("null", lambda p: b"null\n"),
    ("a-list", lambda p: b"[]\n"),
    ("no-seal", lambda p: b"{}\n"),
    ("NUL-bytes", lambda p: b"\x00" * 64),
]


@pytest.mark.parametrize(("kind", "make"), HOSTILE_PASSPORTS, ids=[k for k, _ in HOSTILE_PASSPORTS])
def test_malformed_passports_through_verify_and_report(
        signed: dict[str, Any], scratch: Path, capsys: pytest.CaptureFixture[str], kind: str,
        make: Callable[[bytes], bytes]) -> None:
    """Where the signed passport belongs (its name, its lot folder), a malformed file is
    UNREADABLE: exit 2, one line naming it, never a traceback; ``harness report`` refuses it in
    one line too and writes no page."""
    path = scratch / "K1" / "SIM-0001.passport.json"
    path.parent.mkdir(exist_ok=True)
    path.write_bytes(make(passport_bytes(signed)))
    code, out, err = verify(capsys, signed, str(path), "--trusted-keys", str(signed["pub"]))
    assert code == 2 and err == "", (kind, out, err)
    assert out.startswith(f"{path}: UNREADABLE: ") and out.count("\n") == 1, out
    page = scratch / f"{kind}.html"
    code, out, err = run_cli(capsys, "report", str(path), "-o", str(page), "--trusted-keys",
                             str(signed["pub"]))
    assert code == 2 and out == "", (kind, code, out, err[-300:])
    assert str(path) in one_line(err) or "not a passport" in err, err
    assert not page.exists()


@fuzz(0.5)
@given(st.data())
def test_a_byte_edit_of_a_signed_passport_never_verifies_nor_renders_clean(
        signed: dict[str, Any], scratch: Path, capsys: pytest.CaptureFixture[str],
        data: st.DataObject) -> None:
    raw = passport_bytes(signed)
    pos = data.draw(st.integers(0, len(raw) - 1), label="pos")
    new = data.draw(st.integers(0, 255).filter(lambda b: b != raw[pos]), label="byte")
    path = scratch / "K1" / "SIM-0001.passport.json"
    path.parent.mkdir(exist_ok=True)
    path.write_bytes(raw[:pos] + bytes([new]) + raw[pos + 1:])
    code, out, err = verify(capsys, signed, str(path), "--trusted-keys", str(signed["pub"]))
    assert code in (1, 2) and err == "" and out.count("\n") == 1, (pos, new, out)
    assert out.startswith(f"{path}: {'FAILED' if code == 1 else 'UNREADABLE'}: ")
    code, out, err = run_cli(capsys, "report", str(path), "-o", str(scratch / "edited.html"),
                             "--trusted-keys", str(signed["pub"]))
    assert code in (1, 2) and "Traceback" not in err, (pos, new, err[-300:])


HOSTILE_KEYS: list[tuple[str, bytes]] = [
    ("empty", b""),
    ("not-json", b"{not json"),
    ("non-utf8", b"\xff\xfe{}"),
    ("deep", b"[" * 100000),
    ("huge-integer", b'{"format":1' + b"0" * 5000 + b"}"),
    ("a-list", b"[]"),
    ("wrong-format", b'{"format":"pgp","algorithm":"ed25519"}'),
    ("short-key", b'{"format":"accel-passport-public-key/1","algorithm":"ed25519",'
                  b'"public_key":"AAAA","key_id":"ed25519:0000000000000000","station_id":"sim"}'),
]


@pytest.mark.parametrize(("kind", "content"), HOSTILE_KEYS, ids=[k for k, _ in HOSTILE_KEYS])
def test_hostile_trusted_key_files_are_one_line(
        signed: dict[str, Any], scratch: Path, capsys: pytest.CaptureFixture[str],
        monkeypatch: pytest.MonkeyPatch, kind: str, content: bytes) -> None:
    bad = scratch / f"{kind}.pub.json"
    bad.write_bytes(content)
    code, out, err = verify(capsys, signed, str(signed["passport"]), "--trusted-keys", str(bad))
    assert code == 2 and out == "" and str(bad) in one_line(err), (kind, err)
    monkeypatch.setenv("HARNESS_TRUSTED_KEYS", str(bad))
    code, out, err = verify(capsys, signed, str(signed["passport"]))
    assert code == 2 and out == "" and str(bad) in one_line(err), (kind, err)


def test_a_trusted_key_whose_id_is_not_its_key_is_refused(
        signed: dict[str, Any], scratch: Path, capsys: pytest.CaptureFixture[str]) -> None:
    doc = json.loads(signed["pub"].read_bytes())
    doc["key_id"] = "ed25519:" + "0" * 16
    bad = scratch / "renamed.pub.json"
    bad.write_bytes(canonical_bytes(doc))
    code, out, err = verify(capsys, signed, str(signed["passport"]), "--trusted-keys", str(bad))
    assert code == 2 and out == "" and "key_id: does not match" in one_line(err)
    empty = scratch / "no-keys"
    empty.mkdir(exist_ok=True)
    code, out, err = verify(capsys, signed, str(signed["passport"]), "--trusted-keys",
                            str(empty))
    assert code == 2 and out == "" and "no *.pub.json file" in one_line(err)


def test_hostile_private_key_files_for_replay_are_one_line(
        signed: dict[str, Any], scratch: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from cryptography.hazmat.primitives import serialization
    from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

    folder = scratch / "private"
    folder.mkdir(exist_ok=True)
    readable = folder / "readable.key"
    readable.write_bytes(signed["private"].read_bytes())
    readable.chmod(0o644)
    not_pem = folder / "not-pem.key"
    not_pem.write_bytes(b"\xff\xfe" + b"[" * 1000)
    not_pem.chmod(0o600)
    other = folder / "other.key"
    other.write_bytes(Ed25519PrivateKey.generate().private_bytes(
        serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
        serialization.NoEncryption()))
    other.chmod(0o600)
    expect = {readable: "readable by others (mode 644)", not_pem: "not an Ed25519 private key",
              folder / "missing.key": "cannot read", folder: "cannot read",
              other: "but the journal was signed by"}
    for key, what in expect.items():
        out_path = scratch / "K1" / "replayed.passport.json"
        code, out, err = run_cli(capsys, "replay", str(signed["journal"]), "--key-file",
                                 str(key), "-o", str(out_path))
        assert code == 2 and out == "" and what in one_line(err), (key, err)
        assert_no_private_key(signed, err.encode(), "replay error")
        assert not out_path.exists()


def test_a_replay_of_a_signed_journal_is_signed_by_its_station_and_never_replaces(
        signed: dict[str, Any], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out_path = tmp_path / "K1" / "SIM-0001.passport.json"
    out_path.parent.mkdir()
    code, out, err = run_cli(capsys, "replay", str(signed["journal"]), "-o", str(out_path))
    assert code == 0 and out == f"{out_path}: PASS\n", err
    assert_no_private_key(signed, out_path.read_bytes() + (out + err).encode(), "replay")
    code, out, _ = verify(capsys, signed, "--trusted-keys", str(signed["pub"]), str(out_path))
    assert code == 0 and ": ok: PASS, signed by " in out
    again = out_path.read_bytes()
    code, out, err = run_cli(capsys, "replay", str(signed["journal"]), "-o", str(out_path))
    assert code == 2 and out == "" and "exists already" in one_line(err)
    assert out_path.read_bytes() == again
