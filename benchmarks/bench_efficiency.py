"""Benchmark: estimator efficiency against the Cramér–Rao bound, absolute uncertainties of the
ADXL203 + ADS1100 chain, and the bias that systematic errors leave in each calibration design.

Usage, from the repository root::

    python benchmarks/bench_efficiency.py [--quick] [--json] [--seed S] [--reps N]

Designs (one run; every row is one 2 s dwell whose mean code is fitted):

- ``paper``: 0…90° in 1° steps (91 rows), the paper's plan;
- ``up-down``: 0→90→0° in 1° steps (181 rows);
- ``full-circle``: 0…356° in 4° steps (90 rows, needs a 360° table);
- ``tumble-4``: 0, 90, 180, 270°, 22 dwells at each (88 rows, the tumble of calibration.md
  §5.2, 3 % fewer samples than the paper's plan; needs a 360° table);
- ``reversal-2``: the paper's sweep in mountings A and B (182 rows, 0…90° table);
- ``reversal-4``: the paper's sweep in mountings A, B, C and D (364 rows, 0…90° table);
- ``d-optimal``: 0°, 45°, 90° on a 0…90° table with the paper's total samples: 91 dwells,
  30/31/30 at the three angles.

Sections (keys of :func:`run`'s dict):

1. ``efficiency`` — Monte Carlo over seeded simulated units (bias σ 0.1 m/s², scale error σ 1 %,
   misalignment σ 0.5°, its table-zero/face/sensor parts σ 0.5°/√3 each) with Gaussian noise of
   known σ on each row's mean code (σ = the 8 SPS position-mean σ of section 2), fitted with the
   exact method (:func:`harness.core.batch.fit_batch` for one mounting, :func:`harness.core.fit.fit`
   for reversal data). ``efficiency[design][parameter]`` is the achieved standard deviation over the
   Cramér–Rao bound: the sample standard deviation over units of (error / that unit's CRB). The CRB
   is the design's ``predicted_std`` for the true σ, evaluated at the true parameters (computed here
   from the information matrix and checked against :class:`harness.core.fit.DesignDiagnostics` to
   within 1e-6, the accuracy of the reversal fit's numerical Jacobian). ``efficiency_detail``
   carries the Monte Carlo standard error of each ratio, the mean error over its standard error, the
   mean reported ``_u`` over the CRB, and the paper's linearised estimator (``method="paper"``).
2. ``absolute`` — per ADS1100 data rate: σ per sample, σ of a 2 s position mean (lag
   correlations of the ADXL203's RC-filtered noise included, quantisation independent), and
   each design's CRB in m/s², ppm and degrees for one run and pooled over 4 runs; also the
   position-mean σ with the rounding error that averaging cannot remove (it matters at 128 SPS,
   where the noise is 0.12 code and does not dither the 12-bit converter).
3. ``systematic`` — noise-free bias of every design under an offset drift (repeating in every
   run, or continuing across runs), a table zero offset, a table scale error and an unmodelled
   K2 nonlinearity, in units and in pooled 4-run CRBs at 8 SPS, and whether the acceptance's
   residual-RMS check and chi-square repeatability check (4 noisy runs) would catch it.

``run(quick)`` returns the figures as a JSON-ready dict; :func:`markdown` renders its tables.
Everything is seeded: the same seed gives the same dict.
"""

from __future__ import annotations

import os
import sys

_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "BLIS_NUM_THREADS",
                "VECLIB_MAXIMUM_THREADS", "NUMEXPR_NUM_THREADS")
# The budget is stated for one core; BLAS reads its thread count once, when numpy loads.
if "numpy" not in sys.modules:
    for _var in _THREAD_VARS:
        os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import time  # noqa: E402
import zlib  # noqa: E402
from collections.abc import Sequence  # noqa: E402
from dataclasses import dataclass  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402
import numpy.typing as npt  # noqa: E402

from drivers.sim.adxl203 import Adxl203Spec, lag_correlation, sample_noise_v  # noqa: E402
from harness.core.batch import fit_batch  # noqa: E402
from harness.core.chainnoise import position_mean_sigma_codes, rounding_floor  # noqa: E402
from harness.core.fit import STANDARD_MOUNTINGS, FitResult, fit  # noqa: E402
from harness.core.model import STANDARD_GRAVITY_MPS2, nominal_scale_mps2_per_code  # noqa: E402
from harness.core.planner import clustered_angles  # noqa: E402
from harness.core.stats import TRACKED, repeatability  # noqa: E402
from harness.station.config import load_product_spec  # noqa: E402
from harness.station.preflight import SIM_SPEC  # noqa: E402

FloatArray = npt.NDArray[np.float64]

G_MPS2 = STANDARD_GRAVITY_MPS2
MG_MPS2 = 1e-3 * STANDARD_GRAVITY_MPS2  # one milli-g, m/s²
DEG_PER_RAD = 180.0 / math.pi

# --- the chain (ADXL203 at 5 V, 1 V/g, 1 µF filter capacitor; ADS1100 PGA 1, VDD 5 V) --------
VDD_V = 5.0
SENSITIVITY_V_PER_G = 1.0
PGA = 1
CAPACITANCE_F = 1.0e-6
DATA_RATES_SPS: tuple[int, ...] = (8, 16, 32, 128)
#: Dwell per position: the samples of one position mean are those that fit in it.
DWELL_S = 2.0
#: Station time per row (dwell + move + settle), for the drift's time axis.
TIME_PER_POSITION_S = 3.0
#: The data rate of the Monte Carlo and the systematic-error section (the paper's).
REFERENCE_DATA_RATE_SPS = 8
RUNS = 4

# --- the simulated population ----------------------------------------------------------------
BIAS_SIGMA_MPS2 = 0.1
SCALE_ERROR_SIGMA = 0.01  # relative, dk/k0
MISALIGNMENT_SIGMA_DEG = 0.5  # of the total table_zero + face + sensor
#: Each Δα part (table zero, face, sensor) gets σ/√3, so their sum has σ 0.5°.
PART_SIGMA_DEG = MISALIGNMENT_SIGMA_DEG / math.sqrt(3.0)

