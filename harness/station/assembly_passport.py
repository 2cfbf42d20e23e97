"""The assembly part of a passport: every axis of a 3-D assembly fitted from all mountings at
once, the compensation that turns the unit's codes into the acceleration vector, and the
vector error on orientations the fit never saw — computed from the journal alone.

Rows. Each position of a completed run gives, per axis, the mean code N and its standard error
(the codes' sample standard deviation / √n), at the specific force f = g·u(mounting, read-back
angle) of :mod:`harness.core.frames`. :func:`harness.core.fit3d.fit_axis_3d` fits
N = w·f + c exactly over every run pooled, and over each *repeat* (the plan's runs in groups of
its distinct mountings, e.g. A, tilt-x | A, tilt-x) for repeatability.

Noise of one reading. The compensation weights the axes by the noise of one ADC sample: the
RMS of the positions' sample standard deviations (codes), which is what a firmware reading one
sample per axis sees.

Held-out orientations (the plan's ``[[holdout]]`` blocks, runs after the plan's runs) are
compensated with the passport's matrix and with the nominal one (k0, nominal directions, no
bias); the RMS length of f̂ − f over them (f from the read-back angle) is the measured vector
error before and after, checked against the spec's ``[assembly]`` limits.

Predicted vector error: the RMS over orientations uniform on the sphere of √trace of the
parameters' first-order covariance of f̂ (:meth:`harness.core.compensation.Compensation.
parameter_covariance_mps2`): what the passport's own estimation errors leave in a compensated
vector, on average over calibrations.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from harness.core.assembly import Assembly, axis_nominal
from harness.core.compensation import Compensation, compensation, nominal_compensation
from harness.core.errors import HarnessError
from harness.core.fit3d import K2_MIN_NEGATIVE_G, Fit3DResult, angle_between_deg, fit_axis_3d
from harness.core.frames import specific_force, uniform_directions
from harness.core.layout import assembly_vector_error, measured_axis_error_mps2
from harness.station.config import ProductSpec
from harness.station.decision import (
    ON_TARGET_TOLERANCE_DEG,
    Check,
    RunCompleteness,
    _at_least,
    _at_most,
    _guarded,
    completeness_checks,
)
from harness.station.journal import Journal

#: Orientations (uniform on the sphere, fixed seed) the predicted vector error averages over.
PREDICTION_DIRECTIONS = 2000
PREDICTION_SEED = 20240614
ASSEMBLY_CHECK_AXIS = "assembly"


@dataclass(frozen=True)
class RunRows:
    """One completed run of the journal: its positions' read-back angles (deg), mean codes, the
    samples per mean and their sample standard deviations (positions × axes, codes)."""

    run: int
    mounting: str
    holdout: bool
    angle_deg: np.ndarray
    code: np.ndarray
    samples: np.ndarray
    sample_std: np.ndarray
    completeness: tuple[RunCompleteness, ...]


def journal_assembly(journal: Journal) -> Assembly | None:
    """The assembly the journal's start record describes (None: a per-axis unit)."""
    raw = journal.start.get("assembly")
    if raw is None:
        return None
    return Assembly(str(raw["name"]), tuple(
        axis_nominal(str(a["name"]), int(a["channel"]), direction=a["direction"])
        for a in raw["axes"]))


