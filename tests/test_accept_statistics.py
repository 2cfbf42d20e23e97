"""Statistics of the simulated acceptance: false rejects of in-spec units, rejection of faulty
ones, and coverage of the stated uncertainties.

Eight seeded plates of 28 units (seeds 1…8, SIM-0001…SIM-0028; SIM-0008, -0016 and -0024 of
each plate drawn out of spec) go through the whole simulated chain — Zaber ASCII driver and
stage simulator, ADS1100 drivers on simulated I2C buses, ADXL203 models, journals, passports with
the product spec's checks — as ``harness accept --sim`` wires it, the paper's plan (0…90° in 1°,
4 runs, 16 samples at 8 SPS). Two differences, neither of which changes a sample: the stage is
reached through the simulator's in-memory serial transport instead of a pty, and the journals'
fsync is disabled in the worker processes. That is 200 in-spec and 24 faulty units, 2 axes each.

Measured on this population (seeds 1…8):

- false rejects: **0 of 200** in-spec units (criterion: at most 1 %, i.e. ≤ 2); no ERROR or
  INCOMPLETE. Worst convergence check value 90 measurements (limit 90: it fails only when the
  estimate from the first 90 of 91 positions leaves the 1 u band), least compensation factor
  7.1 (limit 5). Exploration over 1280 other units (seeds 2000…2039, plates of 32) gave 3
  rejects (0.23 %): two chi-square repeatability rejects (one axis each; the three parameters
  of an axis come from the same fits, so they tend to fail together) and one
  ``compensation_factor`` reject of a unit whose errors nearly cancelled — since then the
  factor is demanded only where the raw error exceeds twice the compensation limit, so
  that reject is gone (see :func:`test_false_reject_rate_of_in_spec_units`). At
  0.15–0.3 % per unit, 200 units give more than 2 rejects for at most 1–2 % of seed sets;
- faulty units: 24 of 24 FAIL (10 bias, 9 misalignment, 5 scale error drawn out of spec), each
  with the guarded limit check of that axis and parameter named in its reason;
- coverage of the pooled uncertainty, fraction with |z| ≤ 1 / |z| ≤ 2 for
  z = (pooled − truth)/pooled_u, per axis and parameter (expected 0.728 / 0.966 from the Birge
  inflation, see :func:`expected_coverage`; the normal 0.683 / 0.954 would hold without it):
  X bias 0.715 / 0.975, scale error 0.700 / 0.980, misalignment 0.730 / 0.970;
  Y bias 0.700 / 0.940, scale error 0.710 / 0.960, misalignment 0.715 / 0.950;
  mean z −0.05…+0.15 (bound ±0.28), standard deviation of z 0.90…0.99 (expected 0.93);
  over the 1280 exploration units 0.706…0.734 / 0.958…0.965 and mean z −0.01…+0.02;
- chi-square p-values of the repeatability test are uniform (Kolmogorov–Smirnov p 0.60, 0.87,
  0.51 for bias, scale error, misalignment over 400 axes), so its stated false-reject
  probability ``repeatability_p_min`` = 0.1 % per parameter holds;
- wall time of the module: 39 s on this 2-core machine (two worker processes, 9.2–9.5 s per
  plate of 28; an estimated 75 s in one process). A plate's time is almost all the simulated
  I2C/ADS1100/ADXL203 stack read conversion by conversion (326 144 conversions per plate of
  28, ~28 µs each); with fsync on, a plate takes ~27 % longer on this disk.
"""

from __future__ import annotations

import math
import multiprocessing
import os
import tempfile
import time
from collections import Counter
from collections.abc import Mapping
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from scipy import integrate
from scipy import stats as sps

from drivers.sim.station import build_sim_station, sim_serial
from drivers.sim.units import draw_unit, equivalent_linear
from harness.station.accept import run_plate
from harness.station.build import build_station
from harness.station.canonical import canonical_bytes, sha256_hex
from harness.station.config import load_product_spec, parse_station
from harness.station.preflight import SIM_SPEC
from tests.journal_helpers import new_signer

pytestmark = pytest.mark.slow