#: Repetitions: the MC standard error of an sd ratio is ≈ 1/√(2·reps): 1.0 % full, 3.5 % quick
#: (1.0 % rather than the 1.5 % the 5 % target needs: 26 ratios are judged at once).
REPS_FULL = 5000
REPS_QUICK = 400
SEED = 1

# --- systematic errors -----------------------------------------------------------------------
PAPER_POSITIONS = 91
#: Offset drift: 1 mg over the paper's run (91 rows × 3 s = 273 s); the same rate for every
#: design, so a longer design drifts further.
DRIFT_MPS2_PER_S = MG_MPS2 / (PAPER_POSITIONS * TIME_PER_POSITION_S)
TABLE_ZERO_DEG = 0.01
TABLE_SCALE = 1.0e-4  # relative: the table turns (1 + 1e-4)·commanded
K2_PER_G = 0.005  # second-order nonlinearity: a += K2·(g·sin x)²/g
K2_PER_MPS2 = K2_PER_G / STANDARD_GRAVITY_MPS2

#: The paper estimator's documented case (calibration.md §5.1): Δα 1°, dk/k0 2 %, δa 20 mg.
PAPER_CASE = {"bias_mps2": 0.02 * STANDARD_GRAVITY_MPS2, "scale_error": 0.02,
              "misalignment_deg": 1.0}

BASE_PARAMETERS: tuple[str, str, str] = ("bias_mps2", "scale_error_ppm", "misalignment_deg")


# ---------------------------------------------------------------------------------------------
# Designs


@dataclass(frozen=True)
class Design:
    """One calibration design: a commanded table angle and a mounting per row, in time order."""

    name: str
    angle_deg: FloatArray
    mounting: tuple[str, ...]
    table: str
    note: str

    @property
    def n(self) -> int:
        return int(self.angle_deg.size)

    @property
    def mountings(self) -> tuple[str, ...]:
        return tuple(dict.fromkeys(self.mounting))

    @property
    def reversal(self) -> bool:
        return len(self.mountings) > 1

    @property
    def gravity_sign(self) -> FloatArray:
        return np.array([STANDARD_MOUNTINGS[m].gravity_sign for m in self.mounting], float)

    @property
    def phase_signs(self) -> FloatArray:
        """(rows, 3) signs of the table-zero, face and sensor parts of Δα in each row."""
        return np.array([STANDARD_MOUNTINGS[m].phase_signs for m in self.mounting], float)

    @property
    def first_signs(self) -> FloatArray:
        """Which sum of parts ``misalignment_deg`` is: the first mounting's total phase."""
        return np.array(STANDARD_MOUNTINGS[self.mounting[0]].phase_signs, float)


def _design(name: str, angle: Sequence[float] | FloatArray, mountings: Sequence[str],
            table: str, note: str) -> Design:
    a = np.asarray(angle, dtype=np.float64)
    return Design(name, np.tile(a, len(mountings)),
                  tuple(m for m in mountings for _ in range(a.size)), table, note)


def designs() -> dict[str, Design]:
    """The designs compared, by name (see the module doc)."""
    paper = np.arange(0.0, 91.0)
    return {
        "paper": _design("paper", paper, "A", "0…90°", "0…90° in 1° steps"),
        "up-down": _design("up-down", np.concatenate([paper, paper[-2::-1]]), "A", "0…90°",
                           "0→90→0° in 1° steps"),
        "full-circle": _design("full-circle", np.arange(0.0, 360.0, 4.0), "A", "360°",
                               "0…356° in 4° steps"),
        "tumble-4": _design("tumble-4", np.repeat([0.0, 90.0, 180.0, 270.0], 22), "A", "360°",
                            "0/90/180/270°, 22 dwells each (88 rows, as calibration.md §5.2; "
                            "3 % fewer samples than the paper's plan)"),
        "reversal-2": _design("reversal-2", paper, "AB", "0…90°",
                              "paper sweep in mountings A and B"),
        "reversal-4": _design("reversal-4", paper, "ABCD", "0…90°",
                              "paper sweep in mountings A, B, C and D"),
        "d-optimal": _design("d-optimal", np.repeat([0.0, 45.0, 90.0], [30, 31, 30]), "A",
                             "0…90°", "0/45/90°, the paper's total samples (91 dwells) spread "
                             "30/31/30 over the three angles"),
        "clustered-36": _design("clustered-36", clustered_angles(0.0, 90.0, 36) or (), "A",
                                "0…90°", "the planner's design for the paper's precision on "
                                "the simulated station: 36 angles, 12 at each end and 12 "
                                "around 45° (it takes 27 samples per position there)"),
    }


# ---------------------------------------------------------------------------------------------
# Simulation and the Cramér–Rao bound


@dataclass(frozen=True)
class Units:
    """True error coefficients of m units (arrays of shape (m,); ``parts_deg`` (m, 3) holds
    the table-zero, face and sensor parts of Δα in degrees; ``scale_error`` is dk/k0)."""

    bias_mps2: FloatArray
    scale_error: FloatArray
    parts_deg: FloatArray

    @property
    def size(self) -> int:
        return int(self.bias_mps2.size)

    def total_deg(self, signs: FloatArray) -> FloatArray:
        """The combination ``signs``·parts (degrees) of each unit."""
        return np.asarray(self.parts_deg @ signs, dtype=np.float64)

    @staticmethod
    def nominal(count: int = 1) -> Units:
        return Units(np.zeros(count), np.zeros(count), np.zeros((count, 3)))

    @staticmethod
    def draw(rng: np.random.Generator, count: int) -> Units:
        return Units(rng.normal(0.0, BIAS_SIGMA_MPS2, count),
                     rng.normal(0.0, SCALE_ERROR_SIGMA, count),
                     rng.normal(0.0, PART_SIGMA_DEG, (count, 3)))


