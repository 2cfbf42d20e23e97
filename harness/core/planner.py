"""The sweep planner: the plan that meets target uncertainties of the passport numbers in the
least station time, predicted from the chain's noise model and the table's motion.

What is predicted, per axis of the plate and passport number (``bias_mps2``,
``scale_error_ppm``, ``misalignment_deg``):

- the noise of a position's mean code (:func:`harness.core.chainnoise.position_mean_sigma_codes`:
  the ADXL203's noise through its filter and the ADS1100's averaging, correlations between
  conversions, rounding);
- the per-run Cramér–Rao bound of the exact estimator for the plan's angles (the design
  diagnostics of :func:`harness.core.fit.fit` on noise-free codes; the acceptance's uncertainties
  match it, ``benchmarks/bench_efficiency.py``);
- the pooled uncertainty of R runs: ``CRB/√R`` times the Birge inflation ``max(1, √(χ²/(R−1)))``
  the repeatability pooling applies, taken at a quantile: with ``confidence`` c for the whole
  plate and k targeted numbers on it, each number is planned at quantile ``c^(1/k)`` (numbers
  treated as independent, which errs on the safe side);
- the station time (:func:`harness.core.stationtime.predicted`).

What is searched: every data rate of the ADS1100, the number of positions N from the spec's
``convergence.min_positions`` up (the acceptance's convergence check needs them; fewer would
pass it whatever the data), two angle families inside the table's travel — ``uniform`` (N
evenly spaced angles, one monotonic sweep) and ``clustered`` (N/3 angles 1° apart at each end
and at the middle of the travel, the near-D-optimal design of a 90° table: most of the
information on bias, scale and misalignment lies at 0°, 45° and 90°) — and for each the fewest
samples per position that meet the targets and keep the acceptance's noise-dependent checks
(residual RMS, compensation RMS, repeatability spread) within the spec's limits for an in-spec
unit with probability 1 − ``MAX_CHECK_FALSE_REJECT`` each. What is kept as the station file
says: the number of runs (the acceptance's repeatability check needs them), the mountings (each
change is an operator prompt and ``REMOUNT_S`` of station time), the settling time and the ADC
mode; a station that sweeps up and down (against drift aliasing) gets up-and-down proposals.

A proposal is confirmed by :func:`harness.station.plansim.simulate`, which runs it as a full
simulated acceptance through the real drivers, for comparing predicted and achieved
uncertainties and station time.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cache
from typing import Any

import numpy as np

# scipy is imported by the functions that use it: it costs a third of a second, which
# `harness --help` and every usage error would otherwise pay
from harness.core.chainnoise import position_mean_sigma_codes
from harness.core.configtypes import PlanConfig, ProductSpec, StationConfig, TableConfig
from harness.core.errors import HarnessError, InputError
from harness.core.fit import fit
from harness.core.model import (
    ADS1100_MIN_CODE,
    STANDARD_GRAVITY_MPS2,
    nominal_scale_mps2_per_code,
    predict_codes,
)
from harness.core.stationtime import StationTime, channels_per_bus, physical_minimum, predicted

#: The passport numbers a target can be set for, with their units.
NUMBERS: dict[str, str] = {"bias_mps2": "m/s^2", "scale_error_ppm": "ppm",
                           "misalignment_deg": "deg"}
DATA_RATES_SPS: tuple[int, ...] = tuple(sorted(ADS1100_MIN_CODE))
MAX_SAMPLES = 4096
#: Largest predicted probability that the convergence check rejects an in-spec unit: the check
#: compares the last prefixes of each run with the final estimate, so a design whose last
#: positions carry much of the information (few points per cluster) makes it reject noise.
MAX_CONVERGENCE_FALSE_REJECT = 0.002
#: The same budget for each of the other checks whose outcome depends on the plan's noise
#: level: residual RMS, compensation RMS (the held-out run), the repeatability spread.
MAX_CHECK_FALSE_REJECT = 0.002
MAX_POSITIONS = 181
CLUSTER_STEP_DEG = 1.0
#: The paper's plan: 0…90° in 1° steps, 16 samples (2 s at 8 SPS) per position.
PAPER_ANGLES_DEG: tuple[float, ...] = tuple(float(a) for a in range(91))
PAPER_SAMPLES = 16
PAPER_DATA_RATE_SPS = 8


@dataclass(frozen=True)
class Targets:
    """Target standard uncertainties of the pooled passport numbers; None: no target."""

    bias_mps2: float | None = None
    scale_error_ppm: float | None = None
    misalignment_deg: float | None = None

    def __post_init__(self) -> None:
        for name, value in self.items():
            if not (math.isfinite(value) and value > 0):
                raise InputError(f"target {name}_u {value!r}: expected a positive number")

    def items(self) -> list[tuple[str, float]]:
        return [(n, v) for n in NUMBERS if (v := getattr(self, n)) is not None]

    def __bool__(self) -> bool:
        return bool(self.items())

    def to_dict(self) -> dict[str, float]:
        return {f"{n}_u": v for n, v in self.items()}


@dataclass(frozen=True)
class Design:
    """A candidate plan: angles in order, samples per position and data rate."""

    family: str
    angles_deg: tuple[float, ...]
    samples: int
    data_rate_sps: int

    @property
    def positions(self) -> int:
        return len(self.angles_deg)


@dataclass(frozen=True)
class Proposal:
    """A design with what is predicted for it on the station."""

    design: Design
    runs: int
    mountings: tuple[str, ...]
    settle_s: float
    adc_mode: str
    #: pooled uncertainty per number, worst axis of the plate: at the planning quantile, and
    #: the expected (mean) value
    u: dict[str, float]
    u_mean: dict[str, float]
    station_time: StationTime
    minimum: StationTime
    #: the noise-dependent checks' predicted values for an in-spec unit (:func:`check_values`)
    checks: dict[str, float] = field(default_factory=dict)

    def plan_table(self) -> dict[str, Any]:
        """The station file's ``[plan]`` table for this proposal."""
        return {"kind": "list", "angles_deg": list(self.design.angles_deg),
                "samples": self.design.samples, "settle_s": self.settle_s,
                "adc_mode": self.adc_mode}

    def meets(self, targets: Targets) -> bool:
        return all(self.u[n] <= t * (1.0 + 1e-9) for n, t in targets.items())

    def to_dict(self) -> dict[str, Any]:
        d = self.design
        return {"family": d.family, "positions": d.positions, "angles_deg": list(d.angles_deg),
                "samples": d.samples, "data_rate_sps": d.data_rate_sps,
                "dwell_s": d.samples / d.data_rate_sps, "runs": self.runs,
                "mountings": list(self.mountings), "settle_s": self.settle_s,
                "adc_mode": self.adc_mode, "predicted_u": dict(self.u),
                "predicted_u_mean": dict(self.u_mean),
                "station_time_s": self.station_time.total_s,
                "station_time": self.station_time.to_dict(),
                "minimum_s": self.minimum.total_s, "predicted_checks": dict(self.checks),
                "plan": self.plan_table()}