#: 8 plates of 28 split evenly over 2 cores (7 of 32 would leave one core idle for a plate).
SEEDS: tuple[int, ...] = tuple(range(1, 9))
UNITS_PER_PLATE = 28
#: Slots (0-based) drawn out of spec on every plate: 3 × 8 = 24 faulty, 200 in-spec units.
FAULTY_SLOTS: tuple[int, ...] = (7, 15, 23)
MIN_IN_SPEC_UNITS = 200
MAX_FALSE_REJECT_FRACTION = 0.01
PARAMETERS: tuple[str, ...] = ("bias_mps2", "scale_error_ppm", "misalignment_deg")
AXES: tuple[str, ...] = ("X", "Y")
RUNS = 4
#: Significance of each coverage check (exact two-sided binomial test of a fraction; normal
#: bound on a mean z, whose variance is at most 1). 12 fractions and 6 means are checked, so a
#: correct chain fails one of them on a random seed set with probability ≤ 18 × 1e-4 ≈ 0.2 %;
#: a pooled u off by a factor 1.5 either way, or an estimate biased by 0.5 u, fails each
#: affected axis and parameter with probability ≥ 95 % (computed for 200 units).
COVERAGE_ALPHA = 1e-4
#: Kolmogorov–Smirnov floor for the uniformity of the repeatability p-values (3 tests).
KS_P_MIN = 1e-3


@dataclass(frozen=True)
class UnitResult:
    """What one unit's acceptance produced, reduced to what the statistics need."""

    seed: int
    serial: str
    in_spec: bool
    verdict: str
    reason: str
    failed: tuple[str, ...]  # "AXIS:check" of every failed check
    faulted: str | None  # "AXIS:parameter" pushed out of spec (faulty units only)
    z: dict[str, float]  # "AXIS:parameter" → (pooled − truth)/pooled_u
    p_values: dict[str, float]  # "AXIS:parameter" → chi-square p of the repeatability test
    converged_at: dict[str, float | None]  # "AXIS" → convergence check value
    compensation_factor: dict[str, float | None]  # "AXIS" → worst held-out run's factor


@dataclass(frozen=True)
class Population:
    units: tuple[UnitResult, ...]
    plate_wall_s: tuple[float, ...]
    wall_s: float
    workers: int

    @property
    def in_spec(self) -> list[UnitResult]:
        return [u for u in self.units if u.in_spec]

    @property
    def faulty(self) -> list[UnitResult]:
        return [u for u in self.units if not u.in_spec]


def _no_fsync(fd: object) -> None:
    """Stand-in for os.fsync/os.fdatasync in the worker processes (run_plate_statistics)."""
    del fd


def _faulted_parameter(seed: int, serial: str, axes: Mapping[str, object]) -> str:
    """Which axis parameter the faulty draw replaced: the draw is the in-spec one with one
    field changed (drivers.sim.units.draw_unit), so compare with the in-spec draw."""
    ref = draw_unit(serial, seed).axes
    names = {"bias_mps2": "bias_mps2", "scale_error": "scale_error_ppm",
             "misalignment_deg": "misalignment_deg"}
    changed = [f"{axis}:{param}" for axis, errors in axes.items()
               for field, param in names.items()
               if getattr(errors, field) != getattr(ref[axis], field)]
    assert len(changed) == 1, f"{serial}: expected one faulted parameter, got {changed}"
    return changed[0]


