"""From an axis's runs to its passport numbers: per-run fits, convergence, repeatability, pooled
values, and the joint reversal fit when the runs used more than one mounting."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from harness.core.errors import DesignError, InputError
from harness.core.fit import FitResult, Mounting, Sweep, fit, make_sweep
from harness.core.stats import (
    Convergence,
    Repeatability,
    convergence,
    pooled_parameters,
    repeatability,
)


@dataclass(frozen=True)
class RunData:
    """The rows of one run of one axis (arrays in row order); ``run`` is the run's number as
    people read it — from 1 on a station (the journal's 0-based index + 1), the CSV's label in
    ``harness fit`` — and is what messages, passports and pages show."""

    run: int
    angle_deg: Sequence[float] | npt.NDArray[np.float64]
    code: Sequence[float] | npt.NDArray[np.float64]
    phase_deg: Sequence[float] | npt.NDArray[np.float64] | float = 0.0
    t_s: Sequence[float] | npt.NDArray[np.float64] | None = None
    code_std: Sequence[float] | npt.NDArray[np.float64] | None = None
    mounting: Sequence[str] | str | None = None


@dataclass(frozen=True)
class FitOptions:
    """How every run is fitted: method, optional terms, convergence tolerance."""

    k0_mps2_per_code: float
    g_mps2: float
    method: str = "exact"
    k2: bool = False
    drift: bool = False
    loss: str = "linear"
    tolerance_u: float = 1.0
    mountings: Mapping[str, Mounting] | None = None


@dataclass(frozen=True)
class AxisAnalysis:
    """Everything a passport says about one axis."""

    runs: tuple[int, ...]
    fits: tuple[FitResult, ...]
    convergence: tuple[Convergence, ...]
    repeatability: Repeatability
    pooled: dict[str, float]
    joint: FitResult | None

    @property
    def converged_at(self) -> int | None:
        """The worst run's convergence point (None if any run never converged)."""
        points = [c.converged_at for c in self.convergence]
        return None if any(p is None for p in points) else max(p for p in points if p)

    def to_dict(self, *, traces: bool = False) -> dict[str, Any]:
        """docs/design.md names; ``traces`` adds each run's convergence trace and its residuals
        (m/s², in row order) for reports."""
        runs = []
        for run, f, c in zip(self.runs, self.fits, self.convergence, strict=True):
            entry = {"run": run, **f.to_dict(), "converged_at": c.converged_at}
            if traces:
                k = f.values["scale_mps2_per_code"]
                entry["residuals_mps2"] = [float(r * k) for r in f.residuals_code]
            runs.append(entry)
        conv: dict[str, Any] = {
            "converged_at": self.converged_at,
            "tolerance_u": self.convergence[0].tolerance_u,
            "per_run": [c.to_dict() if traces else
                        {"converged_at": c.converged_at, "tolerance": c.tolerance}
                        for c in self.convergence],
        }
        out: dict[str, Any] = {
            "runs": runs,
            "pooled": dict(self.pooled),
            "repeatability": self.repeatability.to_dict(),
            "convergence": conv,
            "design": self.fits[0].design.to_dict(self.fits[0].names),
        }
        if self.joint is not None:
            out["reversal"] = self.joint.to_dict()
        return out


def _sweep(data: RunData, opts: FitOptions) -> Sweep:
    return make_sweep(data.angle_deg, data.code, phase_deg=data.phase_deg, t_s=data.t_s,
                      code_std=data.code_std, mounting=data.mounting, mountings=opts.mountings)


def analyze_axis(axis: str, runs: Sequence[RunData], opts: FitOptions) -> AxisAnalysis:
    """Fit each run, trace its convergence, and pool the runs; errors name the axis and run."""
    if not runs:
        raise InputError(f"axis {axis}: no runs")
    fits: list[FitResult] = []
    convs: list[Convergence] = []
    for data in runs:
        try:
            sweep = _sweep(data, opts)
            result = fit(data.angle_deg, data.code, k0_mps2_per_code=opts.k0_mps2_per_code,
                         g_mps2=opts.g_mps2, phase_deg=data.phase_deg, t_s=data.t_s,
                         code_std=data.code_std, mounting=data.mounting,
                         mountings=opts.mountings, method=opts.method, k2=opts.k2,
                         drift=opts.drift, loss=opts.loss)
            if len(result.mountings) > 1:
                raise InputError("one run must use one mounting")
            convs.append(convergence(sweep, result, tolerance_u=opts.tolerance_u))
        except (InputError, DesignError) as exc:
            raise type(exc)(f"axis {axis}, run {data.run}: {exc}") from None
        fits.append(result)
    rep = repeatability(fits)
    joint = None
    if len({f.mountings[0] for f in fits}) > 1:
        joint = _joint(axis, runs, opts)
    return AxisAnalysis(tuple(d.run for d in runs), tuple(fits), tuple(convs), rep,
                        pooled_parameters(rep, fits), joint)


def _joint(axis: str, runs: Sequence[RunData], opts: FitOptions) -> FitResult:
    def cat(values: list[Any]) -> Any:
        return np.concatenate([np.broadcast_to(np.asarray(v, dtype=object), (len(d.code),))
                               for v, d in zip(values, runs, strict=True)])

    labels: list[str] = []
    for d in runs:
        if d.mounting is None or isinstance(d.mounting, str):
            labels += [d.mounting or "A"] * len(d.code)
        else:
            labels += [str(m) for m in d.mounting]
    t = None if any(d.t_s is None for d in runs) else cat([d.t_s for d in runs]).astype(float)
    std = (None if any(d.code_std is None for d in runs)
           else cat([d.code_std for d in runs]).astype(float))
    try:
        return fit(cat([d.angle_deg for d in runs]).astype(float),
                   cat([d.code for d in runs]).astype(float),
                   k0_mps2_per_code=opts.k0_mps2_per_code, g_mps2=opts.g_mps2,
                   phase_deg=cat([d.phase_deg for d in runs]).astype(float), t_s=t,
                   code_std=std, mounting=labels,
                   mountings=opts.mountings, method="nonlinear" if opts.method == "nonlinear"
                   else "exact", k2=opts.k2, drift=opts.drift, loss=opts.loss)
    except (InputError, DesignError) as exc:
        raise type(exc)(f"axis {axis}, joint reversal fit: {exc}") from None
