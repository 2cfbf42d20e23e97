"""Acceptance checks as data: each has a measured value, its standard uncertainty, a limit, the
guard band used and a verdict — never a bare ``if``.

Decision rule for a parameter limit L with guard band k (product spec, default k = 2):
PASS only if |value| + k·u ≤ L (guarded acceptance: a unit is accepted only when the limit
holds with margin for the measurement uncertainty). Statistical checks state their false-reject
probability: the chi-square repeatability test rejects a consistent unit with probability
``repeatability_p_min`` per parameter.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from harness.core.analysis import AxisAnalysis, FitOptions, RunData
from harness.core.fit import make_sweep
from harness.core.stats import repeatability
from harness.station.config import ProductSpec

PASS = "pass"
#: The compensation factor is judged only where the raw error exceeds this × the RMS limit.
COMPENSATION_FLOOR_FACTOR = 2.0
FAIL = "fail"


#: A read-back angle further than this from the commanded one marks the position off target.
ON_TARGET_TOLERANCE_DEG = 0.05

@dataclass(frozen=True)
class Check:
    """One acceptance check of one axis; ``value`` and ``limit`` in ``unit``."""

    name: str
    axis: str
    value: float
    u: float
    limit: float
    guard_band_u: float
    unit: str
    verdict: str
    rule: str

    @property
    def passed(self) -> bool:
        return self.verdict == PASS

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "axis": self.axis, "value": _finite(self.value),
                "u": _finite(self.u), "limit": self.limit, "guard_band_u": self.guard_band_u,
                "unit": self.unit, "verdict": self.verdict, "rule": self.rule}


def _finite(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def _guarded(name: str, axis: str, value: float, u: float, limit: float, k: float,
             unit: str) -> Check:
    ok = abs(value) + k * u <= limit
    return Check(name, axis, value, u, limit, k, unit, PASS if ok else FAIL,
                 f"|value| + {k:g}·u <= limit")


def _at_most(name: str, axis: str, value: float, limit: float, unit: str, rule: str) -> Check:
    ok = math.isfinite(value) and value <= limit
    return Check(name, axis, value, 0.0, limit, 0.0, unit, PASS if ok else FAIL, rule)


def _at_least(name: str, axis: str, value: float, limit: float, unit: str, rule: str) -> Check:
    ok = math.isfinite(value) and value >= limit
    return Check(name, axis, value, 0.0, limit, 0.0, unit, PASS if ok else FAIL, rule)


@dataclass(frozen=True)
class RunCompleteness:
    """What the acquisition of one run delivered for one axis."""

    run: int
    planned: int
    measured: int
    saturated: int
    off_target: int


def completeness_checks(axis: str, runs: Sequence[RunCompleteness], planned_runs: int
                        ) -> list[Check]:
    done = len(runs)
    missing = sum(r.planned - r.measured for r in runs) + (planned_runs - done) * (
        runs[0].planned if runs else 0)
    sat = sum(r.saturated for r in runs)
    off = sum(r.off_target for r in runs)
    return [
        _at_least("runs_complete", axis, float(done), float(planned_runs), "runs",
                  "every planned run measured"),
        _at_most("positions_missing", axis, float(missing), 0.0, "positions",
                 "every planned position measured"),
        _at_most("samples_saturated", axis, float(sat), 0.0, "samples",
                 "no sample at the ADC's full scale"),
        _at_most("positions_off_target", axis, float(off), 0.0, "positions",
                 "table read back on target at every position"),
    ]


def analysis_checks(axis: str, a: AxisAnalysis, spec: ProductSpec) -> list[Check]:
    """Convergence, repeatability, limits and fit quality of one axis."""
    k = spec.guard_band_u
    lim = spec.limits
    checks: list[Check] = []
    conv = a.converged_at
    positions = min(f.n for f in a.fits)
    # a short run converges "early" whatever the data: refuse to judge it instead
    checks.append(_at_least("convergence_positions", axis, float(positions),
                            float(spec.convergence_min_positions), "measurements",
                            "enough measurements per run for the convergence check to mean "
                            "anything"))
    checks.append(_at_most("convergence", axis, math.inf if conv is None else float(conv),
                           float(spec.convergence_limit(positions)), "measurements",
                           f"estimate stays within {spec.convergence_tolerance_u:g} u of the "
                           "final one from this many measurements on, in every run"))
    for name in ("bias_mps2", "scale_error_ppm", "misalignment_deg"):
        p = a.repeatability.parameters[name]
        checks.append(_at_most(f"repeatability_spread_{name}", axis, p.spread,
                               lim[f"repeatability_{name}"].limit,
                               lim[f"repeatability_{name}"].unit, "max − min over runs"))
        checks.append(_at_least(f"repeatability_chi2_{name}", axis, p.p_value,
                                spec.repeatability_p_min, "p-value",
                                "chi-square of the runs against their own uncertainties"))
    for name in ("bias_mps2", "scale_error_ppm", "misalignment_deg"):
        checks.append(_guarded(name, axis, a.pooled[name], a.pooled[name + "_u"],
                               lim[name].limit, k, lim[name].unit))
    worst_rms = max(f.residual_rms_mps2 for f in a.fits)
    checks.append(_at_most("residual_rms_mps2", axis, worst_rms, lim["residual_rms_mps2"].limit,
                           "m/s^2", "largest residual RMS over runs"))
    return checks


# ---------------------------------------------------------------------------------------------
# Compensation: what firmware does with the passport


def compensate_mps2(code: npt.ArrayLike, *, bias_mps2: float, scale_mps2_per_code: float,
                    misalignment_deg: float, g_mps2: float, cos_sign: npt.ArrayLike,
                    gravity_sign: float = 1.0) -> npt.NDArray[np.float64]:
    """Acceleration along the axis's nominal direction from raw codes.

    The axis senses a_s = g·sin(θ + Δα) + δa with θ the nominal input angle; undoing the scale
    and bias gives x = (k·N − δa)/g = sin(θ + Δα), and removing the misalignment gives
    g·sin(θ) = g·(x·cos Δα − c·√(1 − x²)·sin Δα), where c = sign(cos(θ + Δα)) says which branch
    (firmware takes it from the second axis; on the table it is known).
    """
    x = np.clip((scale_mps2_per_code * np.asarray(code, float) - bias_mps2)
                / (gravity_sign * g_mps2), -1.0, 1.0)
    d = math.radians(misalignment_deg)
    c = np.asarray(cos_sign, float)
    return np.asarray(gravity_sign * g_mps2
                      * (x * math.cos(d) - c * np.sqrt(1.0 - x * x) * math.sin(d)),
                      dtype=np.float64)


@dataclass(frozen=True)
class CompensationResult:
    """Leave-one-out compensation of one held-out run (RMS errors in m/s²)."""

    run: int
    compensated_rms_mps2: float
    uncompensated_rms_mps2: float

    @property
    def factor(self) -> float:
        if self.compensated_rms_mps2 == 0:
            return math.inf
        return self.uncompensated_rms_mps2 / self.compensated_rms_mps2

    def to_dict(self) -> dict[str, Any]:
        return {"run": self.run, "compensated_rms_mps2": self.compensated_rms_mps2,
                "uncompensated_rms_mps2": self.uncompensated_rms_mps2,
                "factor": _finite(self.factor)}


def leave_one_out(runs: Sequence[RunData], analysis: AxisAnalysis, opts: FitOptions
                  ) -> list[CompensationResult]:
    """For each run: pool the other runs of the same mounting, compensate this run's codes, and
    compare with the true input g·sin(α + φ) of the table angle (and with k0·N uncompensated)."""
    out: list[CompensationResult] = []
    g = opts.g_mps2
    for i, data in enumerate(runs):
        mounting = analysis.fits[i].mountings[0]
        others = [f for j, f in enumerate(analysis.fits)
                  if j != i and f.mountings[0] == mounting]
        if not others:
            continue
        rep = repeatability(others)
        pooled = {n: rep.parameters[n].pooled
                  for n in ("bias_mps2", "scale_mps2_per_code", "misalignment_deg")}
        sweep = make_sweep(data.angle_deg, data.code, phase_deg=data.phase_deg,
                           mounting=data.mounting, mountings=opts.mountings)
        sign = sweep.gravity_sign
        truth = sign * g * np.sin(sweep.theta_rad)
        cos_sign = np.sign(np.cos(sweep.theta_rad + math.radians(pooled["misalignment_deg"])))
        comp = compensate_mps2(sweep.code, bias_mps2=pooled["bias_mps2"],
                               scale_mps2_per_code=pooled["scale_mps2_per_code"],
                               misalignment_deg=pooled["misalignment_deg"], g_mps2=g,
                               cos_sign=np.where(cos_sign == 0, 1.0, cos_sign),
                               gravity_sign=float(sign[0]))
        raw = opts.k0_mps2_per_code * sweep.code
        out.append(CompensationResult(
            data.run, float(np.sqrt(np.mean((comp - truth) ** 2))),
            float(np.sqrt(np.mean((raw - truth) ** 2)))))
    return out


def compensation_checks(axis: str, results: Sequence[CompensationResult], spec: ProductSpec
                        ) -> list[Check]:
    if not results:
        # one run (or one per mounting) leaves nothing to hold out: compensation is unproven
        return [_at_least("compensation_held_out_runs", axis, 0.0, 1.0, "runs",
                          "at least one run checked against parameters from the other runs")]
    worst = max(results, key=lambda r: r.compensated_rms_mps2)
    checks = [_at_most("compensation_rms_mps2", axis, worst.compensated_rms_mps2,
                       spec.compensation_rms_mps2, "m/s^2",
                       "pooled parameters of the other runs applied to the held-out run")]
    # The factor is demanded only where there is something to remove: a unit whose raw error
    # is within twice the compensation limit cannot show an F-fold reduction (a perfect unit
    # would show none), and the RMS check above still bounds what remains. Above that floor
    # and below F × the limit, the factor is the stricter of the two checks.
    floor = COMPENSATION_FLOOR_FACTOR * spec.compensation_rms_mps2
    judged = [r for r in results if r.uncompensated_rms_mps2 > floor]
    if judged:
        least = min(judged, key=lambda r: r.factor)
        checks.append(_at_least(
            "compensation_factor", axis, least.factor, spec.compensation_factor, "ratio",
            f"uncompensated RMS / compensated RMS, held-out run (where uncompensated > "
            f"{floor:g} m/s^2)"))
    return checks
