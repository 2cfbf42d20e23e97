"""The paper's vector-error figure from measured axes: harness.core.layout's
measured_axis_error_mps2 and assembly_vector_error, and ``harness layout evaluate --passport``."""

from __future__ import annotations

import inspect
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from harness.cli import main
from harness.core import fit3d as F3
from harness.core import layout as L
from harness.core.assembly import named_assembly
from harness.core.errors import InputError
from harness.core.frames import plan_up_vectors
from harness.station.seal import seal

G = 9.80665
K0 = G * 5.0 / 32768.0
NOISE = 0.365


def test_measured_axis_error_is_the_quadrature_sum_at_one_g() -> None:
    e = L.measured_axis_error_mps2(3e-4, 25.0, 0.002, G)
    assert e == pytest.approx(math.sqrt(3e-4**2 + (G * 25e-6) ** 2
                                        + (G * math.radians(0.002)) ** 2), rel=1e-15)
    # each term alone
    assert L.measured_axis_error_mps2(3e-4, 0.0, 0.0, G) == 3e-4
    assert L.measured_axis_error_mps2(0.0, 100.0, 0.0, G) == pytest.approx(G * 1e-4)
    assert L.measured_axis_error_mps2(0.0, 0.0, 1.0, 2.0) == pytest.approx(2.0 * math.pi / 180)
    for args, needle in (((-1.0, 0.0, 0.0, G), "bias_u_mps2: expected an uncertainty ≥ 0"),
                         ((0.0, math.nan, 0.0, G), "scale_error_u_ppm: nan is not finite"),
                         ((0.0, 0.0, 0.0, 0.0), "g_mps2: expected a positive")):
        with pytest.raises(InputError, match=needle):
            L.measured_axis_error_mps2(*args)


def test_the_default_criterion_is_evaluates() -> None:
    default = inspect.signature(L.evaluate).parameters["criterion"].default
    assert default == L.DEFAULT_CRITERION == inspect.signature(
        L.assembly_vector_error).parameters["criterion"].default


@pytest.mark.parametrize("criterion", [None, "signed", "rms", "worst"])
def test_assembly_vector_error_is_what_layout_evaluate_reports(
        capsys: pytest.CaptureFixture[str], criterion: str | None) -> None:
    rng = np.random.default_rng(5)
    dirs = rng.standard_normal((5, 3))
    errs = rng.uniform(1e-4, 1e-3, 5)
    # a value starting with a minus sign is attached with "="
    argv = ["layout", "evaluate",
            "--vectors=" + ";".join(",".join(repr(float(c)) for c in d) for d in dirs),
            "--errors", ",".join(repr(float(e)) for e in errs), "--json"]
    if criterion is not None:
        argv += ["--criterion", criterion]
    assert main(argv) == 0
    reported = json.loads(capsys.readouterr().out)["error_mps2"]
    value = (L.assembly_vector_error(dirs, errs) if criterion is None
             else L.assembly_vector_error(dirs, errs, criterion))
    assert value == reported  # exactly the same number
    with pytest.raises(InputError, match="axis_error_mps2: expected 5 errors"):
        L.assembly_vector_error(dirs, errs[:4])


# ---------------------------------------------------------------------------------------------
# A passport's assembly block (format of the passport's schema 2.0), from real 3-D fits


def assembly_block(name: str = "orthogonal-4", seed: int = 3) -> dict[str, Any]:
    asm = named_assembly(name)
    f = G * plan_up_vectors((m, np.arange(0.0, 91.0, 1.0)) for m in ("A", "tilt-x") * 2)
    rng = np.random.default_rng(seed)
    axes: dict[str, Any] = {}
    for axis in asm.axes:
        tilt = axis.vector + rng.normal(0.0, 0.01, 3)  # a few tenths of a degree off nominal
        w, c = F3.linear_parameters(tilt, K0 * (1 + rng.normal(0, 0.01)), rng.normal(0, 0.1))
        codes = F3.predict_codes_3d(w, c, f) + NOISE * rng.standard_normal(f.shape[0])
        r = F3.fit_axis_3d(f, codes, k0_mps2_per_code=K0, axis=axis.name)
        axes[axis.name] = {
            "channel": axis.channel, "nominal_direction": list(axis.direction),
            "k0_mps2_per_code": K0, "direction": [float(v) for v in r.direction],
            "direction_u_deg": r.u.direction_deg,
            "direction_error_deg": r.angle_to_deg(axis.vector),
            "bias_mps2": r.bias_mps2, "bias_mps2_u": r.u.bias_mps2,
            "scale_mps2_per_code": r.k_mps2_per_code,
            "scale_mps2_per_code_u": r.u.k_mps2_per_code,
            "scale_error_ppm": r.scale_error_ppm, "scale_error_ppm_u": r.u.scale_error_ppm,
            "w_code_per_mps2": [float(v) for v in r.w], "c_code": r.c,
            "parameter_covariance": [[float(v) for v in row] for row in r.covariance],
            "noise_code_std": NOISE, "residual_rms_mps2": r.residual_rms_mps2, "n": r.n}
    figure = L.assembly_vector_error(
        [a["direction"] for a in axes.values()],
        [L.measured_axis_error_mps2(a["bias_mps2_u"], a["scale_error_ppm_u"],
                                    a["direction_u_deg"], G) for a in axes.values()])
    return {"name": name, "axes_order": list(asm.names), "g_mps2": G,
            "mountings": ["A", "tilt-x"], "axes": axes,
            "vector_error": {"predicted_rms_mps2": 1e-3, "paper_figure_mps2": figure}}


