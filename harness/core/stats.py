"""Convergence of the LS passport over the rows of a sweep, and repeatability across runs.

Convergence answers the paper's "stable with ≥ 90 measurements": the exact estimate after the
first n rows, for every n, from running sums of the normal equations (O(n) in the rows), and the
first n after which every later estimate stays within a tolerance band of the final one.

Repeatability answers the paper's four runs: per parameter the spread (max − min), the sample
standard deviation, a chi-square test of the runs against their own uncertainties, and an
inverse-variance pooled value whose uncertainty is inflated by the Birge ratio when the runs
scatter more than their uncertainties say, so it never understates the between-run scatter.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy import stats as sps

from harness.core.errors import DesignError, InputError
from harness.core.fit import FitResult, Sweep, exact_design

FloatArray = npt.NDArray[np.float64]

#: Parameters whose convergence and repeatability are judged (docs/design.md names).
TRACKED: tuple[str, ...] = ("bias_mps2", "scale_error_ppm", "misalignment_deg")
#: A prefix whose normal matrix is worse conditioned than this has no estimate yet.
_PREFIX_CONDITION_LIMIT = 1.0e10


@dataclass(frozen=True)
class Convergence:
    """Estimates after the first n rows (``trace[name][i]`` belongs to ``n_rows[i]``).

    ``tolerance[name]`` is the half-width of the band around the final estimate (``tolerance_u``
    final standard uncertainties); ``converged_at`` is the first n from which every later
    estimate of every tracked parameter stays inside its band, or None if only the last does.
    """

    n_rows: npt.NDArray[np.int64]
    trace: dict[str, FloatArray]
    final: dict[str, float]
    tolerance: dict[str, float]
    tolerance_u: float
    converged_at: int | None

    def to_dict(self) -> dict[str, Any]:
        return {
            "converged_at": self.converged_at,
            "tolerance_u": self.tolerance_u,
            "tolerance": dict(self.tolerance),
            "final": dict(self.final),
            "n_rows": [int(v) for v in self.n_rows],
            "trace": {k: [None if not math.isfinite(x) else float(x) for x in v]
                      for k, v in self.trace.items()},
        }


def prefix_estimates(sweep: Sweep, *, k0_mps2_per_code: float, g_mps2: float
                     ) -> tuple[npt.NDArray[np.int64], dict[str, FloatArray]]:
    """Exact estimates (bias, scale error, misalignment) from the first n rows, n = 1…N.

    Running sums of XᵀWX and XᵀWy make this O(N); prefixes too poorly conditioned to identify
    the three parameters give NaN.
    """
    if len(set(sweep.mounting)) > 1:
        raise InputError("convergence: rows from one mounting expected; split the sweep first")
    x = exact_design(sweep)
    w = sweep.weights()
    xtx = np.cumsum(x[:, :, None] * x[:, None, :] * w[:, None, None], axis=0)
    xty = np.cumsum(x * (w * sweep.code)[:, None], axis=0)
    # XᵀWX is symmetric positive semi-definite: its condition number is λmax/λmin, and the
    # eigenvalues of a 3×3 batch cost a fraction of the SVD that np.linalg.cond would run
    with np.errstate(all="ignore"):
        lam = np.linalg.eigvalsh(xtx)
        cond = lam[:, -1] / lam[:, 0]
    ok = np.isfinite(cond) & (cond > 0) & (cond < _PREFIX_CONDITION_LIMIT)
    beta = np.full((sweep.n, 3), np.nan)
    if np.any(ok):
        beta[ok] = np.linalg.solve(xtx[ok], xty[ok][..., None])[..., 0]
    a, b, c = beta[:, 0], beta[:, 1], beta[:, 2]
    k = g_mps2 / np.hypot(a, b)
    trace = {
        "bias_mps2": c * k,
        "scale_error_ppm": (k / k0_mps2_per_code - 1.0) * 1e6,
        "misalignment_deg": np.degrees(np.arctan2(b, a)),
    }
    return np.arange(1, sweep.n + 1, dtype=np.int64), trace


def convergence(sweep: Sweep, result: FitResult, *, tolerance_u: float = 1.0) -> Convergence:
    """Convergence trace of an exact single-mounting fit ``result`` of ``sweep``."""
    if not (math.isfinite(tolerance_u) and tolerance_u > 0):
        raise InputError(f"tolerance_u {tolerance_u!r}: expected a positive number")
    if result.n != sweep.n:
        raise InputError(f"convergence: result has {result.n} rows, sweep {sweep.n}")
    n_rows, trace = prefix_estimates(sweep, k0_mps2_per_code=result.k0_mps2_per_code,
                                     g_mps2=result.g_mps2)
    final = {name: float(trace[name][-1]) for name in TRACKED}
    if not all(math.isfinite(v) for v in final.values()):
        raise DesignError("convergence: the full sweep does not identify the parameters")
    tolerance: dict[str, float] = {}
    inside = np.ones(sweep.n, dtype=bool)
    for name in TRACKED:
        # a floor keeps noise-free data from demanding agreement beyond rounding
        tol = tolerance_u * result.uncertainty(name) + 1e-8 * max(abs(final[name]), 1e-6)
        tolerance[name] = float(tol)
        with np.errstate(invalid="ignore"):
            inside &= np.abs(trace[name] - final[name]) <= tol
    # first index from which every later prefix is inside: scan from the end
    outside = np.flatnonzero(~inside)
    first_inside = 0 if outside.size == 0 else int(outside[-1]) + 1
    converged_at = int(n_rows[first_inside]) if first_inside < sweep.n - 1 else None
    return Convergence(n_rows, trace, final, tolerance, float(tolerance_u), converged_at)


@dataclass(frozen=True)
class ParameterRepeatability:
    """Repeatability of one parameter over R runs (values and uncertainties in its units)."""

    name: str
    values: tuple[float, ...]
    uncertainties: tuple[float, ...]
    spread: float
    std: float
    chi2: float
    dof: int
    p_value: float
    birge_ratio: float
    pooled: float
    pooled_u: float

    def to_dict(self) -> dict[str, Any]:
        return {
            "values": list(self.values), "uncertainties": list(self.uncertainties),
            "spread": self.spread, "std": self.std, "chi2": self.chi2, "dof": self.dof,
            "p_value": self.p_value, "birge_ratio": self.birge_ratio,
            "pooled": self.pooled, "pooled_u": self.pooled_u,
        }


def repeatability_of(name: str, values: Sequence[float], uncertainties: Sequence[float]
                     ) -> ParameterRepeatability:
    """Spread, chi-square consistency and the inflated inverse-variance pooled value."""
    v = np.asarray(values, dtype=np.float64)
    u = np.asarray(uncertainties, dtype=np.float64)
    if v.size == 0 or v.shape != u.shape:
        raise InputError(f"{name}: expected as many uncertainties as values (at least one)")
    if not (np.all(np.isfinite(v)) and np.all(np.isfinite(u))):
        raise InputError(f"{name}: values and uncertainties must be finite")
    if np.any(u <= 0):
        # a noise-free run has no scatter of its own; pool it unweighted
        u = np.full_like(v, max(float(np.max(u)), 1e-300))
    w = 1.0 / u**2
    mean = float(np.sum(w * v) / np.sum(w))
    internal = float(1.0 / math.sqrt(float(np.sum(w))))
    dof = int(v.size - 1)
    chi2 = float(np.sum(w * (v - mean) ** 2))
    p_value = float(sps.chi2.sf(chi2, dof)) if dof > 0 else 1.0
    birge = math.sqrt(chi2 / dof) if dof > 0 else 1.0
    return ParameterRepeatability(
        name=name, values=tuple(map(float, v)), uncertainties=tuple(map(float, u)),
        spread=float(np.ptp(v)), std=float(np.std(v, ddof=1)) if dof > 0 else 0.0,
        chi2=chi2, dof=dof, p_value=p_value, birge_ratio=birge,
        pooled=mean, pooled_u=internal * max(1.0, birge),
    )


@dataclass(frozen=True)
class Repeatability:
    """Repeatability of an axis's tracked parameters over its runs."""

    runs: int
    parameters: dict[str, ParameterRepeatability]

    def to_dict(self) -> dict[str, Any]:
        return {"runs": self.runs,
                "parameters": {k: p.to_dict() for k, p in self.parameters.items()}}


