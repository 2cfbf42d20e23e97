"""``harness fit`` end to end: the bundled example, JSON names, and one-line errors."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from harness.cli import main
from harness.core.model import predict_codes

ROOT = Path(__file__).resolve().parent.parent
EXAMPLE = ROOT / "examples" / "paper_sweep.csv"
NAMES = ("bias_mps2", "scale_mps2_per_code", "scale_error_ppm", "misalignment_deg")


def _run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_example_json_has_the_contract_names_and_recovers_the_truth(
        capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = _run(capsys, "fit", str(EXAMPLE), "--vdd", "5", "--sensitivity", "1",
                        "--data-rate", "8", "--pga", "1", "--json")
    assert code == 0
    doc = json.loads(out)
    assert doc["method"] == "exact" and doc["g_mps2"] == 9.80665
    assert doc["k0_mps2_per_code"] == pytest.approx(9.80665 * 5 / 32768)
    x = doc["axes"]["X"]
    assert set(x) >= {"runs", "pooled", "repeatability", "convergence", "design"}
    assert len(x["runs"]) == 4
    for entry in [*x["runs"], x["pooled"]]:
        for name in NAMES:
            assert name in entry and name + "_u" in entry
        assert {"residual_rms_mps2", "n", "condition_number"} <= set(entry)
    # the example's truth (examples/make_paper_sweep.py): X bias 0.402, Δα 0.95°, +1200 ppm
    pooled = x["pooled"]
    assert abs(pooled["bias_mps2"] - 0.402) < 4 * pooled["bias_mps2_u"]
    assert abs(pooled["misalignment_deg"] - 0.95) < 4 * pooled["misalignment_deg_u"]
    assert abs(pooled["scale_error_ppm"] - 1200) < 4 * pooled["scale_error_ppm_u"]
    assert doc["axes"]["Y"]["pooled"]["misalignment_deg"] == pytest.approx(2.39, abs=0.02)
    assert x["design"]["condition_number"] == pytest.approx(20, rel=0.05)


def test_table_output_and_methods(capsys: pytest.CaptureFixture[str]) -> None:
    for method in ("exact", "paper", "nonlinear"):
        code, out, _ = _run(capsys, "fit", str(EXAMPLE), "--k0", "0.0014964", "--method", method)
        assert code == 0
        assert "pooled" in out and f"method {method}" in out


def _printed_runs(out: str, axis: str) -> list[str]:
    """The run column of the table output for one axis, per-run rows only."""
    return [cols[1] for cols in (line.split() for line in out.splitlines())
            if len(cols) > 2 and cols[0] == axis and cols[1].lstrip("-").isdigit()]


def test_runs_are_the_files_labels_and_default_to_1(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = _run(capsys, "fit", str(EXAMPLE), "--k0", "0.0014964")
    assert code == 0
    assert _printed_runs(out, "X") == ["1", "2", "3", "4"]  # the example numbers runs 1…4
    # labels are printed as the file has them, in ascending order, not renumbered
    a = np.linspace(0, 90, 10)
    c = predict_codes(a, bias_mps2=0.1, scale_mps2_per_code=0.0015, misalignment_deg=0.3)
    rows = [f"{run},{x},{y}" for run in (7, 3) for x, y in zip(a, c, strict=True)]
    code, out, _ = _run(capsys, "fit", _write(tmp_path, "run,angle_deg,code\n"
                                              + "\n".join(rows) + "\n"), "--k0", "0.0015",
                        "--json")
    assert code == 0
    assert [r["run"] for r in json.loads(out)["axes"]["X"]["runs"]] == [3, 7]
    # without a run column the whole file is run 1
    code, out, _ = _run(capsys, "fit", _write(tmp_path, "angle_deg,code\n" + _good_rows()),
                        "--k0", "0.0015", "--json")
    assert code == 0
    assert [r["run"] for r in json.loads(out)["axes"]["X"]["runs"]] == [1]


def _write(tmp_path: Path, text: str) -> str:
    p = tmp_path / "s.csv"
    p.write_text(text)
    return str(p)


def _good_rows(n: int = 10) -> str:
    a = np.linspace(0, 90, n)
    c = predict_codes(a, bias_mps2=0.1, scale_mps2_per_code=0.0015, misalignment_deg=0.3)
    return "".join(f"{x},{y}\n" for x, y in zip(a, c, strict=True))


@pytest.mark.parametrize(("text", "expect"), [
    ("", "empty file"),
    ("angle_deg\n1\n", "missing required column 'code'"),
    ("angle_deg,code,colour\n1,2,3\n", "unknown column 'colour'"),
    ("angle_deg,code\n", "no data rows"),
    ("angle_deg,code\n1,abc\n", "line 2, column code: 'abc' is not a number"),
    ("angle_deg,code\n1,nan\n", "line 2, column code: 'nan' is not finite"),
    ("angle_deg,code\n1,inf\n", "not finite"),
    ("angle_deg,code\n1,2,3\n", "line 2: 3 cells"),
    ("angle_deg,code\n1,2\n1,3\n1,4\n1,5\n", "distinct angle"),
    ("angle_deg,code,run\n1,2,x\n", "column run: 'x' is not an integer"),
])
def test_bad_input_is_one_line_and_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                          text: str, expect: str) -> None:
    code, out, err = _run(capsys, "fit", _write(tmp_path, text), "--k0", "0.0015")
    assert code == 2
    assert out == ""
    assert expect in err
    assert err.count("\n") == 1 and "Traceback" not in err


def test_bad_options_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = _write(tmp_path, "angle_deg,code\n" + _good_rows())
    for argv, expect in [
        (["--k0", "0.0015", "--method", "magic"], "--method 'magic'"),
        ([], "nominal scale: give --k0"),
        (["--vdd", "5"], "missing --sensitivity"),
        (["--k0", "0.0015", "--vdd", "5"], "not both"),
        (["--vdd", "5", "--sensitivity", "1", "--data-rate", "10", "--pga", "1"], "data rate 10"),
        (["--k0", "0.0015", "--g", "3"], "g 3.0"),
        (["--k0", "0.0015", "--drift"], "needs a t_s column"),
    ]:
        code, _, err = _run(capsys, "fit", path, *argv)
        assert code == 2, argv
        assert expect in err, (argv, err)
    code, _, err = _run(capsys, "fit", str(tmp_path / "missing.csv"), "--k0", "1")
    assert code == 2 and "no such file" in err


def test_latitude_sets_local_gravity(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = _write(tmp_path, "angle_deg,code\n" + _good_rows())
    code, out, _ = _run(capsys, "fit", path, "--k0", "0.0015", "--latitude", "55.75",
                        "--height", "150", "--json")
    assert code == 0
    assert json.loads(out)["g_mps2"] == pytest.approx(9.8152, abs=2e-3)


def test_reversal_runs_are_fitted_jointly(tmp_path: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    a = np.arange(0.0, 91.0, 3.0)
    lines = ["run,mounting,angle_deg,code"]
    e0, e1, e2 = 0.05, 0.4, -0.25
    for run, (m, sg, ph) in enumerate([("A", 1, e0 + e1 + e2), ("B", -1, e0 - e1 - e2)],
                                      start=1):
        c = predict_codes(a, bias_mps2=0.1, scale_mps2_per_code=0.0015, misalignment_deg=ph,
                          gravity_sign=sg)
        lines += [f"{run},{m},{x},{y}" for x, y in zip(a, c, strict=True)]
    path = _write(tmp_path, "\n".join(lines) + "\n")
    code, out, _ = _run(capsys, "fit", path, "--k0", "0.0015", "--json")
    assert code == 0
    rev = json.loads(out)["axes"]["X"]["reversal"]
    comps = {c["label"]: c["value_deg"] for c in rev["components"]}
    assert comps["table_zero"] == pytest.approx(e0, abs=1e-9)
    assert comps["face+sensor"] == pytest.approx(e1 + e2, abs=1e-9)


def test_console_script_runs_from_any_directory(tmp_path: Path) -> None:
    proc = subprocess.run([sys.executable, "-m", "harness.cli", "fit", str(EXAMPLE), "--k0",
                           "0.0015"], cwd=tmp_path, capture_output=True, text=True, check=False)
    assert proc.returncode == 0, proc.stderr
    assert "pooled" in proc.stdout
