"""The vectorized batch fit against the single-sweep exact fit, and its validation."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import harness.core.batch as batch
from harness.core.batch import BatchFitResult, fit_batch
from harness.core.errors import DesignError, InputError
from harness.core.fit import fit
from harness.core.model import STANDARD_GRAVITY_MPS2

K0 = 0.0015  # (m/s²)/code: ADXL203 at 1 V/g into an ADS1100 at 8 SPS, PGA 1, VDD 5 V
G = STANDARD_GRAVITY_MPS2
ANGLES = np.arange(0.0, 91.0)
P = ANGLES.size
REL = 1e-10


def _sweeps(rng: np.random.Generator, lead: tuple[int, ...], angle: np.ndarray,
            noise: float = 1.0, phase: Any = 0.0) -> np.ndarray:
    """Codes of random axes (bias ~0.1 m/s², scale ~1 %, Δα ~0.5°) at ``angle`` (..., P)."""
    bias = rng.normal(0.0, 0.1, (*lead, 1))
    k = K0 * (1.0 + rng.normal(0.0, 1e-2, (*lead, 1)))
    mis = rng.normal(0.0, 0.5, (*lead, 1))
    theta = np.radians(np.asarray(angle) + phase + mis)
    clean = (G * np.sin(theta) + bias) / k
    return np.asarray(clean + rng.normal(0.0, noise, clean.shape))


def _assert_matches(got: dict[str, float], cov: np.ndarray, ref: Any, rel: float = REL) -> None:
    """Every number of ``item`` and the covariance agree with ``fit`` to ``rel``.

    Values that can be near zero (a bias, a misalignment, a scale error, the residual rms) are
    also allowed ``rel`` of their full scale — g for the bias and rms, one radian for Δα, k/k0
    for the scale error — since they are differences of quantities of that size, and a relative
    error of a value near zero means nothing.
    """
    want = ref.parameters()
    assert list(got) == list(want)
    full_scale = {"bias_mps2": G, "residual_rms_mps2": G, "misalignment_deg": np.degrees(1.0),
                  "scale_error_ppm": 1e6 * want["scale_mps2_per_code"] / K0}
    for key, expected in want.items():
        floor = full_scale.get(key, 0.0)
        assert got[key] == pytest.approx(expected, rel=rel, abs=rel * floor), key
    d = np.sqrt(np.diag(ref.covariance))
    np.testing.assert_allclose(cov / np.outer(d, d), ref.covariance / np.outer(d, d),
                               rtol=0, atol=rel)


def _reference(angle: np.ndarray, code: np.ndarray, index: tuple[int, ...],
               **kwargs: Any) -> Any:
    """fit() of one sweep, picking that sweep's row of every per-sweep argument."""
    def pick(v: Any) -> Any:
        arr = np.asarray(v)
        return np.broadcast_to(arr, code.shape)[index] if arr.ndim > 1 else arr
    return fit(pick(angle), code[index], k0_mps2_per_code=K0,
               **{k: pick(v) for k, v in kwargs.items()})


LAYOUTS = ["shared", "per_sweep_angles", "per_sweep_weights", "per_sweep_both", "shared_weights",
           "per_sweep_angles_shared_weights", "phase_scalar", "phase_per_sweep",
           "phase_per_sweep_weighted", "angles_per_run"]


def _layout(name: str, rng: np.random.Generator, lead: tuple[int, ...]
            ) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
    jitter = ANGLES + rng.normal(0.0, 0.05, (*lead, P))
    std = rng.uniform(0.5, 3.0, (*lead, P))
    angle: np.ndarray = ANGLES
    kwargs: dict[str, Any] = {}
    if name in ("per_sweep_angles", "per_sweep_both", "per_sweep_angles_shared_weights"):
        angle = jitter
    if name == "angles_per_run":  # one angle vector per run (first axis), shared by its units
        angle = jitter[:, :1]
    if name in ("per_sweep_weights", "per_sweep_both", "phase_per_sweep_weighted"):
        kwargs["code_std"] = std
    if name in ("shared_weights", "per_sweep_angles_shared_weights"):
        kwargs["code_std"] = std.reshape(-1, P)[0]
    if name == "phase_scalar":
        kwargs["phase_deg"] = 30.0
    if name in ("phase_per_sweep", "phase_per_sweep_weighted"):
        kwargs["phase_deg"] = rng.uniform(-90.0, 90.0, (*lead, 1))
    code = _sweeps(rng, lead, angle, phase=kwargs.get("phase_deg", 0.0))
    return angle, code, kwargs