@dataclass(frozen=True)
class PlanResult:
    """The planner's answer: the proposal, the paper's plan on the same station, and what was
    searched."""

    targets: Targets
    targets_from: str
    confidence: float
    quantile: float
    proposal: Proposal
    #: the paper's plan as published (16 samples at 8 SPS), or, when that misses the targets,
    #: the paper's sweep with the samples that meet them
    paper: Proposal
    #: the paper's sweep with the fewest samples that meet the targets (None: none does)
    paper_fitted: Proposal | None
    considered: int
    best_per_rate: dict[int, Proposal | None]
    constraints: dict[str, Any] = field(default_factory=dict)

    @property
    def speedup_vs_paper(self) -> float:
        """Predicted station time of the paper's plan / the proposal's."""
        return self.paper.station_time.total_s / self.proposal.station_time.total_s

    @property
    def speedup_vs_paper_fitted(self) -> float | None:
        """Predicted station time of the paper's sweep with a dwell fitted to the targets /
        the proposal's: what the choice of angles and data rate alone gains."""
        if self.paper_fitted is None:
            return None
        return self.paper_fitted.station_time.total_s / self.proposal.station_time.total_s

    def to_dict(self) -> dict[str, Any]:
        return {"targets": self.targets.to_dict(), "targets_from": self.targets_from,
                "confidence": self.confidence, "quantile_per_number": self.quantile,
                "constraints": dict(self.constraints), "proposal": self.proposal.to_dict(),
                "paper": self.paper.to_dict(), "paper_meets_targets":
                self.paper.meets(self.targets),
                "predicted_speedup_vs_paper": self.speedup_vs_paper,
                "paper_dwell_fitted": None if self.paper_fitted is None
                else self.paper_fitted.to_dict(),
                "predicted_speedup_vs_paper_dwell_fitted": self.speedup_vs_paper_fitted,
                "considered": self.considered,
                "best_per_data_rate": {str(k): None if v is None else v.to_dict()
                                       for k, v in self.best_per_rate.items()}}


