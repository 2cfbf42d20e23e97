"""``harness compensate``: vectors from raw codes with a 3-D assembly passport — the truth's codes
come back within the passport's own predicted accuracy, the fitted model's codes come back
exactly, each reading's standard uncertainty is the block's covariances evaluated at f̂, carried
columns pass through, and bad input (CSV, passport, seal, verdict) is one line with its exit
code."""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from harness.cli import main
from harness.core.compensation import compensation
from harness.core.frames import uniform_directions
from harness.station.canonical import canonical_bytes
from harness.station.export import OUTPUT_COLUMNS, read_compensation
from harness.station.seal import seal
from tests.assembly_helpers import (
    G_MPS2,
    FittedUnit,
    fitted_unit,
    passport_document,
    write_test_passport,
)

ASSEMBLIES = ("orthogonal-4", "paper-optimum")
ORIENTATIONS_MPS2 = G_MPS2 * uniform_directions(100, seed=21)


@pytest.fixture(scope="module", params=ASSEMBLIES)
def fitted(request: pytest.FixtureRequest) -> FittedUnit:
    return fitted_unit(request.param, seed=4)


@pytest.fixture
def passport(tmp_path: Path, fitted: FittedUnit) -> Path:
    path = tmp_path / "SN0001.passport.json"
    write_test_passport(path, passport_document(fitted.block))
    return path