@pytest.mark.parametrize("layout", LAYOUTS)
def test_every_value_and_uncertainty_matches_the_single_sweep_fit(layout: str) -> None:
    rng = np.random.default_rng(LAYOUTS.index(layout))
    lead = (4, 5)
    angle, code, kwargs = _layout(layout, rng, lead)
    res = fit_batch(angle, code, k0_mps2_per_code=K0, **kwargs)
    assert res.shape == lead
    assert len(res) == 4
    assert res.covariance.shape == (*lead, 3, 3)
    for index in np.ndindex(*lead):
        ref = _reference(angle, code, index, **kwargs)
        _assert_matches(res.item(index), res.covariance[index], ref)


@pytest.mark.parametrize("layout", ["per_sweep_angles", "per_sweep_weights", "per_sweep_both"])
def test_svd_fallback_path_matches_too(layout: str, monkeypatch: pytest.MonkeyPatch) -> None:
    # a zero limit sends every sweep through the SVD re-examination of ill-conditioned designs
    monkeypatch.setattr(batch, "GRAM_CONDITION_LIMIT", 0.0)
    rng = np.random.default_rng(11)
    angle, code, kwargs = _layout(layout, rng, (6,))
    res = fit_batch(angle, code, k0_mps2_per_code=K0, **kwargs)
    for i in range(6):
        _assert_matches(res.item(i), res.covariance[i], _reference(angle, code, (i,), **kwargs))


def test_ill_conditioned_narrow_arc_agrees_to_the_precision_fit_itself_has() -> None:
    # a 0…5° arc gives κ ≈ 1e4, beyond GRAM_CONDITION_LIMIT; fit()'s inverse of XᵀX then
    # carries relative errors ~ε·κ², which bounds any agreement
    rng = np.random.default_rng(5)
    angle = np.linspace(0.0, 5.0, 91) + rng.normal(0.0, 1e-3, (3, 91))
    code = _sweeps(rng, (3,), angle, noise=0.2)
    res = fit_batch(angle, code, k0_mps2_per_code=K0)
    for i in range(3):
        ref = _reference(angle, code, (i,))
        assert ref.condition_number > batch.GRAM_CONDITION_LIMIT
        assert res.condition_number[i] == pytest.approx(ref.condition_number, rel=1e-10)
        _assert_matches(res.item(i), res.covariance[i], ref, rel=1e-15 * ref.condition_number**2)


@given(seed=st.integers(0, 2**32 - 1), n_pos=st.integers(6, 40),
       arc=st.floats(20.0, 360.0), weighted=st.booleans(), per_sweep=st.booleans())
def test_random_designs_match_the_single_sweep_fit(seed: int, n_pos: int, arc: float,
                                                   weighted: bool, per_sweep: bool) -> None:
    rng = np.random.default_rng(seed)
    base = np.sort(rng.uniform(0.0, arc, n_pos))
    angle = base + rng.normal(0.0, 0.5, (3, n_pos)) if per_sweep else base
    code = _sweeps(rng, (3,), angle, noise=rng.uniform(0.3, 5.0))
    kwargs: dict[str, Any] = {"code_std": rng.uniform(0.2, 5.0, (3, n_pos))} if weighted else {}
    res = fit_batch(angle, code, k0_mps2_per_code=K0, **kwargs)
    for i in range(3):
        ref = _reference(angle, code, (i,), **kwargs)
        # errors of both solvers grow like ε·κ²; random designs reach κ ~ 1e2
        rel = max(REL, 1e-14 * ref.condition_number**2)
        _assert_matches(res.item(i), res.covariance[i], ref, rel=rel)


def test_noise_free_sweeps_are_recovered_to_machine_precision() -> None:
    lead = (3, 2)
    bias = np.array([[0.1, -0.2], [0.0, 0.3], [-0.05, 0.02]])
    k = K0 * np.array([[1.001, 0.999], [1.0, 1.01], [0.98, 1.002]])
    mis = np.array([[0.5, -1.0], [0.0, 2.0], [0.1, -0.3]])
    code = (G * np.sin(np.radians(ANGLES + mis[..., None])) + bias[..., None]) / k[..., None]
    res = fit_batch(ANGLES, code, k0_mps2_per_code=K0)
    np.testing.assert_allclose(res.bias_mps2, bias, atol=1e-11)
    np.testing.assert_allclose(res.scale_mps2_per_code, k, rtol=1e-12)
    np.testing.assert_allclose(res.misalignment_deg, mis, atol=1e-10)
    np.testing.assert_allclose(res.scale_error_ppm, (k / K0 - 1) * 1e6, atol=1e-6)
    assert res.residual_rms_mps2.shape == lead
    assert np.all(res.residual_rms_mps2 < 1e-10)


