"""Acceptance criteria of the estimator core (harness.core.fit).

Every expected figure below comes either from the model itself (noise-free recovery), from the
calibration notes (reference/calibration.md §4, §5), or from the Cramér–Rao bound checked by
Monte Carlo. Parameterisation used throughout: ``bias_mps2`` = δa, ``scale_mps2_per_code`` =
k = k0·(1 + ε) with ε = dk/k0, ``misalignment_deg`` = Δα; the model is
N = (±g·sin(α + φ + Δα) + δa)/k.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import pytest

from harness.core.errors import DesignError, HarnessError, IdentifiabilityError, InputError
from harness.core.fit import (
    ARC_WARNING_DEG,
    STANDARD_MOUNTINGS,
    FitResult,
    exact_design,
    fit,
    make_sweep,
)
from harness.core.model import STANDARD_GRAVITY_MPS2, predict_codes

G = STANDARD_GRAVITY_MPS2
K0 = 0.00769  # the paper's nominal scale, (m/s²)/code
MG = 1e-3 * G  # one milli-g in m/s²

PAPER = np.arange(0.0, 91.0)  # 0…90° in 1° steps (91 rows)
CIRCLE = np.arange(0.0, 360.0, 4.0)  # full circle, 4° steps (90 rows)
HALF = np.arange(0.0, 181.0, 2.0)  # 0…180° in 2° steps (91 rows)

#: (δa m/s², ε = dk/k0, Δα deg): several true error sets, including none at all
TRUTHS = [
    (0.0, 0.0, 0.0),
    (0.02 * G, 0.02, 1.0),
    (-0.8, -0.05, -5.0),
    (1.0, 0.035, 3.7),
    (1e-3, -1e-4, 0.01),
]


def codes(angles: np.ndarray, bias: float, eps: float, mis: float, **kw: object) -> np.ndarray:
    return predict_codes(angles, bias_mps2=bias, scale_mps2_per_code=K0 * (1.0 + eps),
                         misalignment_deg=mis, **kw)  # type: ignore[arg-type]


def assert_recovers(r: FitResult, bias: float, eps: float, mis: float, rel: float = 1e-9) -> None:
    """Values match the truth to ``rel`` relative (absolute floors only for true zeros)."""
    assert r.value("bias_mps2") == pytest.approx(bias, rel=rel, abs=rel * MG)
    assert r.value("scale_mps2_per_code") == pytest.approx(K0 * (1 + eps), rel=rel)
    assert r.value("scale_error_ppm") == pytest.approx(eps * 1e6, rel=rel, abs=rel * 1e6)
    assert r.value("misalignment_deg") == pytest.approx(mis, rel=rel, abs=rel * 1e-2)


# ---------------------------------------------------------------------------------------------
# Noise-free recovery


@pytest.mark.parametrize("method", ["exact", "nonlinear"])
@pytest.mark.parametrize("truth", TRUTHS)
@pytest.mark.parametrize("phase", [0.0, 90.0, -37.5])
@pytest.mark.parametrize("angles", [PAPER, CIRCLE], ids=["paper", "circle"])
def test_noise_free_recovery(method: str, truth: tuple[float, float, float], phase: float,
                             angles: np.ndarray) -> None:
    bias, eps, mis = truth
    c = codes(angles, bias, eps, mis, phase_deg=phase)
    r = fit(angles, c, k0_mps2_per_code=K0, phase_deg=phase, method=method)
    assert r.method == method
    assert_recovers(r, bias, eps, mis)
    assert np.max(np.abs(r.residuals_code)) < 1e-7
    assert r.success


def test_per_row_phase_array_is_honoured() -> None:
    # X-like and Y-like rows (φ = 0 and 90°) of one axis model in one call
    angles = np.concatenate([PAPER, PAPER])
    phase = np.concatenate([np.zeros(91), np.full(91, 90.0)])
    c = codes(angles, 0.3, 0.01, 0.4, phase_deg=phase)
    for method in ("exact", "nonlinear"):
        assert_recovers(fit(angles, c, k0_mps2_per_code=K0, phase_deg=phase, method=method),
                        0.3, 0.01, 0.4)
    # forgetting the phase gives a wrong answer, so the phase really enters the model
    wrong = fit(angles, c, k0_mps2_per_code=K0)
    assert abs(wrong.value("misalignment_deg") - 0.4) > 1.0


@pytest.mark.parametrize("mis", [179.0, -150.0, 95.0])
@pytest.mark.parametrize("method", ["exact", "nonlinear"])
def test_large_phase_errors_are_recovered_not_folded(method: str, mis: float) -> None:
    # e.g. an axis mounted upside down with its nominal phase left at 0: Δα ≈ 180°, k > 0
    c = codes(CIRCLE, 0.1, 0.01, mis)
    assert_recovers(fit(CIRCLE, c, k0_mps2_per_code=K0, method=method), 0.1, 0.01, mis)


def test_local_g_is_used() -> None:
    g = 9.7803
    c = codes(CIRCLE, 0.05, 0.01, 0.2, g_mps2=g)
    assert_recovers(fit(CIRCLE, c, k0_mps2_per_code=K0, g_mps2=g), 0.05, 0.01, 0.2)
    r_std = fit(CIRCLE, c, k0_mps2_per_code=K0)  # wrong g → scale off by g ratio
    assert r_std.value("scale_mps2_per_code") == pytest.approx(K0 * 1.01 * G / g, rel=1e-9)


def test_single_reversed_mounting_recovers_its_total_phase() -> None:
    # mounting B alone: gravity sign −1, phase = e0 − e1 − e2
    c = codes(PAPER, 0.2, -0.01, 0.6, gravity_sign=-1.0)
    r = fit(PAPER, c, k0_mps2_per_code=K0, mounting="B")
    assert_recovers(r, 0.2, -0.01, 0.6)
    assert r.misalignment_measures == "table_zero-face-sensor"


@pytest.mark.parametrize("phase", [0.0, 30.0])
@pytest.mark.parametrize("angles", [PAPER, CIRCLE], ids=["paper", "circle"])
def test_exact_with_k2_is_exact_when_misalignment_is_zero(phase: float,
                                                          angles: np.ndarray) -> None:
    # the linear k2 column is sin² of the NOMINAL angle α+φ: exact only for Δα = 0
    k2 = 2e-4  # 1/(m/s²): 0.2 % of g at 1 g
    c = codes(angles, 0.1, 0.02, 0.0, phase_deg=phase, k2_per_mps2=k2)
    r = fit(angles, c, k0_mps2_per_code=K0, phase_deg=phase, k2=True)
    assert r.names == ("bias_mps2", "scale_mps2_per_code", "misalignment_deg", "k2_per_mps2")
    assert_recovers(r, 0.1, 0.02, 0.0)
    assert r.value("k2_per_mps2") == pytest.approx(k2, rel=1e-9)


def test_exact_with_k2_is_only_approximate_with_misalignment() -> None:
    # documented limitation: sin²(α) ≠ sin²(α+Δα) — small but far above machine precision
    k2 = 2e-4
    c = codes(CIRCLE, 0.1, 0.02, 3.0, k2_per_mps2=k2)
    r = fit(CIRCLE, c, k0_mps2_per_code=K0, k2=True)
    err = abs(r.value("k2_per_mps2") / k2 - 1.0)
    assert 1e-6 < err < 0.05


@pytest.mark.parametrize("truth", TRUTHS[1:])
@pytest.mark.parametrize("angles", [PAPER, CIRCLE], ids=["paper", "circle"])
def test_nonlinear_with_k2_is_exact_with_misalignment(truth: tuple[float, float, float],
                                                      angles: np.ndarray) -> None:
    bias, eps, mis = truth
    k2 = -3e-4
    c = codes(angles, bias, eps, mis, k2_per_mps2=k2)
    r = fit(angles, c, k0_mps2_per_code=K0, k2=True, method="nonlinear")
    assert_recovers(r, bias, eps, mis)
    assert r.value("k2_per_mps2") == pytest.approx(k2, rel=1e-9)


@pytest.mark.parametrize("method", ["exact", "nonlinear"])
@pytest.mark.parametrize("order", ["monotonic", "up_down"])
def test_drift_term_is_exact(method: str, order: str) -> None:
    angles = PAPER if order == "monotonic" else np.concatenate([PAPER, PAPER[::-1]])
    t = 12.0 * np.arange(angles.size)  # seconds since run start
    drift = 2e-5  # m/s² per second
    c = codes(angles, -0.3, 0.015, 1.5, drift_mps2_per_s=drift, t_s=t)
    r = fit(angles, c, k0_mps2_per_code=K0, t_s=t, drift=True, method=method)
    assert r.names[-1] == "drift_mps2_per_s"
    assert_recovers(r, -0.3, 0.015, 1.5)
    assert r.value("drift_mps2_per_s") == pytest.approx(drift, rel=1e-9)


def test_nonlinear_with_k2_and_drift_together() -> None:
    angles = np.concatenate([CIRCLE, CIRCLE[::-1]])
    t = 5.0 * np.arange(angles.size)
    c = codes(angles, 0.4, -0.02, -2.0, k2_per_mps2=1e-4, drift_mps2_per_s=-1e-5, t_s=t)
    r = fit(angles, c, k0_mps2_per_code=K0, t_s=t, k2=True, drift=True, method="nonlinear")
    assert r.names == ("bias_mps2", "scale_mps2_per_code", "misalignment_deg", "k2_per_mps2",
                       "drift_mps2_per_s")
    assert_recovers(r, 0.4, -0.02, -2.0)
    assert r.value("k2_per_mps2") == pytest.approx(1e-4, rel=1e-9)
    assert r.value("drift_mps2_per_s") == pytest.approx(-1e-5, rel=1e-9)


@pytest.mark.parametrize("terms", ["k2", "drift", "both"])
def test_exact_and_nonlinear_uncertainties_agree_where_both_are_exact(terms: str) -> None:
    # two independent covariance paths: the analytic Jacobian of (A, B, C, E, F) → physical
    # values, and least_squares' numerical Jacobian of the physical model (Δα = 0 for k2)
    angles = np.concatenate([CIRCLE, CIRCLE[::-1]])
    t = 5.0 * np.arange(angles.size)
    k2, drift = terms in ("k2", "both"), terms in ("drift", "both")
    c = codes(angles, 0.2, 0.01, 0.0, k2_per_mps2=1e-4 if k2 else 0.0,
              drift_mps2_per_s=-1e-5 if drift else 0.0, t_s=t)
    c = c + np.random.default_rng(5).normal(0.0, 1.0, angles.size)
    kw: dict[str, object] = {"k0_mps2_per_code": K0, "t_s": t, "k2": k2, "drift": drift}
    ex = fit(angles, c, **kw)  # type: ignore[arg-type]
    nl = fit(angles, c, method="nonlinear", **kw)  # type: ignore[arg-type]
    assert ex.names == nl.names
    for name in ex.names:
        # with noise the fitted Δα is not exactly 0, so the k2 models differ at O(Δα̂)
        assert abs(nl.value(name) - ex.value(name)) < 0.02 * ex.uncertainty(name)
        assert nl.uncertainty(name) == pytest.approx(ex.uncertainty(name), rel=1e-3)
        assert nl.design.predicted_std[name] == pytest.approx(ex.design.predicted_std[name],
                                                              rel=1e-3)


def test_drift_aliasing_of_a_monotonic_sweep_matches_the_notes() -> None:
    # §5.3: a 0→90 sweep with linear drift D aliases into (b, ε, Δα) = (0.50, −0.48, −0.48)·D,
    # residual rms 0.008·D (invisible); an up-and-down sweep gives (0.5, 0, 0)·D.
    total = 10 * MG  # drift over the whole sweep
    t = np.arange(91.0)
    r = fit(PAPER, codes(PAPER, 0, 0, 0, drift_mps2_per_s=total / 90, t_s=t),
            k0_mps2_per_code=K0)
    assert r.value("bias_mps2") / total == pytest.approx(0.50, abs=0.005)
    assert r.value("scale_error_ppm") * 1e-6 / (total / G) == pytest.approx(-0.48, abs=0.005)
    assert math.radians(r.value("misalignment_deg")) / (total / G) == pytest.approx(-0.48,
                                                                                   abs=0.005)
    assert r.residual_rms_mps2 / total == pytest.approx(0.008, abs=0.0005)
    up_down = np.concatenate([PAPER, PAPER[::-1]])
    t2 = np.arange(182.0)
    r2 = fit(up_down, codes(up_down, 0, 0, 0, drift_mps2_per_s=total / 181, t_s=t2),
             k0_mps2_per_code=K0)
    assert r2.value("bias_mps2") / total == pytest.approx(0.5, abs=1e-9)
    assert r2.value("scale_error_ppm") == pytest.approx(0.0, abs=1e-6)
    assert r2.value("misalignment_deg") == pytest.approx(0.0, abs=1e-9)


@pytest.mark.parametrize("method", ["exact", "nonlinear", "paper"])
def test_weights_give_no_influence_to_rows_declared_useless(method: str) -> None:
    # 5 rows carry a gross error but declare code_std = 1e6 codes: WLS must ignore them;
    # the paper method is only first-order, so it gets small true errors.
    bias, eps, mis = (0.2, 0.01, 0.5) if method != "paper" else (0.0, 0.0, 0.0)
    c = codes(PAPER, bias, eps, mis)
    std = np.full(PAPER.size, 0.7)
    bad = [3, 20, 47, 60, 88]
    c[bad] += 500.0
    std[bad] = 1e6
    r = fit(PAPER, c, k0_mps2_per_code=K0, code_std=std, method=method)
    assert_recovers(r, bias, eps, mis, rel=1e-8)
    unweighted = fit(PAPER, c, k0_mps2_per_code=K0, method=method)
    assert abs(unweighted.value("bias_mps2") - bias) > 10 * MG


def test_weighted_fit_equals_an_independent_wls() -> None:
    rng = np.random.default_rng(11)
    std = rng.uniform(0.3, 3.0, CIRCLE.size)
    c = codes(CIRCLE, 0.1, 0.01, 0.8) + rng.normal(0.0, 1.0, CIRCLE.size) * std
    r = fit(CIRCLE, c, k0_mps2_per_code=K0, code_std=std)
    th = np.radians(CIRCLE)
    x = np.column_stack([np.sin(th), np.cos(th), np.ones_like(th)])
    w = 1.0 / std
    (a, b, cc), *_ = np.linalg.lstsq(x * w[:, None], c * w, rcond=None)
    k = G / math.hypot(a, b)
    assert r.value("scale_mps2_per_code") == pytest.approx(k, rel=1e-12)
    assert r.value("misalignment_deg") == pytest.approx(math.degrees(math.atan2(b, a)),
                                                        rel=1e-10)
    assert r.value("bias_mps2") == pytest.approx(cc * k, rel=1e-10)
    # scaling every code_std by a constant changes neither values nor the residual-scaled _u
    r2 = fit(CIRCLE, c, k0_mps2_per_code=K0, code_std=std * 7.0)
    for name in ("bias_mps2", "scale_mps2_per_code", "misalignment_deg"):
        assert r2.value(name) == pytest.approx(r.value(name), rel=1e-12)
        assert r2.uncertainty(name) == pytest.approx(r.uncertainty(name), rel=1e-9)


def test_noise_free_fits_report_zero_uncertainty_and_residual() -> None:
    r = fit(CIRCLE, codes(CIRCLE, 0.1, 0.01, 0.8), k0_mps2_per_code=K0)
    assert r.residual_rms_mps2 < 1e-10
    assert r.uncertainty("bias_mps2") < 1e-10
    p = r.parameters()
    for key in ("bias_mps2", "bias_mps2_u", "scale_mps2_per_code", "scale_mps2_per_code_u",
                "scale_error_ppm", "scale_error_ppm_u", "misalignment_deg",
                "misalignment_deg_u", "residual_rms_mps2", "n", "condition_number"):
        assert key in p
    assert p["n"] == CIRCLE.size
    assert p["scale_error_ppm"] == pytest.approx(1e4, rel=1e-9)


# ---------------------------------------------------------------------------------------------
# The paper's linearised estimator and its documented bias (calibration notes §5.1)


def test_paper_estimator_bias_and_exact_has_none() -> None:
    bias, eps, mis = 0.02 * G, 0.02, 1.0
    c = codes(PAPER, bias, eps, mis)
    paper = fit(PAPER, c, k0_mps2_per_code=K0, method="paper")
    d_mis_arcsec = (paper.value("misalignment_deg") - mis) * 3600.0
    d_bias_mg = (paper.value("bias_mps2") - bias) / MG
    d_eps = paper.value("scale_error_ppm") * 1e-6 - eps
    assert d_mis_arcsec == pytest.approx(-70.8, abs=0.3)  # "71″"
    assert d_bias_mg == pytest.approx(-0.39, abs=0.01)  # "0.39 mg"
    assert d_eps == pytest.approx(-2.4e-4, abs=0.1e-4)  # "240 ppm"
    for method in ("exact", "nonlinear"):
        r = fit(PAPER, c, k0_mps2_per_code=K0, method=method)
        assert abs(r.value("misalignment_deg") - mis) * 3600 < 1e-9 * 3600
        assert_recovers(r, bias, eps, mis)


def test_paper_estimator_is_exact_without_errors_and_first_order_for_small_ones() -> None:
    assert_recovers(fit(PAPER, codes(PAPER, 0, 0, 0), k0_mps2_per_code=K0, method="paper"),
                    0, 0, 0)
    # bias shrinks quadratically: errors 10× smaller → Δα bias ~100× smaller
    c = codes(PAPER, 0.002 * G, 0.002, 0.1)
    d = (fit(PAPER, c, k0_mps2_per_code=K0, method="paper").value("misalignment_deg") - 0.1)
    assert abs(d) * 3600 == pytest.approx(0.708, rel=0.1)


@pytest.mark.parametrize("method", ["exact", "paper", "nonlinear"])
def test_split_misalignment_with_one_mounting_is_refused(method: str) -> None:
    c = codes(PAPER, 0.0, 0.0, 0.5)
    with pytest.raises(IdentifiabilityError, match="table_zero\\+face\\+sensor"):
        fit(PAPER, c, k0_mps2_per_code=K0, method=method, split_misalignment=True)
    r = fit(PAPER, c, k0_mps2_per_code=K0, method=method)
    assert r.misalignment_measures == "table_zero+face+sensor"
    assert [comp.label for comp in r.components] == ["table_zero+face+sensor"]
    assert issubclass(IdentifiabilityError, DesignError)


# ---------------------------------------------------------------------------------------------
# Rank guard and input validation


@pytest.mark.parametrize(
    ("angles", "match"),
    [
        ([0.0, 90.0] * 10, "2 distinct angle"),
        ([45.0] * 20, "1 distinct angle"),
        ([0.0, 180.0, 360.0, 540.0, 720.0, -180.0], "2 distinct angle"),
        ([0.0, 360.0, 720.0, 10.0, 370.0, -350.0], "2 distinct angle"),  # 2 directions mod 360
        ([0.0, 45.0, 90.0], "too few"),
    ],
)
@pytest.mark.parametrize("method", ["exact", "paper", "nonlinear"])
def test_degenerate_designs_raise_design_error(angles: Sequence[float], match: str,
                                               method: str) -> None:
    a = np.asarray(angles)
    c = codes(a, 0.1, 0.01, 0.3)
    with pytest.raises(DesignError, match=match):
        fit(a, c, k0_mps2_per_code=K0, method=method)


def test_sin_always_zero_is_degenerate_even_with_a_phase() -> None:
    a = np.array([0.0, 180.0, 360.0, 540.0, 0.0, 180.0])
    with pytest.raises(DesignError, match="distinct"):
        fit(a, codes(a, 0, 0, 0, phase_deg=90.0), k0_mps2_per_code=K0, phase_deg=90.0)


def test_three_distinct_directions_are_enough() -> None:
    a = np.array([0.0, 360.0, 10.0, 370.0, 20.0, 380.0])
    r = fit(a, codes(a, 0.1, 0.01, 0.3), k0_mps2_per_code=K0)
    assert r.design.distinct_angles == 3
    assert_recovers(r, 0.1, 0.01, 0.3, rel=1e-6)  # 20° arc: cond ~ 1e4, still exact


def test_directions_just_below_360_are_the_zero_direction() -> None:
    # -1e-12 and 359.9999999999 are distinct readings but one direction; neither may vanish
    a = np.array([-1e-12, 90.0, 180.0, 0.0, 90.0, 180.0])
    r = fit(a, codes(a, 0.1, 0.01, 0.3), k0_mps2_per_code=K0)
    assert r.design.distinct_angles == 3
    assert r.design.arc_deg == pytest.approx(180.0)
    a2 = np.array([359.9999999999, 90.0, 180.0, 359.9999999999, 90.0, 180.0])
    assert fit(a2, codes(a2, 0, 0, 0), k0_mps2_per_code=K0).design.distinct_angles == 3
    a3 = np.array([360.0 - 1e-12, 0.0, 90.0, 0.0, 90.0, 360.0])
    with pytest.raises(DesignError, match="2 distinct"):
        fit(a3, codes(a3, 0, 0, 0), k0_mps2_per_code=K0)


@pytest.mark.parametrize("method", ["exact", "paper"])
def test_rank_deficient_k2_design(method: str) -> None:
    # D-optimal {0, 45, 90}×30 cannot carry a fourth (sin²) column: notes §5.2
    a = np.repeat([0.0, 45.0, 90.0], 30)
    c = codes(a, 0, 0, 0)
    fit(a, c, k0_mps2_per_code=K0, method=method)  # fine without k2
    with pytest.raises(DesignError, match="rank-deficient"):
        fit(a, c, k0_mps2_per_code=K0, method=method, k2=True)


def test_k2_needs_more_rows_than_parameters() -> None:
    a = np.array([0.0, 90.0, 180.0, 270.0])
    with pytest.raises(DesignError, match="4 rows for 4 parameters"):
        fit(a, codes(a, 0, 0, 0), k0_mps2_per_code=K0, k2=True)


@pytest.mark.parametrize(("t", "match"), [(np.full(91, 30.0), "rank-deficient"),
                                          (np.zeros(91), "identically zero")])
def test_degenerate_drift_columns(t: np.ndarray, match: str) -> None:
    with pytest.raises(DesignError, match=match):
        fit(PAPER, codes(PAPER, 0, 0, 0), k0_mps2_per_code=K0, t_s=t, drift=True)


def test_drift_without_time_is_an_input_error() -> None:
    for method in ("exact", "paper", "nonlinear"):
        with pytest.raises(InputError, match="t_s"):
            fit(PAPER, codes(PAPER, 0, 0, 0), k0_mps2_per_code=K0, drift=True, method=method)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize("column", ["angle_deg", "code", "phase_deg", "t_s", "code_std"])
@pytest.mark.parametrize("method", ["exact", "paper", "nonlinear"])
def test_non_finite_inputs_raise_input_error_naming_column_and_row(bad: float, column: str,
                                                                   method: str) -> None:
    cols = {
        "angle_deg": PAPER.copy(),
        "code": codes(PAPER, 0.1, 0.01, 0.3),
        "phase_deg": np.zeros(PAPER.size),
        "t_s": np.arange(PAPER.size, dtype=float),
        "code_std": np.ones(PAPER.size),
    }
    cols[column][17] = bad
    with pytest.raises(InputError, match=f"{column}: row 17"):
        fit(cols["angle_deg"], cols["code"], phase_deg=cols["phase_deg"], t_s=cols["t_s"],
            code_std=cols["code_std"], k0_mps2_per_code=K0, method=method)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf, 0.0, -1.0])
@pytest.mark.parametrize("arg", ["k0_mps2_per_code", "g_mps2", "noise_code_std",
                                 "f_scale_code"])
def test_non_finite_or_non_positive_scalars_raise_input_error(bad: float, arg: str) -> None:
    kwargs: dict[str, object] = {"k0_mps2_per_code": K0}
    if arg == "f_scale_code":
        kwargs.update(method="nonlinear", loss="soft_l1")
    kwargs[arg] = bad
    with pytest.raises(InputError):
        fit(PAPER, codes(PAPER, 0.1, 0.01, 0.3), **kwargs)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"code_std": np.r_[np.ones(90), 0.0]}, "code_std: row 90"),
        ({"code_std": np.r_[np.ones(90), -2.0]}, "code_std: row 90"),
        ({"phase_deg": np.zeros(5)}, "phase_deg: expected 91"),
        ({"t_s": np.zeros((91, 2))}, "t_s"),
        ({"mounting": ["A"] * 90}, "mounting: expected 91"),
        ({"mounting": "Z"}, "mounting 'Z'"),
        ({"method": "magic"}, "method"),
        ({"loss": "l3"}, "loss"),
        ({"loss": "huber"}, "needs method 'nonlinear'"),
        ({"g_mps2": 3.7}, "g "),
    ],
)
def test_other_bad_inputs(kwargs: dict[str, object], match: str) -> None:
    with pytest.raises(InputError, match=match):
        fit(PAPER, codes(PAPER, 0.1, 0.01, 0.3), k0_mps2_per_code=K0,
            **kwargs)  # type: ignore[arg-type]


def test_non_numeric_and_mismatched_inputs() -> None:
    with pytest.raises(InputError, match="code"):
        fit(PAPER, ["x"] * 91, k0_mps2_per_code=K0)
    with pytest.raises(InputError, match="code: expected 91"):
        fit(PAPER, np.zeros(90), k0_mps2_per_code=K0)
    with pytest.raises(InputError, match="angle_deg"):
        fit(np.zeros((3, 3)), np.zeros(9), k0_mps2_per_code=K0)


@pytest.mark.parametrize("method", ["exact", "paper", "nonlinear"])
def test_a_dead_channel_is_an_error_not_a_crash(method: str) -> None:
    # all-zero codes have no gravity component: k = g/0 must not escape as ZeroDivisionError
    try:
        r = fit(PAPER, np.zeros(PAPER.size), k0_mps2_per_code=K0, method=method)
    except HarnessError:
        return
    # the linearised paper method has no amplitude to divide by; it must at least be finite
    assert method == "paper"
    assert all(math.isfinite(v) for v in r.values.values())


def test_a_barely_identifiable_design_gives_numbers_and_a_warning_not_linalg_error() -> None:
    # found by Hypothesis: cond ≈ 6e9 passes the rank test, but inv(XᵀX) (cond² ≈ 3e19) raised
    # LinAlgError; the information matrix is now inverted through the SVD of X
    angles = np.array([0.0, 0.0, 44.0, 1.192092896e-07])
    r = fit(angles, codes(angles, 0.1, 0.01, 0.5), k0_mps2_per_code=K0)
    assert all(math.isfinite(v) for v in r.values.values())
    assert any("near-singular" in w for w in r.design.warnings)


def test_a_vanishing_amplitude_is_an_input_error() -> None:
    # found by Hypothesis: amplitude ~1e-157 codes made the Jacobian divide by r³ = 0
    with pytest.raises(InputError, match="no sin/cos"):
        fit([0.0, 0.0, 1.0, 2.0], [0.0, 4.1e-160, 0.0, 0.0], k0_mps2_per_code=K0)


# ---------------------------------------------------------------------------------------------
# Reversal mountings (calibration notes §4)

E_TRUE = (0.4, -0.7, 0.25)  # table zero e0, face e1 (Δα1), sensor e2 (Δα2), degrees
REV_BIAS, REV_EPS = 0.15, -0.012


def reversal_data(letters: str, angles: np.ndarray = PAPER,
                  sigma: float = 0.0, seed: int = 0) -> tuple[np.ndarray, np.ndarray, list[str]]:
    rng = np.random.default_rng(seed)
    a_all, c_all, labels = [], [], []
    for name in letters:
        m = STANDARD_MOUNTINGS[name]
        phase = sum(s * e for s, e in zip(m.phase_signs, E_TRUE, strict=True))
        c = codes(angles, REV_BIAS, REV_EPS, phase, gravity_sign=m.gravity_sign)
        a_all.append(angles)
        c_all.append(c + sigma * rng.normal(size=angles.size))
        labels += [name] * angles.size
    return np.concatenate(a_all), np.concatenate(c_all), labels


def _components(r: FitResult) -> dict[str, float]:
    return {comp.label: comp.value_deg for comp in r.components}


E0, E1, E2 = E_TRUE


@pytest.mark.parametrize(
    ("letters", "expected"),
    [
        ("AB", {"table_zero": E0, "face+sensor": E1 + E2}),
        ("AC", {"table_zero+face": E0 + E1, "sensor": E2}),
        ("ABCD", {"table_zero": E0, "face": E1, "sensor": E2}),
        ("ABC", {"table_zero": E0, "face": E1, "sensor": E2}),
        ("AD", {"table_zero+sensor": E0 + E2, "face": E1}),
    ],
)
def test_reversal_identifies_the_documented_combinations(letters: str,
                                                         expected: dict[str, float]) -> None:
    a, c, labels = reversal_data(letters)
    r = fit(a, c, k0_mps2_per_code=K0, mounting=labels)
    comps = _components(r)
    assert set(comps) == set(expected)
    for label, value in expected.items():
        assert comps[label] == pytest.approx(value, rel=1e-9)
    assert r.mountings == tuple(letters)
    # common bias and scale, and Δα = total phase of the first mounting (A)
    assert_recovers(r, REV_BIAS, REV_EPS, E0 + E1 + E2)
    assert r.misalignment_measures == "table_zero+face+sensor"


def test_split_misalignment_refused_for_a_plus_b_and_accepted_for_all_four() -> None:
    a, c, labels = reversal_data("AB")
    with pytest.raises(IdentifiabilityError, match="face\\+sensor"):
        fit(a, c, k0_mps2_per_code=K0, mounting=labels, split_misalignment=True)
    a, c, labels = reversal_data("AC")
    with pytest.raises(IdentifiabilityError, match="table_zero\\+face"):
        fit(a, c, k0_mps2_per_code=K0, mounting=labels, split_misalignment=True)
    a, c, labels = reversal_data("ABCD")
    r = fit(a, c, k0_mps2_per_code=K0, mounting=labels, split_misalignment=True)
    assert _components(r) == pytest.approx({"table_zero": E0, "face": E1, "sensor": E2},
                                           rel=1e-9)


def test_reversal_aliases_and_order() -> None:
    a, c, labels = reversal_data("BA")  # first mounting B: Δα is B's total phase
    alias = {"A": "baseline", "B": "yaw_flip"}
    r = fit(a, c, k0_mps2_per_code=K0, mounting=[alias[m] for m in labels])
    assert r.value("misalignment_deg") == pytest.approx(E0 - E1 - E2, rel=1e-9)
    assert r.misalignment_measures == "table_zero-face-sensor"
    assert _components(r) == pytest.approx({"table_zero": E0, "face+sensor": E1 + E2}, rel=1e-9)


def test_reversal_with_noise_is_consistent_and_decorrelates_bias() -> None:
    sigma = 1.0
    a, c, labels = reversal_data("ABCD", sigma=sigma, seed=4)
    r = fit(a, c, k0_mps2_per_code=K0, mounting=labels, noise_code_std=sigma)
    for comp, true in zip(r.components, E_TRUE, strict=True):
        assert abs(comp.value_deg - true) < 5 * comp.u_deg
        assert comp.u_deg > 0
    # a flip of the gravity sign decorrelates bias from scale (single A on 0…90°: +0.974)
    i, j = r.names.index("bias_mps2"), r.names.index("scale_mps2_per_code")
    assert abs(r.design.correlation[i, j]) < 0.05
    single = fit(PAPER, codes(PAPER, 0, 0, 0), k0_mps2_per_code=K0, noise_code_std=sigma)
    assert r.design.predicted_std["bias_mps2"] < 0.5 * single.design.predicted_std["bias_mps2"]


def test_reversal_rejects_paper_method_and_bad_mounting_subsets() -> None:
    a, c, labels = reversal_data("AB")
    with pytest.raises(InputError, match="paper"):
        fit(a, c, k0_mps2_per_code=K0, mounting=labels, method="paper")
    # a mounting with fewer than three directions is refused by name, whether it has one row,
    # two rows or many repeated rows (the first two once escaped the rank test, which only
    # looked at min(rows, columns) singular values: LinAlgError or a silent start)
    for kept in ((45.0,), (0.0, 90.0), (0.0, 90.0, 0.0, 90.0)):
        rows_b = [int(np.flatnonzero((a == ang) & (np.array(labels) == "B"))[0]) for ang in kept]
        rows = [i for i, m in enumerate(labels) if m == "A"] + rows_b
        with pytest.raises(DesignError, match="mounting B: design is rank-deficient"):
            fit(a[rows], c[rows], k0_mps2_per_code=K0, mounting=[labels[i] for i in rows])


# ---------------------------------------------------------------------------------------------
# Design diagnostics (calibration notes §5.2)

#: design → (sd(bias), sd(ε), sd(Δα)) in σ multipliers (σ in g, ε relative, Δα in rad),
#: condition number, corr(bias, scale) in our parameterisation
NOTES_52 = {
    "paper 0…90 step 1": (PAPER, (1.053, 0.843, 0.843), 20.2, 0.974),
    "D-optimal {0,45,90}×30": (np.repeat([0.0, 45.0, 90.0], 30), (0.623, 0.555, 0.555), 12.0,
                               0.959),
    "0…180 step 2": (HALF, (0.235, 0.335, 0.147), 4.6, 0.895),
    "−90…90 step 2": (np.arange(-90.0, 91.0, 2.0), (0.235, 0.147, 0.335), 4.6, 0.0),
    "full circle step 4": (CIRCLE, (0.105, 0.149, 0.149), 1.4, 0.0),
    "tumble 0/90/180/270 ×22": (np.repeat([0.0, 90.0, 180.0, 270.0], 22), (0.107, 0.151, 0.151),
                                1.4, 0.0),
}


def crb_multipliers(r: FitResult, sigma_g: float) -> tuple[float, float, float]:
    ps = r.design.predicted_std
    return (ps["bias_mps2"] / G / sigma_g,
            ps["scale_mps2_per_code"] / K0 / sigma_g,
            math.radians(ps["misalignment_deg"]) / sigma_g)


@pytest.mark.parametrize("method", ["exact", "paper", "nonlinear"])
@pytest.mark.parametrize("design", list(NOTES_52))
def test_predicted_std_condition_and_correlation_match_the_notes(design: str,
                                                                 method: str) -> None:
    angles, sds, cond, corr_bs = NOTES_52[design]
    sigma_g = 1e-3  # 1 mg per row; σ in codes = σ_g·g/k0
    r = fit(angles, codes(angles, 0, 0, 0), k0_mps2_per_code=K0, method=method,
            noise_code_std=sigma_g * G / K0)
    assert crb_multipliers(r, sigma_g) == pytest.approx(sds, abs=1.5e-3)
    assert r.condition_number == pytest.approx(cond, abs=0.06)
    corr = r.design.correlation
    i, j = r.names.index("bias_mps2"), r.names.index("scale_mps2_per_code")
    assert corr[i, j] == pytest.approx(corr_bs, abs=1.5e-3)
    np.testing.assert_allclose(corr, corr.T, atol=1e-12)
    np.testing.assert_allclose(np.diag(corr), 1.0, atol=1e-12)


def test_paper_design_correlation_signs_in_our_parameterisation() -> None:
    # The notes' linear model has columns [1, −sin α, cos α] for (b, ε, Δα); our k = k0(1+ε)
    # enters the same way (N·k0 ≈ g·sin α + g·cos α·Δα + δa − ε·g·sin α), so corr(bias, k)
    # has the notes' sign (+0.974); corr(bias, Δα) = −0.974 and corr(k, Δα) = −0.917.
    r = fit(PAPER, codes(PAPER, 0, 0, 0), k0_mps2_per_code=K0)
    names = r.names
    corr = r.design.correlation
    b, k, m = (names.index(n) for n in ("bias_mps2", "scale_mps2_per_code", "misalignment_deg"))
    assert corr[b, k] == pytest.approx(0.974, abs=1e-3)
    assert corr[b, m] == pytest.approx(-0.974, abs=1e-3)
    assert corr[k, m] == pytest.approx(-0.9165, abs=1e-3)
    d = r.design.to_dict(names)
    assert d["correlation"]["names"] == list(names)
    assert d["condition_number"] == pytest.approx(20.15, abs=0.01)


def test_full_circle_crb_formula() -> None:
    # §5.2: information per point diag(1, ½, ½): var(δa) = σ²/N, var(ε) = var(Δα) = 2σ²/(N g²)
    sigma_code = 2.0
    r = fit(CIRCLE, codes(CIRCLE, 0, 0, 0), k0_mps2_per_code=K0, noise_code_std=sigma_code)
    n = CIRCLE.size
    sigma = sigma_code * K0  # m/s²
    ps = r.design.predicted_std
    assert ps["bias_mps2"] == pytest.approx(sigma / math.sqrt(n), rel=1e-9)
    assert ps["scale_mps2_per_code"] / K0 == pytest.approx(math.sqrt(2 / n) * sigma / G, rel=1e-9)
    assert math.radians(ps["misalignment_deg"]) == pytest.approx(math.sqrt(2 / n) * sigma / G,
                                                                 rel=1e-9)
    assert r.condition_number == pytest.approx(math.sqrt(2), rel=1e-9)


@pytest.mark.parametrize(
    ("angles", "sd_k2", "cond"),
    [(PAPER, 3.1, 59.5), (np.repeat([0.0, 90.0, 180.0, 270.0], 22), 0.21, 2.6)],
    ids=["paper", "tumble"],
)
def test_k2_design_figures(angles: np.ndarray, sd_k2: float, cond: float) -> None:
    # §5.2: with K2 (in 1/g) the paper sweep gives sd(K2) = 3.1σ, cond 59.5; tumble 0.21, 2.6
    r = fit(angles, codes(angles, 0, 0, 0), k0_mps2_per_code=K0, k2=True,
            noise_code_std=G / K0)  # σ = 1 g, so the multiplier is read directly
    assert r.design.predicted_std["k2_per_mps2"] * G == pytest.approx(sd_k2, rel=0.02)
    assert r.condition_number == pytest.approx(cond, abs=0.06)


@pytest.mark.parametrize(("angles", "sd_max", "cond"),
                         [("mono", 6.5, 228.0), ("updown", 0.76, 21.6)])
def test_drift_column_inflation(angles: str, sd_max: float, cond: float) -> None:
    # §5.3: a drift column on a monotonic sweep inflates sds to ≈6σ (cond 228); up-down ≈0.6–0.75
    a = PAPER if angles == "mono" else np.concatenate([PAPER, PAPER[::-1]])
    r = fit(a, codes(a, 0, 0, 0), k0_mps2_per_code=K0, t_s=np.arange(a.size, dtype=float),
            drift=True, noise_code_std=G / K0)
    mult = crb_multipliers(r, 1.0)
    assert max(mult) == pytest.approx(sd_max, rel=0.02)
    assert r.condition_number == pytest.approx(cond, rel=0.01)


@pytest.mark.parametrize(
    ("angles", "arc", "warns"),
    [
        (PAPER, 90.0, True),
        (np.arange(0.0, 180.0, 2.0), 178.0, True),
        (HALF, 180.0, False),
        (np.arange(-90.0, 91.0, 2.0), 180.0, False),
        (np.repeat([0.0, 90.0, 180.0, 270.0], 5), 270.0, False),
        (CIRCLE, 356.0, False),
        (np.array([350.0, 355.0, 0.0, 5.0, 10.0, 15.0]), 25.0, True),  # wraps through 0°
    ],
)
def test_arc_warning_below_half_circle(angles: np.ndarray, arc: float, warns: bool) -> None:
    r = fit(angles, codes(angles, 0, 0, 0), k0_mps2_per_code=K0)
    assert r.design.arc_deg == pytest.approx(arc)
    arc_warnings = [w for w in r.design.warnings if "arc" in w]
    assert bool(arc_warnings) is warns
    if warns:
        assert f"{ARC_WARNING_DEG:.0f}°" in arc_warnings[0]


def test_near_singular_design_is_warned() -> None:
    a = np.linspace(0.0, 3.0, 31)  # 3° arc
    r = fit(a, codes(a, 0, 0, 0), k0_mps2_per_code=K0)
    assert r.condition_number > 1e3
    assert any("near-singular" in w for w in r.design.warnings)


def test_predicted_std_scales_with_noise_and_defaults_to_residual_std() -> None:
    c = codes(PAPER, 0, 0, 0)
    r1 = fit(PAPER, c, k0_mps2_per_code=K0, noise_code_std=1.0)
    r3 = fit(PAPER, c, k0_mps2_per_code=K0, noise_code_std=3.0)
    for name in r1.names:
        assert r3.design.predicted_std[name] == pytest.approx(3 * r1.design.predicted_std[name])
    assert r3.design.noise_code_std == 3.0
    noisy = c + np.random.default_rng(1).normal(0, 2.0, c.size)
    r = fit(PAPER, noisy, k0_mps2_per_code=K0)
    s = math.sqrt(np.sum(r.residuals_code**2) / r.dof)
    assert r.design.noise_code_std == pytest.approx(s, rel=1e-12)
    # with residual-scaled covariance, _u equals the prediction at the residual std
    for name in r.names:
        assert r.uncertainty(name) == pytest.approx(r.design.predicted_std[name], rel=1e-9)


def test_exact_design_matrix_columns() -> None:
    sweep = make_sweep([0.0, 90.0, 180.0], [1.0, 2.0, 3.0], phase_deg=30.0,
                       t_s=[0.0, 1.0, 2.0], mounting="B")
    x = exact_design(sweep, k2=True, drift=True)
    th = np.radians([30.0, 120.0, 210.0])
    np.testing.assert_allclose(x, np.column_stack([-np.sin(th), -np.cos(th), np.ones(3),
                                                   np.sin(th) ** 2, [0.0, 1.0, 2.0]]),
                               atol=1e-15)


# ---------------------------------------------------------------------------------------------
# Monte-Carlo efficiency: the exact estimator attains the Cramér–Rao bound

N_MC = 1000


def _monte_carlo(angles: np.ndarray, sigma: float, truth: tuple[float, float, float],
                 seed: int) -> dict[str, dict[str, float]]:
    bias, eps, mis = truth
    true = {"bias_mps2": bias, "scale_mps2_per_code": K0 * (1 + eps), "misalignment_deg": mis}
    clean = codes(angles, bias, eps, mis)
    predicted = fit(angles, clean, k0_mps2_per_code=K0, noise_code_std=sigma).design.predicted_std
    rng = np.random.default_rng(seed)
    noise = rng.normal(0.0, sigma, (N_MC, angles.size))
    err = {n: np.empty(N_MC) for n in true}
    unc = {n: np.empty(N_MC) for n in true}
    for i in range(N_MC):
        r = fit(angles, clean + noise[i], k0_mps2_per_code=K0)
        for n in true:
            err[n][i] = r.value(n) - true[n]
            unc[n][i] = r.uncertainty(n)
    out = {}
    for n in true:
        sd = float(np.std(err[n], ddof=1))
        out[n] = {
            "ratio": sd / predicted[n],
            "mean_over_se": float(np.mean(err[n])) / (sd / math.sqrt(N_MC)),
            "u_ratio": float(np.mean(unc[n])) / predicted[n],
            "coverage": float(np.mean(np.abs(err[n]) <= unc[n])),
        }
    return out


@pytest.mark.parametrize(("angles", "seed"), [(PAPER, 20240601), (CIRCLE, 7)],
                         ids=["paper", "circle"])
def test_monte_carlo_efficiency_and_honest_uncertainty(angles: np.ndarray, seed: int) -> None:
    stats = _monte_carlo(angles, sigma=1.5, truth=(0.02 * G, 0.02, 1.0), seed=seed)
    for name, s in stats.items():
        assert s["ratio"] == pytest.approx(1.0, abs=0.10), (name, s)
        assert abs(s["mean_over_se"]) < 3.0, (name, s)
        assert s["u_ratio"] == pytest.approx(1.0, abs=0.05), (name, s)
        assert 0.62 <= s["coverage"] <= 0.74, (name, s)


# ---------------------------------------------------------------------------------------------
# Robust loss


@pytest.mark.parametrize("loss", ["soft_l1", "huber"])
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_robust_loss_resists_gross_outliers(loss: str, seed: int) -> None:
    sigma = 0.5
    truth = (0.1, 0.01, 0.5)
    clean = codes(CIRCLE, *truth)
    pred = fit(CIRCLE, clean, k0_mps2_per_code=K0, noise_code_std=sigma).design.predicted_std
    rng = np.random.default_rng(seed)
    c = clean + rng.normal(0.0, sigma, CIRCLE.size)
    idx = rng.choice(CIRCLE.size, 4, replace=False)
    c[idx] += 300.0 * rng.choice([-1.0, 1.0], 4)  # four gross outliers (~0.24 g each)
    true = {"bias_mps2": truth[0], "scale_mps2_per_code": K0 * (1 + truth[1]),
            "misalignment_deg": truth[2]}

    def z(r: FitResult) -> np.ndarray:
        return np.array([abs(r.value(n) - v) / pred[n] for n, v in true.items()])

    linear = fit(CIRCLE, c, k0_mps2_per_code=K0)
    robust = fit(CIRCLE, c, k0_mps2_per_code=K0, method="nonlinear", loss=loss,
                 f_scale_code=3 * sigma)
    assert robust.success
    assert np.max(z(robust)) < 4.0
    assert np.max(z(linear)) > 20.0
    assert np.max(z(linear)) > 10 * np.max(z(robust))
    # the robust fit's uncertainty is that of its inliers, not inflated by the outliers
    for name, p in pred.items():
        assert robust.uncertainty(name) == pytest.approx(p, rel=0.35), name


@pytest.mark.parametrize("method", ["exact", "paper", "nonlinear"])
def test_constant_channel_or_wrong_k0_is_refused(method: str) -> None:
    if method != "paper":  # the linearised system cannot tell; the exact ones must
        with pytest.raises(InputError, match="no gravity signal") as info:
            fit(PAPER, np.full(PAPER.size, 100.0), k0_mps2_per_code=K0, method=method)
        # the ratio of a dead channel is rounding noise: it must not be printed
        assert "× k0" not in str(info.value)
    good = codes(PAPER, 0.1, 0.01, 0.5)
    with pytest.raises(InputError, match="wrong k0"):
        fit(PAPER, good, k0_mps2_per_code=K0 * 10, method=method)