def simulate_codes(design: Design, units: Units, *, k0_mps2_per_code: float,
                   table_zero_deg: float = 0.0, table_scale: float = 0.0,
                   k2_per_mps2: float = 0.0, drift_mps2_per_s: float = 0.0,
                   t0_s: float = 0.0) -> FloatArray:
    """Noise-free mean codes (units, rows) of the simulator's model.

    Sensed a = s·g·sin(α' + φ) + K2·a_g² + δa + D·t with s the mounting's gravity sign, a_g the
    gravity term, φ = the row's signs · parts, α' = α·(1 + table_scale) + table_zero_deg the
    angle the table really turned to, and t = t0_s + row index × TIME_PER_POSITION_S; the code
    is a/(k0·(1 + dk/k0)). Without K2, drift and table errors this is harness.core.model's model.
    """
    phase = units.parts_deg @ design.phase_signs.T  # (m, rows), degrees
    angle = design.angle_deg * (1.0 + table_scale) + table_zero_deg
    a_g = design.gravity_sign * G_MPS2 * np.sin(np.radians(angle + phase))
    t = t0_s + TIME_PER_POSITION_S * np.arange(design.n)
    sensed = a_g + k2_per_mps2 * a_g**2 + units.bias_mps2[:, None] + drift_mps2_per_s * t
    k = k0_mps2_per_code * (1.0 + units.scale_error)
    return np.asarray(sensed / k[:, None], dtype=np.float64)


@dataclass(frozen=True)
class Functional:
    """A reported number as a linear function of (δa, k, e0, e1, e2 in radians)."""

    name: str
    row: FloatArray


def functionals(design: Design, components: Sequence[tuple[str, Sequence[float]]],
                k0_mps2_per_code: float) -> list[Functional]:
    """The base parameters (scale as ppm of k0, Δα of the first mounting in degrees) and the
    Δα components the design identifies (``components``: label and (e0, e1, e2) coefficients)."""
    out = [Functional("bias_mps2", np.array([1.0, 0, 0, 0, 0])),
           Functional("scale_error_ppm", np.array([0, 1e6 / k0_mps2_per_code, 0, 0, 0])),
           Functional("misalignment_deg", np.concatenate([[0.0, 0.0],
                                                          DEG_PER_RAD * design.first_signs]))]
    out += [Functional(f"{label}_deg", np.concatenate([[0.0, 0.0],
                                                       DEG_PER_RAD * np.asarray(c, float)]))
            for label, c in components]
    return out


def crb_std(design: Design, units: Units, *, k0_mps2_per_code: float, noise_code_std: float,
            funcs: Sequence[Functional]) -> dict[str, FloatArray]:
    """Cramér–Rao standard deviations (m,) of each functional, in its unit, at the true values.

    Fisher information of white Gaussian noise σ per row on the mean codes: JᵀJ/σ², J the
    derivative of the codes with respect to (δa, k, e0, e1, e2). One mounting identifies only
    e0 + e1 + e2, so the matrix is singular; for an identifiable combination l the bound is
    lᵀ·F⁻·l with any generalised inverse F⁻ (here that of the column-scaled matrix).
    """
    codes = simulate_codes(design, units, k0_mps2_per_code=k0_mps2_per_code)
    k = (k0_mps2_per_code * (1.0 + units.scale_error))[:, None]
    phase = units.parts_deg @ design.phase_signs.T
    cos_term = design.gravity_sign * G_MPS2 * np.cos(np.radians(design.angle_deg + phase)) / k
    jac = np.empty((units.size, design.n, 5))
    jac[:, :, 0] = 1.0 / k
    jac[:, :, 1] = -codes / k
    jac[:, :, 2:] = cos_term[:, :, None] * design.phase_signs[None, :, :]
    info = np.einsum("mri,mrj->mij", jac, jac)
    d = np.sqrt(np.einsum("mii->mi", info))
    scaled = info / (d[:, :, None] * d[:, None, :])
    g_inv = np.linalg.pinv(scaled, rcond=1e-10, hermitian=True) / (d[:, :, None] * d[:, None, :])
    out: dict[str, FloatArray] = {}
    for f in funcs:
        var = np.einsum("i,mij,j->m", f.row, g_inv, f.row)
        out[f.name] = np.asarray(noise_code_std * np.sqrt(var), dtype=np.float64)
    return out


def _components(design: Design, k0: float) -> list[tuple[str, tuple[float, float, float]]]:
    """The Δα components fit() reports for the design's mountings (none beyond the total
    for one mounting, where the only component is ``misalignment_deg`` itself)."""
    if not design.reversal:
        return []
    codes = simulate_codes(design, Units.nominal(), k0_mps2_per_code=k0)[0]
    r = fit(design.angle_deg, codes, k0_mps2_per_code=k0, mounting=list(design.mounting))
    return [(c.label, c.coefficients) for c in r.components]


def _crb_check(design: Design, units: Units, funcs: Sequence[Functional], k0: float,
               sigma: float) -> float:
    """Largest relative difference between :func:`crb_std` and fit()'s ``predicted_std`` for
    the true σ on noise-free codes of ``units`` (the scaling check of the bound)."""
    ours = crb_std(design, units, k0_mps2_per_code=k0, noise_code_std=sigma, funcs=funcs[:3])
    codes = simulate_codes(design, units, k0_mps2_per_code=k0)
    worst = 0.0
    for i in range(units.size):
        r = fit(design.angle_deg, codes[i], k0_mps2_per_code=k0, mounting=list(design.mounting),
                noise_code_std=sigma)
        pred = r.design.predicted_std
        theirs = {"bias_mps2": pred["bias_mps2"],
                  "scale_error_ppm": pred["scale_mps2_per_code"] / k0 * 1e6,
                  "misalignment_deg": pred["misalignment_deg"]}
        for name, value in theirs.items():
            worst = max(worst, abs(float(ours[name][i]) / value - 1.0))
    return worst


