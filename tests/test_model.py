"""The error model and its nominal constants (calibration notes §6.4, §7; WGS 84 normal gravity)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from harness.core.errors import HarnessError, InputError
from harness.core.model import (
    ADS1100_MIN_CODE,
    STANDARD_GRAVITY_MPS2,
    ads1100_min_code,
    nominal_scale_mps2_per_code,
    normal_gravity_mps2,
    predict_codes,
)

G = STANDARD_GRAVITY_MPS2

# calibration.md §6.4: VDD = 5 V, S = 1 V/g, PGA = 1 → codes/g, mg/code, k0 (m/s² per code)
K0_TABLE = [
    (128, 409.6, 2.44, 0.02394),
    (32, 1638.4, 0.610, 0.005985),
    (16, 3276.8, 0.305, 0.002993),
    (8, 6553.6, 0.153, 0.001496),
]


@pytest.mark.parametrize(("rate", "codes_per_g", "mg_per_code", "k0"), K0_TABLE)
def test_k0_matches_the_notes_table(rate: int, codes_per_g: float, mg_per_code: float,
                                    k0: float) -> None:
    got = nominal_scale_mps2_per_code(vdd_v=5.0, sensitivity_v_per_g=1.0, data_rate_sps=rate,
                                      pga=1)
    assert got == pytest.approx(k0, rel=5e-4)  # the table prints 4 significant digits
    assert G / got == pytest.approx(codes_per_g, rel=1e-12)
    assert 1e3 * got / G == pytest.approx(mg_per_code, rel=5e-3)


def test_k0_formula_exactly() -> None:
    # k0 = g_n·VDD/(|MinCode|·PGA·S): the sensitivity is per standard g, never local g
    got = nominal_scale_mps2_per_code(vdd_v=3.3, sensitivity_v_per_g=0.66, data_rate_sps=16,
                                      pga=4)
    assert got == pytest.approx(9.80665 * 3.3 / (16384 * 4 * 0.66), rel=1e-15)


@pytest.mark.parametrize("pga", [1, 2, 4, 8])
def test_k0_scales_inversely_with_pga(pga: int) -> None:
    base = nominal_scale_mps2_per_code(vdd_v=5.0, sensitivity_v_per_g=1.0, data_rate_sps=8,
                                       pga=1)
    got = nominal_scale_mps2_per_code(vdd_v=5.0, sensitivity_v_per_g=1.0, data_rate_sps=8,
                                      pga=pga)
    assert got == pytest.approx(base / pga, rel=1e-15)


def test_paper_k0_matches_no_standard_configuration() -> None:
    # §6.4: the paper's k0 = 0.00769 (≈1275 codes/g) is none of the standard set-ups
    for rate in ADS1100_MIN_CODE:
        for pga in (1, 2, 4, 8):
            k0 = nominal_scale_mps2_per_code(vdd_v=5.0, sensitivity_v_per_g=1.0,
                                             data_rate_sps=rate, pga=pga)
            assert abs(k0 / 0.00769 - 1.0) > 0.05


@pytest.mark.parametrize(("rate", "code"), [(8, -32768), (16, -16384), (32, -8192), (128, -2048)])
def test_min_codes(rate: int, code: int) -> None:
    assert ads1100_min_code(rate) == code


@pytest.mark.parametrize("rate", [0, 1, 15, 64, 860, -8, None, "fast"])
def test_unknown_data_rate_is_an_input_error(rate: object) -> None:
    with pytest.raises(InputError, match="data rate"):
        ads1100_min_code(rate)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"pga": 3}, "pga"),
        ({"pga": 16}, "pga"),
        ({"data_rate_sps": 10}, "data rate"),
        ({"vdd_v": 0.0}, "vdd"),
        ({"vdd_v": -5.0}, "vdd"),
        ({"vdd_v": math.nan}, "vdd"),
        ({"vdd_v": math.inf}, "vdd"),
        ({"sensitivity_v_per_g": 0.0}, "sensitivity"),
        ({"sensitivity_v_per_g": math.nan}, "sensitivity"),
        ({"sensitivity_v_per_g": -math.inf}, "sensitivity"),
    ],
)
def test_bad_scale_inputs_raise_input_error(kwargs: dict[str, object], match: str) -> None:
    args: dict[str, object] = {"vdd_v": 5.0, "sensitivity_v_per_g": 1.0, "data_rate_sps": 8,
                               "pga": 1}
    args.update(kwargs)
    with pytest.raises(InputError, match=match):
        nominal_scale_mps2_per_code(**args)  # type: ignore[arg-type]


def test_input_error_is_a_harness_error() -> None:
    assert issubclass(InputError, HarnessError)


@pytest.mark.parametrize(
    ("latitude", "expected", "abs_tol"),
    [
        (0.0, 9.7803, 1e-4),
        (90.0, 9.8322, 1e-4),
        (-90.0, 9.8322, 1e-4),
        (45.0, 9.8062, 1e-4),
    ],
)
def test_normal_gravity_values(latitude: float, expected: float, abs_tol: float) -> None:
    assert normal_gravity_mps2(latitude) == pytest.approx(expected, abs=abs_tol)


def test_normal_gravity_wgs84_constants_to_more_digits() -> None:
    # WGS 84: γe = 9.7803253359, γp = 9.8321849379 m/s²
    assert normal_gravity_mps2(0.0) == pytest.approx(9.7803253359, abs=1e-9)
    assert normal_gravity_mps2(90.0) == pytest.approx(9.8321849379, abs=1e-8)


def test_normal_gravity_is_symmetric_and_grows_towards_the_poles() -> None:
    lats = np.linspace(0.0, 90.0, 19)
    g = np.array([normal_gravity_mps2(float(x)) for x in lats])
    assert np.all(np.diff(g) > 0)
    for x in lats:
        assert normal_gravity_mps2(-float(x)) == normal_gravity_mps2(float(x))


@pytest.mark.parametrize("height", [-400.0, 100.0, 1000.0, 8848.0])
def test_normal_gravity_free_air_correction(height: float) -> None:
    lat = 52.0
    dg = normal_gravity_mps2(lat, height) - normal_gravity_mps2(lat)
    assert dg == pytest.approx(-3.086e-6 * height, rel=1e-9)
    # 1 km of height costs about 0.31 mgal·1000 = 3.1 mm/s²
    if height == 1000.0:
        assert dg == pytest.approx(-0.003086, abs=1e-9)


@pytest.mark.parametrize(
    ("latitude", "height", "match"),
    [
        (90.5, 0.0, "latitude"),
        (-91.0, 0.0, "latitude"),
        (math.nan, 0.0, "latitude"),
        (math.inf, 0.0, "latitude"),
        (45.0, 9500.0, "height"),
        (45.0, -600.0, "height"),
        (45.0, math.nan, "height"),
        (45.0, -math.inf, "height"),
    ],
)
def test_normal_gravity_bad_inputs(latitude: float, height: float, match: str) -> None:
    with pytest.raises(InputError, match=match):
        normal_gravity_mps2(latitude, height)


def test_predict_codes_is_the_documented_model() -> None:
    a = np.array([-30.0, 0.0, 45.0, 90.0, 200.0])
    k, bias, mis, phase = 0.0015, 0.12, 0.7, 10.0
    got = predict_codes(a, bias_mps2=bias, scale_mps2_per_code=k, misalignment_deg=mis,
                        phase_deg=phase)
    want = (G * np.sin(np.radians(a + phase + mis)) + bias) / k
    np.testing.assert_allclose(got, want, rtol=1e-14)


def test_predict_codes_k2_drift_and_gravity_sign() -> None:
    a = np.linspace(0.0, 180.0, 7)
    t = np.arange(7.0) * 10.0
    k, bias, mis, k2, drift = 0.002, -0.05, -0.3, 1e-3, 2e-5
    got = predict_codes(a, bias_mps2=bias, scale_mps2_per_code=k, misalignment_deg=mis,
                        k2_per_mps2=k2, drift_mps2_per_s=drift, t_s=t, gravity_sign=-1.0)
    acc = -G * np.sin(np.radians(a + mis))
    want = (acc + k2 * acc**2 + bias + drift * t) / k
    np.testing.assert_allclose(got, want, rtol=1e-14)


def test_predict_codes_uses_given_g() -> None:
    got = predict_codes([90.0], bias_mps2=0.0, scale_mps2_per_code=1.0, misalignment_deg=0.0,
                        g_mps2=9.81)
    assert got[0] == pytest.approx(9.81, rel=1e-15)
