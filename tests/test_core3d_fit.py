"""Tests of harness.core.fit3d: the exact 3-D least squares of one axis over several mountings."""

from __future__ import annotations

import math

import numpy as np
import pytest

from harness.core import fit3d as F3
from harness.core.assembly import named_assembly
from harness.core.errors import DesignError, IdentifiabilityError, InputError
from harness.core.frames import Mounting3D, plan_up_vectors
from harness.core.layout import axis_vector

G = 9.80665
K0 = 9.80665 * 5.0 / 32768.0  # 8 SPS, PGA 1, VDD 5 V, 1 V/g: (m/s²)/code
SWEEP = np.arange(0.0, 91.0, 3.0)
NOISE = 1.5  # codes per row


def plan_f(mountings: tuple[str, ...], angles: np.ndarray = SWEEP) -> np.ndarray:
    return G * plan_up_vectors((m, angles) for m in mountings)


def truth(direction: np.ndarray, scale_error: float = 0.02, bias: float = 0.2
          ) -> tuple[np.ndarray, float, float]:
    k = K0 * (1.0 + scale_error)
    w, c = F3.linear_parameters(direction, k, bias)
    return w, c, k


# a direction off every cube axis, so each of its components matters
TILTED = axis_vector(66.0, 86.0) + np.array([0.0, 0.01, -0.02])
TILTED /= np.linalg.norm(TILTED)
FULL = ("A", "tilt-x", "tilt-y")


@pytest.mark.parametrize("plan", [FULL, ("A", "tilt-x"), ("A", "B", "C", "D", "tilt-y")])
@pytest.mark.parametrize("direction", [TILTED, np.array([0.0, 0.0, 1.0]),
                                       axis_vector(-130.0, 86.0), axis_vector(1.0, 6.0)])
def test_noise_free_rows_recover_the_truth(plan: tuple[str, ...], direction: np.ndarray
                                           ) -> None:
    f = plan_f(plan)
    w, c, k = truth(direction)
    r = F3.fit_axis_3d(f, F3.predict_codes_3d(w, c, f), k0_mps2_per_code=K0, axis="P")
    assert r.rank == 3
    assert abs(r.k_mps2_per_code / k - 1.0) < 1e-9
    assert abs(r.bias_mps2 - 0.2) < 1e-9
    assert r.angle_to_deg(direction) < 1e-9
    assert r.scale_error_ppm == pytest.approx(2e4, abs=1e-5)
    np.testing.assert_allclose(r.w, w, rtol=0, atol=1e-9 * float(np.linalg.norm(w)))
    assert r.residual_rms_code < 1e-8


def test_a_two_plane_design_identifies_everything_and_one_plane_is_refused() -> None:
    w, c, _ = truth(TILTED)
    for plan in (("A",), ("A", "B", "C", "D"), ("tilt-x",)):
        f = plan_f(plan)
        with pytest.raises(IdentifiabilityError) as exc:
            F3.fit_axis_3d(f, F3.predict_codes_3d(w, c, f), k0_mps2_per_code=K0, axis="X")
        text = str(exc.value)
        assert "\n" not in text and text.startswith("axis X:") and "span 2 dimension(s)" in text
    # the unknown direction is named: the tilt axis of the one plane
    f = plan_f(("A", "C"))
    with pytest.raises(IdentifiabilityError, match=r"sensitivity along \(0, 0, 1\)"):
        F3.fit_axis_3d(f, F3.predict_codes_3d(w, c, f), k0_mps2_per_code=K0)
    f = plan_f(("tilt-x",))
    with pytest.raises(IdentifiabilityError, match=r"along \(1, 0, 0\)"):
        F3.fit_axis_3d(f, F3.predict_codes_3d(w, c, f), k0_mps2_per_code=K0)
    # adding one turned mounting to one tilt plane is enough
    f = plan_f(("A", "B", "tilt-x"))
    r = F3.fit_axis_3d(f, F3.predict_codes_3d(w, c, f), k0_mps2_per_code=K0)
    assert r.rank == 3 and r.angle_to_deg(TILTED) < 1e-9


def test_a_design_that_confounds_bias_and_sensitivity_is_refused() -> None:
    # up vectors only ever +x, +y, +z: all on the plane x + y + z = 1, so w·(1,1,1) ≡ c
    f = np.repeat(plan_f(("A", "tilt-x"), np.array([0.0, 90.0])), 2, axis=0)
    with pytest.raises(DesignError, match="cannot separate the bias"):
        F3.fit_axis_3d(f, np.arange(f.shape[0], dtype=float), k0_mps2_per_code=K0)