# ---------------------------------------------------------------------------------------------
# Section 2: noise of the chain


def _noise_parts(data_rate_sps: int, samples: int, *, vdd_v: float, sensitivity_v_per_g: float,
                 pga: int, capacitance_f: float) -> dict[str, float]:
    if isinstance(samples, bool) or not isinstance(samples, int | np.integer) or samples < 1:
        raise ValueError(f"samples {samples!r}: expected an integer ≥ 1")
    k0 = nominal_scale_mps2_per_code(vdd_v=vdd_v, sensitivity_v_per_g=sensitivity_v_per_g,
                                     data_rate_sps=data_rate_sps, pga=pga)
    spec = Adxl203Spec(vs_v=vdd_v, filter_capacitance_f=capacitance_f)
    # volts per code = VDD/(|MinCode|·PGA) = k0·S/g_n: the ADC and the sensor share VDD
    v_per_code = k0 * sensitivity_v_per_g / STANDARD_GRAVITY_MPS2
    window_s = 1.0 / data_rate_sps  # continuous mode: each conversion averages its whole period
    filtered = sample_noise_v(spec.noise_density_v_per_rthz, spec.tau_s, window_s) / v_per_code
    quantisation = 1.0 / math.sqrt(12.0)  # one LSB is one code
    n = int(samples)
    lag_sum = sum((1.0 - j / n) * lag_correlation(spec.tau_s, window_s, j) for j in range(1, n))
    var_mean = filtered**2 / n * (1.0 + 2.0 * lag_sum) + quantisation**2 / n
    # the harness's model (what the planner uses) adds the rounding error that does not average
    with_floor = position_mean_sigma_codes(data_rate_sps, n, vdd_v=vdd_v,
                                           sensitivity_v_per_g=sensitivity_v_per_g, pga=pga,
                                           capacitance_f=capacitance_f)
    floor = rounding_floor(filtered)
    return {
        "k0_mps2_per_code": k0,
        "filtered_sample_sigma_codes": filtered,
        "quantisation_sigma_codes": quantisation,
        "sample_sigma_codes": math.hypot(filtered, quantisation),
        "lag1_correlation": lag_correlation(spec.tau_s, window_s, 1),
        "variance_factor": 1.0 + 2.0 * lag_sum,
        "position_mean_sigma_no_floor_codes": math.sqrt(var_mean),
        "rounding_floor_codes": math.sqrt(floor),
        "position_mean_sigma_codes": with_floor,
        "floor_factor": with_floor / math.sqrt(var_mean),
    }


def samples_per_position(data_rate_sps: int) -> int:
    """Conversions that fit in one :data:`DWELL_S` dwell at a data rate."""
    return round(DWELL_S * data_rate_sps)


# ---------------------------------------------------------------------------------------------
# Section 1: efficiency


def _rng(seed: int, tag: str) -> np.random.Generator:
    # one stream per purpose, so that adding a design or a section changes no other number
    return np.random.default_rng(np.random.SeedSequence([seed, zlib.crc32(tag.encode())]))


def _fit_values(design: Design, codes: FloatArray, k0: float, sigma: float,
                comp_names: Sequence[str]) -> tuple[dict[str, FloatArray], dict[str, FloatArray]]:
    """Exact-fit estimates and reported uncertainties of every functional, per row of codes."""
    if not design.reversal:
        res = fit_batch(design.angle_deg, codes, k0_mps2_per_code=k0)
        vals = {name: np.asarray(getattr(res, name), float) for name in BASE_PARAMETERS}
        us = {name: np.asarray(getattr(res, name + "_u"), float) for name in BASE_PARAMETERS}
        return vals, us
    names = [*BASE_PARAMETERS, *comp_names]
    vals = {name: np.empty(codes.shape[0]) for name in names}
    us = {name: np.empty(codes.shape[0]) for name in names}
    mounting = list(design.mounting)
    for i in range(codes.shape[0]):
        r = fit(design.angle_deg, codes[i], k0_mps2_per_code=k0, mounting=mounting,
                noise_code_std=sigma)
        for name in BASE_PARAMETERS:
            vals[name][i] = r.value(name)
            us[name][i] = r.uncertainty(name)
        for c, name in zip(r.components, comp_names, strict=True):
            vals[name][i] = c.value_deg
            us[name][i] = c.u_deg
    return vals, us


def _truth(f: Functional, units: Units, k0: float) -> FloatArray:
    """True value of a functional per unit (scale as ppm of k0, angles in degrees)."""
    if f.name == "bias_mps2":
        return units.bias_mps2
    if f.name == "scale_error_ppm":
        return units.scale_error * 1e6
    return np.asarray(units.parts_deg @ (f.row[2:] / DEG_PER_RAD), dtype=np.float64)


def _stats(err: FloatArray, u: FloatArray, crb: FloatArray) -> dict[str, float]:
    reps = err.size
    z = err / crb  # per-unit CRBs differ by ~1 % (the scale errors); normalise each
    ratio = float(np.std(z, ddof=1))
    sd = float(np.std(err, ddof=1))
    mean = float(np.mean(err))
    return {
        "achieved_over_crb": ratio,
        "mc_standard_error": ratio / math.sqrt(2.0 * (reps - 1)),
        "achieved_sd": sd,
        "crb": float(np.mean(crb)),
        "mean_error": mean,
        "mean_error_over_se": mean / (sd / math.sqrt(reps)) if sd > 0 else 0.0,
        "u_over_crb": float(np.mean(u / crb)),
    }