# ---------------------------------------------------------------------------------------------
# Statistics of the pooled uncertainty


def birge_quantile(runs: int, q: float) -> float:
    """Quantile ``q`` of the pooling's inflation ``max(1, √(χ²_{R−1}/(R−1)))`` over R runs."""
    from scipy import stats

    if runs < 2:
        return 1.0
    dof = runs - 1
    return max(1.0, math.sqrt(float(stats.chi2.ppf(q, dof)) / dof))


def birge_mean(runs: int) -> float:
    """Expected inflation ``E[max(1, √(χ²_{R−1}/(R−1)))]`` over R runs."""
    from scipy import integrate, stats

    if runs < 2:
        return 1.0
    dof = runs - 1
    below = float(stats.chi2.cdf(dof, dof))
    above, _ = integrate.quad(lambda x: math.sqrt(x / dof) * stats.chi2.pdf(x, dof),
                              dof, math.inf)
    return below + float(above)


# ---------------------------------------------------------------------------------------------
# Designs


def uniform_angles(lo_deg: float, hi_deg: float, n: int) -> tuple[float, ...]:
    """``n`` angles evenly spaced from ``lo_deg`` to ``hi_deg`` inclusive, rounded to 1e-6°."""
    return tuple(round(float(a), 6) for a in np.linspace(lo_deg, hi_deg, n))


def clustered_angles(lo_deg: float, hi_deg: float, n: int,
                     step_deg: float = CLUSTER_STEP_DEG) -> tuple[float, ...] | None:
    """``n`` (a multiple of 3) angles in three clusters ``step_deg`` apart: rising from
    ``lo_deg``, around the middle, falling to ``hi_deg``; one monotonic sweep. None if the
    clusters would overlap on this travel."""
    if n % 3:
        return None
    m = n // 3
    width = (m - 1) * step_deg
    mid = 0.5 * (lo_deg + hi_deg)
    first = [lo_deg + i * step_deg for i in range(m)]
    middle = [mid - width / 2 + i * step_deg for i in range(m)]
    last = [hi_deg - width + i * step_deg for i in range(m)]
    if not (first[-1] < middle[0] and middle[-1] < last[0]):
        return None
    return tuple(round(a, 6) for a in (*first, *middle, *last))


@dataclass(frozen=True)
class _Chain:
    """What the noise of one axis depends on."""

    vdd_v: float
    sensitivity_v_per_g: float
    pga: int
    phase_deg: float


