"""One simulated unit with model-breaking effects through the whole acceptance chain, and the
judgement of its verdict against the unit's truth (see docs/robustness.md).

The chain is the one ``harness accept --sim`` wires — Zaber ASCII driver and stage simulator,
ADS1100 drivers on a simulated I2C bus, ADXL203 models, journal, passport with the product
spec's checks — with two differences that change no sample: the stage is reached through the
simulator's in-memory serial transport instead of a pty, and fsync is skipped while the plate
runs (durability is not under test; see :func:`no_fsync`).

**Truth.** What the unit *is*, from its simulated parameters, never from the measurement:

- bias, scale error and misalignment of each axis: :func:`drivers.sim.units.equivalent_linear`
  (cross-axis sensitivity folded in: in the tilt plane it is indistinguishable from a rotation of
  the sensitive axis, and the folded values are what compensation needs); with a time-varying
  offset (linear drift, tempco × a thermal cycle) the bias is judged at every position's sample
  window — in spec if it stays within 80 % of the limit throughout, out of spec if it is beyond
  120 % throughout — and its excursion (max − min over the whole acceptance) is judged against
  the bias repeatability limit: a unit whose offset wanders by more than the spread the spec
  allows between runs is not stable enough, whether it wanders within a run or across runs;
- the *remainder*: the RMS, over the plan's angles, of what no linear compensation can remove —
  the noise-averaged expected code (second-order nonlinearity K2, stuck ADC bits) minus its best
  fit by [sin θ, cos θ, 1]; judged against the residual RMS limit;
- a stuck ADC bit k changes some code in the ±1 g operating range by 2^k LSB: judged against
  the compensation RMS limit (the unit can read wrong by that much somewhere in its range).

Table angle errors and noise bursts belong to the station and its environment, not to the unit:
they change the measurement, never the truth.

**In spec** = every truth ≤ :data:`IN_SPEC_FRACTION` (80 %) of its limit (the remainder
combined in quadrature with the chain's own residual noise :data:`NOISE_RESIDUAL_RMS_MPS2`);
**out of spec** = some truth ≥ :data:`OUT_OF_SPEC_FRACTION` (120 %) of its limit (a bias: in
every sample window). In between is a gray zone where neither verdict is false. A **false
PASS** is an out-of-spec unit with verdict PASS; a **false FAIL** an in-spec unit with any
other verdict — except a *retest*, which a prototype disturbance check can ask for
(:func:`disturbance_check`): it rejects nothing.

Prototype checks proposed for ``harness/station/decision.py`` (docs/robustness.md, "Proposed code"):
:func:`stuck_bits_check`, :func:`k2_fit_check`, :func:`disturbance_check`.
"""

from __future__ import annotations

import math
import tempfile
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from scipy.special import ndtr

from benchmarks.nofsync import no_fsync
from drivers.base import VirtualClock
from drivers.sim.adxl203 import Adxl203Axis, AxisErrors, NoiseBurst
from drivers.sim.station import SIM_SAMPLES, SIM_SETTLE_S, build_sim_station
from drivers.sim.units import equivalent_linear
from drivers.sim.world import TableAngleError, World
from harness.core.analysis import FitOptions, RunData, analyze_axis
from harness.core.errors import HarnessError
from harness.core.model import STANDARD_GRAVITY_MPS2
from harness.station.accept import run_plate
from harness.station.build import build_station
from harness.station.canonical import canonical_bytes, sha256_hex
from harness.station.config import ProductSpec, load_product_spec, parse_station
from harness.station.journal import read_journal
from harness.station.passport import axis_data
from harness.station.preflight import SIM_SPEC
from tests.journal_helpers import new_signer