def run_rows(journal: Journal, names: Sequence[str]) -> list[RunRows]:
    """The journal's completed runs (the last attempt of each after a resume), in run order."""
    start = journal.start
    plan = start["plan"]
    holdout = plan.get("holdout") or []
    runs = int(plan["runs"])
    out: list[RunRows] = []
    for run, (mounting, positions) in journal.run_positions().items():
        planned = len(plan["angles_deg"]) if run < runs else \
            len(holdout[run - runs]["angles_deg"])
        angle = np.array([float(p["readback_deg"]) for p in positions])
        code = np.array([[float(p["channels"][n]["mean"]) for n in names] for p in positions])
        std = np.array([[float(p["channels"][n]["std"]) for n in names] for p in positions])
        count = np.array([[int(p["channels"][n]["n"]) for n in names] for p in positions])
        off = int(sum(abs(float(p["readback_deg"]) - float(p["commanded_deg"]))
                      > ON_TARGET_TOLERANCE_DEG for p in positions))
        comp = tuple(RunCompleteness(run + 1, planned, len(positions),
                                     sum(int(p["channels"][n]["saturated"]) for p in positions),
                                     off) for n in names)
        out.append(RunRows(run, mounting, run >= runs, angle,
                           code.reshape(len(positions), len(names)),
                           count.reshape(len(positions), len(names)),
                           std.reshape(len(positions), len(names)), comp))
    return out


@dataclass(frozen=True)
class AssemblyOutcome:
    """What the assembly adds to a passport: the ``assembly`` block, the per-axis entries,
    every check (per axis and the assembly's own) and the fit's refusal, if any."""

    block: dict[str, Any] | None
    axes: dict[str, dict[str, Any]]
    checks: list[Check]
    error: str | None


def reaches_negative(rows: Sequence[RunRows], direction: np.ndarray, g: float) -> bool:
    """Whether the rows point the (nominal) axis ``direction`` down to −0.2 g or lower: only
    then is a second-order term identifiable (:data:`harness.core.fit3d.K2_MIN_NEGATIVE_G`)."""
    f = np.concatenate([specific_force(r.mounting, r.angle_deg, g) for r in rows])
    return bool(np.min(f @ direction) <= -K2_MIN_NEGATIVE_G * g)


def _fit(rows: Sequence[RunRows], i: int, name: str, k0: float, g: float,
         k2: bool = False) -> Fit3DResult:
    f = np.concatenate([specific_force(r.mounting, r.angle_deg, g) for r in rows])
    code = np.concatenate([r.code[:, i] for r in rows])
    # One weight per run, from the RMS of its positions' sample deviations: the noise of the
    # chain does not depend on the angle, and a weight per position from its own 16-odd codes
    # is so noisy (a relative spread of ~45 % in variance) that the weighted fit's covariance
    # would understate its scatter by ~15 %; a run of its own level (a noise burst) is still
    # weighted down as a whole.
    se = np.concatenate([np.full(r.code.shape[0], _run_se(r, i)) for r in rows])
    return fit_axis_3d(f, code, k0_mps2_per_code=k0, code_std=se, axis=name, k2=k2)


def _run_se(r: RunRows, i: int) -> float:
    """Standard error (codes) of one position's mean code in run ``r``, axis ``i``: the RMS
    sample deviation over the run's positions / √(samples per position), floored so that a
    run whose codes never varied (a noise-free chain) keeps a finite weight."""
    std = math.sqrt(float(np.mean(r.sample_std[:, i] ** 2)))
    se = std / math.sqrt(max(float(np.mean(r.samples[:, i])), 1.0))
    return max(se, 1e-6)


def _repeats(rows: Sequence[RunRows], mountings: Sequence[str]) -> list[list[RunRows]]:
    """The plan's runs in groups of its distinct mountings; a group missing a run is left
    out (a half-finished run never reaches a passport anyway)."""
    size = len(dict.fromkeys(mountings))
    by_run = {r.run: r for r in rows}
    out = []
    for first in range(0, len(mountings), size):
        group = [by_run.get(run) for run in range(first, first + size)]
        if all(g is not None for g in group):
            out.append([g for g in group if g is not None])
    return out