def _chains(cfg: StationConfig) -> list[_Chain]:
    """Distinct axis set-ups of the plate (first mounting's phase: the passport numbers are
    those of the first mounting)."""
    first = cfg.mountings[0]
    seen: dict[_Chain, None] = {}
    for slot in cfg.slots:
        for a in slot.axes:
            seen[_Chain(a.vdd_v, a.sensitivity_v_per_g, a.pga, a.phase_deg[first])] = None
    if not seen:
        raise InputError(f"{cfg.source}: slot: the plate has no axes to plan for")
    return list(seen)


@cache
def _unit_crb(angles_deg: tuple[float, ...], phase_deg: float, k0: float, g: float
              ) -> dict[str, float]:
    """Per-run CRB of the three numbers for 1 code of noise on each position's mean."""
    a = np.asarray(angles_deg, float)
    codes = predict_codes(a, bias_mps2=0.0, scale_mps2_per_code=k0, misalignment_deg=0.0,
                          g_mps2=g, phase_deg=phase_deg)
    r = fit(a, codes, k0_mps2_per_code=k0, g_mps2=g, phase_deg=phase_deg, noise_code_std=1.0)
    p = r.design.predicted_std
    return {"bias_mps2": p["bias_mps2"],
            "scale_error_ppm": p["scale_mps2_per_code"] / k0 * 1e6,
            "misalignment_deg": p["misalignment_deg"]}


def _chain_terms(design: Design, c: _Chain, g_mps2: float
                 ) -> tuple[float, float, dict[str, float]]:
    """(k0 in m/s² per code, σ of a position's mean code, per-run CRB per code of noise) of
    one axis set-up under ``design``."""
    k0 = nominal_scale_mps2_per_code(vdd_v=c.vdd_v, sensitivity_v_per_g=c.sensitivity_v_per_g,
                                     data_rate_sps=design.data_rate_sps, pga=c.pga)
    sigma = position_mean_sigma_codes(design.data_rate_sps, design.samples, vdd_v=c.vdd_v,
                                      sensitivity_v_per_g=c.sensitivity_v_per_g, pga=c.pga)
    return k0, sigma, _unit_crb(design.angles_deg, c.phase_deg, k0, g_mps2)


def convergence_false_reject(angles_deg: tuple[float, ...], chains: Sequence[_Chain],
                             spec: ProductSpec, runs: int, axes_per_unit: int,
                             g_mps2: float = STANDARD_GRAVITY_MPS2) -> float:
    """Predicted probability (union bound) that the convergence check rejects an in-spec unit
    measured with these angles: a prefix of n ≥ the limit positions differs from the final
    estimate by a Gaussian of variance CRB_n² − CRB_N² (nested least squares), and the check
    fails when that exceeds ``tolerance_u`` final uncertainties, for any number, run or axis.
    Noise-free of the noise level: both sides scale with it."""
    from scipy import stats

    n_all = len(angles_deg)
    limit = spec.convergence_limit(n_all)
    tol = spec.convergence_tolerance_u
    per_axis = 0.0
    for c in chains:
        k0 = nominal_scale_mps2_per_code(vdd_v=c.vdd_v, sensitivity_v_per_g=c.sensitivity_v_per_g,
                                         data_rate_sps=8, pga=c.pga)
        final = _unit_crb(angles_deg, c.phase_deg, k0, g_mps2)
        p_axis = 0.0
        for n in range(max(limit, 3), n_all):
            try:
                prefix = _unit_crb(angles_deg[:n], c.phase_deg, k0, g_mps2)
            except HarnessError:  # a prefix that does not identify the numbers: always outside
                return 1.0
            for name in NUMBERS:
                extra = prefix[name] ** 2 - final[name] ** 2
                if extra > 0:
                    p_axis += 2.0 * float(stats.norm.sf(tol * final[name] / math.sqrt(extra)))
        per_axis = max(per_axis, p_axis)
    return min(1.0, per_axis * runs * axes_per_unit)