def repeatability(results: Sequence[FitResult]) -> Repeatability:
    """Repeatability over fits of the same axis; Δα is pooled only over runs whose mounting
    matches the first run's (a reversal mounting measures another sum of the Δα parts)."""
    if not results:
        raise InputError("repeatability: no runs")
    params: dict[str, ParameterRepeatability] = {}
    for name in TRACKED:
        chosen = results
        if name == "misalignment_deg":
            chosen = [r for r in results if r.misalignment_measures
                      == results[0].misalignment_measures]
        params[name] = repeatability_of(name, [r.value(name) for r in chosen],
                                        [r.uncertainty(name) for r in chosen])
    params["scale_mps2_per_code"] = repeatability_of(
        "scale_mps2_per_code", [r.value("scale_mps2_per_code") for r in results],
        [r.uncertainty("scale_mps2_per_code") for r in results])
    return Repeatability(len(results), params)


def pooled_parameters(rep: Repeatability, results: Sequence[FitResult]) -> dict[str, float]:
    """The pooled estimate under docs/design.md names: residual RMS over all rows of all runs,
    ``n`` the rows of all runs, the condition number of the worst run."""
    out: dict[str, float] = {}
    for name in ("bias_mps2", "scale_mps2_per_code", "scale_error_ppm", "misalignment_deg"):
        p = rep.parameters[name]
        out[name] = p.pooled
        out[name + "_u"] = p.pooled_u
    n = sum(r.n for r in results)
    out["residual_rms_mps2"] = math.sqrt(sum(r.residual_rms_mps2**2 * r.n for r in results) / n)
    out["n"] = n
    out["condition_number"] = max(r.condition_number for r in results)
    return out
