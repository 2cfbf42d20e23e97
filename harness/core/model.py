"""The error model of one accelerometer axis read through an ADS1100, and nominal constants.

Model (docs/design.md): N = (g·sin(α + φ + Δα) + δa) / (k0 + dk), with N in ADC codes, α the
table angle, φ the axis's nominal phase in the mounting, Δα the misalignment, δa the bias in
m/s² and k = k0 + dk the scale factor in (m/s²)/code.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from harness.core.errors import InputError

STANDARD_GRAVITY_MPS2 = 9.80665

#: ADS1100 data rate (samples/s) → most negative output code (datasheet, resolution 16…12 bits).
ADS1100_MIN_CODE: dict[int, int] = {8: -32768, 16: -16384, 32: -8192, 128: -2048}
ADS1100_PGA: tuple[int, ...] = (1, 2, 4, 8)


def ads1100_min_code(data_rate_sps: int) -> int:
    """MinCode of the ADS1100 at a data rate; raises InputError for a rate the chip lacks."""
    if isinstance(data_rate_sps, bool) or data_rate_sps not in ADS1100_MIN_CODE:
        raise InputError(f"data rate {data_rate_sps!r}: expected one of 8, 16, 32, 128 samples/s")
    return ADS1100_MIN_CODE[int(data_rate_sps)]


def nominal_scale_mps2_per_code(
    *,
    vdd_v: float,
    sensitivity_v_per_g: float,
    data_rate_sps: int,
    pga: int,
) -> float:
    """k0 in (m/s²)/code.

    code = −MinCode·PGA·V/VDD and V = S·a/g_n, so k0 = g_n·VDD/(|MinCode|·PGA·S). The sensitivity
    S is per *standard* gravity g_n (datasheets state mV/g), so k0 does not depend on local g;
    local g enters the model only as the input g·sin(α).
    """
    if isinstance(pga, bool) or pga not in ADS1100_PGA:
        raise InputError(f"pga {pga!r}: expected one of 1, 2, 4, 8")
    for name, value in (("vdd", vdd_v), ("sensitivity", sensitivity_v_per_g)):
        if not (math.isfinite(value) and value > 0):
            raise InputError(f"{name} {value!r}: expected a positive finite number")
    min_code = ads1100_min_code(data_rate_sps)
    return STANDARD_GRAVITY_MPS2 * vdd_v / (abs(min_code) * pga * sensitivity_v_per_g)


def normal_gravity_mps2(latitude_deg: float, height_m: float = 0.0) -> float:
    """Normal gravity in m/s² on the WGS 84 ellipsoid (Somigliana) with the free-air gradient.

    g(φ) = g_e·(1 + k·sin²φ)/√(1 − e²·sin²φ), then −3.086e-6 m/s² per metre of height
    (the standard free-air correction). Good to a few 1e-5 m/s² against measured values,
    far below the scale-factor uncertainty of a MEMS passport; give g directly when a
    gravimetric value for the site is known.
    """
    if not (math.isfinite(latitude_deg) and -90.0 <= latitude_deg <= 90.0):
        raise InputError(f"latitude {latitude_deg!r}: expected degrees in [-90, 90]")
    if not (math.isfinite(height_m) and -500.0 <= height_m <= 9000.0):
        raise InputError(f"height {height_m!r}: expected metres in [-500, 9000]")
    g_e = 9.7803253359
    k = 0.00193185265241
    e2 = 0.00669437999013
    s2 = math.sin(math.radians(latitude_deg)) ** 2
    return g_e * (1.0 + k * s2) / math.sqrt(1.0 - e2 * s2) - 3.086e-6 * height_m


def _check_g(g_mps2: float) -> None:
    if not (math.isfinite(g_mps2) and 9.7 <= g_mps2 <= 9.9):
        raise InputError(f"g {g_mps2!r}: expected local gravity in m/s² within [9.7, 9.9]")


def predict_codes(
    angle_deg: npt.ArrayLike,
    *,
    bias_mps2: float,
    scale_mps2_per_code: float,
    misalignment_deg: float,
    g_mps2: float = STANDARD_GRAVITY_MPS2,
    phase_deg: npt.ArrayLike = 0.0,
    k2_per_mps2: float = 0.0,
    drift_mps2_per_s: float = 0.0,
    t_s: npt.ArrayLike = 0.0,
    gravity_sign: npt.ArrayLike = 1.0,
) -> npt.NDArray[np.float64]:
    """Noise-free codes of the model (real-valued; the ADC would round them).

    ``k2_per_mps2`` adds K2·a² to the sensed acceleration a = ±g·sin(α + φ + Δα);
    ``drift_mps2_per_s`` adds a bias that grows linearly in ``t_s``; ``gravity_sign`` is −1 in
    a reversal mounting that turns the axis against gravity.
    """
    a = np.asarray(gravity_sign, float) * g_mps2 * np.sin(
        np.radians(np.asarray(angle_deg, float) + np.asarray(phase_deg, float) + misalignment_deg)
    )
    sensed = a + k2_per_mps2 * a**2 + bias_mps2 + drift_mps2_per_s * np.asarray(t_s, float)
    return np.asarray(sensed / scale_mps2_per_code, dtype=np.float64)
