"""The efficiency benchmark: structure of its result and figures checked independently.

The run uses a handful of Monte Carlo units, so its efficiency ratios are only loosely bounded;
the figures that must be right are checked against closed forms computed here: the noise of a
2 s position mean (as the average of an Ornstein–Uhlenbeck process over the whole dwell), the
full circle's Cramér–Rao bound (its information matrix is diagonal), the paper estimator's
documented −70.77″, and the biases a drift and a K2 must leave.
"""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np
import pytest

from benchmarks import bench_efficiency as be
from drivers.sim.adxl203 import NOISE_DENSITY_V_PER_RTHZ, R_FILTER_OHM, sample_noise_v
from harness.core.chainnoise import position_mean_sigma_codes, rounding_floor
from harness.core.model import STANDARD_GRAVITY_MPS2, predict_codes

G = STANDARD_GRAVITY_MPS2
DESIGNS = ("paper", "up-down", "full-circle", "tumble-4", "reversal-2", "reversal-4",
           "d-optimal", "clustered-36")
BASE = ("bias_mps2", "scale_error_ppm", "misalignment_deg")
REPS = 24


@pytest.fixture(scope="module")
def result() -> dict[str, Any]:
    return be.run(reps=REPS, seed=3)


def _dwell_sigma_codes(data_rate: int, samples: int) -> float:
    """σ of the mean code over ``samples`` back-to-back conversions, computed as the average
    of the stationary RC-filtered noise over the whole dwell L = samples/rate (variance
    2·s²·τ²·(L/τ − 1 + e^(−L/τ))/L², s² = n²/(4τ)), plus independent quantisation."""
    tau = R_FILTER_OHM * 1e-6
    length = samples / data_rate
    s2 = NOISE_DENSITY_V_PER_RTHZ**2 / (4.0 * tau)
    var_v = 2.0 * s2 * tau**2 * (length / tau - 1.0 + math.exp(-length / tau)) / length**2
    lsb_v = 5.0 / {8: 32768, 16: 16384, 32: 8192, 128: 2048}[data_rate]
    return math.sqrt(var_v / lsb_v**2 + 1.0 / (12.0 * samples))


@pytest.mark.parametrize(("rate", "samples"), [(8, 16), (16, 32), (128, 256), (32, 7)])
def test_position_mean_sigma_matches_the_dwell_average(rate: int, samples: int) -> None:
    """harness.core.chainnoise (the planner's model) against the dwell average plus the rounding
    floor found by direct integration."""
    lsb_v = 5.0 / {8: 32768, 16: 16384, 32: 8192, 128: 2048}[rate]
    sigma_lsb = sample_noise_v(NOISE_DENSITY_V_PER_RTHZ, R_FILTER_OHM * 1e-6, 1 / rate) / lsb_v
    floor = _floor_by_integration(sigma_lsb) if sigma_lsb < 0.7 else 0.0
    want = math.sqrt(_dwell_sigma_codes(rate, samples) ** 2 + floor * (1 - 1 / samples))
    got = position_mean_sigma_codes(rate, samples)
    assert got == pytest.approx(want, rel=1e-6)


def test_position_mean_sigma_of_one_sample_and_its_figures() -> None:
    lsb_v = 5.0 / 32768
    one = math.hypot(sample_noise_v(NOISE_DENSITY_V_PER_RTHZ, 0.032, 0.125) / lsb_v,
                     1.0 / math.sqrt(12.0))
    assert position_mean_sigma_codes(8, 1) == pytest.approx(one, rel=1e-12)
    assert one == pytest.approx(1.281, abs=1e-3)  # 190.4 µV and 44 µV in 152.6 µV codes
    # correlated samples average down more slowly than white ones
    assert position_mean_sigma_codes(8, 16) == pytest.approx(0.3648, abs=1e-4)
    assert position_mean_sigma_codes(8, 16) > one / 4.0
    # the noise is in volts: the sensitivity does not change it in codes
    assert position_mean_sigma_codes(8, 16, sensitivity_v_per_g=0.5) == pytest.approx(
        position_mean_sigma_codes(8, 16), rel=1e-12)
    with pytest.raises(ValueError):
        position_mean_sigma_codes(8, 0)


def _floor_by_integration(sigma: float, grid: int = 4000) -> float:
    """Variance over a uniform fractional part μ of E[round(μ + σZ) − (μ + σZ)], from the
    normal CDF over the rounding cells (no Fourier series)."""
    mus = (np.arange(grid) + 0.5) / grid
    js = np.arange(-12, 13)
    cdf = np.vectorize(lambda x: 0.5 * math.erfc(-x / math.sqrt(2.0)))
    upper = cdf((js[None, :] + 0.5 - mus[:, None]) / sigma)
    lower = cdf((js[None, :] - 0.5 - mus[:, None]) / sigma)
    mean_error = (js[None, :] * (upper - lower)).sum(axis=1) - mus
    return float(np.mean(mean_error**2))