def _paper_estimator(design: Design, units: Units, codes: FloatArray, crb: dict[str, FloatArray],
                     k0: float, sigma: float) -> dict[str, Any]:
    """The paper's linearised estimator on the paper design: its documented reference case
    (noise-free) and its bias and spread over the Monte Carlo population."""
    case = Units(np.array([PAPER_CASE["bias_mps2"]]), np.array([PAPER_CASE["scale_error"]]),
                 np.array([[PAPER_CASE["misalignment_deg"], 0.0, 0.0]]))
    clean = simulate_codes(design, case, k0_mps2_per_code=k0)[0]
    case_crb = crb_std(design, case, k0_mps2_per_code=k0, noise_code_std=sigma,
                       funcs=functionals(design, [], k0))
    truth = {"bias_mps2": PAPER_CASE["bias_mps2"],
             "scale_error_ppm": PAPER_CASE["scale_error"] * 1e6,
             "misalignment_deg": PAPER_CASE["misalignment_deg"]}
    reference: dict[str, Any] = {"truth": dict(truth)}
    for method in ("paper", "exact"):
        r = fit(design.angle_deg, clean, k0_mps2_per_code=k0, method=method)
        err = {name: r.value(name) - truth[name] for name in BASE_PARAMETERS}
        reference[method] = {
            "error": err,
            "error_over_crb": {n: err[n] / float(case_crb[n][0]) for n in BASE_PARAMETERS},
            "misalignment_error_arcsec": err["misalignment_deg"] * 3600.0,
            "bias_error_mg": err["bias_mps2"] / MG_MPS2,
        }
    errs = {name: np.empty(units.size) for name in BASE_PARAMETERS}
    for i in range(units.size):
        r = fit(design.angle_deg, codes[i], k0_mps2_per_code=k0, method="paper")
        for name in BASE_PARAMETERS:
            errs[name][i] = r.value(name)
    mc: dict[str, dict[str, float]] = {}
    for f in functionals(design, [], k0):
        e = errs[f.name] - _truth(f, units, k0)
        z = e / crb[f.name]
        mc[f.name] = {
            "mean_error": float(np.mean(e)),
            "mean_error_over_crb": float(np.mean(z)),
            "sd_over_crb": float(np.std(z, ddof=1)),
            "rms_over_crb": float(np.sqrt(np.mean(z**2))),
            "max_abs_error": float(np.max(np.abs(e))),
        }
    return {"design": design.name, "reference_case": reference, "monte_carlo": mc,
            "note": "linearisation bias grows with the product of the errors; the population's "
                    "errors are smaller than the reference case's"}


def efficiency(reps: int, seed: int, *, crb_check_units: int = 2
               ) -> tuple[dict[str, dict[str, float]], dict[str, Any]]:
    """Section 1: achieved sd / CRB per design and parameter, and the details."""
    dr = REFERENCE_DATA_RATE_SPS
    n_samples = samples_per_position(dr)
    sigma = position_mean_sigma_codes(dr, n_samples)
    k0 = nominal_scale_mps2_per_code(vdd_v=VDD_V, sensitivity_v_per_g=SENSITIVITY_V_PER_G,
                                     data_rate_sps=dr, pga=PGA)
    units = Units.draw(_rng(seed, "units"), reps)  # the same units in every design
    ratios: dict[str, dict[str, float]] = {}
    per_design: dict[str, Any] = {}
    paper: dict[str, Any] = {}
    worst_check = 0.0
    for name, design in designs().items():
        comps = _components(design, k0)
        funcs = functionals(design, comps, k0)
        crb = crb_std(design, units, k0_mps2_per_code=k0, noise_code_std=sigma, funcs=funcs)
        clean = simulate_codes(design, units, k0_mps2_per_code=k0)
        codes = clean + _rng(seed, f"noise/{name}").normal(0.0, sigma, clean.shape)
        vals, us = _fit_values(design, codes, k0, sigma, [f.name for f in funcs[3:]])
        params = {f.name: _stats(vals[f.name] - _truth(f, units, k0), us[f.name], crb[f.name])
                  for f in funcs}
        check_units = Units(units.bias_mps2[:crb_check_units],
                            units.scale_error[:crb_check_units],
                            units.parts_deg[:crb_check_units])
        check = _crb_check(design, check_units, funcs, k0, sigma)
        worst_check = max(worst_check, check)
        ratios[name] = {p: s["achieved_over_crb"] for p, s in params.items()}
        per_design[name] = {
            "positions": design.n, "mountings": list(design.mountings), "table": design.table,
            "note": design.note, "crb_check_max_rel_diff": check, "parameters": params,
        }
        if name == "paper":
            paper = _paper_estimator(design, units, codes, crb, k0, sigma)
    detail = {
        "method": "exact",
        "reps": reps,
        "ratio_mc_standard_error": 1.0 / math.sqrt(2.0 * (reps - 1)),
        "data_rate_sps": dr,
        "samples_per_position": n_samples,
        "noise_code_std": sigma,
        "k0_mps2_per_code": k0,
        "population": {"bias_sigma_mps2": BIAS_SIGMA_MPS2,
                       "scale_error_sigma_ppm": SCALE_ERROR_SIGMA * 1e6,
                       "misalignment_sigma_deg": MISALIGNMENT_SIGMA_DEG,
                       "misalignment_part_sigma_deg": PART_SIGMA_DEG},
        "crb_definition": "predicted_std of the design for the true noise σ at the true "
                          "parameters (checked against fit().design.predicted_std)",
        "crb_check_max_rel_diff": worst_check,
        "designs": per_design,
        "paper_estimator": paper,
    }
    return ratios, detail


# ---------------------------------------------------------------------------------------------
# Section 2: absolute uncertainties