#: In spec: every truth at most this fraction of its limit.
IN_SPEC_FRACTION = 0.8
#: Out of spec: some truth at least this fraction of its limit.
OUT_OF_SPEC_FRACTION = 1.2
#: Residual RMS of an ideal unit on the simulated chain (16 samples at 8 SPS per position:
#: measured 0.00055–0.00061 m/s²); the remainder adds to it in quadrature.
NOISE_RESIDUAL_RMS_MPS2 = 0.0006
#: Codes per g_n at 8 SPS, PGA 1, VDD = Vs = 5 V, 1 V/g: 32768/5.
CODES_PER_G = 32768.0 / 5.0
#: The operating range in which a stuck bit is judged (static tilt: ±1 g plus the bias limit).
OPERATING_RANGE_CODES = math.ceil(CODES_PER_G * 1.0) + 400
G = STANDARD_GRAVITY_MPS2
AXES = ("X", "Y")
PHASES = {"X": 0.0, "Y": 90.0}


# --- the scenario ------------------------------------------------------------------------------


@dataclass(frozen=True)
class StuckBit:
    """Bit ``bit`` (0 = LSB, 15 = sign) of the ADS1100 output register of ``axis`` stuck at
    ``value``."""

    axis: str
    bit: int
    value: int

    def apply(self, codes: np.ndarray) -> np.ndarray:
        raw = np.asarray(codes, dtype=np.int64) & 0xFFFF
        m = 1 << self.bit
        raw = (raw & ~m) | (m if self.value else 0)
        return np.where(raw & 0x8000, raw - 0x10000, raw)


@dataclass(frozen=True)
class ThermalCycle:
    """Sensor temperature 25 °C + amplitude·sin(2π·t/period + phase) (an air-conditioning
    cycle, or with the period of a run, a warm-up that repeats in every run)."""

    amplitude_c: float
    period_s: float
    phase_deg: float = 0.0

    def __call__(self, t_s: float) -> float:
        return 25.0 + self.amplitude_c * math.sin(2.0 * math.pi * t_s / self.period_s
                                                  + math.radians(self.phase_deg))


@dataclass(frozen=True)
class RepeatingRamp:
    """Sensor temperature 25 °C + amplitude·frac((t − start)/period): a warm-up that starts
    afresh every ``period`` — with the period of a run, the same offset ramp in every run."""

    amplitude_c: float
    period_s: float
    start_s: float = 0.0

    def __call__(self, t_s: float) -> float:
        x = (t_s - self.start_s) / self.period_s
        return 25.0 + self.amplitude_c * (x - math.floor(x))


#: Station time from a position of one run to the same position of the next on the simulated
#: Zaber stage (single-shot reading; every run repeats the same timing): the paper's sweep, and
#: the up-and-down sweep 0→90→0.
RUN_PERIOD_S = {"sweep": 298.81842, "up-down": 587.98582}


@dataclass(frozen=True)
class Scenario:
    """A unit (true errors of both axes) and the effects around it."""

    x: AxisErrors = field(default_factory=lambda: AxisErrors(phase_deg=0.0))
    y: AxisErrors = field(default_factory=lambda: AxisErrors(phase_deg=90.0))
    table: TableAngleError | None = None
    bursts: tuple[NoiseBurst, ...] = ()
    stuck: tuple[StuckBit, ...] = ()
    thermal: ThermalCycle | RepeatingRamp | None = None
    seed: int = 0
    plan: str = "sweep"  # or "up-down" (0→90→0): the paper's 1° steps either way

    @property
    def axes(self) -> dict[str, AxisErrors]:
        return {"X": self.x, "Y": self.y}


# --- running it --------------------------------------------------------------------------------


@dataclass(frozen=True)
class Outcome:
    """What the acceptance of one scenario produced."""

    verdict: str
    reason: str
    checks: dict[str, dict[str, Any]]  # "AXIS:name" → the passport's check entry
    pooled: dict[str, dict[str, float]]  # axis → pooled numbers (absent if not analysed)
    sample_times: dict[int, list[float]]  # run → mid-time of each position's sample window
    codes: dict[str, list[int]]  # axis → every raw code of every run, in order
    rows: dict[str, list[RunData]]  # axis → each run's (read-back angle, mean code, time) rows
    stds: dict[str, list[float]]  # axis → each position's sample standard deviation, codes
    angles_deg: tuple[float, ...]  # the plan
    k0_mps2_per_code: dict[str, float]
    wall_s: float

    @property
    def failed(self) -> list[str]:
        return [k for k, c in self.checks.items() if c["verdict"] != "pass"]


