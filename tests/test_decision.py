"""Acceptance checks as data: the guarded decision rule, completeness, and compensation."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from harness.core.analysis import FitOptions, RunData, analyze_axis
from harness.core.model import predict_codes
from harness.station.config import load_product_spec
from harness.station.decision import (
    COMPENSATION_FLOOR_FACTOR,
    CompensationResult,
    RunCompleteness,
    _guarded,
    compensate_mps2,
    compensation_checks,
    completeness_checks,
    leave_one_out,
)

SPEC = load_product_spec(Path(__file__).resolve().parent.parent / "harness" / "data"
                         / "sim_product_spec.toml")


@pytest.mark.parametrize(("value", "u", "verdict"), [
    (0.50, 0.04, "pass"),    # 0.50 + 2·0.04 = 0.58 ≤ 0.6
    (0.50, 0.06, "fail"),    # 0.62 > 0.6: inside the limit, but not with the guard band
    (-0.59, 0.001, "pass"),  # the sign does not matter
    (0.61, 0.0, "fail"),
])
def test_guarded_acceptance(value: float, u: float, verdict: str) -> None:
    c = _guarded("bias_mps2", "X", value, u, 0.6, 2.0, "m/s^2")
    assert c.verdict == verdict
    assert c.to_dict()["guard_band_u"] == 2.0


def test_completeness_counts_missing_runs_and_positions() -> None:
    runs = [RunCompleteness(0, 91, 91, 0, 0), RunCompleteness(1, 91, 90, 2, 1)]
    checks = {c.name: c for c in completeness_checks("X", runs, planned_runs=4)}
    assert checks["runs_complete"].verdict == "fail" and checks["runs_complete"].value == 2
    assert checks["positions_missing"].value == 1 + 2 * 91
    assert checks["samples_saturated"].value == 2
    assert checks["positions_off_target"].value == 1


def test_compensation_factor_is_demanded_only_where_there_is_error_to_remove() -> None:
    floor = COMPENSATION_FLOOR_FACTOR * SPEC.compensation_rms_mps2
    perfect = [CompensationResult(r, 0.0006, 0.0006) for r in range(4)]  # nothing to remove
    names = [c.name for c in compensation_checks("X", perfect, SPEC)]
    assert names == ["compensation_rms_mps2"]
    weak = [CompensationResult(r, 0.0025, 1.5 * floor) for r in range(4)]  # factor 3.6 < 5
    checks = {c.name: c for c in compensation_checks("X", weak, SPEC)}
    assert checks["compensation_factor"].verdict == "fail"
    assert checks["compensation_rms_mps2"].verdict == "pass"


def test_compensation_inverts_the_model() -> None:
    theta = np.radians(np.arange(0.0, 181.0, 5.0))
    bias, k, mis, g = 0.3, 0.0015 * 1.004, 1.7, 9.80665
    codes = predict_codes(np.degrees(theta), bias_mps2=bias, scale_mps2_per_code=k,
                          misalignment_deg=mis, g_mps2=g)
    cos_sign = np.sign(np.cos(theta + np.radians(mis)))
    comp = compensate_mps2(codes, bias_mps2=bias, scale_mps2_per_code=k, misalignment_deg=mis,
                           g_mps2=g, cos_sign=np.where(cos_sign == 0, 1, cos_sign))
    assert np.max(np.abs(comp - g * np.sin(theta))) < 1e-9


def test_leave_one_out_compensates_every_run_of_an_erroneous_unit() -> None:
    rng = np.random.default_rng(4)
    angles = np.arange(0.0, 91.0)
    runs = [RunData(r, angles, predict_codes(angles, bias_mps2=0.25, misalignment_deg=2.0,
                                             scale_mps2_per_code=0.0015 * 1.006)
                    + rng.normal(0.0, 0.4, angles.size)) for r in range(4)]
    opts = FitOptions(0.0015, 9.80665)
    results = leave_one_out(runs, analyze_axis("X", runs, opts), opts)
    assert [r.run for r in results] == [0, 1, 2, 3]
    for r in results:
        assert r.compensated_rms_mps2 < 0.001 < 0.1 < r.uncompensated_rms_mps2


def test_compensation_without_a_held_out_run_is_a_failed_check() -> None:
    checks = compensation_checks("X", [], SPEC)
    assert [(c.name, c.verdict) for c in checks] == [("compensation_held_out_runs", "fail")]
