"""Noise of the ADXL203 → ADS1100 chain at the ADC output, from datasheet numbers: what the
simulator draws (:mod:`drivers.sim.adxl203`) and what the planner predicts from.

The ADXL203's output noise (110 µV/√Hz at 5 V) passes its RC output filter (32 kΩ × the
external capacitor) and is averaged by the ADS1100 over each conversion (a boxcar of 1/DR), so a
conversion's noise is ``n·√ENBW_eff`` and consecutive conversions are correlated (an
Ornstein–Uhlenbeck process sampled by window averages). The ADC's rounding adds its own part:
a share that averages out over the samples of a position and, when the analog noise is small
against one LSB (128 SPS), a share that does not (the rounding error of the position's mean
value, fixed for a given input).
"""

from __future__ import annotations

import math

from harness.core.model import ADS1100_MIN_CODE, ADS1100_PGA

#: Datasheet noise density at the output, V/√Hz (110 µg/√Hz at 1 V/g, constant in volts).
NOISE_DENSITY_V_PER_RTHZ = 110e-6
#: Internal filter resistor in series with the Cx/Cy pin, ohms.
R_FILTER_OHM = 32.0e3
#: The simulated station's (and the calibration notes') output filter capacitor, farads.
DEFAULT_CAPACITANCE_F = 1.0e-6


def filter_f3db_hz(capacitance_f: float, r_filter_ohm: float = R_FILTER_OHM) -> float:
    """−3 dB bandwidth of the output filter, 1/(2π·R·C), Hz."""
    return 1.0 / (2.0 * math.pi * r_filter_ohm * capacitance_f)


def enbw_hz(tau_s: float, window_s: float) -> float:
    """Effective noise bandwidth of an RC low-pass (τ) followed by a boxcar average over
    ``window_s``: ∫₀^∞ |H_RC|²·sinc²(f·T) df in closed form, Hz (one-sided)."""
    if not (tau_s >= 0 and window_s > 0):
        raise ValueError("tau_s must be ≥ 0 and window_s > 0")
    if tau_s == 0:
        return 0.5 / window_s
    u = window_s / tau_s
    return 0.5 / window_s - tau_s * (-math.expm1(-u)) / (2.0 * window_s**2)


def sample_noise_v(density_v_per_rthz: float, tau_s: float, window_s: float) -> float:
    """Standard deviation of one conversion's mean noise, volts: n·√ENBW_eff."""
    return density_v_per_rthz * math.sqrt(enbw_hz(tau_s, window_s))


def lag_correlation(tau_s: float, window_s: float, lag: int = 1) -> float:
    """Correlation of window averages ``lag`` windows apart (back-to-back windows)."""
    if lag == 0:
        return 1.0
    if tau_s == 0:
        return 0.0
    u = window_s / tau_s
    a = math.exp(-u)
    return (-math.expm1(-u)) ** 2 * a ** (abs(lag) - 1) / (2.0 * (u - 1.0 + a))


def rounding_floor(sigma_lsb: float) -> float:
    """Variance (LSB²) of the rounding error that averaging cannot remove: the mean rounding
    error of a Gaussian input of ``sigma_lsb`` LSB around a fixed value, over a uniformly
    distributed fractional part — Σₖ exp(−4π²k²σ²)/(2π²k²); 1/12 at σ = 0, nil from σ ≈ 1."""
    total = 0.0
    k_max = 2000
    for k in range(1, k_max + 1):
        term = math.exp(-4.0 * math.pi**2 * k**2 * sigma_lsb**2) / (2.0 * math.pi**2 * k**2)
        total += term
        if term < 1e-18:
            return total
    # the terms beyond k_max, bounded by the integral of the last one's envelope
    return total + math.exp(-4.0 * math.pi**2 * k_max**2 * sigma_lsb**2) / (
        2.0 * math.pi**2 * k_max)


def position_mean_sigma_codes(data_rate_sps: int, samples: int, *, vdd_v: float = 5.0,
                              sensitivity_v_per_g: float = 1.0, pga: int = 1,
                              capacitance_f: float = DEFAULT_CAPACITANCE_F,
                              density_v_per_rthz: float = NOISE_DENSITY_V_PER_RTHZ) -> float:
    """Standard deviation of the mean of ``samples`` consecutive conversions, in codes.

    The analog part ``σ²/n·(1 + 2Σₖ(1 − k/n)ρₖ)`` with the window-average correlations ρₖ;
    the rounding part ``LSB²·(F + (1/12 − F)/n)`` with the non-averaging floor F of
    :func:`rounding_floor`. The density is taken constant in volts, as the simulator models
    it (at other supplies the datasheet gives it in µg/√Hz; ``sensitivity_v_per_g`` is kept
    for that refinement and only checked here).
    """
    if not sensitivity_v_per_g > 0:
        raise ValueError(f"sensitivity_v_per_g {sensitivity_v_per_g!r}: expected > 0")
    if data_rate_sps not in ADS1100_MIN_CODE:
        raise ValueError(f"data_rate_sps {data_rate_sps!r}: expected one of 8, 16, 32, 128")
    if pga not in ADS1100_PGA or samples < 1:
        raise ValueError("expected pga 1, 2, 4 or 8 and samples ≥ 1")
    window = 1.0 / data_rate_sps
    tau = R_FILTER_OHM * capacitance_f
    lsb_v = vdd_v / (-ADS1100_MIN_CODE[data_rate_sps] * pga)
    sigma_lsb = sample_noise_v(density_v_per_rthz, tau, window) / lsb_v
    n = samples
    if n == 1:
        factor = 1.0
    else:
        rho1 = lag_correlation(tau, window, 1)
        a = math.exp(-window / tau)
        # Σ_{k=1}^{n−1} (1 − k/n)·ρ₁·a^(k−1), summed in closed form would lose precision
        # for a → 1; n is at most a few thousand
        s = sum((1.0 - k / n) * a ** (k - 1) for k in range(1, n))
        factor = 1.0 + 2.0 * rho1 * s
    floor = rounding_floor(sigma_lsb)
    var = sigma_lsb**2 * factor / n + floor + (1.0 / 12.0 - floor) / n
    return math.sqrt(var)