_SPEC: ProductSpec | None = None


def product_spec() -> ProductSpec:
    global _SPEC
    if _SPEC is None:
        _SPEC = load_product_spec(SIM_SPEC)
    return _SPEC


def run_scenario(s: Scenario) -> Outcome:
    """Acquire the scenario's unit on a one-unit plate (the paper's plan, 4 runs) and return
    its passport's verdict and checks with what the truth needs from the journal."""
    start = time.perf_counter()
    sim = build_sim_station(n_units=1, seed=s.seed, use_pty=False)
    serial = sim.rigs[0].unit.serial
    for ch in sim.rigs[0].channels:
        errors = s.axes[ch.axis]
        if errors.phase_deg != ch.sensor.errors.phase_deg:
            raise ValueError(f"axis {ch.axis}: phase {errors.phase_deg} ≠ the plate's "
                             f"{ch.sensor.errors.phase_deg}")
        ch.sensor.errors = errors
        ch.sensor.temperature_c = s.thermal
        ch.sensor.noise_bursts = s.bursts
        for st in s.stuck:
            if st.axis == ch.axis:
                ch.chip.stuck_bits_mask |= 1 << st.bit
                if st.value:
                    ch.chip.stuck_bits_value |= 1 << st.bit
                else:
                    ch.chip.stuck_bits_value &= ~(1 << st.bit)
    sim.world.table_error_fn = s.table
    with tempfile.TemporaryDirectory(prefix="robustness_") as tmp, no_fsync():
        root = Path(tmp)
        plan, spec_path = None, SIM_SPEC
        if s.plan != "sweep":
            # the spec's convergence limit is a fraction of the plan, so it fits 181 positions
            plan = {"kind": s.plan, "start_deg": 0.0, "stop_deg": 90.0, "step_deg": 1.0,
                    "samples": SIM_SAMPLES, "settle_s": SIM_SETTLE_S}
        table = sim.station_table(product_spec=str(spec_path), reports_dir=str(root),
                                  plan=plan)
        cfg = parse_station(table, "simulated station", sha256_hex(canonical_bytes(table)), root)
        station = build_station(cfg, [serial], operator=sim.operator,
                                operator_name="simulated operator", sim=sim)
        try:
            outcomes = run_plate(station, load_product_spec(cfg.product_spec), [serial],
                                 "ROBUSTNESS", root, signer=new_signer(simulated=True))
        finally:
            station.close()
        journal = read_journal(outcomes[0].paths.journal)
    doc = outcomes[0].passport
    checks: dict[str, dict[str, Any]] = {}
    pooled: dict[str, dict[str, float]] = {}
    for axis in AXES:
        entry = doc["axes"][axis]
        checks.update({f"{axis}:{c['name']}": c for c in entry["checks"]})
        if "pooled" in entry:
            pooled[axis] = entry["pooled"]
    times: dict[int, list[float]] = {}
    codes: dict[str, list[int]] = {a: [] for a in AXES}
    stds: dict[str, list[float]] = {a: [] for a in AXES}
    for rec in journal.records:
        if rec["type"] == "position":
            ch = rec["channels"]["X"]
            times.setdefault(int(rec["run"]), []).append(
                0.5 * (float(ch["t_first_s"]) + float(ch["t_last_s"])))
            for a in AXES:
                codes[a] += [int(c) for c in rec["channels"][a]["codes"]]
                stds[a].append(float(rec["channels"][a]["std"]))
    k0 = {a: float(v["k0_mps2_per_code"]) for a, v in journal.start["axes"].items()}
    rows = {a: list(d.runs) for a, d in axis_data(journal).items()}
    return Outcome(doc["verdict"], doc["verdict_reason"], checks, pooled, times, codes, rows, stds,
                   tuple(float(a) for a in journal.start["plan"]["angles_deg"]), k0,
                   time.perf_counter() - start)