def predict_u(design: Design, chains: Sequence[_Chain], runs: int, g_mps2: float,
              inflation: float) -> dict[str, float]:
    """Pooled uncertainty of each number over ``runs`` runs, worst axis, times
    ``inflation``."""
    worst = dict.fromkeys(NUMBERS, 0.0)
    for c in chains:
        _, sigma, crb = _chain_terms(design, c, g_mps2)
        for n in NUMBERS:
            worst[n] = max(worst[n], sigma * crb[n] / math.sqrt(runs) * inflation)
    return worst


# ---------------------------------------------------------------------------------------------
# The acceptance's other noise-dependent checks


@cache
def _range_quantile(runs: int, p: float) -> float:
    """Quantile ``1 − p`` of the range of ``runs`` standard normal values."""
    from scipy import stats

    return float(stats.studentized_range.ppf(1.0 - p, runs, 1e5))


@cache
def _rms_quantile(n: int, dof: int, p: float) -> float:
    """Quantile ``1 − p`` of √(χ²_dof / n): the RMS of n residuals with dof degrees of
    freedom, in units of the noise σ."""
    from scipy import stats

    return math.sqrt(float(stats.chi2.ppf(1.0 - p, dof)) / n)


def check_values(design: Design, chains: Sequence[_Chain], runs: int, axes_per_unit: int,
                 g_mps2: float) -> dict[str, float]:
    """What the noise-dependent checks will show for an in-spec unit, at the quantile that a
    whole unit stays within with probability 1 − :data:`MAX_CHECK_FALSE_REJECT` per check
    (union bound over runs, axes and numbers): the worst residual RMS and compensated RMS
    (m/s²), and the repeatability spread per number (its units)."""
    n = design.positions
    p_runs = MAX_CHECK_FALSE_REJECT / (runs * axes_per_unit)
    p_spread = MAX_CHECK_FALSE_REJECT / (len(NUMBERS) * axes_per_unit)
    out = dict.fromkeys(("residual_rms_mps2", "compensation_rms_mps2",
                         *(f"repeatability_{name}" for name in NUMBERS)), 0.0)
    for c in chains:
        k0, sigma, crb = _chain_terms(design, c, g_mps2)
        noise_mps2 = sigma * k0
        out["residual_rms_mps2"] = max(out["residual_rms_mps2"],
                                       noise_mps2 * _rms_quantile(n, n - 3, p_runs))
        # the held-out run against parameters pooled from the others: its own noise plus
        # their error, spread over its n positions (3 parameters from (runs − 1)·n rows)
        comp = noise_mps2 * math.sqrt(1.0 + 3.0 / max(1, (runs - 1) * n))
        out["compensation_rms_mps2"] = max(out["compensation_rms_mps2"],
                                           comp * _rms_quantile(n, n, p_runs))
        for name in NUMBERS:
            key = f"repeatability_{name}"
            out[key] = max(out[key], sigma * crb[name] * _range_quantile(runs, p_spread))
    return out


def checks_ok(values: dict[str, float], spec: ProductSpec) -> bool:
    """The predicted check values are within the spec's limits."""
    lim = spec.limits
    return (values["residual_rms_mps2"] <= lim["residual_rms_mps2"].limit
            and values["compensation_rms_mps2"] <= spec.compensation_rms_mps2
            and all(values[f"repeatability_{n}"] <= lim[f"repeatability_{n}"].limit
                    for n in NUMBERS))


# ---------------------------------------------------------------------------------------------
# The search


@dataclass(frozen=True)
class _Station:
    """What the planner needs from a station file."""

    table: TableConfig
    runs: int
    mountings: tuple[str, ...]
    settle_s: float
    adc_mode: str
    channels: int
    chains: tuple[_Chain, ...]
    g_mps2: float
    axes_per_unit: int
    spec: ProductSpec
    #: the station sweeps up and down (0→90→0): a line's choice against drift aliasing, kept
    up_down: bool = False
    #: channels on the busiest I2C bus (each bus has its own reader); None: all on one
    channels_per_bus: int | None = None


