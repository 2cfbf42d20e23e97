"""Hypothesis properties of the estimator core.

Profiles (tests/conftest.py): ``default``/``ci`` run 60 derandomized examples per property;
``HYPOTHESIS_PROFILE=robustness`` (or ``--hypothesis-profile robustness``) runs 5000.

Noise is drawn from a NumPy generator seeded by Hypothesis, so each example is a genuine random
sweep and a failure replays exactly. The statistical properties compare with the standard
deviations *predicted* from the design at the true noise (``noise_code_std`` = true σ, or
``code_std`` = the true per-row σ), not with the residual-based ``_u``, which is itself noisy
when there are only a few rows.
"""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from harness.core.errors import DesignError, HarnessError, InputError
from harness.core.fit import fit
from harness.core.model import STANDARD_GRAVITY_MPS2, predict_codes

G = STANDARD_GRAVITY_MPS2
K0 = 0.00769
NAMES = ("bias_mps2", "scale_mps2_per_code", "misalignment_deg")

#: The CRB is a linearisation of k = g/√(A²+B²) and Δα = atan2(B, A); it describes the error
#: distribution when the amplitude is known to a few per cent. Noise is capped so that the
#: predicted relative sd of k stays below 2 % and that of Δα below 1° (only short arcs with
#: the largest noise hit the cap); the linear-coefficient property below has no cap.
MAX_REL_SD_SCALE = 0.02
MAX_SD_MIS_DEG = 1.0
Z_MAX = 6.0


@st.composite
def angle_sets(draw: st.DrawFn, min_rows: int = 6) -> np.ndarray:
    """≥ min_rows table angles with ≥ 3 distinct directions spanning ≥ 30°, repeats allowed."""
    n = draw(st.integers(min_rows, 40))
    start = draw(st.floats(-360.0, 360.0, allow_nan=False))
    arc = draw(st.floats(30.0, 359.0, allow_nan=False))
    inner = draw(st.lists(st.integers(0, 1000), min_size=n - 3, max_size=n - 3))
    u = np.array([0, 500, 1000, *inner], dtype=float) / 1000.0  # ends + middle: 3 directions
    perm = draw(st.permutations(range(n)))
    return np.asarray(start + arc * u[list(perm)], dtype=float)


truths = st.tuples(
    st.floats(-1.0, 1.0, allow_nan=False),  # δa, m/s²
    st.floats(-0.05, 0.05, allow_nan=False),  # ε = dk/k0
    st.floats(-5.0, 5.0, allow_nan=False),  # Δα, degrees
)
phases = st.one_of(st.sampled_from([0.0, 90.0, -90.0, 180.0]),
                   st.floats(-180.0, 180.0, allow_nan=False))
noise_fraction_of_g = st.floats(1e-5, 0.01, allow_nan=False)  # per-row white noise, σ/g
seeds = st.integers(0, 2**32 - 1)


def _row_factors(draw: st.DrawFn, n: int, weighted: bool) -> np.ndarray:
    if not weighted:
        return np.ones(n)
    return np.array(draw(st.lists(st.floats(0.5, 2.0, allow_nan=False), min_size=n,
                                  max_size=n)))


@given(angles=angle_sets(), truth=truths, phase=phases, noise=noise_fraction_of_g, seed=seeds,
       weighted=st.booleans(), data=st.data())
def test_exact_fit_lands_within_six_predicted_sd(angles, truth, phase, noise, seed, weighted,
                                                 data):
    bias, eps, mis = truth
    k = K0 * (1.0 + eps)
    true = {"bias_mps2": bias, "scale_mps2_per_code": k, "misalignment_deg": mis}
    factors = _row_factors(data.draw, angles.size, weighted)
    clean = predict_codes(angles, bias_mps2=bias, scale_mps2_per_code=k, misalignment_deg=mis,
                          phase_deg=phase)
    # predicted sd per unit noise, at the truth
    unit = fit(angles, clean, k0_mps2_per_code=K0, phase_deg=phase, code_std=factors,
               noise_code_std=None if weighted else 1.0).design.predicted_std
    sigma = min(noise * G / k,  # codes: σ_code = noise_mps2 / k
                MAX_REL_SD_SCALE * k / unit["scale_mps2_per_code"],
                MAX_SD_MIS_DEG / unit["misalignment_deg"])
    rng = np.random.default_rng(seed)
    row_sigma = sigma * factors
    noisy = clean + rng.normal(0.0, 1.0, angles.size) * row_sigma
    if weighted:
        r = fit(angles, noisy, k0_mps2_per_code=K0, phase_deg=phase, code_std=row_sigma)
    else:
        r = fit(angles, noisy, k0_mps2_per_code=K0, phase_deg=phase, noise_code_std=sigma)
    assert r.dof > 0
    for name in NAMES:
        pred = r.design.predicted_std[name]
        assert pred > 0 and math.isfinite(pred)
        assert pred == np.float64(pred)
        assert abs(r.value(name) - true[name]) <= Z_MAX * pred, (name, r.value(name), pred)
        u = r.uncertainty(name)
        assert math.isfinite(u) and u > 0


