"""``harness export``: the firmware's coefficients of a 3-D assembly passport as JSON and as a C99
header. The header is compiled with the system C compiler (strict: -std=c99 -Wall -Wextra
-Werror -pedantic) into a program whose output on 10,000 random code vectors matches
``harness compensate`` within float32 rounding, also with axis names that need escaping."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from harness.cli import main
from harness.station.export import (
    JSON_SCHEMA,
    OUTPUT_COLUMNS,
    c_float,
    c_string_literal,
)
from tests.assembly_helpers import FittedUnit, fitted_unit, passport_document, write_test_passport

CFLAGS = ("-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic")
#: Axis names a C string and a C comment must survive: quotes, backslashes (one at the end),
#: a trigraph, comment delimiters, control characters and non-ASCII text.
HOSTILE_NAMES = ('x"quoted"', "back\\slash\\", "tri??=graph", "end*/ /*start\nnew\tline ü€")

TEST_PROGRAM = r"""
#include <stdio.h>
#include "passport.h"

/* "names": each axis name as hex bytes, one per line, then whether out-of-range indices give
   a null pointer; otherwise PASSPORT_N_AXES codes per reading from stdin, a_mps2 out. */
int main(int argc, char **argv)
{
    int32_t codes[PASSPORT_N_AXES];
    float a[3];
    long v;
    int i;
    if (argc > 1 && argv[1][0] == 'n') {
        for (i = 0; i < PASSPORT_N_AXES; ++i) {
            const char *s = passport_axis_name(i);
            for (; *s != '\0'; ++s) {
                printf("%02x", (unsigned)(unsigned char)*s);
            }
            printf("\n");
        }
        printf("%s\n", (passport_axis_name(-1) == 0 && passport_axis_name(PASSPORT_N_AXES) == 0)
                       ? "null" : "not null");
        return 0;
    }
    for (;;) {
        for (i = 0; i < PASSPORT_N_AXES; ++i) {
            if (scanf("%ld", &v) != 1) {
                return i == 0 ? 0 : 1;
            }
            codes[i] = (int32_t)v;
        }
        passport_compensate(codes, a);
        printf("%.9g %.9g %.9g\n", (double)a[0], (double)a[1], (double)a[2]);
    }
}
"""


def c_compiler() -> str:
    """The system C compiler; without one the test fails in CI (CI=true) and skips elsewhere."""
    cc = shutil.which("cc")
    if cc is None:
        reason = ("no C compiler: `cc` is not on PATH (./dev installs gcc when run as root "
                  "with apt-get)")
        if os.environ.get("CI") == "true":
            pytest.fail(reason)
        pytest.skip(reason)
    return cc


def export(capsys: pytest.CaptureFixture[str], passport: Path, *argv: str) -> tuple[int, str,
                                                                                      str]:
    code = main(["export", str(passport), *argv])
    out, err = capsys.readouterr()
    return code, out, err


def build_program(tmp_path: Path, header: str) -> Path:
    (tmp_path / "passport.h").write_text(header, encoding="utf-8")
    (tmp_path / "main.c").write_text(TEST_PROGRAM, encoding="utf-8")
    exe = tmp_path / "compensate"
    done = subprocess.run([c_compiler(), *CFLAGS, "-I", str(tmp_path), "-o", str(exe),
                           str(tmp_path / "main.c")], capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0, done.stderr
    return exe


def sealed(tmp_path: Path, fitted: FittedUnit, verdict: str = "PASS"
           ) -> tuple[Path, dict[str, Any]]:
    path = tmp_path / "SN0001.passport.json"
    doc = write_test_passport(path, passport_document(fitted.block, verdict=verdict))
    return path, doc


@pytest.mark.parametrize("assembly", ["orthogonal-4", "paper-optimum"])
def test_the_compiled_header_matches_compensate_within_float32_rounding(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], assembly: str) -> None:
    fitted = fitted_unit(assembly, seed=2)
    passport, _ = sealed(tmp_path, fitted)
    code, header, err = export(capsys, passport, "--format", "c-header")
    assert code == 0, err
    exe = build_program(tmp_path, header)
    n = len(fitted.assembly.names)
    codes = np.random.default_rng(13).integers(-32768, 32768, size=(10_000, n))
    done = subprocess.run([str(exe)], input="\n".join(" ".join(map(str, r)) for r in codes),
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    a_c = np.loadtxt(done.stdout.splitlines())
    csv_path = tmp_path / "codes.csv"
    csv_path.write_text(",".join(fitted.assembly.names) + "\n"
                        + "\n".join(",".join(map(str, r)) for r in codes) + "\n",
                        encoding="utf-8")
    out_path = tmp_path / "out.json"
    assert main(["compensate", str(passport), str(csv_path), "--json", "-o",
                 str(out_path)]) == 0
    a_py = np.array([[row[k] for k in OUTPUT_COLUMNS[:3]]
                     for row in json.loads(out_path.read_text(encoding="utf-8"))])
    # float32 with unit roundoff u = 2^-24: M and o are each rounded once (u·|M|·|N|, u·|o|),
    # the codes are exact (|N| ≤ 2^24), and a loop of n products and n additions adds at most
    # γ_(n+1) ≈ (n+1)·u of the sum of the magnitudes: |Δa_k| ≤ (n+3)·u·(|M|·|N| + |o|)_k. The
    # printed %.9g reads back as the same float32; the double reference's own error is ~1e-16.
    m = fitted.compensation.matrix_mps2_per_code
    o = fitted.compensation.offset_mps2
    bound = (n + 3) * 2.0**-24 * (np.abs(codes) @ np.abs(m).T + np.abs(o))
    diff = np.abs(a_c - a_py)
    assert np.all(diff <= bound), float(np.max(diff / bound))
    assert np.max(diff) > 0  # float arithmetic really: a double loop would match to ~1e-16


def test_axis_names_that_need_escaping_still_compile_and_read_back(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    fitted = fitted_unit("orthogonal-4", seed=2, names=HOSTILE_NAMES)
    passport, _ = sealed(tmp_path, fitted)
    code, header, err = export(capsys, passport, "--format", "c-header")
    assert code == 0, err
    exe = build_program(tmp_path, header)
    done = subprocess.run([str(exe), "names"], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    lines = done.stdout.splitlines()
    assert [bytes.fromhex(h).decode("utf-8") for h in lines[:-1]] == list(HOSTILE_NAMES)
    assert lines[-1] == "null"
    # a name cannot close the header's comment early or open another one
    comment = header[:header.index("*/") + 2]
    assert comment.count("*/") == 1 and comment.count("/*") == 1


def test_the_header_names_the_passport_and_has_the_c_interface(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    fitted = fitted_unit("paper-optimum", seed=2)
    passport, doc = sealed(tmp_path, fitted)
    out_path = tmp_path / "passport.h"
    code, out, err = export(capsys, passport, "--format", "c-header", "-o", str(out_path))
    assert code == 0 and out == "", err
    header = out_path.read_text(encoding="utf-8")
    head = header[:header.index("*/")]
    assert doc["seal"]["sha256"] in head and '"SN0001"' in head and '"L1"' in head
    guard = re.search(r"^#ifndef (\w+)\n#define \1\n", header, re.M)
    assert guard is not None and header.rstrip().endswith(f"#endif /* {guard.group(1)} */")
    assert "#include <stdint.h>" in header and "#define PASSPORT_N_AXES 4\n" in header
    assert ("static inline void passport_compensate(const int32_t codes[PASSPORT_N_AXES], "
            "float a_mps2[3])") in header
    assert "malloc" not in header and "<math.h>" not in header
    # every coefficient, read back from the text, is the block's as float32
    body = header[header.index("PASSPORT_MATRIX_MPS2_PER_CODE[3]"):]
    floats = [float(t) for t in re.findall(r"(-?[\d.]+(?:e[+-]\d+)?)f\b", body)]
    want = [*np.ravel(fitted.compensation.matrix_mps2_per_code), *fitted.compensation.offset_mps2]
    assert np.array_equal(np.array(floats, dtype=np.float32), np.array(want, dtype=np.float32))


def test_the_json_export_carries_the_blocks_numbers(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    fitted = fitted_unit("orthogonal-4", seed=2)
    passport, doc = sealed(tmp_path, fitted)
    code, out, err = export(capsys, passport, "--format", "json")
    assert code == 0, err
    got = json.loads(out)
    comp = doc["assembly"]["compensation"]
    assert got == {
        "schema": JSON_SCHEMA, "unit": "SN0001", "lot": "L1", "attempt": 1,
        "product": "cube-4", "passport_sha256": doc["seal"]["sha256"],
        "axes_order": ["Ox", "Oy", "Oz", "Ox2"], "matrix": comp["matrix"],
        "offset_mps2": comp["offset_mps2"],
        "noise_covariance_mps2": comp["noise_covariance_mps2"],
        "g_mps2": doc["assembly"]["g_mps2"],
    }


def test_export_refuses_what_compensate_refuses(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    fitted = fitted_unit("orthogonal-4", seed=2)
    passport, _ = sealed(tmp_path, fitted, verdict="FAIL")
    code, out, err = export(capsys, passport, "--format", "json")
    assert code == 1 and out == "" and "verdict FAIL" in err, err
    code, out, err = export(capsys, passport, "--format", "json", "--allow-failed")
    assert code == 0 and json.loads(out)["unit"] == "SN0001", err
    bare = tmp_path / "bare.passport.json"
    write_test_passport(bare, passport_document(None))
    code, out, err = export(capsys, bare, "--format", "c-header")
    assert code == 2 and "has no assembly block" in err, err
    with pytest.raises(SystemExit) as exc:
        main(["export", str(passport), "--format", "yaml"])
    assert exc.value.code == 2 and "--format" in capsys.readouterr().err


#: printable ASCII but the quote, the backslash and "?" (0x20-0x21, 0x23-0x3e, 0x40-0x5b,
#: 0x5d-0x7e), or one of the literal's escapes
_LITERAL = re.compile(r'"((?:[ !#->@-\[\]-~]|\\["\\?]|\\[0-7]{3})*)"')


def _c_unescape(body: str) -> bytes:
    out = bytearray()
    i = 0
    while i < len(body):
        if body[i] == "\\":
            if body[i + 1] in '"\\?':
                out.append(ord(body[i + 1]))
                i += 2
            else:
                out.append(int(body[i + 1:i + 4], 8))
                i += 4
        else:
            out.append(ord(body[i]))
            i += 1
    return bytes(out)


@given(st.text())
def test_a_c_string_literal_is_printable_ascii_and_decodes_to_the_utf8(text: str) -> None:
    lit = c_string_literal(text)
    m = _LITERAL.fullmatch(lit)
    assert m is not None, lit  # only plain printable characters and the escapes above
    assert "??" not in lit  # no trigraph can form
    assert _c_unescape(m.group(1)) == text.encode("utf-8")


@given(st.floats(allow_nan=False, allow_infinity=False, width=32)
       | st.floats(min_value=-3.0e38, max_value=3.0e38))
def test_a_c_float_literal_reads_back_as_the_nearest_float32(x: float) -> None:
    lit = c_float(x)
    assert re.fullmatch(r"-?\d+(\.\d*)?(e[+-]\d+)?f", lit) and ("." in lit or "e" in lit), lit
    assert np.float32(float(lit[:-1])) == np.float32(x)