@pytest.fixture(scope="module")
def monte_carlo() -> dict[str, np.ndarray]:
    """600 seeded noisy datasets of one axis on the three-mounting plan."""
    f = plan_f(FULL)
    w, c, k = truth(TILTED)
    clean = F3.predict_codes_3d(w, c, f)
    rng = np.random.default_rng(20240614)
    rows: dict[str, list[float]] = {key: [] for key in (
        "k", "b", "angle", "w_x", "w_y", "w_z", "c", "u_k", "u_b", "u_angle", "u_w_x", "u_w_y",
        "u_w_z", "u_c", "crb_k", "crb_b", "crb_angle")}
    for _ in range(600):
        r = F3.fit_axis_3d(f, clean + NOISE * rng.standard_normal(clean.size),
                           k0_mps2_per_code=K0, noise_code_std=NOISE)
        rows["k"].append(r.k_mps2_per_code - k)
        rows["b"].append(r.bias_mps2 - 0.2)
        rows["angle"].append(r.angle_to_deg(TILTED))
        for i, name in enumerate(F3.NAMES):
            rows[name].append(float(np.r_[r.w, r.c][i] - np.r_[w, c][i]))
            rows["u_" + name].append(math.sqrt(r.covariance[i, i]))
        rows["u_k"].append(r.u.k_mps2_per_code)
        rows["u_b"].append(r.u.bias_mps2)
        rows["u_angle"].append(r.u.direction_deg)
        rows["crb_k"].append(r.crb.k_mps2_per_code)
        rows["crb_b"].append(r.crb.bias_mps2)
        rows["crb_angle"].append(r.crb.direction_deg)
    return {key: np.array(v) for key, v in rows.items()}


@pytest.mark.parametrize(("error", "reported"), [
    ("k", "u_k"), ("b", "u_b"), ("w_x", "u_w_x"), ("w_y", "u_w_y"), ("w_z", "u_w_z"),
    ("c", "u_c"), ("k", "crb_k"), ("b", "crb_b")])
def test_reported_uncertainties_match_the_scatter(monte_carlo: dict[str, np.ndarray],
                                                  error: str, reported: str) -> None:
    e, u = monte_carlo[error], monte_carlo[reported]
    # the residual-scaled uncertainty varies per dataset: compare its RMS with the scatter
    ratio = math.sqrt(np.mean(u**2)) / float(np.std(e, ddof=1))
    assert 0.9 <= ratio <= 1.1, ratio
    # unbiased: the mean error is within 3 standard errors of zero
    assert abs(float(np.mean(e))) < 3.0 * float(np.std(e, ddof=1)) / math.sqrt(e.size)


@pytest.mark.parametrize("reported", ["u_angle", "crb_angle"])
def test_direction_uncertainty_is_the_rms_angle_to_the_truth(
        monte_carlo: dict[str, np.ndarray], reported: str) -> None:
    rms_angle = math.sqrt(float(np.mean(monte_carlo["angle"] ** 2)))
    ratio = math.sqrt(float(np.mean(monte_carlo[reported] ** 2))) / rms_angle
    assert 0.9 <= ratio <= 1.1, ratio


def test_crb_is_the_design_bound_and_absolute_covariance_trusts_the_noise() -> None:
    f = plan_f(FULL)
    w, c, _ = truth(TILTED)
    codes = F3.predict_codes_3d(w, c, f) + NOISE * np.random.default_rng(1).standard_normal(
        f.shape[0])
    r = F3.fit_axis_3d(f, codes, k0_mps2_per_code=K0, noise_code_std=NOISE,
                       covariance="absolute")
    assert r.covariance_kind == "absolute" and r.crb_noise_code_std == NOISE
    np.testing.assert_allclose(r.covariance, r.crb_covariance)
    cov, u = F3.design_crb_3d(f, w=w, c=c, noise_code_std=NOISE, k0_mps2_per_code=K0)
    np.testing.assert_allclose(cov, r.crb_covariance, rtol=1e-12)
    # the bound at the truth and at the estimate agree to first order
    assert u.k_mps2_per_code == pytest.approx(r.crb.k_mps2_per_code, rel=1e-3)
    assert u.direction_deg == pytest.approx(r.crb.direction_deg, rel=1e-3)
    # residual scaling: the same matrix times s² (the fit of pure noise has s ≈ NOISE)
    res = F3.fit_axis_3d(f, codes, k0_mps2_per_code=K0)
    s2 = float(np.sum(res.residuals_code**2)) / res.dof
    np.testing.assert_allclose(res.covariance, s2 / NOISE**2 * r.covariance, rtol=1e-10)
    assert res.crb_noise_code_std == pytest.approx(math.sqrt(s2))