def run_plate_statistics(seed: int) -> tuple[float, list[UnitResult]]:
    """Acquire one simulated plate and reduce every unit's passport (runs in a worker)."""
    # Durability is not under test here, and the journals' fsync per unit per position (about
    # 10 000 per plate) costs ~27 % of a plate on this disk and can cost far more on a CI
    # volume. This is a worker process of its own (spawned), so the patch cannot leak into
    # other tests.
    os.fsync = _no_fsync
    os.fdatasync = _no_fsync

    start = time.perf_counter()
    faulty = [sim_serial(i) for i in FAULTY_SLOTS]
    sim = build_sim_station(n_units=UNITS_PER_PLATE, seed=seed, faulty=faulty, use_pty=False)
    with tempfile.TemporaryDirectory(prefix="accept_stats_") as tmp:
        root = Path(tmp)
        table = sim.station_table(product_spec=str(SIM_SPEC), reports_dir=str(root))
        cfg = parse_station(table, "simulated station", sha256_hex(canonical_bytes(table)), root)
        serials = [u.serial for u in sim.units]
        station = build_station(cfg, serials, operator=sim.operator,
                                operator_name="simulated operator", sim=sim)
        try:
            outcomes = run_plate(station, load_product_spec(cfg.product_spec), serials,
                                 f"STATS-{seed}", root, signer=new_signer(simulated=True))
        finally:
            station.close()
    results = []
    for unit, rig, outcome in zip(sim.units, sim.rigs, outcomes, strict=True):
        doc = outcome.passport
        g_station = float(doc["station"]["g_mps2"])
        z: dict[str, float] = {}
        p_values: dict[str, float] = {}
        converged: dict[str, float | None] = {}
        factor: dict[str, float | None] = {}
        failed: list[str] = []
        for axis in AXES:
            entry = doc["axes"][axis]
            checks = {c["name"]: c for c in entry["checks"]}
            failed += [f"{axis}:{c['name']}" for c in entry["checks"] if c["verdict"] != "pass"]
            # absent when the analysis itself failed (the verdict then says why)
            converged[axis] = checks.get("convergence", {}).get("value")
            factor[axis] = checks.get("compensation_factor", {}).get("value")
            if "pooled" not in entry:
                continue
            truth = equivalent_linear(unit.axis(axis))
            # The fit assumes the station's g; the sensor model senses its own g. A ratio ≠ 1
            # would scale the fitted k and bias by g_station/g_sensor (both are g_n here, so
            # the ratio is 1, but the truth should not silently depend on that).
            ratio = g_station / rig.channel(axis).sensor.g_mps2
            want = {"bias_mps2": truth.bias_mps2 * ratio,
                    "scale_error_ppm": ((1.0 + truth.scale_error) * ratio - 1.0) * 1e6,
                    "misalignment_deg": truth.misalignment_deg}
            pooled = entry["pooled"]
            for name in PARAMETERS:
                z[f"{axis}:{name}"] = (pooled[name] - want[name]) / pooled[name + "_u"]
                p_values[f"{axis}:{name}"] = checks[f"repeatability_chi2_{name}"]["value"]
        results.append(UnitResult(
            seed=seed, serial=unit.serial, in_spec=unit.in_spec, verdict=doc["verdict"],
            reason=doc["verdict_reason"], failed=tuple(failed),
            faulted=None if unit.in_spec else _faulted_parameter(seed, unit.serial, unit.axes),
            z=z, p_values=p_values, converged_at=converged, compensation_factor=factor))
    return time.perf_counter() - start, results


def _workers(jobs: int) -> int:
    try:
        cpus = len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        cpus = os.cpu_count() or 1
    return max(1, min(jobs, cpus))


@pytest.fixture(scope="module")
def population() -> Population:
    """Every plate of the population, acquired once for the module's tests."""
    start = time.perf_counter()
    workers = _workers(len(SEEDS))
    # spawn, not fork: the pytest process may hold threads (simulators of earlier tests), and
    # a forked child inherits their locks in whatever state they were
    with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn")) as pool:
        plates = list(pool.map(run_plate_statistics, SEEDS))
    units = tuple(u for _, results in plates for u in results)
    return Population(units, tuple(t for t, _ in plates), time.perf_counter() - start, workers)


def expected_coverage(k: float, runs: int = RUNS) -> float:
    """P(|z| ≤ k) for z = (pooled − truth)/pooled_u with the Birge-inflated pooled_u.

    With R runs of correctly stated uncertainties, (pooled − truth)/u_int is N(0, 1) and the
    Birge ratio is B = √(χ²/(R − 1)) with χ² ~ χ²(R − 1) independent of the weighted mean; the
    harness states pooled_u = u_int·max(1, B), so
    P(|z| ≤ k) = E[2Φ(k·max(1, B)) − 1] over χ². For R = 4: 0.728 (k = 1) and 0.966 (k = 2),
    above the normal 0.683 / 0.954 because the inflation only ever widens u.
    """
    dof = runs - 1

    def integrand(c: float) -> float:
        return float((2.0 * sps.norm.cdf(k * max(1.0, math.sqrt(c / dof))) - 1.0)
                     * sps.chi2.pdf(c, dof))

    below, _ = integrate.quad(integrand, 0.0, dof)
    above, _ = integrate.quad(integrand, dof, np.inf)
    return float(below + above)


def test_enough_units_were_measured(population: Population) -> None:
    assert len(population.in_spec) >= MIN_IN_SPEC_UNITS
    assert len(population.faulty) == len(SEEDS) * len(FAULTY_SLOTS)
    print(f"\n{len(population.units)} units on {len(SEEDS)} plates: {population.wall_s:.1f} s wall "
          f"with {population.workers} workers (plates "
          f"{', '.join(f'{t:.1f}' for t in population.plate_wall_s)} s)")