def absolute() -> dict[str, Any]:
    """Section 2: chain noise per data rate and each design's CRB (one run, pooled over 4)."""
    out: dict[str, Any] = {
        "chain": {"vdd_v": VDD_V, "sensitivity_v_per_g": SENSITIVITY_V_PER_G, "pga": PGA,
                  "capacitance_f": CAPACITANCE_F, "filter_tau_s": Adxl203Spec().tau_s,
                  "noise_density_v_per_rthz": Adxl203Spec().noise_density_v_per_rthz,
                  "dwell_s": DWELL_S, "runs_pooled": RUNS},
        "notes": [
            "position_mean_sigma_codes (harness.core.chainnoise, what the planner uses) and the "
            "design CRBs include the rounding error that does not average: "
            "'rounding_floor_codes', its mean over the noise at a fixed input, rms over the "
            "input's fractional part; it matters when the filtered noise does not dither the "
            "ADC (128 SPS). 'position_mean_sigma_no_floor_codes' counts quantisation as "
            "independent per sample; 'floor_factor' is their ratio",
            "pooled = one run / √4: four independent runs of the same design",
        ],
        "data_rates": {},
    }
    all_designs = designs()
    nominal = Units.nominal()
    for dr in DATA_RATES_SPS:
        n = samples_per_position(dr)
        parts = _noise_parts(dr, n, vdd_v=VDD_V, sensitivity_v_per_g=SENSITIVITY_V_PER_G,
                             pga=PGA, capacitance_f=CAPACITANCE_F)
        k0 = parts["k0_mps2_per_code"]
        sigma = parts["position_mean_sigma_codes"]
        per_design: dict[str, Any] = {}
        for name, design in all_designs.items():
            funcs = functionals(design, _components(design, k0), k0)
            crb = crb_std(design, nominal, k0_mps2_per_code=k0, noise_code_std=sigma,
                          funcs=funcs)
            one = {f.name: float(crb[f.name][0]) for f in funcs}
            per_design[name] = {"one_run": one,
                                "pooled": {k: v / math.sqrt(RUNS) for k, v in one.items()}}
        out["data_rates"][str(dr)] = {
            "samples_per_position": n,
            **parts,
            "white_sigma_codes": parts["sample_sigma_codes"] / math.sqrt(n),
            "position_mean_sigma_mps2": sigma * k0,
            "designs": per_design,
        }
    return out


# ---------------------------------------------------------------------------------------------
# Section 3: systematic errors


@dataclass(frozen=True)
class Systematic:
    """One unmodelled error of the station or the unit (see :func:`simulate_codes`)."""

    name: str
    description: str
    table_zero_deg: float = 0.0
    table_scale: float = 0.0
    k2_per_mps2: float = 0.0
    drift_mps2_per_s: float = 0.0
    #: the drift carries on across runs (run r starts r run-lengths later) instead of
    #: restarting identically in every run
    continuing: bool = False


SYSTEMATICS: tuple[Systematic, ...] = (
    Systematic("none", "control: noise only"),
    Systematic("drift", "offset drift 1 mg per 273 s (the paper's run), restarting in every run",
               drift_mps2_per_s=DRIFT_MPS2_PER_S),
    Systematic("drift_continuing", "the same drift carrying on across the 4 runs",
               drift_mps2_per_s=DRIFT_MPS2_PER_S, continuing=True),
    Systematic("table_zero", "table zero offset 0.01°", table_zero_deg=TABLE_ZERO_DEG),
    Systematic("table_scale", "table angle scale error 1e-4 (angle-proportional)",
               table_scale=TABLE_SCALE),
    Systematic("k2", "unmodelled K2 = 0.005/g", k2_per_mps2=K2_PER_MPS2),
)


SYSTEMATIC_NOTES: tuple[str, ...] = (
    "truth is a unit without errors, so every noise-free estimate is the bias",
    "drift restarts identically in every run: the runs agree, so the chi-square repeatability "
    "check cannot see it whatever its size; only the residual RMS can",
    "drift_continuing: bias is the mean over the runs; the bias changes from run to run",
    "table_zero: one mounting measures table_zero+face+sensor, so the table zero lands in "
    "misalignment_deg; reversal mountings attribute it to table_zero_deg",
    "d-optimal has three distinct angles for three parameters: an error that depends on the "
    "angle alone leaves no residual",
)


def _fit_one(design: Design, codes: FloatArray, k0: float) -> FitResult:
    return fit(design.angle_deg, codes, k0_mps2_per_code=k0, mounting=list(design.mounting))


def _run_codes(design: Design, s: Systematic, k0: float) -> list[FloatArray]:
    """Noise-free codes of the nominal unit in each of the RUNS runs under ``s``."""
    run_s = design.n * TIME_PER_POSITION_S
    out = []
    for r in range(RUNS):
        t0 = r * run_s if s.continuing else 0.0
        out.append(simulate_codes(design, Units.nominal(), k0_mps2_per_code=k0,
                                  table_zero_deg=s.table_zero_deg, table_scale=s.table_scale,
                                  k2_per_mps2=s.k2_per_mps2, drift_mps2_per_s=s.drift_mps2_per_s,
                                  t0_s=t0)[0])
    return out


def _values(r: FitResult, names: Sequence[str]) -> dict[str, float]:
    out = {name: r.value(name) for name in BASE_PARAMETERS}
    if len(names) > 3:  # one mounting's only component is misalignment_deg itself
        out.update({name: c.value_deg for name, c in zip(names[3:], r.components, strict=True)})
    return out


