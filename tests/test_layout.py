"""Tests of harness.core.layout: closed forms, invariances, the paper's numbers, the optimizer."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.optimize import minimize
from scipy.spatial.transform import Rotation

from harness.core import layout as L
from harness.core.errors import InputError

PAPER4 = list(L.PAPER_FOUR_ERRORS_MPS2)
DOCS = Path(__file__).resolve().parents[1] / "docs" / "layout.md"

angle = st.floats(-180.0, 180.0, allow_nan=False)
theta = st.floats(0.0, 180.0, allow_nan=False)
magnitude = st.floats(0.01, 1.0, allow_nan=False)
signed_error = st.tuples(magnitude, st.booleans()).map(lambda p: p[0] if p[1] else -p[0])

FAST = settings(max_examples=25, deadline=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])


def layout_of(pairs: list[tuple[float, float]]) -> L.Layout:
    return L.Layout.from_angles(pairs)


def well_conditioned(pairs: list[tuple[float, float]], limit: float = 50.0) -> bool:
    return L.condition_number(layout_of(pairs)) < limit


def all_values(ev: L.LayoutEvaluation) -> list[float]:
    vals = [ev.ols_errors_by_criterion[c] for c in L.CRITERIA] + [ev.condition_number]
    if ev.wls_errors_by_criterion is not None:
        vals += [ev.wls_errors_by_criterion[c] for c in L.CRITERIA]
    return vals


# --- directions -------------------------------------------------------------------------------


def test_axis_vector_conventions() -> None:
    np.testing.assert_allclose(L.axis_vector(0, 90), [1, 0, 0], atol=1e-15)
    np.testing.assert_allclose(L.axis_vector(37, 0), [0, 1, 0], atol=1e-15)
    np.testing.assert_allclose(L.axis_vector(90, 90), [0, 0, 1], atol=1e-15)
    # The paper's axis 3 (1°, 6°) is near Oy; the other three near the Oxz plane.
    paper = L.named_layout("paper").matrix
    assert paper[2, 1] > 0.99
    assert np.all(np.abs(paper[[0, 1, 3], 1]) < 0.07)


@given(angle, theta)
def test_angles_round_trip(alpha: float, th: float) -> None:
    u = L.axis_vector(alpha, th)
    assert math.isclose(float(np.linalg.norm(u)), 1.0, rel_tol=1e-12)
    a2, t2 = L.axis_angles_deg(u)
    assert -180.0 < a2 <= 180.0 and 0.0 <= t2 <= 180.0
    np.testing.assert_allclose(L.axis_vector(a2, t2), u, atol=1e-8)


def test_vectors_are_normalised_and_validated() -> None:
    lay = L.Layout.from_vectors([(2, 0, 0), (0, 3, 0), (0, 0, 0.5), (1, 1, 1)])
    np.testing.assert_allclose(np.linalg.norm(lay.matrix, axis=1), 1.0)
    with pytest.raises(InputError):
        L.Layout.from_vectors([(0, 0, 0), (0, 1, 0), (0, 0, 1)])
    with pytest.raises(InputError):
        L.Layout.from_vectors([(1, 0), (0, 1, 0), (0, 0, 1)])


def test_named_layouts() -> None:
    for name in L.NAMED_LAYOUTS:
        lay = L.named_layout(name)
        assert lay.m >= 3
        assert L.condition_number(lay) < 2.0
    assert L.named_layout("oxoyozox") == L.named_layout("OxOyOzOx")
    for tight in ("tetrahedron", "cone4", "cone5", "cone6", "dodecahedron"):
        assert L.condition_number(L.named_layout(tight)) == pytest.approx(1.0, abs=1e-12)
    assert L.condition_number(L.named_layout("OxOyOzOx")) == pytest.approx(math.sqrt(2))
    with pytest.raises(InputError, match="unknown named layout"):
        L.named_layout("octahedron")


# --- closed forms -----------------------------------------------------------------------------


@given(st.lists(signed_error, min_size=4, max_size=4))
def test_orthogonal_redundant_ox_closed_form(d: list[float]) -> None:
    ev = L.evaluate(L.named_layout("OxOyOzOx"), d)
    expected = np.array([(d[0] + d[3]) / 2, d[1], d[2]])
    np.testing.assert_allclose(ev.estimate_error_mps2, expected, atol=1e-14)
    assert ev.errors_by_criterion["signed"] == pytest.approx(float(np.linalg.norm(expected)))
    rms = math.sqrt((d[0] ** 2 + d[3] ** 2) / 4 + d[1] ** 2 + d[2] ** 2)
    assert ev.errors_by_criterion["rms"] == pytest.approx(rms)
    worst = math.hypot((abs(d[0]) + abs(d[3])) / 2, d[1], d[2])
    assert ev.errors_by_criterion["worst"] == pytest.approx(worst)
    assert ev.condition_number == pytest.approx(math.sqrt(2))


def test_estimation_matrices_are_left_inverses() -> None:
    a = L.named_layout("paper").matrix
    sig = [0.4, 0.1, 0.03, 0.2]
    for est in L.ESTIMATORS:
        m = L.estimation_matrix(a, est, sig)
        np.testing.assert_allclose(m @ a, np.eye(3), atol=1e-12)
    w = np.diag(1 / np.square(sig))
    np.testing.assert_allclose(L.estimation_matrix(a, "wls", sig),
                               np.linalg.inv(a.T @ w @ a) @ a.T @ w, atol=1e-12)


def test_loss_percent_is_the_papers() -> None:
    assert L.loss_percent(2.42, 1.0) == pytest.approx(142.0)
    assert L.loss_percent(1.0, 2.0) == pytest.approx(-50.0)
    assert L.loss_percent(1.0, 0.0, scale_mps2=1.0) is None
    assert L.loss_percent(0.0, 0.0, scale_mps2=1.0) == 0.0


# --- invariances ------------------------------------------------------------------------------


@FAST
@given(st.lists(st.tuples(angle, theta), min_size=4, max_size=5),
       st.lists(signed_error, min_size=5, max_size=5), st.integers(0, 4))
def test_flipping_an_axis_with_its_error_changes_nothing(
        pairs: list[tuple[float, float]], d: list[float], i: int) -> None:
    i %= len(pairs)
    d = d[: len(pairs)]
    if not well_conditioned(pairs):
        return
    a = layout_of(pairs).matrix
    a_flip = a.copy()
    a_flip[i] *= -1
    d_flip = list(d)
    d_flip[i] *= -1
    ev = L.evaluate(L.Layout.from_vectors(a), d)
    ev_flip = L.evaluate(L.Layout.from_vectors(a_flip), d_flip)
    np.testing.assert_allclose(all_values(ev_flip), all_values(ev), rtol=1e-9)


@FAST
@given(st.lists(st.tuples(angle, theta), min_size=4, max_size=5),
       st.lists(signed_error, min_size=5, max_size=5),
       st.lists(st.floats(-1, 1, allow_nan=False), min_size=4, max_size=4))
def test_a_common_rotation_changes_nothing(
        pairs: list[tuple[float, float]], d: list[float], q: list[float]) -> None:
    d = d[: len(pairs)]
    if not well_conditioned(pairs) or np.linalg.norm(q) < 1e-3:
        return
    rot = Rotation.from_quat(q).as_matrix()
    a = layout_of(pairs).matrix
    ev = L.evaluate(L.Layout.from_vectors(a), d)
    ev_rot = L.evaluate(L.Layout.from_vectors(a @ rot.T), d)
    np.testing.assert_allclose(all_values(ev_rot), all_values(ev), rtol=1e-9)
    # The error vector itself turns with the axes.
    np.testing.assert_allclose(ev_rot.estimate_error_mps2, rot @ ev.estimate_error_mps2,
                               atol=1e-9)


@FAST
@given(st.lists(st.tuples(angle, theta), min_size=4, max_size=5),
       st.lists(signed_error, min_size=5, max_size=5))
def test_criteria_order_and_wls_optimality(pairs: list[tuple[float, float]], d: list[float]
                                           ) -> None:
    d = d[: len(pairs)]
    if not well_conditioned(pairs):
        return
    ev = L.evaluate(layout_of(pairs), d)
    c = ev.ols_errors_by_criterion
    # With σ = |δa| the rms is the RMS over random signs, so it cannot exceed the maximum.
    assert c["signed"] <= c["worst"] * (1 + 1e-12)
    assert c["rms"] <= c["worst"] * (1 + 1e-12)
    assert ev.wls_errors_by_criterion is not None and ev.wls_gain_percent is not None
    # Gauss–Markov: WLS has the smallest covariance, so it never loses under rms.
    assert ev.wls_errors_by_criterion["rms"] <= c["rms"] * (1 + 1e-12)
    gain = ev.wls_gain_percent["rms"]
    assert gain is not None and gain >= -1e-9
    a = layout_of(pairs).matrix
    w = 1 / np.square(d)
    assert ev.wls_errors_by_criterion["rms"] == pytest.approx(
        math.sqrt(np.trace(np.linalg.inv(a.T @ (w[:, None] * a)))))


def test_equal_accuracy_makes_wls_equal_ols() -> None:
    ev = L.evaluate(L.named_layout("paper"), [0.1, -0.1, 0.1, 0.1])
    assert ev.wls_errors_by_criterion is not None
    for c in L.CRITERIA:
        assert ev.wls_errors_by_criterion[c] == pytest.approx(ev.ols_errors_by_criterion[c])


# --- the paper ---------------------------------------------------------------------------------


def test_paper_0_3315_needs_the_mean_as_fourth_error() -> None:
    ox = L.named_layout("OxOyOzOx")
    ev = L.evaluate(ox, PAPER4)
    assert PAPER4[3] == pytest.approx(0.193)
    assert ev.error_mps2 == pytest.approx(0.3315, abs=5e-5)
    # The other readings of a missing fourth error do not give 0.3315.
    for d4 in (0.0, 0.035, 0.142, 0.402):
        for c in L.CRITERIA:
            value = L.evaluate(ox, [*L.PAPER_ERRORS_MPS2, d4]).errors_by_criterion[c]
            assert abs(value - 0.3315) > 0.01
    paper = L.evaluate(L.named_layout("paper"), PAPER4)
    loss = L.compare(ev, paper).loss_percent
    assert loss is not None and loss == pytest.approx(141.3, abs=0.05)  # paper: 142 % (1° angles)


def test_paper_layout_against_orthogonal_under_each_criterion() -> None:
    ox = L.evaluate(L.named_layout("OxOyOzOx"), PAPER4)
    paper = L.evaluate(L.named_layout("paper"), PAPER4)
    assert paper.errors_by_criterion["signed"] < ox.errors_by_criterion["signed"]
    assert paper.errors_by_criterion["rms"] > ox.errors_by_criterion["rms"]
    assert paper.errors_by_criterion["worst"] > ox.errors_by_criterion["worst"]


def test_documented_numbers_match_the_tool() -> None:
    """Every figure quoted in docs/layout.md is recomputed here."""
    text = DOCS.read_text(encoding="utf-8")
    ox = L.evaluate(L.named_layout("OxOyOzOx"), PAPER4)
    paper = L.evaluate(L.named_layout("paper"), PAPER4)
    cmp = L.compare(ox, paper)
    for ev in (ox, paper):
        for c in L.CRITERIA:
            assert f"{ev.ols_errors_by_criterion[c]:.4f}" in text
            assert ev.wls_errors_by_criterion is not None
            assert f"{ev.wls_errors_by_criterion[c]:.4f}" in text
    for c in L.CRITERIA:
        lp = cmp.loss_percent_by_criterion[c]
        assert lp is not None and f"{lp:.1f} %" in text
    cases = [("signed", "free", 1.514, "ols"), ("signed", "free", 10.0, "ols"),
             ("signed", "cube", None, "ols"), ("signed", "cube", math.sqrt(2), "ols"),
             ("rms", "free", None, "ols"), ("rms", "free", None, "wls"),
             ("worst", "free", None, "ols"), ("worst", "free", None, "wls"),
             ("worst", "cube", None, "ols")]
    for crit, family, cap, est in cases:
        res = L.optimize(PAPER4, crit, estimator=est, family=family, max_condition=cap,
                         starts=8 if family == "free" else 0)
        assert f"{res.fun:.4f}" in text, (crit, family, cap, est, res.fun)
        assert res.loss_percent is not None and f"{res.loss_percent:.1f} %" in text, (
            crit, family, cap, est, res.loss_percent)
    assert ox.wls_gain_percent is not None
    for c in L.CRITERIA:
        assert f"{ox.wls_gain_percent[c]:.1f} %" in text
    # The table of readings of the missing fourth error.
    for d4 in (0.0, 0.142, 0.402):
        value = L.evaluate(L.named_layout("OxOyOzOx"), [*L.PAPER_ERRORS_MPS2, d4]).error_mps2
        assert re.search(rf"\b{value:.4f}\b", text)


def test_documented_claims_about_the_papers_optimum() -> None:
    text = DOCS.read_text(encoding="utf-8")
    d = np.array(PAPER4)
    x0 = np.radians(np.array(L.PAPER_OPTIMUM_DEG, dtype=float).ravel())
    ox = L.evaluate(L.named_layout("OxOyOzOx"), PAPER4).error_mps2

    def signed(x: np.ndarray) -> float:
        return float(np.linalg.norm(np.linalg.pinv(L._angles_matrix(x)) @ d))

    # Angles printed to 1°: within ±0.5° the loss of OxOyOzOx reaches 148 % (paper: 142 %).
    half = math.radians(0.5)
    res = minimize(signed, x0, method="L-BFGS-B", bounds=[(v - half, v + half) for v in x0])
    assert f"{(ox / res.fun - 1) * 100:.0f} %" in text and ox / res.fun - 1 > 1.42
    # A local search from the paper's layout, keeping its condition number, ends at 0.0694.
    cap = L.condition_number(L.named_layout("paper"))
    problem = L._Problem(d=d, sig=np.abs(d), root_w=np.ones(4), patterns=None,
                         criterion="signed", max_condition=cap)
    x_end, _ = L._local(problem, x0)
    assert f"{problem.value(L._angles_matrix(x_end)):.4f}" in text
    # Unconstrained, the error falls towards (δa₁ − δa₂ − δa₃ − δa₄)/4 = 0.008.
    limit = (d[0] - d[1] - d[2] - d[3]) / 4
    assert limit == pytest.approx(0.008)
    assert limit * 0.99 < L.optimize(PAPER4, "signed", starts=2).fun < limit * 1.2


# --- the optimizer -----------------------------------------------------------------------------


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(signed_error, min_size=4, max_size=4), st.sampled_from(L.CRITERIA))
def test_optimizer_never_loses_to_orthogonal_or_paper(d: list[float], crit: str) -> None:
    res = L.optimize(d, crit, starts=4)
    for name in ("OxOyOzOx", "paper", "tetrahedron"):
        other = L.evaluate(L.named_layout(name), d, crit).error_mps2
        assert res.fun <= other * (1 + 1e-9)
    base = next(c for c in res.comparisons if c.evaluation.layout.name == "OxOyOzOx")
    assert base.loss_percent is None or base.loss_percent >= -1e-6
    assert res.loss_percent == base.loss_percent


def test_same_seed_same_layout() -> None:
    a = L.optimize(PAPER4, "worst", seed=7, starts=4)
    b = L.optimize(PAPER4, "worst", seed=7, starts=4)
    assert a.layout == b.layout and a.fun == b.fun and a.x == b.x


def test_rms_optimum_for_equal_errors_is_a_tight_frame() -> None:
    # trace((AᵀA)⁻¹) ≥ 9/trace(AᵀA) = 9/m, with equality for a tight frame: rms ≥ 3σ/√m.
    res = L.optimize([0.1] * 4, "rms", seed=1, starts=4)
    assert res.fun == pytest.approx(0.15, rel=1e-6)
    assert res.evaluation.condition_number == pytest.approx(1.0, abs=1e-4)
    assert res.loss_percent == pytest.approx((math.sqrt(2.5 * 0.01) / 0.15 - 1) * 100, rel=1e-5)


def test_wls_rms_optimum_for_the_paper_is_the_orthogonal_layout() -> None:
    # Frame theory: the most accurate axis alone, then the next, the two worst averaged.
    res = L.optimize(PAPER4, "rms", estimator="wls", starts=4)
    inv_var = 1 / np.square(PAPER4)
    bound = math.sqrt(1 / inv_var[2] + 1 / inv_var[1] + 1 / (inv_var[0] + inv_var[3]))
    assert res.fun == pytest.approx(bound, rel=1e-9)
    assert res.loss_percent == pytest.approx(0.0, abs=1e-6)


def test_signed_cancellation_makes_the_loss_unbounded() -> None:
    # Equal biases of known sign can cancel exactly (Σ δaᵢ·uᵢ = 0 for a tetrahedron).
    res = L.optimize([0.1, 0.1, 0.1, 0.1], "signed", starts=2)
    assert res.fun < 1e-9
    assert res.loss_percent is None


def test_unconstrained_signed_optimum_is_flagged_degenerate() -> None:
    res = L.optimize(PAPER4, "signed", starts=2)
    assert res.fun < 0.02
    assert not res.success and res.warnings
    assert res.evaluation.condition_number > L.DEGENERATE_CONDITION


def test_condition_limit_is_respected() -> None:
    for crit in L.CRITERIA:
        res = L.optimize(PAPER4, crit, max_condition=1.2, starts=2)
        assert res.evaluation.condition_number <= 1.2 * (1 + 1e-6)
        # The tetrahedron (cond 1) is feasible, so the optimum is no worse.
        assert res.fun <= L.evaluate(L.named_layout("tetrahedron"), PAPER4, crit).error_mps2 \
            * (1 + 1e-9)
        assert res.success
    with pytest.raises(InputError):
        L.optimize(PAPER4, max_condition=0.9)


def test_cube_family_uses_cube_directions_only() -> None:
    dirs = L._cube_directions()
    for crit in L.CRITERIA:
        res = L.optimize(PAPER4, crit, family="cube")
        assert res.exhaustive
        for v in res.layout.matrix:
            assert np.min(np.linalg.norm(dirs - v, axis=1)) < 1e-9
        # The orthogonal triads with a redundant axis are in the family.
        assert res.loss_percent is not None and res.loss_percent >= -1e-6
    res = L.optimize(PAPER4, "rms", family="cube")
    assert res.layout.vectors == L.named_layout("OxOyOzOx").vectors


def test_three_axes_and_six_axes() -> None:
    res3 = L.optimize([0.3, 0.1, 0.2], "rms", starts=2)
    assert res3.fun <= L.evaluate(L.named_layout("OxOyOz"), [0.3, 0.1, 0.2], "rms").error_mps2
    res6 = L.optimize([0.2, 0.1, 0.3, 0.1, 0.2, 0.1], "rms", family="cube", starts=2)
    assert not res6.exhaustive
    assert res6.layout.m == 6


# --- bad input ----------------------------------------------------------------------------------


def test_bad_inputs_raise_input_error() -> None:
    ox = L.named_layout("OxOyOzOx")
    with pytest.raises(InputError, match="3 errors for 4 axes"):
        L.evaluate(ox, [0.1, 0.2, 0.3])
    with pytest.raises(InputError, match="at least 3"):
        L.evaluate(L.Layout.from_angles([(0, 90), (0, 0)]), [0.1, 0.2])
    coplanar = L.Layout.from_angles([(0, 90), (45, 90), (90, 90), (135, 90)])
    with pytest.raises(InputError, match="rank < 3"):
        L.evaluate(coplanar, [0.1] * 4)
    with pytest.raises(InputError):
        L.evaluate(ox, [0.1, 0.2, 0.3, 0.4], criterion="mean")
    with pytest.raises(InputError):
        L.axis_errors([0.1, float("nan"), 0.2])
    with pytest.raises(InputError, match="wls"):
        L.evaluate(ox, [0.1, 0.0, 0.2, 0.1], estimator="wls")
    ev = L.evaluate(ox, [0.1, 0.0, 0.2, 0.1])
    assert ev.wls_errors_by_criterion is None


# --- passports ----------------------------------------------------------------------------------


def write_passport(path: Path, unit: str, axes: dict[str, tuple[float, float]]) -> Path:
    data = {"schema_version": 1, "unit": unit,
            "axes": {name: {"pooled": {"bias_mps2": b, "bias_mps2_u": u, "n": 364}}
                     for name, (b, u) in axes.items()}}
    path.write_text(json.dumps(data), encoding="utf-8")
    return path


def test_load_passport_errors(tmp_path: Path) -> None:
    p1 = write_passport(tmp_path / "SN1.passport.json", "SN1",
                        {"X": (0.4, 0.01), "Y": (-0.1, 0.02)})
    p2 = write_passport(tmp_path / "SN2.passport.json", "SN2",
                        {"X": (0.03, 0.005), "Y": (0.2, 0.03)})
    errs = L.load_passport_errors([p1, p2])
    assert errs.errors_mps2 == (0.4, -0.1, 0.03, 0.2)
    assert errs.std_mps2 == (0.01, 0.02, 0.005, 0.03)
    assert errs.labels == ("SN1:X", "SN1:Y", "SN2:X", "SN2:Y")
    ev = L.evaluate(L.named_layout("OxOyOzOx"), errs, "rms")
    assert ev.error_mps2 == pytest.approx(math.sqrt((0.01**2 + 0.03**2) / 4 + 0.02**2 + 0.005**2))


def test_load_passport_errors_rejects_bad_files(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="cannot read"):
        L.load_passport_errors([tmp_path / "missing.json"])
    bad = tmp_path / "bad.json"
    bad.write_text("{", encoding="utf-8")
    with pytest.raises(InputError, match="not valid JSON"):
        L.load_passport_errors([bad])
    bad.write_text(json.dumps({"axes": {"X": {"pooled": {"bias_mps2": 0.1}}}}), encoding="utf-8")
    with pytest.raises(InputError, match="bias_mps2_u"):
        L.load_passport_errors([bad])
    bad.write_text(json.dumps({"axes": {"X": {"pooled": {"bias_mps2": "a", "bias_mps2_u": 1}}}}),
                   encoding="utf-8")
    with pytest.raises(InputError, match="not a number"):
        L.load_passport_errors([bad])
    bad.write_text(json.dumps({"unit": "U"}), encoding="utf-8")
    with pytest.raises(InputError, match="axes"):
        L.load_passport_errors([bad])