def test_false_reject_rate_of_in_spec_units(population: Population) -> None:
    """At most 1 % of in-spec units are rejected, and none ends in ERROR or INCOMPLETE.

    The rejecting checks are reported in the failure message. Known contributor (measured, not
    from this seed set): ``compensation_factor`` (uncompensated/compensated RMS ≥ 5) rejects an
    axis whose true errors happen to cancel over the sweep, so that its *uncompensated* RMS is
    already within 5 × the noise (measured: a unit with zero errors gets a factor of 0.97 and
    FAILs).
    """
    units = population.in_spec
    rejected = [u for u in units if u.verdict != "PASS"]
    broken = [u for u in rejected if u.verdict in ("ERROR", "INCOMPLETE")]
    by_check = Counter(c.split(":", 1)[1] for u in rejected for c in u.failed)
    detail = "; ".join(f"seed {u.seed} {u.serial}: {u.verdict} ({u.reason})" for u in rejected)
    assert not broken, f"in-spec units not judged: {detail}"
    allowed = math.floor(MAX_FALSE_REJECT_FRACTION * len(units))
    assert len(rejected) <= allowed, (
        f"{len(rejected)} of {len(units)} in-spec units rejected (allowed {allowed}); "
        f"checks {dict(by_check)}: {detail}")
    worst_conv = max(v for u in units for v in u.converged_at.values() if v is not None)
    least_factor = min(v for u in units for v in u.compensation_factor.values() if v is not None)
    print(f"\nfalse rejects {len(rejected)}/{len(units)} {dict(by_check)}; worst convergence "
          f"{worst_conv:g} measurements; least compensation factor {least_factor:.1f}")


def test_faulty_units_fail_on_their_parameter_limit(population: Population) -> None:
    """Every out-of-spec unit FAILs (not ERROR), and the guarded limit check of the parameter
    that was drawn out of spec is among the failed checks its reason names."""
    for u in population.faulty:
        assert u.verdict == "FAIL", f"seed {u.seed} {u.serial}: {u.verdict} ({u.reason})"
        assert u.faulted is not None
        assert u.faulted in u.failed, (f"seed {u.seed} {u.serial}: {u.faulted} out of spec, but "
                                       f"failed {u.failed}")
        assert u.faulted in u.reason
    faulted = Counter(u.faulted.split(":", 1)[1] for u in population.faulty if u.faulted)
    print(f"\n{len(population.faulty)} faulty units FAIL on their limit: {dict(faulted)}")


@pytest.mark.parametrize("axis", AXES)
@pytest.mark.parametrize("name", PARAMETERS)
def test_pooled_uncertainty_covers_the_truth(population: Population, axis: str,
                                             name: str) -> None:
    """(pooled − truth)/pooled_u over the in-spec units: coverage at 1 u and 2 u matches the
    Birge-inflated expectation within a binomial tolerance, and the mean is near 0."""
    z = np.array([u.z[f"{axis}:{name}"] for u in population.in_spec if u.z])
    n = z.size
    assert n >= MIN_IN_SPEC_UNITS
    for k in (1.0, 2.0):
        want = expected_coverage(k)
        inside = int(np.sum(np.abs(z) <= k))
        p = sps.binomtest(inside, n, want).pvalue
        assert p >= COVERAGE_ALPHA, (f"{axis} {name}: {inside / n:.3f} within {k:g} u over {n} "
                                     f"units, expected {want:.3f} (binomial p {p:.2g})")
    # z has variance ≤ 1 (pooled_u is never below the internal uncertainty), so this bound on
    # the mean is conservative
    bound = float(sps.norm.isf(COVERAGE_ALPHA / 2.0)) / math.sqrt(n)
    assert abs(float(np.mean(z))) <= bound, (
        f"{axis} {name}: mean z {np.mean(z):+.3f} over {n} units, bound ±{bound:.3f} (a bias "
        "in the estimate or in the truth)")
    print(f"\n{axis} {name}: |z|<=1 {np.mean(np.abs(z) <= 1):.3f}, |z|<=2 "
          f"{np.mean(np.abs(z) <= 2):.3f}, mean {np.mean(z):+.3f}, sd {np.std(z):.3f}")


@pytest.mark.parametrize("name", PARAMETERS)
def test_repeatability_p_values_are_uniform(population: Population, name: str) -> None:
    """The chi-square test's stated false-reject probability (``repeatability_p_min`` per
    parameter) holds only if consistent units give uniform p-values; X and Y have independent
    noise, so both axes of every in-spec unit are independent draws."""
    p = np.array([u.p_values[f"{axis}:{name}"] for u in population.in_spec for axis in AXES
                  if f"{axis}:{name}" in u.p_values])
    result = sps.kstest(p, "uniform")
    assert result.pvalue >= KS_P_MIN, f"{name}: p-values not uniform (KS p {result.pvalue:.2g})"
    print(f"\n{name}: KS p {result.pvalue:.3f} over {p.size} axes, "
          f"{np.sum(p < 1e-3)} below 0.001")