def test_weighted_rows() -> None:
    f = plan_f(FULL)
    w, c, _ = truth(TILTED)
    std = np.where(np.arange(f.shape[0]) % 2 == 0, 0.5, 5.0)
    codes = F3.predict_codes_3d(w, c, f) + std * np.random.default_rng(2).standard_normal(
        f.shape[0])
    r = F3.fit_axis_3d(f, codes, k0_mps2_per_code=K0, code_std=std, covariance="absolute")
    assert r.crb_noise_code_std is None
    np.testing.assert_allclose(r.covariance, r.crb_covariance)
    x = np.column_stack([f, np.ones(f.shape[0])]) / std[:, None]
    np.testing.assert_allclose(r.covariance, np.linalg.inv(x.T @ x), rtol=1e-8)
    # the weighted estimate beats the unweighted one's predicted spread
    plain = F3.fit_axis_3d(f, codes, k0_mps2_per_code=K0, noise_code_std=float(np.sqrt(
        np.mean(std**2))), covariance="absolute")
    assert r.u.direction_deg < plain.u.direction_deg


def test_fit_axes_over_an_assembly() -> None:
    asm = named_assembly("paper-optimum")
    f = plan_f(FULL)
    params = [truth(a.vector, 0.01 * i, 0.05 * i) for i, a in enumerate(asm.axes)]
    codes = np.column_stack([F3.predict_codes_3d(w, c, f) for w, c, _ in params])
    results = F3.fit_axes_3d(asm.names, f, codes, k0_mps2_per_code=K0)
    for r, a, (_, _, k) in zip(results, asm.axes, params, strict=True):
        assert r.axis == a.name
        assert r.angle_to_deg(a.vector) < 1e-9 and abs(r.k_mps2_per_code / k - 1) < 1e-9
    d = results[0].to_dict()
    assert d["axis"] == "S1" and d["covariance"]["names"] == ["w_x", "w_y", "w_z", "c"]


def test_plan_of_the_paper_with_the_third_axis_brought_in_by_tilt_x() -> None:
    # the paper's axis 3 (1°, 6°) is nearly along Oy; Oz-heavy axis 1 needs a turned mounting
    f = plan_f(("A", "tilt-x"))
    w, c, _ = truth(axis_vector(66.0, 86.0))
    r = F3.fit_axis_3d(f, F3.predict_codes_3d(w, c, f), k0_mps2_per_code=K0)
    assert r.angle_to_deg(axis_vector(66.0, 86.0)) < 1e-9


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"f_mps2": np.zeros((10, 2))}, "f_mps2: expected shape (n, 3)"),
    ({"code": np.zeros(3)}, "code: expected 10 values"),
    ({"code_std": -np.ones(10)}, "code_std: expected one positive"),
    ({"covariance": "robust"}, "covariance 'robust': expected one of residual, absolute"),
    ({"covariance": "absolute"}, "covariance 'absolute' needs code_std or noise_code_std"),
    ({"k0_mps2_per_code": 0.0}, "k0 0.0: expected a positive"),
    ({"noise_code_std": math.nan}, "noise_code_std nan"),
    ({"f_mps2": np.zeros((4, 3)), "code": np.zeros(4)}, "need at least 5 rows"),
    ({"code": np.full(10, math.inf)}, "must be finite"),
])
def test_bad_inputs_are_one_line_errors(kwargs: dict[str, object], message: str) -> None:
    args: dict[str, object] = {"f_mps2": plan_f(("A", "tilt-x"), np.arange(0.0, 50.0, 10.0)),
                               "code": np.arange(10.0), "k0_mps2_per_code": K0}
    args.update(kwargs)
    with pytest.raises(InputError) as exc:
        F3.fit_axis_3d(**args)  # type: ignore[arg-type]
    assert message in str(exc.value) and "\n" not in str(exc.value)


def test_dead_channel_is_refused() -> None:
    f = plan_f(FULL)
    with pytest.raises(InputError, match="axis axis: the channel shows no gravity signal"):
        F3.fit_axis_3d(f, np.full(f.shape[0], 12.0), k0_mps2_per_code=K0)
    w, c, _ = truth(TILTED, scale_error=4.0)
    with pytest.raises(InputError, match="outside"):
        F3.fit_axis_3d(f, F3.predict_codes_3d(w, c, f), k0_mps2_per_code=K0)