# --- the truth ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class AxisTruth:
    """What one axis of the unit is (see the module doc)."""

    bias_mps2: tuple[float, ...]  # at every position's sample window, all runs in order
    scale_error_ppm: float
    misalignment_deg: float
    remainder_rms_mps2: float
    stuck_error_mps2: float

    @property
    def bias_excursion_mps2(self) -> float:
        """How far the bias moves during the acceptance: max − min over the sample windows."""
        return max(self.bias_mps2) - min(self.bias_mps2)


def _offset_mps2(errors: AxisErrors, thermal: ThermalCycle | RepeatingRamp | None,
                 t_s: float) -> float:
    off = errors.drift_mps2_per_s * t_s
    if errors.tempco_mps2_per_degc and thermal is not None:
        off += errors.tempco_mps2_per_degc * (thermal(t_s) - 25.0)
    return off


def expected_codes(x: np.ndarray, sigma_codes: float, stuck: Sequence[StuckBit]) -> np.ndarray:
    """E[code] of a conversion whose exact value is ``x`` (codes) with Gaussian noise of
    ``sigma_codes``, rounded half up and passed through the stuck bits."""
    span = math.ceil(8.0 * sigma_codes) + 2
    base = np.floor(x + 0.5).astype(np.int64)
    c = base[:, None] + np.arange(-span, span + 1)[None, :]
    p = ndtr((c + 0.5 - x[:, None]) / sigma_codes) - ndtr((c - 0.5 - x[:, None]) / sigma_codes)
    out = c.astype(np.int64)
    for st in stuck:
        out = st.apply(out)
    return np.asarray((p * out).sum(axis=1) / p.sum(axis=1), dtype=np.float64)


def remainder_rms_mps2(errors: AxisErrors, stuck: Sequence[StuckBit],
                       angles_deg: Sequence[float], k0_mps2_per_code: float) -> float:
    """RMS over the plan of the expected code minus its best [sin θ, cos θ, 1] fit, m/s²."""
    sensor = Adxl203Axis(World(VirtualClock()), unit="truth", axis="truth",
                         errors=replace(errors, drift_mps2_per_s=0.0, tempco_mps2_per_degc=0.0))
    lsb_v = 5.0 / 32768.0
    x = np.array([(sensor.output_v(sensor.sensed_mps2(a, 0.0)) - sensor.reference_v) / lsb_v
                  for a in angles_deg])
    sigma = sensor.sample_noise_v(1.0 / 8.0) / lsb_v
    y = expected_codes(x, sigma, stuck) if stuck else x
    theta = np.radians(np.asarray(angles_deg, dtype=float) + errors.phase_deg)
    design = np.column_stack([np.sin(theta), np.cos(theta), np.ones_like(theta)])
    coef, *_ = np.linalg.lstsq(design, y, rcond=None)
    return float(np.sqrt(np.mean((y - design @ coef) ** 2)) * k0_mps2_per_code)


def swept_codes(errors: AxisErrors, angles_deg: Sequence[float], *, margin: int = 8
                ) -> np.ndarray:
    """Every code the sweep can produce on this axis: the noise-free codes of the plan's angles
    (no drift), widened by ``margin`` codes (6σ of a sample) — a superset of what is read."""
    sensor = Adxl203Axis(World(VirtualClock()), unit="truth", axis="truth",
                         errors=replace(errors, drift_mps2_per_s=0.0, tempco_mps2_per_degc=0.0))
    lsb_v = 5.0 / 32768.0
    x = [(sensor.output_v(sensor.sensed_mps2(a, 0.0)) - sensor.reference_v) / lsb_v
         for a in angles_deg]
    lo, hi = math.floor(min(x)) - margin, math.ceil(max(x)) + margin
    return np.arange(lo, hi + 1, dtype=np.int64)


def sweep_sees(s: Scenario, bit: StuckBit, angles_deg: Sequence[float] | None = None) -> bool:
    """Whether the stuck bit changes any code the 0…90° sweep can produce on its axis."""
    angles = angles_deg if angles_deg is not None else [float(a) for a in range(91)]
    c = swept_codes(s.axes[bit.axis], angles)
    return bool(np.any(bit.apply(c) != c))


