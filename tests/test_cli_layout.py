"""Tests of ``harness layout`` through harness.cli.main."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import pytest

from harness.cli import main

PAPER_ERRORS = "0.402,0.142,0.035,0.193"
PAPER_AXES = "66,86;-24,86;1,6;-130,86"


def run_json(capsys: pytest.CaptureFixture[str], argv: list[str]) -> dict[str, Any]:
    assert main([*argv, "--json"]) == 0
    out: dict[str, Any] = json.loads(capsys.readouterr().out)
    return out


def run_error(capsys: pytest.CaptureFixture[str], argv: list[str]) -> str:
    assert main(argv) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1, captured.err
    assert lines[0].startswith("harness layout: ")
    return lines[0]


def test_evaluate_json_reproduces_the_papers_0_3315(capsys: pytest.CaptureFixture[str]) -> None:
    out = run_json(capsys, ["layout", "evaluate", "--errors", PAPER_ERRORS, "--named", "OxOyOzOx"])
    assert out["command"] == "evaluate"
    assert out["criterion"] == "signed"
    assert out["error_mps2"] == pytest.approx(0.3315, abs=5e-5)
    assert set(out["errors_by_criterion"]) == {"signed", "rms", "worst"}
    assert out["condition_number"] == pytest.approx(math.sqrt(2))
    assert out["axes_deg"] == [[0.0, 90.0], [0.0, 0.0], [90.0, 90.0], [0.0, 90.0]]
    assert out["unit_vectors"][3] == [1.0, 0.0, 0.0]
    assert out["estimate_error_mps2"] == pytest.approx([0.2975, 0.142, 0.035])
    assert out["wls_gain_percent"]["rms"] > 0


def test_evaluate_against_the_papers_layout(capsys: pytest.CaptureFixture[str]) -> None:
    out = run_json(capsys, ["layout", "evaluate", "--errors", PAPER_ERRORS, "--named", "OxOyOzOx",
                            "--against", "paper"])
    against = out["against"]
    assert against["name"] == "paper"
    assert against["error_mps2"] == pytest.approx(0.13738, abs=1e-5)
    assert against["loss_percent"] == pytest.approx(141.3, abs=0.05)
    by = against["loss_percent_by_criterion"]
    assert by["rms"] < 0 and by["worst"] < 0  # the paper's layout loses under rms and worst


def test_axes_as_angles_match_the_named_layout(capsys: pytest.CaptureFixture[str]) -> None:
    named = run_json(capsys, ["layout", "evaluate", "--errors", PAPER_ERRORS, "--named", "paper",
                              "--criterion", "rms"])
    typed = run_json(capsys, ["layout", "evaluate", "--errors", PAPER_ERRORS, "--axes", PAPER_AXES,
                              "--criterion", "rms"])
    assert typed["error_mps2"] == pytest.approx(named["error_mps2"], rel=1e-12)
    assert typed["axes_deg"] == named["axes_deg"] == [[66.0, 86.0], [-24.0, 86.0], [1.0, 6.0],
                                                      [-130.0, 86.0]]
    vec = run_json(capsys, ["layout", "evaluate", "--errors", PAPER_ERRORS, "--vectors",
                            "1,0,0;0,1,0;0,0,1;1,0,0", "--criterion", "worst"])
    assert vec["error_mps2"] == pytest.approx(0.3315, abs=5e-5)


def test_evaluate_table(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["layout", "evaluate", "--errors", PAPER_ERRORS, "--named", "OxOyOzOx",
                 "--against", "paper"]) == 0
    out = capsys.readouterr().out
    assert "0.331505" in out and "0.137379" in out and "141.31" in out
    assert "condition number 1.4142" in out


def test_wls_and_std(capsys: pytest.CaptureFixture[str]) -> None:
    out = run_json(capsys, ["layout", "evaluate", "--errors", "0.4,0.1,0.03,0.2", "--std",
                            "0.01,0.01,0.01,0.01", "--named", "OxOyOzOx", "--criterion", "rms",
                            "--estimator", "wls"])
    assert out["estimator"] == "wls"
    assert out["error_mps2"] == pytest.approx(math.sqrt(0.01**2 / 2 + 2 * 0.01**2))


def test_optimize_json(capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["layout", "optimize", "--errors", PAPER_ERRORS, "--criterion", "worst",
            "--seed", "3", "--starts", "4"]
    out = run_json(capsys, argv)
    assert out["command"] == "optimize"
    assert out["criterion"] == "worst" and out["family"] == "free" and out["seed"] == 3
    assert out["baseline"] == "OxOyOzOx"
    names = [c["name"] for c in out["comparisons"]]
    assert names == ["OxOyOzOx", "paper"]
    base = out["comparisons"][0]
    assert out["loss_percent"] == base["loss_percent"]
    assert base["error_mps2"] == pytest.approx(out["error_mps2"] * (1 + out["loss_percent"] / 100))
    assert out["error_mps2"] == out["errors_by_criterion"]["worst"]
    assert len(out["axes_deg"]) == 4 and len(out["unit_vectors"]) == 4
    again = run_json(capsys, argv)
    assert again["axes_deg"] == out["axes_deg"]


def test_optimize_cube_and_condition_limit(capsys: pytest.CaptureFixture[str]) -> None:
    out = run_json(capsys, ["layout", "optimize", "--errors", PAPER_ERRORS, "--family", "cube",
                            "--max-condition", "1.4143"])
    assert out["exhaustive"] is True
    assert out["condition_number"] <= 1.4143
    assert out["error_mps2"] == pytest.approx(0.0886, abs=5e-5)
    assert main(["layout", "optimize", "--errors", PAPER_ERRORS, "--criterion", "rms",
                 "--starts", "2", "--compare", "tetrahedron"]) == 0
    table = capsys.readouterr().out
    assert "tetrahedron" in table and "OxOyOzOx" in table and "loss" in table


def test_optimize_warns_about_a_degenerate_signed_optimum(
        capsys: pytest.CaptureFixture[str]) -> None:
    out = run_json(capsys, ["layout", "optimize", "--errors", PAPER_ERRORS, "--starts", "2"])
    assert out["success"] is False and out["warnings"]


def test_from_passport(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    files = []
    for unit, axes in (("SN1", {"X": (0.4, 0.02), "Y": (0.1, 0.01)}),
                       ("SN2", {"X": (0.03, 0.005), "Y": (0.2, 0.03)})):
        data = {"unit": unit, "axes": {k: {"pooled": {"bias_mps2": b, "bias_mps2_u": u}}
                                       for k, (b, u) in axes.items()}}
        path = tmp_path / f"{unit}.passport.json"
        path.write_text(json.dumps(data), encoding="utf-8")
        files += ["--from-passport", str(path)]
    out = run_json(capsys, ["layout", "evaluate", *files, "--named", "OxOyOzOx",
                            "--criterion", "rms"])
    assert out["axis_errors"]["labels"] == ["SN1:X", "SN1:Y", "SN2:X", "SN2:Y"]
    assert out["axis_errors"]["std_mps2"] == [0.02, 0.01, 0.005, 0.03]
    assert out["error_mps2"] == pytest.approx(math.sqrt((0.02**2 + 0.03**2) / 4 + 0.01**2
                                                        + 0.005**2))
    opt = run_json(capsys, ["layout", "optimize", *files, "--criterion", "rms", "--starts", "2"])
    assert opt["error_mps2"] <= out["error_mps2"] * (1 + 1e-9)


@pytest.mark.parametrize(("argv", "needle"), [
    (["evaluate", "--errors", "0.1,0.2,0.3", "--named", "OxOyOzOx"], "3 errors for 4 axes"),
    (["evaluate", "--errors", "0.1,abc,0.3,0.4", "--named", "OxOyOzOx"], "not a number"),
    (["evaluate", "--errors", "0.1,0.2", "--axes", "0,90;0,0"], "at least 3"),
    (["evaluate", "--errors", "0.1,0.2,0.3", "--axes", "0,90;45,90;90,90"], "rank < 3"),
    (["evaluate", "--errors", "0.1,0.2,0.3,0.4", "--named", "hexapod"], "unknown named layout"),
    (["evaluate", "--errors", "0.1,0.2,0.3", "--axes", "0,90;0;90,90"], "expected 2"),
    (["evaluate", "--errors", "0.1,0.2,0.3", "--axes", "0,90;0,0;90,90", "--criterion", "max"],
     "criterion"),
    (["evaluate", "--errors", "0.1,,0.3", "--axes", "0,90;0,0;90,90"], "comma-separated"),
    (["optimize", "--errors", "0.1,0.2"], "at least 3"),
    (["optimize", "--errors", "0.1,0.2,0.3,0.4", "--max-condition", "0.5"], "max condition"),
    (["optimize", "--errors", "0.1,0.2,0.3,0.4", "--max-condition", "big"], "not a number"),
    (["optimize", "--errors", "0.1,0.2,0.3,0.4", "--family", "sphere"], "family"),
    (["optimize", "--errors", "0.1,0.2,0.3,0.4", "--seed", "x"], "not an integer"),
    (["optimize", "--from-passport", "/nonexistent/p.json"], "cannot read passport"),
])
def test_bad_input_is_one_line_and_exit_2(capsys: pytest.CaptureFixture[str], argv: list[str],
                                          needle: str) -> None:
    assert needle in run_error(capsys, ["layout", *argv])


def test_usage_errors_exit_2(capsys: pytest.CaptureFixture[str]) -> None:
    for argv in (["layout"], ["layout", "evaluate", "--named", "paper"],
                 ["layout", "evaluate", "--errors", "1,2,3"]):
        with pytest.raises(SystemExit) as exc:
            main(argv)
        assert exc.value.code == 2
    capsys.readouterr()


def test_list(capsys: pytest.CaptureFixture[str]) -> None:
    out = run_json(capsys, ["layout", "list"])
    names = [lay["name"] for lay in out["layouts"]]
    assert "OxOyOzOx" in names and "paper" in names and "tetrahedron" in names
    assert main(["layout", "list"]) == 0
    assert "paper" in capsys.readouterr().out