def _station(cfg: StationConfig, spec: ProductSpec) -> _Station:
    if cfg.table is None:
        raise InputError(f"{cfg.source}: table: missing (the planner needs the table's travel "
                         "min_deg/max_deg, max_speed_deg_s and accel_deg_s2)")
    channels = sum(len(s.axes) for s in cfg.slots)
    if cfg.runs < 2:
        raise InputError(f"{cfg.source}: runs: the acceptance needs at least 2 runs for its "
                         f"repeatability check, got {cfg.runs}")
    return _Station(cfg.table, cfg.runs, cfg.mountings, cfg.plan.settle_s, cfg.plan.adc_mode,
                    channels, tuple(_chains(cfg)), cfg.g_mps2,
                    max(len(s.axes) for s in cfg.slots), spec,
                    cfg.plan.kind == "up-down",
                    channels_per_bus(s.bus for s in cfg.slots for _ in s.axes))


def _proposal(st: _Station, design: Design, inflation: float, mean_inflation: float
              ) -> Proposal:
    plan = PlanConfig("list", design.angles_deg, design.samples, st.settle_s, st.adc_mode)
    t = predicted(plan, runs=st.runs, data_rate_sps=design.data_rate_sps, table=st.table,
                  channels=st.channels, mountings=st.mountings,
                  channels_per_bus=st.channels_per_bus)
    m = physical_minimum(design.angles_deg, runs=st.runs, samples=design.samples,
                         data_rate_sps=design.data_rate_sps, settle_s=st.settle_s,
                         table=st.table, mountings=st.mountings)
    return Proposal(design, st.runs, st.mountings, st.settle_s, st.adc_mode,
                    predict_u(design, st.chains, st.runs, st.g_mps2, inflation),
                    predict_u(design, st.chains, st.runs, st.g_mps2, mean_inflation), t, m,
                    check_values(design, st.chains, st.runs, st.axes_per_unit, st.g_mps2))


def _fewest_samples(st: _Station, family: str, angles: tuple[float, ...], rate: int,
                    targets: Targets, inflation: float) -> int | None:
    """Fewest samples per position meeting every target (the uncertainty falls with the
    samples), or None if even MAX_SAMPLES does not."""
    def ok(n: int) -> bool:
        design = Design(family, angles, n, rate)
        u = predict_u(design, st.chains, st.runs, st.g_mps2, inflation)
        return (all(u[name] <= t for name, t in targets.items())
                and checks_ok(check_values(design, st.chains, st.runs, st.axes_per_unit,
                                           st.g_mps2), st.spec))

    if not ok(MAX_SAMPLES):
        return None
    lo, hi = 1, MAX_SAMPLES
    while lo < hi:
        mid = (lo + hi) // 2
        if ok(mid):
            hi = mid
        else:
            lo = mid + 1
    return lo


def _families(table: TableConfig, n: int, up_down: bool = False
              ) -> list[tuple[str, tuple[float, ...]]]:
    """The candidate angle sequences of ``n`` positions. Up and down, the ``m`` distinct
    angles are swept there and back without repeating the last (2m − 1 positions), as a
    station file's ``up-down`` plan does."""
    if up_down:
        if n % 2 == 0:
            return []
        m = (n + 1) // 2
        return [(f"{family}-up-down", (*a, *a[-2::-1]))
                for family, a in _families(table, m)]
    out: list[tuple[str, tuple[float, ...]]] = [
        ("uniform", uniform_angles(table.min_deg, table.max_deg, n))]
    clustered = clustered_angles(table.min_deg, table.max_deg, n)
    if clustered is not None:
        out.append(("clustered", clustered))
    return out


def paper_design(table: TableConfig) -> Design:
    """The paper's plan, if the table can do it (0…90° in 1° steps, 16 samples at 8 SPS)."""
    if table.min_deg > 0.0 or table.max_deg < 90.0:
        raise InputError(f"table: the paper's plan needs 0…90°, the table travels "
                         f"[{table.min_deg:g}, {table.max_deg:g}]°")
    return Design("paper", PAPER_ANGLES_DEG, PAPER_SAMPLES, PAPER_DATA_RATE_SPS)