def stuck_error_mps2(stuck: Sequence[StuckBit], k0_mps2_per_code: float) -> float:
    """Largest code error the stuck bits cause within the operating range, m/s²."""
    if not stuck:
        return 0.0
    c = np.arange(-OPERATING_RANGE_CODES, OPERATING_RANGE_CODES + 1, dtype=np.int64)
    out = c
    for st in stuck:
        out = st.apply(out)
    return float(np.max(np.abs(out - c)) * k0_mps2_per_code)


def axis_truth(s: Scenario, axis: str, outcome: Outcome) -> AxisTruth:
    errors = s.axes[axis]
    lin = equivalent_linear(errors)
    r = math.hypot(1.0, errors.cross_axis)
    times = [t for run in sorted(outcome.sample_times) for t in outcome.sample_times[run]]
    bias = tuple(lin.bias_mps2 + _offset_mps2(errors, s.thermal, t) / r
                 for t in times) or (lin.bias_mps2,)
    stuck = [b for b in s.stuck if b.axis == axis]
    k0 = outcome.k0_mps2_per_code[axis]
    return AxisTruth(bias, lin.scale_error * 1e6, lin.misalignment_deg,
                     remainder_rms_mps2(errors, stuck, outcome.angles_deg, k0),
                     stuck_error_mps2(stuck, k0))


@dataclass(frozen=True)
class Judgement:
    """``kind`` "in", "out" or "gray"; per "AXIS:quantity" the truth as a fraction of its
    limit: ``upper`` (judged for in spec) and ``lower`` (judged for out of spec)."""

    kind: str
    upper: dict[str, float]
    lower: dict[str, float]

    @property
    def out_of_spec(self) -> list[str]:
        return [k for k, v in self.lower.items() if v >= OUT_OF_SPEC_FRACTION]

    @property
    def worst_in_spec(self) -> str:
        return max(self.upper, key=lambda k: self.upper[k])


def judge(truths: Mapping[str, AxisTruth], spec: ProductSpec) -> Judgement:
    lim = {k: v.limit for k, v in spec.limits.items()}
    upper: dict[str, float] = {}
    lower: dict[str, float] = {}
    for axis, t in truths.items():
        biases = [abs(b) for b in t.bias_mps2]
        upper[f"{axis}:bias_mps2"] = max(biases) / lim["bias_mps2"]
        lower[f"{axis}:bias_mps2"] = min(biases) / lim["bias_mps2"]
        for name, value in (("scale_error_ppm", t.scale_error_ppm),
                            ("misalignment_deg", t.misalignment_deg),
                            ("repeatability_bias_mps2", t.bias_excursion_mps2)):
            upper[f"{axis}:{name}"] = lower[f"{axis}:{name}"] = abs(value) / lim[name]
        upper[f"{axis}:remainder_rms_mps2"] = (math.hypot(t.remainder_rms_mps2,
                                                          NOISE_RESIDUAL_RMS_MPS2)
                                               / lim["residual_rms_mps2"])
        lower[f"{axis}:remainder_rms_mps2"] = t.remainder_rms_mps2 / lim["residual_rms_mps2"]
        upper[f"{axis}:stuck_bits"] = lower[f"{axis}:stuck_bits"] = (
            t.stuck_error_mps2 / spec.compensation_rms_mps2)
    if any(v >= OUT_OF_SPEC_FRACTION for v in lower.values()):
        kind = "out"
    elif all(v <= IN_SPEC_FRACTION for v in upper.values()):
        kind = "in"
    else:
        kind = "gray"
    return Judgement(kind, upper, lower)


# --- margins and findings ----------------------------------------------------------------------


COMPLETENESS = ("runs_complete", "positions_missing", "samples_saturated",
                "positions_off_target")
#: Checks that pass with value ≥ limit (the others, but for the guarded ones, value ≤ limit).
AT_LEAST = ("runs_complete", "repeatability_chi2_", "compensation_factor")