@given(angles=angle_sets(), truth=truths, phase=phases, noise=noise_fraction_of_g, seed=seeds,
       weighted=st.booleans(), data=st.data())
def test_implied_linear_coefficients_are_gaussian_within_six_sd(angles, truth, phase, noise,
                                                                seed, weighted, data):
    # The exact method is linear LS in (A, B, C) = (g·cos Δα/k, g·sin Δα/k, δa/k): whatever the
    # noise, the (A, B, C) implied by the reported values are Gaussian with covariance
    # σ²·(XᵀWX)⁻¹, computed here independently of harness.core.fit.
    bias, eps, mis = truth
    k = K0 * (1.0 + eps)
    factors = _row_factors(data.draw, angles.size, weighted)
    sigma = noise * G / k
    clean = predict_codes(angles, bias_mps2=bias, scale_mps2_per_code=k, misalignment_deg=mis,
                          phase_deg=phase)
    row_sigma = sigma * factors
    noisy = clean + np.random.default_rng(seed).normal(0.0, 1.0, angles.size) * row_sigma
    r = fit(angles, noisy, k0_mps2_per_code=K0, phase_deg=phase,
            code_std=row_sigma if weighted else None)

    def coeffs(b: float, kk: float, m_deg: float) -> np.ndarray:
        m = math.radians(m_deg)
        return np.array([G * math.cos(m) / kk, G * math.sin(m) / kk, b / kk])

    est = coeffs(r.value("bias_mps2"), r.value("scale_mps2_per_code"),
                 r.value("misalignment_deg"))
    th = np.radians(angles + phase)
    x = np.column_stack([np.sin(th), np.cos(th), np.ones_like(th)]) / row_sigma[:, None]
    cov = np.linalg.inv(x.T @ x)
    z = (est - coeffs(bias, k, mis)) / np.sqrt(np.diag(cov))
    assert np.all(np.abs(z) <= Z_MAX), z


@given(angles=angle_sets(), truth=truths, phase=phases,
       method=st.sampled_from(["exact", "nonlinear"]))
def test_noise_free_recovery_on_any_design(angles, truth, phase, method):
    bias, eps, mis = truth
    k = K0 * (1.0 + eps)
    clean = predict_codes(angles, bias_mps2=bias, scale_mps2_per_code=k, misalignment_deg=mis,
                          phase_deg=phase)
    r = fit(angles, clean, k0_mps2_per_code=K0, phase_deg=phase, method=method)
    # relative to the design's conditioning: a 30° arc loses a few digits
    tol = 1e-12 * max(r.condition_number, 1.0) ** 2 + 1e-10
    assert abs(r.value("scale_mps2_per_code") / k - 1.0) <= tol
    assert abs(r.value("bias_mps2") - bias) <= tol * G
    assert abs(math.radians(r.value("misalignment_deg") - mis)) <= tol


# ---------------------------------------------------------------------------------------------
# Bad inputs: a typed HarnessError, never a number

BAD = st.sampled_from([math.nan, math.inf, -math.inf])
COLUMNS = ("angle_deg", "code", "phase_deg", "t_s", "code_std")
METHODS = st.sampled_from(["exact", "paper", "nonlinear"])


@given(angles=angle_sets(min_rows=4), column=st.sampled_from(COLUMNS), bad=BAD,
       method=METHODS, data=st.data())