def systematic(seed: int, pooled_u: dict[str, dict[str, float]]) -> dict[str, Any]:
    """Section 3: per design and systematic error, the bias (noise-free, truth = a unit with
    no errors, so every estimate is the bias) and what the acceptance's checks make of it."""
    spec = load_product_spec(SIM_SPEC)
    rms_limit = spec.limits["residual_rms_mps2"].limit
    p_min = spec.repeatability_p_min
    dr = REFERENCE_DATA_RATE_SPS
    sigma = position_mean_sigma_codes(dr, samples_per_position(dr))
    k0 = nominal_scale_mps2_per_code(vdd_v=VDD_V, sensitivity_v_per_g=SENSITIVITY_V_PER_G,
                                     data_rate_sps=dr, pga=PGA)
    out: dict[str, Any] = {
        "data_rate_sps": dr, "noise_code_std": sigma, "runs": RUNS,
        "residual_rms_limit_mps2": rms_limit, "repeatability_p_min": p_min,
        "time_per_position_s": TIME_PER_POSITION_S, "drift_mps2_per_s": DRIFT_MPS2_PER_S,
        "errors": {s.name: s.description for s in SYSTEMATICS},
        "notes": list(SYSTEMATIC_NOTES),
        "designs": {},
    }
    for name, design in designs().items():
        names = [f.name for f in functionals(design, _components(design, k0), k0)]
        # the same noise in every systematic case: differences are the systematic's alone
        noise = _rng(seed, f"systematic/{name}").normal(0.0, sigma, (RUNS, design.n))
        cases: dict[str, Any] = {}
        for s in SYSTEMATICS:
            clean = _run_codes(design, s, k0)
            distinct = clean if s.continuing else clean[:1]
            free = [_fit_one(design, c, k0) for c in distinct]
            bias = {p: float(np.mean([_values(r, names)[p] for r in free])) for p in names}
            noisy = [_fit_one(design, c + noise[i], k0) for i, c in enumerate(clean)]
            rep = repeatability(noisy)
            p_values = {p: rep.parameters[p].p_value for p in TRACKED}
            spread = {p: rep.parameters[p].spread for p in TRACKED}
            spread_fail = any(spread[p] > spec.limits[f"repeatability_{p}"].limit
                              for p in TRACKED)
            noisy_rms = max(r.residual_rms_mps2 for r in noisy)
            cases[s.name] = {
                "bias": bias,
                "bias_over_u": {p: bias[p] / pooled_u[name][p] for p in names},
                "residual_rms_mps2": max(r.residual_rms_mps2 for r in free),
                "residual_rms_noisy_mps2": noisy_rms,
                "caught_by_residual": bool(noisy_rms > rms_limit),
                "repeatability_p_values": p_values,
                "caught_by_repeatability": bool(min(p_values.values()) < p_min),
                "repeatability_spread": spread,
                "caught_by_repeatability_spread": bool(spread_fail),
            }
        out["designs"][name] = {"run_s": design.n * TIME_PER_POSITION_S,
                                "drift_over_run_mps2": DRIFT_MPS2_PER_S * design.n
                                * TIME_PER_POSITION_S,
                                "cases": cases}
    return out


# ---------------------------------------------------------------------------------------------
# Entry points


def run(quick: bool = False, *, seed: int = SEED, reps: int | None = None) -> dict[str, Any]:
    """All three sections as a JSON-ready dict (see the module doc).

    ``quick`` uses REPS_QUICK Monte Carlo units instead of REPS_FULL; ``reps`` overrides both
    (at least 10, e.g. for a smoke test).
    """
    n = (REPS_QUICK if quick else REPS_FULL) if reps is None else int(reps)
    if n < 10:
        raise ValueError(f"reps must be at least 10, got {n}")
    ratios, detail = efficiency(n, seed)
    abs_ = absolute()
    pooled = {name: d["pooled"] for name, d in
              abs_["data_rates"][str(REFERENCE_DATA_RATE_SPS)]["designs"].items()}
    return {
        "benchmark": "efficiency",
        "seed": seed,
        "quick": bool(quick),
        "reps": n,
        "efficiency": ratios,
        "efficiency_detail": detail,
        "absolute": abs_,
        "systematic": systematic(seed, pooled),
    }


# ---------------------------------------------------------------------------------------------
# Markdown


def _g(x: float, digits: int = 3) -> str:
    return f"{x:.{digits}g}"


def _bias_cell(case: dict[str, Any], param: str) -> str:
    """"bias (bias/u)"; rounding noise of a noise-free fit (below 1e-6 u) shows as 0."""
    over_u = case["bias_over_u"][param]
    if abs(over_u) < 1e-6:
        return "0"
    return f"{_g(case['bias'][param])} ({over_u:+.3g} u)"


def _table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return lines


def _param_columns(per_design: dict[str, Any]) -> list[str]:
    cols: list[str] = []
    for params in per_design.values():
        cols += [p for p in params if p not in cols]
    return cols