def check_margin(c: Mapping[str, Any]) -> float:
    """How far a check is from flipping, as a fraction of its limit: > 0 passes, < 0 fails
    (p-value checks on a log scale: one decade = 1/3)."""
    value, limit = c["value"], float(c["limit"])
    if value is None or not math.isfinite(float(value)):
        return -1.0
    v = float(value)
    if str(c["rule"]).startswith("|value|"):
        return (limit - abs(v) - float(c["guard_band_u"]) * float(c["u"] or 0.0)) / limit
    if c["unit"] == "p-value":
        return math.log10(max(v, 1e-300) / limit) / 3.0
    if str(c["name"]) in COMPLETENESS:  # counts: nothing to be close to
        return 1.0 if c["verdict"] == "pass" else -1.0
    scale = abs(limit)
    if str(c["name"]).startswith(AT_LEAST):
        return (v - limit) / scale
    return (limit - v) / scale


def min_margin(outcome: Outcome) -> float:
    if outcome.verdict in ("ERROR", "INCOMPLETE"):
        return -1.0
    if not outcome.checks:
        return -1.0
    return min(check_margin(c) for c in outcome.checks.values())


class FalseVerdict(AssertionError):
    """A false PASS or false FAIL (subclassed per finding so that Hypothesis shrinks each kind
    of finding on its own)."""


_FINDINGS: dict[str, type[FalseVerdict]] = {}


def finding(kind: str, key: str) -> type[FalseVerdict]:
    """The exception class of one kind of finding, e.g. ``FalseFail[residual_rms_mps2]``."""
    name = f"{kind}[{key}]"
    cls = _FINDINGS.get(name)
    if cls is None:
        cls = _FINDINGS[name] = type(name, (FalseVerdict,), {})
    return cls


@dataclass(frozen=True)
class Verdict:
    """The outcome against the truth."""

    scenario: Scenario
    outcome: Outcome
    judgement: Judgement
    extra_failed: tuple[str, ...] = ()  # prototype checks (not in harness/station/decision.py yet)
    retest: tuple[str, ...] = ()  # prototype disturbance checks: the verdict becomes a retest

    @property
    def passed(self) -> bool:
        return self.outcome.verdict == "PASS" and not self.extra_failed and not self.retest

    @property
    def false_pass(self) -> bool:
        return self.judgement.kind == "out" and self.passed

    @property
    def false_fail(self) -> bool:
        """Rejected although in spec; a retest (the measurement was disturbed) rejects nothing."""
        return self.judgement.kind == "in" and not self.passed and not self.retest

    def describe(self) -> str:
        o, j = self.outcome, self.judgement
        failed = [*o.failed, *self.extra_failed]
        truths = ", ".join(f"{k} {j.lower[k]:.2f}–{j.upper[k]:.2f}"
                           for k in sorted(j.upper) if j.upper[k] > 0.01)
        checks = "; ".join(f"{k} value {o.checks[k]['value']} limit {o.checks[k]['limit']}"
                           for k in o.failed)
        proto = ", ".join(self.extra_failed) or "none"
        retest = ", ".join(self.retest) or "none"
        return (f"verdict {o.verdict} ({o.reason}); truth {j.kind} of spec "
                f"[fractions of limits: {truths}]; failed checks: {checks or 'none'}; "
                f"prototype checks failed: {proto}; retest: {retest}; all failed {failed}")

    def raise_if_false(self) -> None:
        if self.false_pass:
            key = ",".join(sorted({k.split(":", 1)[1] for k in self.judgement.out_of_spec}))
            raise finding("FalsePass", key)(f"false PASS: {self.describe()}")
        if self.false_fail:
            failed = [*self.outcome.failed, *self.extra_failed]
            key = ",".join(sorted({k.split(":", 1)[1] for k in failed})) or self.outcome.verdict
            raise finding("FalseFail", key)(f"false FAIL: {self.describe()}")


ExtraCheck = Callable[[Outcome], list[str]]


def evaluate(s: Scenario, extra_checks: Sequence[ExtraCheck] = (),
             retest_checks: Sequence[ExtraCheck] = ()) -> Verdict:
    """Run the scenario and judge its verdict; ``extra_checks`` are prototype checks whose
    failures count as a FAIL, ``retest_checks`` prototype checks whose failures turn the
    verdict into a retest (ERROR: the measurement was disturbed)."""
    outcome = run_scenario(s)
    truths = {a: axis_truth(s, a, outcome) for a in AXES}
    extra = tuple(name for check in extra_checks for name in check(outcome))
    retest = tuple(name for check in retest_checks for name in check(outcome))
    return Verdict(s, outcome, judge(truths, product_spec()), extra, retest)