def test_chunking_changes_nothing(monkeypatch: pytest.MonkeyPatch) -> None:
    rng = np.random.default_rng(2)
    for layout in ("shared", "per_sweep_both"):
        angle, code, kwargs = _layout(layout, rng, (50,))
        whole = fit_batch(angle, code, k0_mps2_per_code=K0, **kwargs)
        monkeypatch.setattr(batch, "CHUNK_SWEEPS", 7)
        pieces = fit_batch(angle, code, k0_mps2_per_code=K0, **kwargs)
        monkeypatch.undo()
        for f in dataclasses.fields(BatchFitResult):
            # BLAS may block a product differently for a different row count: rounding only
            np.testing.assert_allclose(getattr(pieces, f.name), getattr(whole, f.name),
                                       rtol=1e-11, atol=1e-13)


def test_result_shapes_item_and_immutability() -> None:
    rng = np.random.default_rng(4)
    code = _sweeps(rng, (2, 3, 4), ANGLES)
    code = np.round(code).astype(np.int64)  # integer codes are accepted as they are
    res = fit_batch(ANGLES, code, k0_mps2_per_code=K0)
    assert res.shape == (2, 3, 4) and res.ndim == 3 and res.size == 24 and len(res) == 2
    assert res.n.shape == (2, 3, 4) and int(res.n[1, 2, 3]) == P
    assert np.all(res.condition_number == res.condition_number[0, 0, 0])
    one = res.item((1, 2, 3))
    assert list(one) == list(BatchFitResult.KEYS)
    assert isinstance(one["n"], int) and one["n"] == P
    assert one["bias_mps2"] == res.bias_mps2[1, 2, 3]
    with pytest.raises(IndexError):
        res.item(1)
    with pytest.raises(ValueError):
        res.bias_mps2[0, 0, 0] = 1.0  # read-only
    with pytest.raises(dataclasses.FrozenInstanceError):
        res.bias_mps2 = res.bias_mps2  # type: ignore[misc]

    single = fit_batch(ANGLES, code[0, 0, 0], k0_mps2_per_code=K0)
    assert single.shape == () and single.size == 1
    assert single.item()["bias_mps2"] == pytest.approx(res.item((0, 0, 0))["bias_mps2"],
                                                       rel=1e-12)
    with pytest.raises(TypeError):
        len(single)
    empty = fit_batch(ANGLES, np.empty((0, P)), k0_mps2_per_code=K0)
    assert empty.shape == (0,) and len(empty) == 0 and empty.covariance.shape == (0, 3, 3)
    per_sweep = fit_batch(ANGLES + np.zeros((5, P)), code[0, 0, :1].repeat(5, 0),
                          k0_mps2_per_code=K0)
    assert per_sweep.shape == (5,) and per_sweep.condition_number.shape == (5,)


# ---------------------------------------------------------------------------------------------
# Validation


@pytest.mark.parametrize(("arg", "index", "value"), [
    ("code", (2, 5), np.nan),
    ("code", (0, 90), np.inf),
    ("angle_deg", (3, 0), np.nan),
    ("code_std", (1, 7), -np.inf),
    ("phase_deg", (4, 0), np.nan),
])
def test_non_finite_input_names_the_argument_and_first_bad_index(arg: str, index: tuple[int, ...],
                                                                 value: float) -> None:
    rng = np.random.default_rng(0)
    args: dict[str, Any] = {
        "angle_deg": ANGLES + np.zeros((5, P)),
        "code": _sweeps(rng, (5,), ANGLES),
        "code_std": np.ones((5, P)),
        "phase_deg": np.zeros((5, 1)),
    }
    args[arg][index] = value
    args[arg][4, -1] = value  # a later bad element must not be the one reported
    with pytest.raises(InputError, match=rf"{arg}\[{index[0]}, {index[1]}\]"):
        fit_batch(args["angle_deg"], args["code"], k0_mps2_per_code=K0,
                  code_std=args["code_std"], phase_deg=args["phase_deg"])


def test_bad_shapes_and_scalars_are_input_errors() -> None:
    code = _sweeps(np.random.default_rng(0), (4,), ANGLES)
    cases: list[dict[str, Any]] = [
        {"angle_deg": ANGLES[:-1], "code": code},
        {"angle_deg": ANGLES + np.zeros((3, P)), "code": code},
        {"angle_deg": ANGLES, "code": code, "code_std": np.ones(P - 1)},
        {"angle_deg": ANGLES, "code": code, "phase_deg": np.zeros((4, 2))},
        {"angle_deg": ANGLES, "code": 5.0},
        {"angle_deg": 10.0, "code": code},
        {"angle_deg": ANGLES, "code": code, "code_std": np.zeros(P)},
        {"angle_deg": ANGLES, "code": [["a"] * P]},
    ]
    for case in cases:
        with pytest.raises(InputError):
            fit_batch(k0_mps2_per_code=K0, **case)
    with pytest.raises(InputError, match=r"code_std\[2, 3\]"):
        std = np.ones((4, P))
        std[2, 3] = 0.0
        fit_batch(ANGLES, code, k0_mps2_per_code=K0, code_std=std)
    for k0 in (0.0, -1.0, float("nan")):
        with pytest.raises(InputError):
            fit_batch(ANGLES, code, k0_mps2_per_code=k0)
    with pytest.raises(InputError):
        fit_batch(ANGLES, code, k0_mps2_per_code=K0, g_mps2=1.0)