@pytest.mark.parametrize("sigma", [0.121, 0.2, 0.434])
def test_rounding_floor_matches_direct_integration(sigma: float) -> None:
    assert rounding_floor(sigma) == pytest.approx(_floor_by_integration(sigma),
                                                                rel=1e-4, abs=1e-12)
    assert rounding_floor(0.0) == pytest.approx(1.0 / 12.0)


def test_simulated_codes_are_the_harness_model() -> None:
    design = be.designs()["reversal-2"]
    units = be.Units(np.array([0.13]), np.array([-0.007]), np.array([[0.2, -0.3, 0.45]]))
    k0 = 0.0015
    got = be.simulate_codes(design, units, k0_mps2_per_code=k0)[0]
    want = predict_codes(design.angle_deg, bias_mps2=0.13, scale_mps2_per_code=k0 * 0.993,
                         misalignment_deg=0.0,
                         phase_deg=design.phase_signs @ units.parts_deg[0],
                         gravity_sign=design.gravity_sign)
    np.testing.assert_allclose(got, want, rtol=1e-12)


def test_result_structure_and_json(result: dict[str, Any]) -> None:
    assert result["benchmark"] == "efficiency"
    assert result["reps"] == REPS and result["seed"] == 3 and result["quick"] is False
    assert set(result) >= {"efficiency", "efficiency_detail", "absolute", "systematic"}
    assert tuple(result["efficiency"]) == DESIGNS
    assert json.loads(json.dumps(result)) == result
    eff = result["efficiency"]
    for name in DESIGNS:
        assert set(BASE) <= set(eff[name])
    assert set(eff["reversal-2"]) == {*BASE, "table_zero_deg", "face+sensor_deg"}
    assert set(eff["reversal-4"]) == {*BASE, "table_zero_deg", "face_deg", "sensor_deg"}
    assert set(eff["paper"]) == set(BASE)
    assert set(result["absolute"]["data_rates"]) == {"8", "16", "32", "128"}
    assert result["absolute"]["data_rates"]["128"]["samples_per_position"] == 256
    # 1.25 codes of filtered noise dither the 16-bit ADC at 8 SPS; 0.12 codes at 128 SPS do not
    rates = result["absolute"]["data_rates"]
    assert rates["8"]["floor_factor"] == pytest.approx(1.0, abs=1e-12)
    assert rates["128"]["floor_factor"] > 3.0
    sy = result["systematic"]["designs"]
    for name in DESIGNS:
        assert set(sy[name]["cases"]) == {"none", "drift", "drift_continuing", "table_zero",
                                          "table_scale", "k2"}
        for case in sy[name]["cases"].values():
            assert set(case["bias"]) == set(eff[name])
            assert isinstance(case["caught_by_residual"], bool)
            assert isinstance(case["caught_by_repeatability"], bool)


def test_efficiency_is_near_the_bound(result: dict[str, Any]) -> None:
    det = result["efficiency_detail"]
    # the bound is fit()'s own predicted_std for the true σ
    assert det["crb_check_max_rel_diff"] < 1e-5
    ratios = [v for params in result["efficiency"].values() for v in params.values()]
    assert all(math.isfinite(v) and 0.6 < v < 1.6 for v in ratios)
    # 26 ratios of 24 units each: their mean is known to ≈ 3 %
    assert 0.88 < float(np.mean(ratios)) < 1.12
    for d in det["designs"].values():
        for p in d["parameters"].values():
            # u/CRB = s/σ: ≈ 1 to a few percent; a wrong σ or CRB scaling moves it
            assert p["u_over_crb"] == pytest.approx(1.0, abs=0.08)
            assert abs(p["mean_error_over_se"]) < 5.0