def test_agrees_with_todays_in_plane_fit_for_an_axis_in_the_tilt_plane() -> None:
    # an X axis misaligned by 0.7° in A's plane: today's exact fit of the A rows and the 3-D
    # fit of A + tilt-y rows see the same k, bias and Δα = atan2(s_y, s_x)
    from harness.core.fit import fit

    s = np.array([math.cos(math.radians(0.7)), math.sin(math.radians(0.7)), 0.0])
    w, c, k = truth(s, 0.015, 0.12)
    f = plan_f(("A", "tilt-y"))
    r3 = F3.fit_axis_3d(f, F3.predict_codes_3d(w, c, f), k0_mps2_per_code=K0)
    today = fit(SWEEP, F3.predict_codes_3d(w, c, plan_f(("A",))), k0_mps2_per_code=K0,
                g_mps2=G)
    assert r3.k_mps2_per_code == pytest.approx(today.values["scale_mps2_per_code"], rel=1e-9)
    assert r3.bias_mps2 == pytest.approx(today.values["bias_mps2"], abs=1e-9)
    assert math.degrees(math.atan2(r3.direction[1], r3.direction[0])) == pytest.approx(
        today.values["misalignment_deg"], abs=1e-9)
    assert today.values["scale_mps2_per_code"] == pytest.approx(k, rel=1e-9)


def test_per_axis_values_must_match_the_axes() -> None:
    f = plan_f(FULL)
    with pytest.raises(InputError, match="k0: expected one value or 2"):
        F3.fit_axes_3d(["a", "b"], f, np.zeros((f.shape[0], 2)), k0_mps2_per_code=[K0])
    with pytest.raises(InputError, match=r"codes: expected shape \(n, 2\)"):
        F3.fit_axes_3d(["a", "b"], f, np.zeros(f.shape[0]), k0_mps2_per_code=K0)


# ---------------------------------------------------------------------------------------------
# The second-order term K2: N = (s·f + K2·(s·f)² + b)/k

K2_5 = 0.005 / G  # 0.005/g, in (m/s²)⁻¹: 5 mg at 1 g
# upside-down twins of A and tilt-x (built here, not among the built-ins): with them every
# direction is driven to −g somewhere on a 0…90° table
A_DOWN = Mounting3D("A-down", tilt="+z", up="-y")
TILT_X_DOWN = Mounting3D("tilt-x-down", tilt="+x", up="-z")
PAPER_SWEEP = np.arange(0.0, 91.0, 1.0)


def plan_f3(mountings: tuple[Mounting3D | str, ...], angles: np.ndarray = SWEEP) -> np.ndarray:
    return G * plan_up_vectors((m, angles) for m in mountings)


@pytest.mark.parametrize("k2", [K2_5, -0.003 / G, 0.0])
@pytest.mark.parametrize("direction", [TILTED, np.array([0.0, 1.0, 0.0]),
                                       axis_vector(-130.0, 86.0)])
def test_k2_noise_free_truth_is_recovered(k2: float, direction: np.ndarray) -> None:
    f = plan_f3(("A", "tilt-x", A_DOWN, TILT_X_DOWN))
    w, c, k = truth(direction)
    r = F3.fit_axis_3d(f, F3.predict_codes_3d(w, c, f, k2), k0_mps2_per_code=K0, k2=True,
                       axis="P")
    assert r.k2_per_mps2 is not None and r.k2_per_mps2_u is not None
    assert abs(r.k2_per_mps2 - k2) <= 1e-9 * K2_5
    assert abs(r.k_mps2_per_code / k - 1.0) < 1e-9
    assert abs(r.bias_mps2 - 0.2) < 1e-9
    assert r.angle_to_deg(direction) < 1e-9
    assert r.dof == f.shape[0] - 5 and r.covariance_k2 is not None
    assert r.covariance_k2.shape == (5, 5)
    np.testing.assert_array_equal(r.covariance, r.covariance_k2[:4, :4])
    d = r.to_dict()
    assert d["k2_per_mps2"] == r.k2_per_mps2 and d["covariance_k2"]["names"][-1] == "k2"