def test_non_finite_anywhere_is_an_input_error(angles, column, bad, method, data):
    n = angles.size
    cols = {
        "angle_deg": angles.copy(),
        "code": predict_codes(angles, bias_mps2=0.1, scale_mps2_per_code=K0,
                              misalignment_deg=0.2),
        "phase_deg": np.zeros(n),
        "t_s": np.arange(n, dtype=float),
        "code_std": np.ones(n),
    }
    row = data.draw(st.integers(0, n - 1))
    cols[column][row] = bad
    drift = data.draw(st.booleans())
    try:
        fit(cols["angle_deg"], cols["code"], phase_deg=cols["phase_deg"], t_s=cols["t_s"],
            code_std=cols["code_std"], k0_mps2_per_code=K0, method=method, drift=drift)
    except InputError as exc:
        assert column in str(exc)
    else:
        raise AssertionError(f"{column}[{row}] = {bad} was accepted")


@given(angles=angle_sets(min_rows=4), arg=st.sampled_from(["k0_mps2_per_code", "g_mps2",
                                                           "noise_code_std", "f_scale_code"]),
       bad=BAD, method=METHODS)
def test_non_finite_scalars_are_input_errors(angles, arg, bad, method):
    c = predict_codes(angles, bias_mps2=0.1, scale_mps2_per_code=K0, misalignment_deg=0.2)
    kwargs = {"k0_mps2_per_code": K0, "method": method, arg: bad}
    try:
        fit(angles, c, **kwargs)
    except InputError:
        return
    raise AssertionError(f"{arg} = {bad} was accepted")


@st.composite
def degenerate_angle_sets(draw: st.DrawFn) -> np.ndarray:
    """At most two directions (mod 360), any number of rows, or three directions in ≤ 3 rows."""
    kind = draw(st.sampled_from(["one", "two", "sin_zero", "too_few"]))
    if kind == "too_few":
        base = draw(st.lists(st.floats(-720.0, 720.0, allow_nan=False), min_size=1,
                             max_size=3))
        return np.array(base)
    if kind == "sin_zero":
        dirs = [0.0, 180.0]
    else:
        dirs = draw(st.lists(st.floats(0.0, 359.0, allow_nan=False),
                             min_size=1, max_size=1 if kind == "one" else 2))
    n = draw(st.integers(1, 40))
    picks = draw(st.lists(st.sampled_from(dirs), min_size=n, max_size=n))
    turns = draw(st.lists(st.integers(-2, 2), min_size=n, max_size=n))
    return np.array(picks) + 360.0 * np.array(turns)


@given(angles=degenerate_angle_sets(), method=METHODS, seed=seeds,
       k2=st.booleans())
def test_degenerate_designs_are_design_errors(angles, method, seed, k2):
    c = np.random.default_rng(seed).uniform(-20000.0, 20000.0, angles.size)
    try:
        fit(angles, c, k0_mps2_per_code=K0, method=method, k2=k2)
    except DesignError:
        return
    raise AssertionError(f"degenerate design {angles.tolist()} gave a fit")


@given(
    rows=st.lists(
        st.tuples(st.floats(-720.0, 720.0, allow_nan=False),  # angle
                  st.floats(-32768.0, 32767.0, allow_nan=False),  # code
                  st.sampled_from("AABCD"),  # mounting
                  st.floats(0.0, 1e4, allow_nan=False),  # t_s
                  st.floats(1e-3, 1e3, allow_nan=False),  # code_std
                  st.floats(-180.0, 180.0, allow_nan=False)),  # phase
        max_size=30),
    method=METHODS, k2=st.booleans(), drift=st.booleans(), weighted=st.booleans(),
    loss=st.sampled_from(["linear", "linear", "soft_l1", "huber"]),
)
def test_any_finite_input_gives_finite_numbers_or_a_harness_error(rows, method, k2, drift,
                                                                   weighted, loss):
    angles, c, labels, t, std, phase = (list(col) for col in zip(*rows, strict=True)) if rows \
        else ([], [], [], [], [], [])
    if loss != "linear":
        method = "nonlinear"
    try:
        r = fit(angles, c, k0_mps2_per_code=K0, method=method, k2=k2, drift=drift, loss=loss,
                mounting=labels, t_s=t, code_std=std if weighted else None, phase_deg=phase)
    except HarnessError:
        return
    for name, value in r.values.items():
        assert math.isfinite(value), name