def plan(cfg: StationConfig, spec: ProductSpec, targets: Targets | None = None, *,
         confidence: float = 0.9, rates: Sequence[int] = DATA_RATES_SPS,
         max_positions: int = MAX_POSITIONS) -> PlanResult:
    """The least-time plan meeting ``targets`` on the station of ``cfg`` (see the module
    docstring). Without targets, the paper's plan's own predicted uncertainties are the
    targets: the same passport precision in the least time."""
    if not 0.0 < confidence < 1.0:
        raise InputError(f"confidence {confidence!r}: expected a probability in (0, 1)")
    bad = [r for r in rates if r not in DATA_RATES_SPS]
    if bad or not rates:
        raise InputError(f"data rates {list(rates)}: expected some of 8, 16, 32, 128")
    st = _station(cfg, spec)
    paper = paper_design(st.table)
    targets_from = "given"
    if not targets:
        targets_from = "the paper's plan"
    # every targeted number of every axis on the plate meets its target with probability
    # ≥ confidence (without targets, all three numbers are targeted)
    numbers = sum(len(s.axes) for s in cfg.slots) * (len(targets.items()) if targets
                                                     else len(NUMBERS))
    quantile = confidence ** (1.0 / numbers)
    inflation = birge_quantile(st.runs, quantile)
    mean_inflation = birge_mean(st.runs)
    paper_p = _proposal(st, paper, inflation, mean_inflation)
    if not targets:
        targets = Targets(**paper_p.u)
    # the paper's sweep with just the samples the targets need (more or fewer than its 16)
    fitted = _fewest_samples(st, "paper", paper.angles_deg, PAPER_DATA_RATE_SPS, targets,
                             inflation)
    paper_fitted = None if fitted is None else _proposal(
        st, Design("paper-dwell-fitted", paper.angles_deg, fitted, PAPER_DATA_RATE_SPS),
        inflation, mean_inflation)
    if not paper_p.meets(targets) and paper_fitted is not None:
        # the published plan misses the targets: compare with the paper's sweep that meets them
        paper_p = paper_fitted
    lo_n = spec.convergence_min_positions
    hi_n = max(lo_n, max_positions if not st.up_down else 2 * max_positions - 1)
    best: Proposal | None = None
    per_rate: dict[int, Proposal | None] = dict.fromkeys(sorted(rates))
    considered = 0
    for rate in sorted(rates):
        for n in range(lo_n, hi_n + 1):
            for family, angles in _families(st.table, n, st.up_down):
                if convergence_false_reject(angles, st.chains, spec, st.runs, st.axes_per_unit,
                                            st.g_mps2) > MAX_CONVERGENCE_FALSE_REJECT:
                    continue
                samples = _fewest_samples(st, family, angles, rate, targets, inflation)
                considered += 1
                if samples is None:
                    continue
                p = _proposal(st, Design(family, angles, samples, rate), inflation,
                              mean_inflation)
                cur = per_rate[rate]
                if cur is None or p.station_time.total_s < cur.station_time.total_s:
                    per_rate[rate] = p
                if best is None or p.station_time.total_s < best.station_time.total_s:
                    best = p
    if best is None:
        raise InputError(f"no plan of at most {hi_n} positions and {MAX_SAMPLES} samples per "
                         f"position meets the targets {targets.to_dict()} on this station")
    constraints = {"runs": st.runs, "mountings": list(st.mountings), "min_positions": lo_n,
                   "max_positions": hi_n, "settle_s": st.settle_s, "adc_mode": st.adc_mode,
                   "table": dataclasses.asdict(st.table), "channels": st.channels}
    return PlanResult(targets, targets_from, confidence, quantile, best, paper_p,
                      paper_fitted, considered, per_rate, constraints)