def write_passport(tmp_path: Path, block: dict[str, Any] | None, *, sealed: bool = False
                   ) -> Path:
    doc: dict[str, Any] = {"schema_version": "2.0", "unit": "SN1", "lot": "L1", "axes": {}}
    if block is not None:
        doc["assembly"] = block
    if sealed:
        doc = seal(doc, None)  # a digest, no signature: readable, never verifiable
    path = tmp_path / "SN1.passport.json"
    path.write_text(json.dumps(doc), encoding="utf-8")
    return path


@pytest.mark.parametrize("sealed", [False, True])
def test_evaluate_passport_reproduces_the_passports_figure(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], sealed: bool) -> None:
    block = assembly_block()
    path = write_passport(tmp_path, block, sealed=sealed)
    assert main(["layout", "evaluate", "--passport", str(path), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["figure_mps2"] == block["vector_error"]["paper_figure_mps2"]
    assert out["matches_passport"] is True and out["signature_verified"] is False
    assert out["seal"].startswith("altered: not signed" if sealed else "none: an unsealed")
    assert [a["name"] for a in out["axes"]] == ["Ox", "Oy", "Oz", "Ox2"]
    ox = block["axes"]["Ox"]
    assert out["axes"][0]["axis_error_mps2"] == L.measured_axis_error_mps2(
        ox["bias_mps2_u"], ox["scale_error_ppm_u"], ox["direction_u_deg"], G)
    # the suggestion: axes of the measured quality (the mean error) in a better layout
    sug = out["suggestion"]
    errors = [a["axis_error_mps2"] for a in out["axes"]]
    assert sug["axis_error_mps2"] == pytest.approx(sum(errors) / 4)
    assert sug["criterion"] == "rms"
    assert sug["error_mps2"] < sug["measured_layout_error_mps2"]  # it lowers the rms figure
    assert len(sug["layout"]["unit_vectors"]) == 4
    # the text form says the same and that the signature was not checked
    assert main(["layout", "evaluate", "--passport", str(path)]) == 0
    text = capsys.readouterr().out
    assert f"{out['figure_mps2']:.6g} m/s²" in text and "matches" in text
    assert "signature not verified" in text and "suggested layout" in text


def test_another_criterion_is_reported_but_not_compared(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    block = assembly_block("paper-optimum")
    path = write_passport(tmp_path, block)
    assert main(["layout", "evaluate", "--passport", str(path), "--criterion", "rms",
                 "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["matches_passport"] is None
    errs = [a["axis_error_mps2"] for a in out["axes"]]
    assert out["figure_mps2"] == L.assembly_vector_error(
        [a["direction"] for a in out["axes"]], errs, "rms")


def test_a_passport_figure_that_differs_fails_the_check(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    block = assembly_block()
    block["vector_error"]["paper_figure_mps2"] *= 1.01
    path = write_passport(tmp_path, block)
    assert main(["layout", "evaluate", "--passport", str(path)]) == 1
    assert "DIFFERS" in capsys.readouterr().out
    del block["vector_error"]["paper_figure_mps2"]
    path = write_passport(tmp_path, block)
    assert main(["layout", "evaluate", "--passport", str(path)]) == 0
    assert "none in the assembly block" in capsys.readouterr().out


def one_line_error(capsys: pytest.CaptureFixture[str], argv: list[str]) -> str:
    assert main(argv) == 2
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert captured.out == "" and len(lines) == 1, captured.err
    return lines[0]


def test_bad_passports_are_one_line_errors(tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    path = write_passport(tmp_path, None)
    line = one_line_error(capsys, ["layout", "evaluate", "--passport", str(path)])
    assert line.startswith("harness layout: passport ") and "no 'assembly' block" in line
    block = assembly_block()
    del block["axes"]["Oz"]["direction_u_deg"]
    path = write_passport(tmp_path, block)
    line = one_line_error(capsys, ["layout", "evaluate", "--passport", str(path)])
    assert line.endswith("assembly.axes.Oz.direction_u_deg: missing")
    block = assembly_block()
    block["axes"]["Oy"]["direction"] = [0.0, 1.0]
    path = write_passport(tmp_path, block)
    assert "assembly.axes.Oy.direction: expected 3 numbers" in one_line_error(
        capsys, ["layout", "evaluate", "--passport", str(path)])
    path.write_text("{not json", encoding="utf-8")
    assert "not JSON" in one_line_error(capsys, ["layout", "evaluate", "--passport", str(path)])
    assert "cannot read" in one_line_error(
        capsys, ["layout", "evaluate", "--passport", str(tmp_path / "missing.json")])


def test_passport_excludes_the_other_sources(tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    path = write_passport(tmp_path, assembly_block())
    with pytest.raises(SystemExit) as exc:
        main(["layout", "evaluate", "--passport", str(path), "--named", "paper"])
    assert exc.value.code == 2
    assert "not allowed with --named" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        main(["layout", "evaluate", "--passport", str(path), "--errors", "1,2,3"])
    assert exc.value.code == 2
    with pytest.raises(SystemExit):
        main(["layout", "evaluate", "--help"])
    assert "NOT verified" in capsys.readouterr().out