def test_full_circle_bound_is_the_orthogonal_design(result: dict[str, Any]) -> None:
    d8 = result["absolute"]["data_rates"]["8"]
    sigma_mps2 = d8["position_mean_sigma_codes"] * d8["k0_mps2_per_code"]
    one = d8["designs"]["full-circle"]["one_run"]
    n = 90  # var(δa) = σ²/N, var(ε) = var(Δα) = 2σ²/(N·g²) (calibration notes §5.2)
    assert one["bias_mps2"] == pytest.approx(sigma_mps2 / math.sqrt(n), rel=1e-9)
    assert one["scale_error_ppm"] == pytest.approx(
        1e6 * sigma_mps2 * math.sqrt(2.0 / n) / G, rel=1e-9)
    assert one["misalignment_deg"] == pytest.approx(
        math.degrees(sigma_mps2 * math.sqrt(2.0 / n) / G), rel=1e-9)
    pooled = d8["designs"]["full-circle"]["pooled"]
    assert pooled["bias_mps2"] == pytest.approx(one["bias_mps2"] / 2.0, rel=1e-12)
    # the paper's sweep is about 10×, 5.7× and 5.7× worse (calibration notes §0.3)
    paper = d8["designs"]["paper"]["one_run"]
    assert paper["bias_mps2"] / one["bias_mps2"] == pytest.approx(10.0, rel=0.05)
    assert paper["scale_error_ppm"] / one["scale_error_ppm"] == pytest.approx(5.66, rel=0.05)


def test_paper_estimator_has_its_documented_bias(result: dict[str, Any]) -> None:
    ref = result["efficiency_detail"]["paper_estimator"]["reference_case"]
    assert ref["paper"]["misalignment_error_arcsec"] == pytest.approx(-70.77, abs=0.5)
    assert ref["paper"]["bias_error_mg"] == pytest.approx(-0.39, abs=0.01)
    assert abs(ref["exact"]["misalignment_error_arcsec"]) < 1e-6


def test_systematic_biases(result: dict[str, Any]) -> None:
    sy = result["systematic"]["designs"]
    for name in DESIGNS:
        none = sy[name]["cases"]["none"]
        assert all(abs(v) < 1e-6 for v in none["bias_over_u"].values())
        assert not none["caught_by_residual"]
        # a drift that carries on across runs moves the bias by ~1 mg per run
        assert sy[name]["cases"]["drift_continuing"]["caught_by_repeatability"]
    # K2 = 0.005/g: the paper's sweep aliases it into scale and misalignment, the full circle
    # into the bias only (its mean K2·g²/2), and shows it in the residuals
    paper, circle = sy["paper"]["cases"]["k2"], sy["full-circle"]["cases"]["k2"]
    assert abs(paper["bias_over_u"]["scale_error_ppm"]) > 10.0
    assert abs(paper["bias_over_u"]["misalignment_deg"]) > 10.0
    for p in ("scale_error_ppm", "misalignment_deg"):
        assert abs(circle["bias"][p]) < 1e-6 * abs(paper["bias"][p])
    assert circle["bias"]["bias_mps2"] == pytest.approx(0.005 / G * G**2 / 2.0, rel=1e-6)
    assert circle["caught_by_residual"] and not paper["caught_by_residual"]
    # a drift of D over a monotonic run: bias D/2; the up-and-down sweep cancels the rest
    drift = sy["paper"]["cases"]["drift"]
    total = be.DRIFT_MPS2_PER_S * 91 * be.TIME_PER_POSITION_S
    assert drift["bias"]["bias_mps2"] == pytest.approx(0.5 * total, rel=0.02)
    assert drift["bias"]["scale_error_ppm"] == pytest.approx(-0.48e6 * total / G, rel=0.05)
    updown = sy["up-down"]["cases"]["drift"]["bias"]
    assert abs(updown["scale_error_ppm"]) < 1e-6 and abs(updown["misalignment_deg"]) < 1e-9
    # the table zero is part of one mounting's Δα; reversal attributes it to the table
    for name in DESIGNS:
        assert sy[name]["cases"]["table_zero"]["bias"]["misalignment_deg"] == pytest.approx(
            0.01, rel=1e-6)
    rev = sy["reversal-4"]["cases"]["table_zero"]["bias"]
    assert rev["table_zero_deg"] == pytest.approx(0.01, rel=1e-6)
    assert abs(rev["face_deg"]) < 1e-9 and abs(rev["sensor_deg"]) < 1e-9


def test_markdown_has_every_table(result: dict[str, Any]) -> None:
    text = be.markdown(result)
    for name in DESIGNS:
        assert f"| {name} " in text
    assert "achieved sd / CRB" in text and "Pooled 4-run CRB of bias_mps2" in text
    assert "Bias of misalignment_deg" in text and "Detection" in text


def test_run_is_deterministic_and_refuses_tiny_reps() -> None:
    a = be.efficiency(12, 5, crb_check_units=1)
    b = be.efficiency(12, 5, crb_check_units=1)
    assert a == b
    with pytest.raises(ValueError):
        be.run(reps=3)