def markdown(result: dict[str, Any]) -> str:
    """Markdown tables of a :func:`run` result: efficiency, absolute u, systematic errors."""
    out: list[str] = []
    det = result["efficiency_detail"]
    eff = result["efficiency"]
    cols = _param_columns(eff)
    out += [f"### Estimator efficiency (exact method): achieved sd / CRB, {result['reps']} "
            f"units, seed {result['seed']}", "",
            f"Noise {det['noise_code_std']:.4f} codes per row (position mean of "
            f"{det['samples_per_position']} samples at {det['data_rate_sps']} SPS); "
            "± is the Monte Carlo standard error; t = mean error / its standard error; "
            "u/CRB = mean reported uncertainty over the CRB. CRB check against "
            f"fit().predicted_std: max relative difference {det['crb_check_max_rel_diff']:.1e}.",
            ""]
    rows = []
    for name, params in eff.items():
        d = det["designs"][name]["parameters"]
        rows.append([f"{name} ({det['designs'][name]['positions']})",
                     *[f"{params[c]:.3f} ± {d[c]['mc_standard_error']:.3f}" if c in params
                       else "—" for c in cols]])
    out += _table(["design (rows)", *cols], rows)
    out.append("")
    rows = []
    for name in eff:
        d = det["designs"][name]["parameters"]
        rows.append([name, *[f"{d[c]['mean_error_over_se']:+.2f} / {d[c]['u_over_crb']:.3f}"
                             if c in d else "—" for c in cols]])
    out += _table(["t / u/CRB", *cols], rows)
    pe = det["paper_estimator"]
    ref = pe["reference_case"]
    out += ["", "### The paper's linearised estimator (paper design)", "",
            "Reference case Δα 1°, dk/k0 2 %, δa 20 mg, noise-free; and over the Monte Carlo "
            "population (mean error in CRBs, rms error in CRBs).", ""]
    rows = []
    for method in ("paper", "exact"):
        e = ref[method]["error"]
        rows.append([method, f"{e['bias_mps2'] / MG_MPS2:+.4g} mg",
                     f"{e['scale_error_ppm']:+.4g} ppm",
                     f"{ref[method]['misalignment_error_arcsec']:+.4g}″",
                     " / ".join(f"{ref[method]['error_over_crb'][p]:+.3g}"
                                for p in BASE_PARAMETERS)])
    out += _table(["method", "bias error", "scale error", "misalignment error",
                   "errors / CRB (b, s, Δα)"], rows)
    out.append("")
    mc = pe["monte_carlo"]
    out += _table(["paper estimator, population", *BASE_PARAMETERS],
                  [["mean error / CRB", *[f"{mc[p]['mean_error_over_crb']:+.3f}"
                                          for p in BASE_PARAMETERS]],
                   ["rms error / CRB", *[f"{mc[p]['rms_over_crb']:.3f}"
                                         for p in BASE_PARAMETERS]]])

    ab = result["absolute"]
    out += ["", "### Chain noise per data rate (ADXL203 5 V, 1 V/g, 1 µF; ADS1100 PGA 1)", ""]
    rows = []
    for dr, d in ab["data_rates"].items():
        rows.append([dr, str(d["samples_per_position"]), _g(d["k0_mps2_per_code"], 4),
                     f"{d['filtered_sample_sigma_codes']:.3f}",
                     f"{d['sample_sigma_codes']:.3f}", f"{d['lag1_correlation']:.3f}",
                     f"{d['position_mean_sigma_codes']:.4f}", f"{d['white_sigma_codes']:.4f}",
                     _g(d["position_mean_sigma_mps2"]),
                     f"{d['position_mean_sigma_no_floor_codes']:.4f} "
                     f"(×{d['floor_factor']:.3f})"])
    out += _table(["SPS", "samples / 2 s", "k0 (m/s²/code)", "σ filtered (codes)",
                   "σ sample (codes)", "ρ1", "σ mean (codes)", "σ/√n (codes)",
                   "σ mean (m/s²)", "σ mean without rounding floor (codes)"], rows)
    out += ["", "σ mean and the CRBs below include the rounding error that averaging cannot "
            "remove when the noise is below about 0.5 code (128 SPS); the last column counts "
            "quantisation as independent per sample instead (σ mean is that × the factor)."]
    units = {"bias_mps2": "m/s²", "scale_error_ppm": "ppm", "misalignment_deg": "°"}
    design_names = list(eff)
    for param, unit in units.items():
        out += ["", f"### Pooled 4-run CRB of {param} ({unit})", ""]
        rows = [[dr, *[_g(d["designs"][n]["pooled"][param]) for n in design_names]]
                for dr, d in ab["data_rates"].items()]
        out += _table(["SPS", *design_names], rows)
    comp_rows = []
    for dr, d in ab["data_rates"].items():
        for n in design_names:
            extra = {k: v for k, v in d["designs"][n]["pooled"].items() if k not in units}
            if extra:
                comp_rows.append([dr, n, ", ".join(f"{k} {_g(v)}" for k, v in extra.items())])
    if comp_rows:
        out += ["", "### Pooled 4-run CRB of the Δα components (°)", ""]
        out += _table(["SPS", "design", "components"], comp_rows)

    sy = result["systematic"]
    errors = list(sy["errors"])
    out += ["", f"### Systematic errors: noise-free bias (in pooled 4-run CRBs at "
            f"{sy['data_rate_sps']} SPS)", "",
            "; ".join(f"{k}: {v}" for k, v in sy["errors"].items()) + ".", "",
            *[f"- {note}" for note in sy["notes"]]]
    for param, unit in units.items():
        rows = []
        for n in design_names:
            cases = sy["designs"][n]["cases"]
            rows.append([n, *[_bias_cell(cases[e], param) for e in errors]])
        out += ["", f"Bias of {param} ({unit}):", ""]
        out += _table(["design", *errors], rows)
    rows = []
    for n in design_names:
        cases = sy["designs"][n]["cases"]
        for comp in cases["none"]["bias"]:
            if comp in units:
                continue
            rows.append([f"{n} {comp}", *[_bias_cell(cases[e], comp) for e in errors]])
    if rows:
        out += ["", "Bias of the Δα components (°):", ""]
        out += _table(["design component", *errors], rows)
    rows = []
    for n in design_names:
        cases = sy["designs"][n]["cases"]
        cells = []
        for e in errors:
            c = cases[e]
            flags = [f for f, hit in (("R", c["caught_by_residual"]),
                                      ("χ²", c["caught_by_repeatability"]),
                                      ("S", c["caught_by_repeatability_spread"])) if hit]
            rms = c["residual_rms_mps2"]
            cells.append(f"{_g(rms, 2) if rms > 1e-12 else '0'} {'+'.join(flags) or '—'}")
        rows.append([n, *cells])
    out += ["", f"Detection: noise-free residual RMS (m/s²; limit {sy['residual_rms_limit_mps2']:g}"
            f" with noise) and the checks that catch it over {sy['runs']} noisy runs: R residual "
            f"RMS, χ² repeatability (p < {sy['repeatability_p_min']:g}), S repeatability spread.",
            ""]
    out += _table(["design", *errors], rows)
    return "\n".join(out) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0] if __doc__ else None)
    parser.add_argument("--quick", action="store_true",
                        help=f"{REPS_QUICK} Monte Carlo units instead of {REPS_FULL}")
    parser.add_argument("--json", action="store_true", help="print the figures as JSON")
    parser.add_argument("--seed", type=int, default=SEED)
    parser.add_argument("--reps", type=int, help="Monte Carlo units (overrides --quick)")
    args = parser.parse_args(argv)
    if args.reps is not None and args.reps < 10:
        parser.error(f"--reps must be at least 10, got {args.reps}")
    start = time.perf_counter()
    result = run(args.quick, seed=args.seed, reps=args.reps)
    elapsed = time.perf_counter() - start
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        print(markdown(result))
        print(f"({elapsed:.1f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