def _entry(fit: Fit3DResult, nominal: np.ndarray) -> dict[str, Any]:
    u = fit.u
    k2 = {} if fit.k2_per_mps2 is None else {"k2_per_mps2": fit.k2_per_mps2,
                                              "k2_per_mps2_u": fit.k2_per_mps2_u}
    return {
        **k2,
        "bias_mps2": fit.bias_mps2, "bias_mps2_u": u.bias_mps2,
        "scale_mps2_per_code": fit.k_mps2_per_code,
        "scale_mps2_per_code_u": u.k_mps2_per_code,
        "scale_error_ppm": fit.scale_error_ppm, "scale_error_ppm_u": u.scale_error_ppm,
        "direction": [float(v) for v in fit.direction],
        "direction_u_deg": u.direction_deg,
        "direction_error_deg": angle_between_deg(fit.direction, nominal),
        "residual_rms_mps2": fit.residual_rms_mps2, "n": fit.n,
        "condition_number": fit.condition_number,
    }


def mean_parameter_covariance_mps2(comp: Compensation, g_mps2: float) -> np.ndarray:
    """The parameters' first-order covariance of f̂ ((m/s²)², 3×3) averaged over orientations
    uniform on the sphere, f = g·u (see the module's docstring)."""
    dirs = uniform_directions(PREDICTION_DIRECTIONS, PREDICTION_SEED) * g_mps2
    return np.asarray(np.mean([comp.parameter_covariance_mps2(f) for f in dirs], axis=0),
                      dtype=np.float64)


def predicted_vector_error_mps2(comp: Compensation, g_mps2: float) -> float:
    """RMS over orientations uniform on the sphere of the f̂ error the parameters leave:
    √trace of :func:`mean_parameter_covariance_mps2` (m/s²)."""
    return math.sqrt(float(np.trace(mean_parameter_covariance_mps2(comp, g_mps2))))