def test_degenerate_shared_design_is_a_design_error() -> None:
    rng = np.random.default_rng(0)
    two = np.where(ANGLES < 45, 0.0, 90.0)
    with pytest.raises(DesignError, match="2 distinct"):
        fit_batch(two, _sweeps(rng, (3,), two), k0_mps2_per_code=K0)
    with pytest.raises(DesignError, match="2 distinct"):  # per-sweep weights, shared angles
        fit_batch(two, _sweeps(rng, (3,), two), k0_mps2_per_code=K0,
                  code_std=rng.uniform(1, 2, (3, P)))
    with pytest.raises(DesignError, match="too few"):
        fit_batch([0.0, 30.0, 60.0], np.ones((2, 3)), k0_mps2_per_code=K0)


def test_degenerate_per_sweep_design_names_the_first_bad_sweep(
        monkeypatch: pytest.MonkeyPatch) -> None:
    rng = np.random.default_rng(1)
    angle = ANGLES + rng.normal(0.0, 0.01, (3, 4, P))
    angle[1, 2] = np.where(ANGLES < 45, 10.0, 50.0)  # two directions only
    angle[2, 0] = 30.0  # one direction, later: must not be the one named
    code = _sweeps(rng, (3, 4), angle)
    with pytest.raises(DesignError, match=r"sweep \[1, 2\].*2 distinct"):
        fit_batch(angle, code, k0_mps2_per_code=K0)
    monkeypatch.setattr(batch, "CHUNK_SWEEPS", 4)  # the bad sweep in a later chunk
    with pytest.raises(DesignError, match=r"sweep \[1, 2\]"):
        fit_batch(angle, code, k0_mps2_per_code=K0, code_std=np.ones((3, 4, P)))
    near = ANGLES + np.zeros((2, P))
    # three distinct directions, but two only 1e-9° apart: numerically rank 2
    near[1] = np.where(ANGLES < 30, 0.0, np.where(ANGLES < 60, 1e-9, 90.0))
    with pytest.raises(DesignError, match=r"sweep \[1\].*rank-deficient"):
        fit_batch(near, _sweeps(rng, (2,), near), k0_mps2_per_code=K0)
    with pytest.raises(DesignError):
        fit(near[1], _sweeps(rng, (), near[1]), k0_mps2_per_code=K0)  # the same verdict
    flat = ANGLES + np.zeros((2, P))
    flat[1] = np.where(ANGLES < 45, 0.0, 180.0)  # the sin column is identically zero
    with pytest.raises(DesignError, match=r"sweep \[1\].*2 distinct"):
        fit_batch(flat, _sweeps(rng, (2,), flat), k0_mps2_per_code=K0)


def test_results_are_never_silently_non_finite() -> None:
    rng = np.random.default_rng(3)
    code = _sweeps(rng, (3,), ANGLES)
    code[1] = 0.0  # a dead channel: no tilt response at all
    with pytest.raises(InputError, match=r"sweep \[1\].*scale factor is undefined"):
        fit_batch(ANGLES, code, k0_mps2_per_code=K0)
    with pytest.raises(InputError, match=r"sweep \[1\]"):
        fit_batch(ANGLES + np.zeros((3, P)), code, k0_mps2_per_code=K0)
    huge = _sweeps(rng, (2,), ANGLES) * 1e300
    with pytest.raises(InputError, match=r"sweep \[0\].*not finite"):
        fit_batch(ANGLES, huge, k0_mps2_per_code=K0)


def test_benchmark_run_reports_rates_and_agreement() -> None:
    from benchmarks import bench_batch

    r = bench_batch.run(True, sweeps=2000, repeats=1, loop_sweeps=5)
    assert r["points_per_sweep"] == 91 and r["sweeps"] == 2000
    assert set(r["variants"]) == {"shared_angles", "per_sweep_angles", "per_sweep_weights"}
    assert r["sweeps_per_s"] > 0 and r["loop_sweeps_per_s"] > 0 and r["speedup"] > 1
    assert r["max_rel_diff_vs_loop"] < 1e-10


def test_constant_channel_is_refused_not_fitted() -> None:
    angles = np.arange(0.0, 91.0)
    codes = np.full((3, angles.size), 100.0)
    codes[0] = 6000.0 * np.sin(np.radians(angles))
    with pytest.raises(InputError, match=r"sweep \[1\].*no gravity signal"):
        fit_batch(angles, codes, k0_mps2_per_code=9.80665 / 6000.0)