def test_k2_model_codes() -> None:
    # N = (s·f + K2·(s·f)² + b)/k, written out
    f = plan_f3(("A", "tilt-x"))
    w, c, k = truth(TILTED)
    a = f @ TILTED
    np.testing.assert_allclose(F3.predict_codes_3d(w, c, f, K2_5),
                               (a + K2_5 * a**2 + 0.2) / k, rtol=1e-13)


def test_without_k2_nothing_is_reported() -> None:
    f = plan_f3(("A", "tilt-x"))
    w, c, _ = truth(TILTED)
    r = F3.fit_axis_3d(f, F3.predict_codes_3d(w, c, f), k0_mps2_per_code=K0)
    assert r.k2_per_mps2 is None and r.k2_per_mps2_u is None and r.covariance_k2 is None
    d = r.to_dict()
    assert d["k2_per_mps2"] is None and d["k2_per_mps2_u"] is None


@pytest.fixture(scope="module")
def k2_monte_carlo() -> dict[str, np.ndarray]:
    """300 seeded noisy datasets of the tilted axis (it reaches −0.4 g in B) with K2 = 0.005/g,
    fitted with and without K2."""
    f = plan_f3(("A", "B", "tilt-x"))
    w, c, _ = truth(TILTED)
    clean = F3.predict_codes_3d(w, c, f, K2_5)
    # two tilts of the direction, perpendicular to the true one
    t1 = np.cross(TILTED, [0.0, 1.0, 0.0])
    t1 /= np.linalg.norm(t1)
    t2 = np.cross(TILTED, t1)
    rng = np.random.default_rng(20250101)
    out: dict[str, list[float]] = {}
    for _ in range(300):
        codes = clean + NOISE * rng.standard_normal(clean.size)
        for tag, with_k2 in (("lin", False), ("k2", True)):
            r = F3.fit_axis_3d(f, codes, k0_mps2_per_code=K0, k2=with_k2, axis="T")
            for key, err, u in (
                    ("scale", r.scale_error_ppm - 2e4, r.u.scale_error_ppm),
                    ("bias", r.bias_mps2 - 0.2, r.u.bias_mps2),
                    ("tilt1", math.degrees(float(r.direction @ t1)), r.u.direction_deg),
                    ("tilt2", math.degrees(float(r.direction @ t2)), r.u.direction_deg),
                    ("k2", (r.k2_per_mps2 or 0.0) - K2_5, r.k2_per_mps2_u or 0.0)):
                out.setdefault(f"{tag}_{key}", []).append(err)
                out.setdefault(f"{tag}_{key}_u", []).append(u)
    return {key: np.array(v) for key, v in out.items()}


def test_k2_in_the_data_biases_the_linear_fit_and_not_the_k2_fit(
        k2_monte_carlo: dict[str, np.ndarray]) -> None:
    mc = k2_monte_carlo
    # without K2: the scale error and the direction are off by many of their own u
    for key, at_least in (("scale", 20.0), ("tilt1", 10.0)):
        bias_in_u = abs(float(np.mean(mc[f"lin_{key}"]))) / float(np.mean(mc[f"lin_{key}_u"]))
        assert bias_in_u > at_least, (key, bias_in_u)
    # with K2: unbiased (mean error within 3 standard errors of zero, so well within 3 u) and
    # the reported u matches the scatter
    for key in ("scale", "bias", "tilt1", "tilt2", "k2"):
        e, u = mc[f"k2_{key}"], mc[f"k2_{key}_u"]
        sd = float(np.std(e, ddof=1))
        assert abs(float(np.mean(e))) < 3.0 * sd / math.sqrt(e.size), key
        assert abs(float(np.mean(e))) < 3.0 * float(np.mean(u)), key
        if key not in ("tilt1", "tilt2"):  # u.direction_deg is the two tilts in quadrature
            assert 0.85 <= math.sqrt(float(np.mean(u**2))) / sd <= 1.15, key


