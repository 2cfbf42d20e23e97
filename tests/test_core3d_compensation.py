"""Tests of harness.core.compensation: the acceleration vector from calibrated axes."""

from __future__ import annotations

import math

import numpy as np
import pytest

from harness.core import compensation as C
from harness.core import fit3d as F3
from harness.core.assembly import named_assembly
from harness.core.errors import IdentifiabilityError, InputError
from harness.core.frames import plan_up_vectors, uniform_directions

G = 9.80665
K0 = 9.80665 * 5.0 / 32768.0  # (m/s²)/code at 8 SPS, PGA 1, VDD 5 V, 1 V/g
PLAN = ("A", "tilt-x", "tilt-y")
SWEEP = np.arange(0.0, 91.0, 3.0)
F_CAL = G * plan_up_vectors((m, SWEEP) for m in PLAN)
ORIENTATIONS = G * uniform_directions(100, seed=7)


def tilted(direction: np.ndarray, angle_deg: float, seed: int) -> np.ndarray:
    """``direction`` turned by ``angle_deg`` about a random axis perpendicular to it."""
    rng = np.random.default_rng(seed)
    p = np.cross(direction, rng.standard_normal(3))
    p /= np.linalg.norm(p)
    a = math.radians(angle_deg)
    return math.cos(a) * direction + math.sin(a) * p


def true_unit(scale_error: float, tilt_deg: float, bias_mps2: float
              ) -> tuple[np.ndarray, np.ndarray]:
    """(W, c) of the paper's optimum 4-axis unit with the given errors on every axis."""
    asm = named_assembly("paper-optimum")
    rows = [F3.linear_parameters(tilted(a.vector, tilt_deg, i), K0 * (1 + scale_error),
                                 bias_mps2 * (-1) ** i)
            for i, a in enumerate(asm.axes)]
    return np.array([w for w, _ in rows]), np.array([c for _, c in rows])


def test_noise_free_codes_are_compensated_exactly() -> None:
    w, c = true_unit(0.02, 1.0, 0.1)
    comp = C.compensation(w, c, [1.0, 2.0, 1.5, 3.0])
    codes = ORIENTATIONS @ w.T + c
    np.testing.assert_allclose(comp.apply(codes), ORIENTATIONS, rtol=0, atol=1e-9)
    assert C.vector_error_rms(comp.matrix_mps2_per_code, comp.offset_mps2, w_true=w, c_true=c,
                              f_mps2=ORIENTATIONS) < 1e-9
    np.testing.assert_allclose(comp.apply(codes[0]), ORIENTATIONS[0], atol=1e-9)
    np.testing.assert_allclose(comp.matrix_mps2_per_code @ w, np.eye(3), atol=1e-12)


def test_nominal_compensation_is_much_worse_than_the_measured() -> None:
    w, c = true_unit(0.02, 1.0, 0.0)
    rng = np.random.default_rng(11)
    noise = 1.5
    cal = F_CAL @ w.T + c + noise * rng.standard_normal((F_CAL.shape[0], 4))
    fits = F3.fit_axes_3d(named_assembly("paper-optimum").names, F_CAL, cal,
                          k0_mps2_per_code=K0)
    measured = C.compensation_from_fits(fits)
    nominal = C.nominal_compensation(named_assembly("paper-optimum"), K0)
    assert nominal.kind == "nominal" and measured.kind == "measured"
    e_meas = C.vector_error_rms(measured.matrix_mps2_per_code, measured.offset_mps2, w_true=w,
                                c_true=c, f_mps2=ORIENTATIONS)
    e_nom = C.vector_error_rms(nominal.matrix_mps2_per_code, nominal.offset_mps2, w_true=w,
                               c_true=c, f_mps2=ORIENTATIONS)
    # 2 % of g is 0.2 m/s² and 1° of g 0.17 m/s²; the passport's error is the noise's
    assert e_nom > 0.15
    assert e_nom >= 10.0 * e_meas, (e_nom, e_meas)


def test_noisy_codes_scatter_as_predicted() -> None:
    w, c = true_unit(0.01, 0.5, 0.05)
    sig = np.array([1.0, 2.0, 1.5, 3.0])
    comp = C.compensation(w, c, sig)
    f = ORIENTATIONS[3]
    rng = np.random.default_rng(5)
    codes = f @ w.T + c + sig * rng.standard_normal((8000, 4))
    err = comp.apply(codes) - f
    sample = np.cov(err.T)
    pred = comp.covariance_mps2()
    np.testing.assert_allclose(np.diag(sample), np.diag(pred), rtol=0.10)
    assert np.linalg.norm(sample - pred) < 0.10 * np.linalg.norm(pred)
    # the predicted covariance is (WᵀΣ⁻¹W)⁻¹ and the estimator is the weighted one
    np.testing.assert_allclose(pred, np.linalg.inv(w.T @ (w / sig[:, None] ** 2)), rtol=1e-10)
    ols = np.linalg.pinv(w)
    assert np.trace(pred) < np.trace(ols @ np.diag(sig**2) @ ols.T)