def assembly_outcome(journal: Journal, assembly: Assembly, spec: ProductSpec, g_mps2: float,
                     complete: bool) -> AssemblyOutcome:
    """Fit the assembly from the journal and check it (see the module's docstring)."""
    start = journal.start
    names = [a.name for a in sorted(assembly.axes, key=lambda a: a.channel)]
    k0 = [float(start["axes"][n]["k0_mps2_per_code"]) for n in names]
    planned_runs = int(start["plan"]["runs"])
    mountings = [start["plan"]["mountings"][r % len(start["plan"]["mountings"])]
                 for r in range(planned_runs)]
    rows = run_rows(journal, names)
    fit_rows = [r for r in rows if not r.holdout]
    hold_rows = [r for r in rows if r.holdout]
    checks: list[Check] = []
    axes: dict[str, dict[str, Any]] = {}
    for i, n in enumerate(names):
        comp_runs = [r.completeness[i] for r in fit_rows]
        checks_i = completeness_checks(n, comp_runs, planned_runs)
        axes[n] = {"k0_mps2_per_code": k0[i], "kind": "3d", "checks": checks_i}
        checks += checks_i
    if not (complete and fit_rows):
        for n in names:
            axes[n]["checks"] = [c.to_dict() for c in axes[n]["checks"]]
        return AssemblyOutcome(None, axes, checks, None)
    # K2 is fitted where the plan makes it identifiable for every axis (each one pointed down
    # to −0.2 g or lower): it then no longer biases scale and direction
    k2 = all(reaches_negative(fit_rows, assembly.axis(n).vector, g_mps2) for n in names)
    try:
        fits = [_fit(fit_rows, i, n, k0[i], g_mps2, k2) for i, n in enumerate(names)]
    except HarnessError as exc:
        for n in names:
            axes[n]["checks"] = [c.to_dict() for c in axes[n]["checks"]]
        return AssemblyOutcome(None, axes, checks, str(exc))
    repeats = _repeats(fit_rows, mountings)
    lim, kg = spec.limits, spec.guard_band_u
    sample_std = np.sqrt(np.mean(np.concatenate([r.sample_std for r in fit_rows]) ** 2, axis=0))
    for i, (n, fit) in enumerate(zip(names, fits, strict=True)):
        nominal = assembly.axis(n).vector
        entry = _entry(fit, nominal)
        per_repeat: list[dict[str, Any]] = []
        if len(repeats) > 1:
            for j, group in enumerate(repeats):
                rf = _fit(group, i, n, k0[i], g_mps2,
                          k2 and reaches_negative(group, nominal, g_mps2))
                per_repeat.append({"repeat": j + 1, "runs": [r.run + 1 for r in group],
                                   **_entry(rf, nominal)})
        a_checks = [
            _guarded("bias_mps2", n, fit.bias_mps2, fit.u.bias_mps2, lim["bias_mps2"].limit,
                     kg, lim["bias_mps2"].unit),
            _guarded("scale_error_ppm", n, fit.scale_error_ppm, fit.u.scale_error_ppm,
                     lim["scale_error_ppm"].limit, kg, lim["scale_error_ppm"].unit),
            # the direction's angle from nominal, against the misalignment limit
            _guarded("direction_error_deg", n, entry["direction_error_deg"],
                     fit.u.direction_deg, lim["misalignment_deg"].limit, kg, "deg"),
            _at_most("residual_rms_mps2", n, fit.residual_rms_mps2,
                     lim["residual_rms_mps2"].limit, "m/s^2", "residual RMS of the 3-D fit"),
        ]
        if fit.k2_per_mps2 is not None and spec.k2_limit_per_g is not None:
            a_checks.append(_guarded("k2_per_g", n, fit.k2_per_mps2 * g_mps2,
                                     float(fit.k2_per_mps2_u or 0.0) * g_mps2,
                                     spec.k2_limit_per_g, kg, "1/g"))
        if len(per_repeat) > 1:
            for key in ("bias_mps2", "scale_error_ppm"):
                vals = [r[key] for r in per_repeat]
                a_checks.append(_at_most(f"repeatability_spread_{key}", n,
                                         max(vals) - min(vals),
                                         lim[f"repeatability_{key}"].limit,
                                         lim[f"repeatability_{key}"].unit,
                                         "max − min over repeats"))
            spread = max(angle_between_deg(a["direction"], b["direction"])
                         for a in per_repeat for b in per_repeat)
            a_checks.append(_at_most("repeatability_spread_direction_deg", n, spread,
                                     lim["repeatability_misalignment_deg"].limit, "deg",
                                     "largest angle between repeats' directions"))
        axes[n]["fit3d"] = {
            "nominal_direction": [float(v) for v in nominal],
            "pooled": entry,
            "repeats": per_repeat,
            "design": {"crb": fit.crb.to_dict(), "rank": fit.rank,
                       "condition_number": fit.condition_number},
            "w_code_per_mps2": [float(v) for v in fit.w], "c_code": fit.c,
        }
        axes[n]["checks"] = [c.to_dict() for c in [*axes[n]["checks"], *a_checks]]
        checks += a_checks
    comp = compensation([f.w for f in fits], [f.c for f in fits], np.maximum(sample_std, 1e-6),
                        axes=names, parameter_covariances=[f.covariance for f in fits])
    axis_errors = [measured_axis_error_mps2(f.u.bias_mps2, f.u.scale_error_ppm,
                                            f.u.direction_deg, g_mps2) for f in fits]
    block: dict[str, Any] = {
        "name": assembly.name,
        "axes_order": names,
        "g_mps2": g_mps2,
        "mountings": list(dict.fromkeys(r.mounting for r in fit_rows)),
        # with K2 fitted, the compensation below is still the linear part (w, c): what a
        # firmware's matrix can apply; the K2 term stays in the vector error
        "k2_fitted": k2,
        "axes": {n: {
            "channel": assembly.axis(n).channel,
            "nominal_direction": [float(v) for v in assembly.axis(n).vector],
            "k0_mps2_per_code": k0[i],
            **axes[n]["fit3d"]["pooled"],
            "w_code_per_mps2": [float(v) for v in fit.w], "c_code": fit.c,
            "parameter_covariance": [[float(v) for v in row] for row in fit.covariance],
            "noise_code_std": float(sample_std[i]),
        } for i, (n, fit) in enumerate(zip(names, fits, strict=True))},
        "compensation": {
            "model": "f = matrix · N + offset_mps2",
            "matrix": [[float(v) for v in row] for row in comp.matrix_mps2_per_code],
            "offset_mps2": [float(v) for v in comp.offset_mps2],
            "noise_covariance_mps2": [[float(v) for v in row]
                                      for row in comp.noise_covariance_mps2],
            # the predicted covariance of f̂ beyond one reading's noise: the passport's own
            # parameter errors, averaged over orientations (at a given f: the block's
            # parameter_covariance per axis, docs/compensation.md)
            "parameter_covariance_mean_mps2": [[float(v) for v in row]
                                               for row in mean_parameter_covariance_mps2(
                                                   comp, g_mps2)],
        },
        "vector_error": {
            "predicted_rms_mps2": predicted_vector_error_mps2(comp, g_mps2),
            "axis_error_mps2": dict(zip(names, axis_errors, strict=True)),
            "paper_figure_mps2": assembly_vector_error(
                np.array([f.direction for f in fits]), axis_errors),
        },
    }
    v_checks = _holdout(block, hold_rows, comp, assembly, k0, names, g_mps2, spec,
                        start["plan"].get("holdout") or [])
    block["checks"] = [c.to_dict() for c in v_checks]
    checks += v_checks
    return AssemblyOutcome(block, axes, checks, None)


