"""Convergence and repeatability statistics on cases with known answers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from harness.core.errors import InputError
from harness.core.fit import fit, make_sweep
from harness.core.model import predict_codes
from harness.core.stats import convergence, prefix_estimates, repeatability, repeatability_of

K0 = 0.0015
ANGLES = np.arange(0.0, 91.0)
TRUE = {"bias_mps2": 0.2, "scale_mps2_per_code": K0 * 1.002, "misalignment_deg": 0.7}


def _codes(rng: np.random.Generator | None = None, sigma: float = 0.0) -> np.ndarray:
    c = predict_codes(ANGLES, **TRUE)
    return c if rng is None else c + rng.normal(0.0, sigma, c.size)


def test_prefix_estimates_match_independent_fits_of_each_prefix() -> None:
    codes = _codes(np.random.default_rng(3), 2.0)
    n_rows, trace = prefix_estimates(make_sweep(ANGLES, codes), k0_mps2_per_code=K0,
                                     g_mps2=9.80665)
    for n in (5, 17, 46, 91):
        ref = fit(ANGLES[:n], codes[:n], k0_mps2_per_code=K0)
        assert trace["bias_mps2"][n - 1] == pytest.approx(ref.value("bias_mps2"), rel=1e-8)
        assert trace["misalignment_deg"][n - 1] == pytest.approx(
            ref.value("misalignment_deg"), rel=1e-8)
        assert trace["scale_error_ppm"][n - 1] == pytest.approx(
            ref.value("scale_error_ppm"), rel=1e-8)
    # fewer than three rows cannot identify three parameters
    assert np.all(np.isnan(trace["bias_mps2"][:2]))
    assert n_rows[-1] == 91


def test_converged_at_is_the_first_n_after_which_every_estimate_stays_in_band() -> None:
    codes = _codes(np.random.default_rng(5), 2.0)
    sweep = make_sweep(ANGLES, codes)
    result = fit(ANGLES, codes, k0_mps2_per_code=K0)
    conv = convergence(sweep, result)
    assert conv.converged_at is not None
    i = conv.converged_at - 1
    for name, tol in conv.tolerance.items():
        tail = conv.trace[name][i:]
        assert np.all(np.abs(tail - conv.final[name]) <= tol)
        assert tol == pytest.approx(result.uncertainty(name), rel=1e-3)
    # the estimate just before converged_at is outside the band for some parameter
    before = [abs(conv.trace[n][i - 1] - conv.final[n]) > conv.tolerance[n]
              for n in conv.tolerance]
    assert any(before)


def test_wider_band_converges_earlier_and_noise_free_data_converge_at_once() -> None:
    codes = _codes(np.random.default_rng(7), 2.0)
    sweep = make_sweep(ANGLES, codes)
    result = fit(ANGLES, codes, k0_mps2_per_code=K0)
    tight = convergence(sweep, result, tolerance_u=1.0).converged_at
    loose = convergence(sweep, result, tolerance_u=5.0).converged_at
    assert tight is not None and loose is not None and loose < tight
    clean = _codes()
    conv = convergence(make_sweep(ANGLES, clean), fit(ANGLES, clean, k0_mps2_per_code=K0))
    assert conv.converged_at is not None and conv.converged_at <= 20


def test_convergence_rejects_bad_tolerance() -> None:
    codes = _codes()
    with pytest.raises(InputError):
        convergence(make_sweep(ANGLES, codes), fit(ANGLES, codes, k0_mps2_per_code=K0),
                    tolerance_u=0.0)


def test_repeatability_of_consistent_values() -> None:
    rep = repeatability_of("x", [1.0, 1.2, 0.9, 1.1], [0.1, 0.1, 0.1, 0.1])
    assert rep.spread == pytest.approx(0.3)
    assert rep.std == pytest.approx(np.std([1.0, 1.2, 0.9, 1.1], ddof=1))
    assert rep.pooled == pytest.approx(1.05)
    # chi² = Σ(x − x̄)²/u² = 0.05/0.01 = 5 on 3 dof
    assert rep.chi2 == pytest.approx(5.0)
    assert rep.p_value == pytest.approx(0.1718, abs=1e-3)
    assert rep.pooled_u == pytest.approx(0.05 * math.sqrt(5.0 / 3.0))


def test_pooled_uncertainty_never_below_internal_or_scatter() -> None:
    consistent = repeatability_of("x", [1.0, 1.01, 0.99, 1.0], [0.1, 0.1, 0.1, 0.1])
    assert consistent.pooled_u == pytest.approx(0.05)  # Birge ratio < 1 is not used to shrink
    scattered = repeatability_of("x", [1.0, 2.0, 0.0, 1.0], [0.1, 0.1, 0.1, 0.1])
    assert scattered.p_value < 1e-6
    # with equal weights the Birge-inflated value is exactly the standard error of the mean
    assert scattered.pooled_u == pytest.approx(scattered.std / 2)


def test_weighted_pooling_favours_the_precise_run() -> None:
    rep = repeatability_of("x", [0.0, 1.0], [0.1, 1.0])
    assert rep.pooled == pytest.approx(1.0 / 101.0)


def test_repeatability_over_simulated_runs_is_calibrated() -> None:
    """Chi-square p-values of consistent runs are uniform: about 5 % fall below 0.05."""
    rng = np.random.default_rng(11)
    p_values = []
    for _ in range(200):
        fits = [fit(ANGLES, _codes(rng, 2.0), k0_mps2_per_code=K0) for _ in range(4)]
        p_values.append(repeatability(fits).parameters["bias_mps2"].p_value)
    frac = np.mean(np.array(p_values) < 0.05)
    assert 0.01 <= frac <= 0.11


def test_repeatability_rejects_mismatched_input() -> None:
    with pytest.raises(InputError):
        repeatability_of("x", [1.0, 2.0], [0.1])
    with pytest.raises(InputError):
        repeatability_of("x", [1.0, math.nan], [0.1, 0.1])
    with pytest.raises(InputError):
        repeatability([])