def test_parameter_errors_add_the_predicted_covariance() -> None:
    w, c = true_unit(0.01, 0.5, 0.05)
    names = named_assembly("paper-optimum").names
    rng = np.random.default_rng(9)
    noise = 1.5
    f = ORIENTATIONS[10]
    errs, covs = [], []
    clean = F_CAL @ w.T + c
    for _ in range(300):
        fits = F3.fit_axes_3d(names, F_CAL, clean + noise * rng.standard_normal(clean.shape),
                              k0_mps2_per_code=K0, noise_code_std=noise, covariance="absolute")
        comp = C.compensation_from_fits(fits, noise_code_std=noise)
        errs.append(comp.apply(f @ w.T + c) - f)  # noise-free reading: parameter error only
        covs.append(comp.parameter_covariance_mps2(f))
    sample = np.cov(np.array(errs).T)
    pred = np.mean(covs, axis=0)
    ratio = np.sqrt(np.diag(sample) / np.diag(pred))
    assert np.all((ratio > 0.9) & (ratio < 1.1)), ratio
    np.testing.assert_allclose(comp.covariance_mps2(f), comp.noise_covariance_mps2 + covs[-1])


def test_axes_that_do_not_span_space_are_refused() -> None:
    two = named_assembly("two-axis")
    planar = np.vstack([two.matrix, [[1.0, 1.0, 0.0]]]) / K0
    with pytest.raises(IdentifiabilityError) as exc:
        C.compensation(planar, np.zeros(3), 1.0, axes=["X", "Y", "XY"])
    assert "axes X, Y, XY do not span 3-D" in str(exc.value)
    assert "(0, 0, 1)" in str(exc.value) and "\n" not in str(exc.value)
    with pytest.raises(InputError, match="at least 3 axes"):
        C.nominal_compensation(two, K0)


def test_nominal_compensation_of_an_ideal_unit_is_exact() -> None:
    asm = named_assembly("orthogonal-4")
    comp = C.nominal_compensation(asm, K0, [1.0, 1.0, 1.0, 1.0])
    w, c = asm.matrix / K0, np.zeros(4)
    assert C.vector_error_rms(comp.matrix_mps2_per_code, comp.offset_mps2, w_true=w, c_true=c,
                              f_mps2=ORIENTATIONS) < 1e-12
    # the redundant Ox halves the variance along x
    cov = comp.covariance_mps2()
    assert cov[0, 0] == pytest.approx(cov[1, 1] / 2)


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"w": np.zeros((4, 2))}, "w: expected shape (n, 3)"),
    ({"c": np.zeros(3)}, "c: expected shape (4,)"),
    ({"noise_code_std": [1.0, 0.0, 1.0, 1.0]}, "noise > 0"),
    ({"axes": ["a"]}, "axes: expected 4 names"),
    ({"parameter_covariances": [np.eye(4)]}, "parameter_covariances: expected 4"),
    ({"w": np.full((4, 3), math.nan)}, "w: expected finite numbers"),
])
def test_bad_inputs(kwargs: dict[str, object], message: str) -> None:
    w, c = true_unit(0.0, 0.0, 0.0)
    args: dict[str, object] = {"w": w, "c": c, "noise_code_std": 1.0}
    args.update(kwargs)
    with pytest.raises(InputError) as exc:
        C.compensation(**args)  # type: ignore[arg-type]
    assert message in str(exc.value)
    comp = C.compensation(w, c, 1.0)
    with pytest.raises(InputError, match="no parameter covariances"):
        comp.parameter_covariance_mps2(np.zeros(3))
    with pytest.raises(InputError, match="expected 4 per reading"):
        comp.apply(np.zeros(3))


def test_row_variances_are_the_diagonal_of_the_covariance_at_each_force() -> None:
    rng = np.random.default_rng(4)
    covs = [np.diag(rng.uniform(1e-8, 1e-6, 4)) for _ in range(4)]
    comp = C.compensation(rng.normal(size=(4, 3)), rng.normal(size=4), [1.0, 2.0, 1.5, 0.7],
                          parameter_covariances=covs)
    f = rng.normal(size=(7, 3)) * 9.8
    want = np.array([np.diag(comp.covariance_mps2(row)) for row in f])
    np.testing.assert_allclose(comp.variances_mps2(f), want, rtol=1e-12)