def _holdout(block: dict[str, Any], rows: Sequence[RunRows], comp: Compensation,
             assembly: Assembly, k0: Sequence[float], names: Sequence[str], g_mps2: float,
             spec: ProductSpec, planned: Sequence[Mapping[str, Any]]) -> list[Check]:
    checks: list[Check] = []
    if planned:
        positions = sum(len(h["angles_deg"]) for h in planned)
        measured = sum(r.angle_deg.size for r in rows)
        checks.append(_at_most("holdout_positions_missing", ASSEMBLY_CHECK_AXIS,
                               float(positions - measured), 0.0, "positions",
                               "every held-out orientation measured"))
    if rows:
        f = np.concatenate([specific_force(r.mounting, r.angle_deg, g_mps2) for r in rows])
        n = np.concatenate([r.code for r in rows])
        nominal = nominal_compensation(Assembly(assembly.name, tuple(
            assembly.axis(a) for a in names)), list(k0))
        after = float(np.sqrt(np.mean(np.sum((comp.apply(n) - f) ** 2, axis=1))))
        before = float(np.sqrt(np.mean(np.sum((nominal.apply(n) - f) ** 2, axis=1))))
        block["holdout"] = {
            "orientations": [{"mounting": r.mounting,
                              "angles_deg": [float(a) for a in r.angle_deg]} for r in rows],
            "positions": int(f.shape[0]),
            "rms_before_mps2": before, "rms_after_mps2": after,
        }
        if spec.vector_error_mps2 is not None:
            checks.append(_at_most("vector_error_mps2", ASSEMBLY_CHECK_AXIS, after,
                                   spec.vector_error_mps2, "m/s^2",
                                   "RMS vector error over the held-out orientations after "
                                   "compensation"))
            checks.append(_at_least("vector_error_improvement", ASSEMBLY_CHECK_AXIS,
                                    before / after if after > 0 else math.inf,
                                    spec.vector_error_factor, "times",
                                    "vector error before compensation ÷ after"))
    elif spec.vector_error_mps2 is not None:
        checks.append(_at_least("holdout_positions", ASSEMBLY_CHECK_AXIS, 0.0, 1.0, "positions",
                                "the spec checks the vector error on held-out orientations: "
                                "the plan needs [[holdout]]"))
    return checks