def write_codes(path: Path, header: list[str], rows: list[list[Any]]) -> Path:
    with path.open("w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(header)
        w.writerows(rows)
    return path


def run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = main(["compensate", *argv])
    out, err = capsys.readouterr()
    return code, out, err


def result_rows(text: str) -> list[dict[str, str]]:
    return list(csv.DictReader(io.StringIO(text)))


def vectors(rows: list[dict[str, str]], names: tuple[str, ...]) -> np.ndarray:
    return np.array([[float(r[n]) for n in names] for r in rows])


def test_the_truths_codes_come_back_within_the_passports_accuracy(
        tmp_path: Path, fitted: FittedUnit, passport: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    exact = ORIENTATIONS_MPS2 @ fitted.w_true.T + fitted.c_true
    codes = np.rint(exact).astype(int)  # an ADC reads integers: ±0.5 code of quantization
    names = list(fitted.assembly.names)
    csv_path = write_codes(tmp_path / "codes.csv", names, codes.tolist())
    code, out, err = run(capsys, str(passport), str(csv_path))
    assert code == 0, err
    f_hat = vectors(result_rows(out), OUTPUT_COLUMNS[:3])
    err_v = f_hat - ORIENTATIONS_MPS2
    m = fitted.compensation.matrix_mps2_per_code
    # the passport's parameter errors at each f, plus the quantization (uniform, 1/12 code²)
    sd = np.array([np.sqrt(np.diag(fitted.compensation.parameter_covariance_mps2(f)
                                   + (m / 12.0) @ m.T)) for f in ORIENTATIONS_MPS2])
    z = err_v / sd
    assert np.max(np.abs(z)) < 5.0, np.max(np.abs(z))
    rms_z = float(np.sqrt(np.mean(z**2)))
    assert 0.3 < rms_z < 2.0, rms_z  # the predicted accuracy is neither optimistic nor vacuous
    # about 1 mg, where the nominal compensation of such a unit is off by ~0.1 m/s²
    assert np.max(np.linalg.norm(err_v, axis=1)) < 0.01


def test_the_fitted_models_own_codes_come_back_exactly(fitted: FittedUnit, tmp_path: Path,
                                                        passport: Path) -> None:
    # the codes N = w_fit·f + c_fit are not integers, which a codes CSV refuses: the read
    # passport's compensation (what the command applies after parsing the CSV) takes them
    from harness.station.seal import read_passport_file

    _, doc = read_passport_file(passport)
    pc = read_compensation(doc, str(passport))
    codes = ORIENTATIONS_MPS2 @ fitted.w_fit.T + fitted.c_fit
    np.testing.assert_allclose(pc.apply(codes), ORIENTATIONS_MPS2, rtol=0, atol=1e-9)


def test_uncertainty_is_the_blocks_covariances_at_the_estimate(
        tmp_path: Path, fitted: FittedUnit, passport: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    rng = np.random.default_rng(8)
    codes = rng.integers(-32768, 32768, size=(50, len(fitted.assembly.names)))
    csv_path = write_codes(tmp_path / "codes.csv", list(fitted.assembly.names), codes.tolist())
    code, out, err = run(capsys, str(passport), str(csv_path))
    assert code == 0, err
    rows = result_rows(out)
    f_hat = vectors(rows, OUTPUT_COLUMNS[:3])
    u = vectors(rows, OUTPUT_COLUMNS[3:])
    # an independent path: the core's compensation rebuilt from the block's numbers
    b = fitted.block
    axes = [b["axes"][a] for a in b["axes_order"]]
    comp = compensation([a["w_code_per_mps2"] for a in axes], [a["c_code"] for a in axes],
                        [a["noise_code_std"] for a in axes], axes=b["axes_order"],
                        parameter_covariances=[a["parameter_covariance"] for a in axes])
    np.testing.assert_allclose(comp.noise_covariance_mps2,
                               b["compensation"]["noise_covariance_mps2"], rtol=1e-12)
    np.testing.assert_allclose(f_hat, comp.apply(codes), rtol=1e-12, atol=1e-12)
    want = np.array([np.sqrt(np.diag(comp.covariance_mps2(f))) for f in f_hat])
    np.testing.assert_allclose(u, want, rtol=1e-10)
    # both parts count: far from zero the parameters' share is the larger one
    noise_only = np.sqrt(np.diag(comp.noise_covariance_mps2))
    assert np.all(u > noise_only) and np.max(u / noise_only) > 2.0


def test_carried_columns_lead_unchanged_and_column_order_is_free(
        tmp_path: Path, fitted: FittedUnit, passport: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    names = list(fitted.assembly.names)
    header = ["t_s", *reversed(names), "note"]
    codes = [[100, -200, 3000, 40], [-5, 6, 7000, -8]]
    rows = [["0.125", *reversed(c), "first, quoted"] for c in codes[:1]]
    rows += [["1.50", *reversed(codes[1]), ""]]
    csv_path = write_codes(tmp_path / "codes.csv", header, rows)
    code, out, err = run(capsys, str(passport), str(csv_path))
    assert code == 0, err
    got = result_rows(out)
    assert list(got[0]) == ["t_s", "note", *OUTPUT_COLUMNS]
    assert [r["t_s"] for r in got] == ["0.125", "1.50"]  # as written, not re-formatted
    assert [r["note"] for r in got] == ["first, quoted", ""]
    np.testing.assert_allclose(vectors(got, OUTPUT_COLUMNS[:3]),
                               fitted.compensation.apply(np.array(codes)), rtol=1e-12, atol=1e-12)
    # --json: the same numbers, the carried columns as text, written with -o
    out_path = tmp_path / "out.json"
    code, out, err = run(capsys, str(passport), str(csv_path), "--json", "-o", str(out_path))
    assert code == 0 and out == "", err
    doc = json.loads(out_path.read_text(encoding="utf-8"))
    assert [list(d) for d in doc] == [["t_s", "note", *OUTPUT_COLUMNS]] * 2
    assert doc[1]["t_s"] == "1.50"
    for d, r in zip(doc, got, strict=True):
        assert [d[k] for k in OUTPUT_COLUMNS] == [float(r[k]) for k in OUTPUT_COLUMNS]


@pytest.mark.parametrize(("header", "rows", "words"), [
    (["t_s", "Ox", "Oy", "Oz"], [[0, 1, 2, 3]], ["line 1", "missing column 'Ox2'"]),
    (["Ox", "Oy", "Oz", "Ox2"], [[1, 2, 3, 4], [1, 2.5, 3, 4]],
     ["line 3, column Oy", "'2.5' is not an integer"]),
    (["Ox", "Oy", "Oz", "Ox2"], [[1, 2, "nan", 4]], ["line 2, column Oz", "not finite"]),
    (["Ox", "Oy", "Oz", "Ox2"], [[1, 2, 3, "-inf"]], ["line 2, column Ox2", "not finite"]),
    (["Ox", "Oy", "Oz", "Ox2"], [[1, 2, 3, "x"]], ["line 2, column Ox2", "not an integer"]),
    (["Ox", "Oy", "Oz", "Ox2"], [[1, 2, 3, 2**31]], ["line 2, column Ox2", "int32"]),
    (["Ox", "Oy", "Oz", "Ox2"], [[1, 2, 3, "9" * 5000]], ["line 2, column Ox2", "int32"]),
    (["Ox", "Oy", "Oz", "Ox2"], [[1, 2, 3, 4], [1, 2, 3]], ["line 3", "3 cells, header has 4"]),
    (["Ox", "Oy", "Oz", "Ox2", "Ox"], [[1, 2, 3, 4, 5]], ["line 1", "'Ox' appears twice"]),
    (["Ox", "Oy", "Oz", "Ox2", "ax_mps2"], [[1, 2, 3, 4, 5]], ["'ax_mps2' is an output"]),
])
def test_bad_codes_are_one_line_naming_line_and_column(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], header: list[str],
        rows: list[list[Any]], words: list[str]) -> None:
    fitted = fitted_unit("orthogonal-4", seed=4)
    passport = tmp_path / "p.passport.json"
    write_test_passport(passport, passport_document(fitted.block))
    csv_path = write_codes(tmp_path / "codes.csv", header, rows)
    code, out, err = run(capsys, str(passport), str(csv_path))
    assert code == 2 and out == ""
    assert err.count("\n") == 1 and str(csv_path) in err, err
    for w in words:
        assert w in err, err


def test_a_passport_without_an_assembly_block_gives_no_vector(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    passport = tmp_path / "p.passport.json"
    write_test_passport(passport, passport_document(None))
    csv_path = write_codes(tmp_path / "codes.csv", ["X", "Y"], [[1, 2]])
    code, out, err = run(capsys, str(passport), str(csv_path))
    assert code == 2 and out == ""
    assert err == (f"harness compensate: {passport}: has no assembly block (a per-axis passport "
                   "of a two-axis unit cannot give a vector)\n")


def _codes_for(tmp_path: Path) -> Path:
    return write_codes(tmp_path / "codes.csv", ["Ox", "Oy", "Oz", "Ox2"], [[1, 2, 3, 4]])


def test_a_passport_whose_digest_does_not_hold_is_refused(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    fitted = fitted_unit("orthogonal-4", seed=4)
    passport = tmp_path / "p.passport.json"
    doc = write_test_passport(passport, passport_document(fitted.block))
    # a number changed, the file still canonical JSON: only the digest can tell
    doc["assembly"]["compensation"]["offset_mps2"][0] += 0.01
    passport.write_bytes(canonical_bytes(doc) + b"\n")
    code, out, err = run(capsys, str(passport), str(_codes_for(tmp_path)))
    assert code == 1 and out == "" and err.count("\n") == 1
    assert "seal does not hold" in err and "sha256 does not match" in err, err
    # unsigned: a digest alone is not a station's seal
    passport.write_bytes(canonical_bytes(seal(doc, None)) + b"\n")
    code, _, err = run(capsys, str(passport), str(_codes_for(tmp_path)))
    assert code == 1 and "not signed" in err, err
    passport.write_text("{not json", encoding="utf-8")
    code, _, err = run(capsys, str(passport), str(_codes_for(tmp_path)))
    assert code == 2 and "not a readable passport" in err, err


def test_a_failed_verdict_is_refused_unless_allowed(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    fitted = fitted_unit("orthogonal-4", seed=4)
    passport = tmp_path / "p.passport.json"
    write_test_passport(passport, passport_document(fitted.block, verdict="FAIL"))
    codes = _codes_for(tmp_path)
    code, out, err = run(capsys, str(passport), str(codes))
    assert code == 1 and out == "" and err.count("\n") == 1
    assert "verdict FAIL" in err and "--allow-failed" in err, err
    code, out, err = run(capsys, str(passport), str(codes), "--allow-failed")
    assert code == 0 and err == ""
    assert len(result_rows(out)) == 1


def test_a_block_whose_matrix_is_not_its_axes_inverse_is_refused(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    fitted = fitted_unit("paper-optimum", seed=4)
    block = json.loads(json.dumps(fitted.block))
    for row in block["compensation"]["matrix"]:  # columns 1 and 2 swapped
        row[0], row[1] = row[1], row[0]
    passport = tmp_path / "p.passport.json"
    write_test_passport(passport, passport_document(block))
    csv_path = write_codes(tmp_path / "codes.csv", ["1", "2", "3", "4"], [[1, 2, 3, 4]])
    code, _, err = run(capsys, str(passport), str(csv_path))
    assert code == 2 and "assembly.compensation.matrix" in err and "axes_order" in err, err


@pytest.mark.parametrize(("edit", "words"), [
    (lambda b: b["axes"].pop("Oz"), 'assembly.axes["Oz"]: missing'),
    (lambda b: b["compensation"].__setitem__("matrix", [[1.0] * 4] * 2),
     "assembly.compensation.matrix: expected 3 × 4 numbers"),
    (lambda b: b["axes"]["Oy"].__setitem__("parameter_covariance", "none"),
     'assembly.axes["Oy"].parameter_covariance'),
    (lambda b: b.__setitem__("axes_order", ["Ox", "Oy"]), "at least 3 axes"),
])
def test_a_malformed_block_names_its_field(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], edit: Any, words: str) -> None:
    block = json.loads(json.dumps(fitted_unit("orthogonal-4", seed=4).block))
    edit(block)
    passport = tmp_path / "p.passport.json"
    write_test_passport(passport, passport_document(block))
    code, _, err = run(capsys, str(passport), str(_codes_for(tmp_path)))
    assert code == 2 and err.count("\n") == 1 and words in err, err