# --- prototype checks (proposed for harness/station/decision.py) -------------------------------


def stuck_bits(codes: Sequence[int], *, min_bit: int = 0) -> list[int]:
    """Output bits from ``min_bit`` up that never toggle although the codes span at least two
    of their periods (any run of 2^(k+1) consecutive codes holds both values of bit k)."""
    if len(codes) == 0:
        return []
    c = np.asarray(codes, dtype=np.int64)
    span = int(c.max() - c.min())
    raw = c & 0xFFFF
    out = []
    for k in range(min_bit, 16):
        if span < 1 << (k + 1):
            break
        ones = (raw >> k) & 1
        if not ones.any() or ones.all():
            out.append(k)
    return out


def stuck_bits_check(outcome: Outcome) -> list[str]:
    """``adc_bits_toggle``: every output bit whose weight is at least the compensation limit
    (2^k·k0 ≥ compensation_rms_mps2: bit 2 and up here) toggles over the acceptance's codes."""
    limit = product_spec().compensation_rms_mps2
    failed = []
    for axis, codes in outcome.codes.items():
        k0 = outcome.k0_mps2_per_code[axis]
        min_bit = max(0, math.ceil(math.log2(limit / k0)))
        if stuck_bits(codes, min_bit=min_bit):
            failed.append(f"{axis}:adc_bits_toggle")
    return failed


def k2_fit_check(outcome: Outcome) -> list[str]:
    """The guarded limit checks judged on a fit with the K2 (sin²) column: the pooled bias,
    scale error and misalignment of :func:`harness.core.analysis.analyze_axis` with
    ``FitOptions(k2=True)``, each ``|value| + k·u ≤ limit``."""
    spec = product_spec()
    failed = []
    for axis, runs in outcome.rows.items():
        if not runs:
            continue
        opts = FitOptions(k0_mps2_per_code=outcome.k0_mps2_per_code[axis], g_mps2=G, k2=True,
                          tolerance_u=spec.convergence_tolerance_u)
        try:
            pooled = analyze_axis(axis, runs, opts).pooled
        except HarnessError:
            failed.append(f"{axis}:k2_fit")
            continue
        for name in ("bias_mps2", "scale_error_ppm", "misalignment_deg"):
            value, u = pooled[name], pooled[name + "_u"]
            if not abs(value) + spec.guard_band_u * u <= spec.limits[name].limit:
                failed.append(f"{axis}:{name}(k2 fit)")
    return failed


#: A position whose sample standard deviation exceeds this multiple of the quietest run's
#: median is disturbed. Healthy axes reach at most 1.9 × (max over 364 positions of 30 drawn
#: units: 16 correlated, quantised samples estimate a std to about 20 %).
DISTURBANCE_FACTOR = 3.0


def disturbed_positions(stds_by_run: Sequence[Sequence[float]],
                        factor: float = DISTURBANCE_FACTOR) -> list[tuple[int, int]]:
    """(run index, position) of every position whose sample std exceeds ``factor`` × the
    median of the quietest run (a noise burst; the quietest run is the reference so that bursts
    covering most of the acceptance are still seen)."""
    medians = [float(np.median(r)) for r in stds_by_run if len(r)]
    if not medians or min(medians) <= 0:
        return []
    ref = factor * min(medians)
    return [(i, j) for i, r in enumerate(stds_by_run) for j, v in enumerate(r) if v > ref]


def disturbance_check(outcome: Outcome) -> list[str]:
    """``noise_stationarity``: no position's sample noise above 3 × the quietest run's median."""
    out = []
    for axis, stds in outcome.stds.items():
        per_run = len(outcome.angles_deg)
        runs = [stds[i:i + per_run] for i in range(0, len(stds), per_run)]
        if disturbed_positions(runs):
            out.append(f"{axis}:noise_stationarity")
    return out