def test_k2_is_refused_when_the_axis_never_points_down() -> None:
    # A + tilt-x on 0…90°: every direction with nonnegative components sees s·f ≥ 0
    f = plan_f3(("A", "tilt-x"))
    w, c, _ = truth(TILTED)
    with pytest.raises(IdentifiabilityError) as exc:
        F3.fit_axis_3d(f, F3.predict_codes_3d(w, c, f, K2_5), k0_mps2_per_code=K0, k2=True,
                       axis="Oz")
    text = str(exc.value)
    assert "\n" not in text and text.startswith("axis Oz: K2 is not identified")
    assert "−0.2 g" in text
    # B points x down, but not y: an axis along Oy is still refused, one along Ox is not
    f = plan_f3(("A", "B", "tilt-x"))
    for direction, refused in (((0.0, 1.0, 0.0), True), ((1.0, 0.0, 0.0), False)):
        w, c, _ = truth(np.array(direction))
        codes = F3.predict_codes_3d(w, c, f, K2_5)
        if refused:
            with pytest.raises(IdentifiabilityError, match="axis Oy: K2 is not identified"):
                F3.fit_axis_3d(f, codes, k0_mps2_per_code=K0, k2=True, axis="Oy")
        else:
            r = F3.fit_axis_3d(f, codes, k0_mps2_per_code=K0, k2=True, axis="Ox")
            assert r.k2_per_mps2 == pytest.approx(K2_5, rel=1e-9)
    # the threshold itself: the lowest s·f just above −0.2 g is refused, just below accepted
    w, c, _ = truth(np.array([1.0, 0.0, 0.0]))
    for lowest_deg, refused in ((11.0, True), (12.0, False)):  # sin 11.5° = 0.2
        f = np.vstack([plan_f3(("A", "tilt-x")),
                       plan_f3(("B",), np.array([0.0, 5.0, lowest_deg]))])
        codes = F3.predict_codes_3d(w, c, f, K2_5)
        if refused:
            with pytest.raises(IdentifiabilityError):
                F3.fit_axis_3d(f, codes, k0_mps2_per_code=K0, k2=True)
        else:
            r = F3.fit_axis_3d(f, codes, k0_mps2_per_code=K0, k2=True)
            assert r.k2_per_mps2 == pytest.approx(K2_5, rel=1e-6)


# Robustness finding 1 re-measured for the 3-D fit (docs/robustness.md, "Finding 1 in 3-D"):
# what K2 = 0.001/g does to the linear 3-D fit of each axis on the two mountings the
# mounting planner picks (A + tilt-x, 0…90° in 1° steps), noise-free:
# (bias in mg, scale error in ppm, direction error in deg, residual RMS in mg)
K2_SENSITIVITY_3D = {
    ("orthogonal-4", "Ox"): (0.250, -715.5, 0.0183, 0.063),
    ("orthogonal-4", "Oy"): (0.500, -581.4, 0.0471, 0.034),
    ("orthogonal-4", "Oz"): (0.250, -715.5, 0.0183, 0.063),
    ("paper-optimum", "S1"): (0.136, -664.5, 0.0167, 0.038),
    ("paper-optimum", "S2"): (0.207, -573.3, 0.0225, 0.030),
    ("paper-optimum", "S3"): (0.365, -656.0, 0.0387, 0.038),
    ("paper-optimum", "S4"): (0.374, 269.9, 0.0228, 0.021),
}


@pytest.mark.parametrize(("key", "expected"), list(K2_SENSITIVITY_3D.items()))
def test_robustness_finding_1_in_3d(key: tuple[str, str], expected: tuple[float, ...]
                                    ) -> None:
    axis = named_assembly(key[0]).axis(key[1])
    w, c = F3.linear_parameters(axis.vector, K0, 0.0)
    f = plan_f3(("A", "tilt-x"), PAPER_SWEEP)
    r = F3.fit_axis_3d(f, F3.predict_codes_3d(w, c, f, 0.001 / G), k0_mps2_per_code=K0)
    mg = 1e-3 * G
    got = (r.bias_mps2 / mg, r.scale_error_ppm, r.angle_to_deg(axis.vector),
           r.residual_rms_mps2 / mg)
    assert got == pytest.approx(expected, abs=0.0015, rel=0.002), got
    # the K2 fit on a plan that points every axis down (the upside-down twins) is exact, and
    # on that symmetric plan the linear fit's scale and direction are not moved at all:
    # (s·f)² is even where s·f is odd, so K2 goes into the bias alone
    f4 = plan_f3(("A", "tilt-x", A_DOWN, TILT_X_DOWN), PAPER_SWEEP)
    codes = F3.predict_codes_3d(w, c, f4, 0.001 / G)
    lin = F3.fit_axis_3d(f4, codes, k0_mps2_per_code=K0)
    assert abs(lin.scale_error_ppm) < 1e-6 and lin.angle_to_deg(axis.vector) < 1e-9
    full = F3.fit_axis_3d(f4, codes, k0_mps2_per_code=K0, k2=True)
    assert abs(full.bias_mps2) < 1e-9 and full.k2_per_mps2 == pytest.approx(0.001 / G, rel=1e-9)
