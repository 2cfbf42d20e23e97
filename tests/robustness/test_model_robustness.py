"""Fuzzing the model's robustness: simulated units that break the model's assumptions, run through
the whole simulated acceptance, searched for false PASS and false FAIL (docs/robustness.md).

Each property draws a unit — in spec (every bias, scale error and misalignment within 80 % of
its limit) or out of spec (one of them at 120–300 % of its limit) — and a model-breaking effect
of a drawn magnitude, runs it through the chain (:func:`tests.robustness.chain.evaluate`) and
asserts that the verdict is neither a false PASS nor a false FAIL against the unit's truth.
Hypothesis's ``target`` steers towards large effects and towards verdicts close to flipping;
every drawn number is an integer in a readable unit (percent of a limit, arc seconds, 1e-4/g,
...) so that a finding shrinks quickly to the smallest effect that still causes it.

The magnitudes drawn are bounded by the **documented limits** of docs/robustness.md: below them
the harness gives no false verdict, and these properties back that claim. The properties named
``..._with_the_proposed_...`` draw beyond those limits and judge with a prototype check
(tests/robustness/chain.py) to show that the check removes the limit. The examples at the end
of the module pin each known limit just above its documented magnitude.

Examples per property: 2 in the ``default``/``ci`` profiles (derandomized, ~1 s each); the
profile's own ``max_examples`` otherwise (``--hypothesis-profile=robustness``: 5000);
``ROBUSTNESS_EXAMPLES=N`` overrides both. ``ROBUSTNESS_EXPLORE=1`` widens every effect to its
search range, beyond the documented limits, to look for findings.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import replace

import pytest
from hypothesis import HealthCheck, assume, given, note, settings, target
from hypothesis import strategies as st

from drivers.sim.adxl203 import AxisErrors, NoiseBurst
from drivers.sim.world import TableAngleError
from tests.robustness.chain import (
    AXES,
    PHASES,
    RUN_PERIOD_S,
    ExtraCheck,
    G,
    RepeatingRamp,
    Scenario,
    StuckBit,
    ThermalCycle,
    Verdict,
    disturbance_check,
    evaluate,
    k2_fit_check,
    min_margin,
    product_spec,
    stuck_bits_check,
    sweep_sees,
)

pytestmark = pytest.mark.slow

CI_EXAMPLES = 2  # a smoke run in CI: the search itself is the robustness profile
EXPLORE = os.environ.get("ROBUSTNESS_EXPLORE", "") not in ("", "0")


def _examples() -> int:
    env = os.environ.get("ROBUSTNESS_EXAMPLES")
    if env:
        return int(env)
    current = settings.default  # the loaded profile
    profile = current.max_examples if current is not None else CI_EXAMPLES
    return profile if profile > 100 else CI_EXAMPLES


FUZZ = settings(max_examples=_examples(), deadline=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])

#: Station time of one run of the paper's plan on the simulated Zaber stage (the 4 runs take
#: 1193 s of station time), used to state drift per run.
RUN_S = 298.8
ARCSEC_DEG = 1.0 / 3600.0
MG = 1e-3 * G


def bound(documented: int, search: int) -> int:
    """An effect's magnitude bound: its documented limit, or its search range when exploring."""
    return search if EXPLORE else documented


# --- the unit ----------------------------------------------------------------------------------

LIMITS = {"bias_mps2": product_spec().limits["bias_mps2"].limit,
          "scale_error": product_spec().limits["scale_error_ppm"].limit * 1e-6,
          "misalignment_deg": product_spec().limits["misalignment_deg"].limit}
Base = dict[str, dict[str, float]]


@st.composite
def units(draw: st.DrawFn) -> Base:
    """Base errors of both axes, each a whole percent of its limit within ±80 %; for an
    out-of-spec unit one of them at ±(120…300) %."""
    values = {axis: {name: draw(st.integers(-80, 80)) / 100 * lim for name, lim in LIMITS.items()}
              for axis in AXES}
    if draw(st.booleans()):
        axis = draw(st.sampled_from(AXES))
        name = draw(st.sampled_from(sorted(LIMITS)))
        values[axis][name] = draw(st.sampled_from((1, -1))) * draw(st.integers(120, 300)) / 100 \
            * LIMITS[name]
    return values


def scenario(base: Base, seed: int, extra: dict[str, dict[str, float]] | None = None,
             **effects: object) -> Scenario:
    """The unit with per-axis error fields ``extra`` and scenario fields ``effects``."""
    axes = {a: AxisErrors(phase_deg=PHASES[a], **base[a], **(extra or {}).get(a, {}))
            for a in AXES}
    return replace(Scenario(x=axes["X"], y=axes["Y"], seed=seed), **effects)  # type: ignore[arg-type]


seeds = st.integers(0, 1000)


def pair(n: int) -> st.SearchStrategy[tuple[int, int]]:
    """One signed integer per axis within ±n."""
    return st.tuples(st.integers(-n, n), st.integers(-n, n))


# --- the property ------------------------------------------------------------------------------


#: Other noise seeds on which a false verdict must recur to be the effect's doing.
RECUR_SEEDS = (1009, 2003)


def _same(v: Verdict, b: Verdict) -> bool:
    return (b.false_pass, b.false_fail) == (v.false_pass, v.false_fail)


def check(s: Scenario, size: float, *, baseline: Scenario,
          extra: Sequence[ExtraCheck] = (), retest: Sequence[ExtraCheck] = ()) -> Verdict:
    """Run ``s`` and assert it gives no false verdict; ``size`` (0…1) is the effect's magnitude
    relative to its bound, for ``target``.

    Noise is not a finding: the chi-square test rejects a consistent unit with its designed
    probability, and the convergence check rides on the last positions' noise, so ``target``
    finds seeds on the edge. A false verdict counts only if the ``baseline`` (the same unit and
    noise seed without the effect) is judged correctly *and* the false verdict recurs on one of
    the noise seeds :data:`RECUR_SEEDS` (offset from the drawn one)."""
    note(f"scenario: {s!r}")
    v = evaluate(s, extra, retest)
    target(size, label="effect size")
    margin = min_margin(v.outcome)
    if v.judgement.kind == "out":
        target(margin, label="closeness to a false PASS")
    elif v.judgement.kind == "in":
        target(-margin, label="closeness to a false FAIL")
    note(v.describe())
    if v.false_pass or v.false_fail:
        if baseline != s:
            b = evaluate(baseline, extra, retest)
            if _same(v, b):
                note(f"the noise's doing: without the effect {b.describe()}")
                return v
        others = [evaluate(replace(s, seed=s.seed + k), extra, retest) for k in RECUR_SEEDS]
        if not any(_same(v, o) for o in others):
            note("the noise's doing: the false verdict does not recur on other noise seeds: "
                 + "; ".join(o.describe() for o in others))
            return v
    v.raise_if_false()
    return v


# --- the effects -------------------------------------------------------------------------------

#: Second-order nonlinearity K2 in 1e-4/g (a = … + K2·a_along²/g_n: 20 is 2 mg at 1 g). The
#: datasheet's ±0.2 % of FS (FS 1.7 g) corresponds to |K2| ≈ 24.
K2_E4_PER_G = bound(45, 300)
K2_SEARCH_E4_PER_G = 300
#: Cross-axis sensitivity in ‰ (datasheet: 15 typ, 30 max).
CROSS_AXIS_PERMILLE = bound(50, 300)
#: Linear offset drift in µg per run (299 s), and the offset excursion of a thermal cycle
#: (tempco × 5 °C amplitude) in µg.
DRIFT_UG_PER_RUN = bound(10, 20000)
THERMAL_UG = bound(10, 20000)
#: An offset ramp that repeats in every run, µg over the run.
RAMP_UG = bound(1000, 20000)
RAMP_SEARCH_UG = 20000
#: Table angle errors in arc seconds: constant, e1·sin α, slope·90°, and a periodic error.
TABLE_OFFSET_ARCSEC = bound(600, 3600)
TABLE_SIN_ARCSEC = bound(240, 3600)
TABLE_SLOPE_ARCSEC = bound(240, 3600)
TABLE_PERIODIC_ARCSEC = bound(60, 600)
#: Noise bursts: factor on the noise density, in tenths.
BURST_FACTOR_TENTHS = bound(30, 1000)
BURST_SEARCH_TENTHS = 1000


def _size(values: Sequence[int], limit: int) -> float:
    return max(abs(v) for v in values) / limit if limit else 0.0


def _k2(base: Base, seed: int, k2_e4_per_g: tuple[int, int]) -> Scenario:
    extra = {a: {"k2_per_mps2": n * 1e-4 / G} for a, n in zip(AXES, k2_e4_per_g, strict=True)}
    return scenario(base, seed, extra)


@FUZZ
@given(base=units(), seed=seeds, k2_e4_per_g=pair(K2_E4_PER_G))
def test_second_order_nonlinearity(base: Base, seed: int, k2_e4_per_g: tuple[int, int]) -> None:
    check(_k2(base, seed, k2_e4_per_g), _size(k2_e4_per_g, K2_E4_PER_G),
          baseline=scenario(base, seed))


@FUZZ
@given(base=units(), seed=seeds, k2_e4_per_g=pair(K2_SEARCH_E4_PER_G))
def test_second_order_nonlinearity_with_the_proposed_k2_fit(base: Base, seed: int,
                                                            k2_e4_per_g: tuple[int, int]) -> None:
    """With the limits also judged on a fit with the K2 column (chain.k2_fit_check), K2 up to
    0.03/g (12 × the datasheet's typical) gives no false verdict."""
    check(_k2(base, seed, k2_e4_per_g), _size(k2_e4_per_g, K2_SEARCH_E4_PER_G),
          baseline=scenario(base, seed), extra=(k2_fit_check,))


@FUZZ
@given(base=units(), seed=seeds, cross_permille=pair(CROSS_AXIS_PERMILLE))
def test_cross_axis_sensitivity(base: Base, seed: int, cross_permille: tuple[int, int]) -> None:
    extra = {a: {"cross_axis": n * 1e-3} for a, n in zip(AXES, cross_permille, strict=True)}
    check(scenario(base, seed, extra), _size(cross_permille, CROSS_AXIS_PERMILLE),
          baseline=scenario(base, seed))


@FUZZ
@given(base=units(), seed=seeds, drift_ug_per_run=pair(DRIFT_UG_PER_RUN),
       thermal_ug=pair(THERMAL_UG), period_s=st.integers(60, 3600),
       phase_deg=st.integers(0, 359))
def test_offset_drift(base: Base, seed: int, drift_ug_per_run: tuple[int, int],
                      thermal_ug: tuple[int, int], period_s: int, phase_deg: int) -> None:
    """A linear offset drift through the whole acceptance (4 runs, 21 minutes) plus tempco × a
    sinusoidal temperature (5 °C amplitude, period 1 min … 1 h)."""
    extra = {a: {"drift_mps2_per_s": d * 1e-3 * MG / RUN_S,
                 "tempco_mps2_per_degc": c * 1e-3 * MG / 5.0}
             for a, d, c in zip(AXES, drift_ug_per_run, thermal_ug, strict=True)}
    s = scenario(base, seed, extra, thermal=ThermalCycle(5.0, float(period_s), float(phase_deg)))
    size = max(_size(drift_ug_per_run, DRIFT_UG_PER_RUN), _size(thermal_ug, THERMAL_UG))
    check(s, size, baseline=scenario(base, seed))


def _ramp(base: Base, seed: int, ramp_ug: tuple[int, int], plan: str) -> Scenario:
    extra = {a: {"tempco_mps2_per_degc": n * 1e-3 * MG} for a, n in zip(AXES, ramp_ug, strict=True)}
    return scenario(base, seed, extra, thermal=RepeatingRamp(1.0, RUN_PERIOD_S[plan]), plan=plan)


@FUZZ
@given(base=units(), seed=seeds, ramp_ug=pair(RAMP_UG))
def test_offset_ramp_repeating_in_every_run(base: Base, seed: int,
                                            ramp_ug: tuple[int, int]) -> None:
    """The same offset ramp in every run (a warm-up after every homing) on the paper's sweep:
    invisible, so bounded to where the unit is still in spec (see
    :func:`test_known_limit_repeating_ramp_is_invisible_on_a_monotonic_sweep`)."""
    check(_ramp(base, seed, ramp_ug, "sweep"), _size(ramp_ug, RAMP_UG),
          baseline=scenario(base, seed))


@FUZZ
@given(base=units(), seed=seeds, ramp_ug=pair(RAMP_SEARCH_UG))
def test_offset_ramp_on_the_up_and_down_sweep(base: Base, seed: int,
                                              ramp_ug: tuple[int, int]) -> None:
    """On the up-and-down sweep (0→90→0) the same ramps, up to 20 mg a run, give no false
    verdict: the two legs disagree and the residual check sees it."""
    check(_ramp(base, seed, ramp_ug, "up-down"), _size(ramp_ug, RAMP_SEARCH_UG),
          baseline=scenario(base, seed, plan="up-down"))


@FUZZ
@given(base=units(), seed=seeds,
       offset_arcsec=st.integers(-TABLE_OFFSET_ARCSEC, TABLE_OFFSET_ARCSEC),
       sin_arcsec=st.integers(-TABLE_SIN_ARCSEC, TABLE_SIN_ARCSEC),
       slope_arcsec=st.integers(-TABLE_SLOPE_ARCSEC, TABLE_SLOPE_ARCSEC),
       periodic_arcsec=st.integers(0, TABLE_PERIODIC_ARCSEC),
       period_tenth_deg=st.integers(5, 900), phase_deg=st.integers(0, 359))
def test_table_angle_errors(base: Base, seed: int, offset_arcsec: int, sin_arcsec: int,
                            slope_arcsec: int, periodic_arcsec: int, period_tenth_deg: int,
                            phase_deg: int) -> None:
    """e(α) = offset + e1·sin α + slope·α + A·sin(2π·α/P + ψ): a table zero error, an eccentric
    axis, a gear-ratio error and a periodic encoder error (slope given as its value at 90°)."""
    err = TableAngleError(offset_deg=offset_arcsec * ARCSEC_DEG,
                          sin_deg=sin_arcsec * ARCSEC_DEG,
                          slope=slope_arcsec * ARCSEC_DEG / 90.0,
                          periodic_deg=periodic_arcsec * ARCSEC_DEG,
                          period_deg=period_tenth_deg / 10.0, phase_deg=float(phase_deg))
    size = max(abs(offset_arcsec) / TABLE_OFFSET_ARCSEC, abs(sin_arcsec) / TABLE_SIN_ARCSEC,
               abs(slope_arcsec) / TABLE_SLOPE_ARCSEC, periodic_arcsec / TABLE_PERIODIC_ARCSEC)
    check(scenario(base, seed, table=err), size, baseline=scenario(base, seed))


@st.composite
def bursts(draw: st.DrawFn, max_factor_tenths: int) -> tuple[NoiseBurst, ...]:
    """One to three bursts, each over a range of positions of one run (where they overlap, the
    largest factor applies)."""
    out = []
    for _ in range(draw(st.integers(1, 3))):
        first = draw(st.integers(0, 90))
        out.append(NoiseBurst(run=draw(st.integers(0, 3)), first_position=first,
                              positions=draw(st.integers(1, 91 - first)),
                              factor=draw(st.integers(10, max_factor_tenths)) / 10.0))
    return tuple(out)


def _burst_size(noise: Sequence[NoiseBurst], max_factor_tenths: int) -> float:
    return (max(b.factor for b in noise) - 1.0) / (max_factor_tenths / 10.0 - 1.0)


@FUZZ
@given(base=units(), seed=seeds, noise=bursts(BURST_FACTOR_TENTHS))
def test_noise_bursts(base: Base, seed: int, noise: tuple[NoiseBurst, ...]) -> None:
    """Without any disturbance check: bursts up to the documented factor."""
    check(scenario(base, seed, bursts=noise), _burst_size(noise, BURST_FACTOR_TENTHS),
          baseline=scenario(base, seed))


@FUZZ
@given(base=units(), seed=seeds, noise=bursts(BURST_SEARCH_TENTHS))
def test_noise_bursts_with_the_proposed_disturbance_check(base: Base, seed: int,
                                                          noise: tuple[NoiseBurst, ...]) -> None:
    """With the proposed ``noise_stationarity`` check (chain.disturbance_check: a position's
    sample noise above 3 × the quietest run's median makes the verdict a retest), bursts of any
    factor up to 100 give no false verdict."""
    check(scenario(base, seed, bursts=noise), _burst_size(noise, BURST_SEARCH_TENTHS),
          baseline=scenario(base, seed), retest=(disturbance_check,))


@FUZZ
@given(base=units(), seed=seeds, axis=st.sampled_from(AXES), bit=st.integers(0, 15),
       value=st.integers(0, 1))
def test_stuck_adc_bit_with_the_proposed_bit_check(base: Base, seed: int, axis: str, bit: int,
                                                   value: int) -> None:
    """Any output bit of either axis's ADS1100 stuck at 0 or 1, judged with the proposed
    ``adc_bits_toggle`` check (chain.stuck_bits_check) — except a bit that only changes codes
    the 0…90° sweep never produces (the known limit, see
    :func:`test_known_limit_stuck_bit_outside_the_swept_codes`)."""
    stuck = StuckBit(axis, bit, value)
    s = scenario(base, seed, stuck=(stuck,))
    assume(sweep_sees(s, stuck))
    check(s, bit / 15.0, baseline=scenario(base, seed), extra=(stuck_bits_check,))


# --- the known limits, pinned just above their documented magnitudes --------------------------


def _axis(**errors: float) -> dict[str, float]:
    return {"bias_mps2": 0.0, "scale_error": 0.0, "misalignment_deg": 0.0, **errors}


IDEAL: Base = {"X": _axis(), "Y": _axis()}


def test_known_limit_k2_aliases_into_the_scale_error() -> None:
    """K2 on a 0…90° sweep moves the scale error by −581 ppm per 1e-3/g: K2 = 0.0055/g
    (2.3 × the datasheet's typical) makes a unit 20 % beyond the scale limit PASS; the fit with
    the K2 column sees the true scale error and FAILs it."""
    base = {"X": _axis(scale_error=1.2 * LIMITS["scale_error"]), "Y": _axis()}
    v = evaluate(_k2(base, 0, (55, 0)), (k2_fit_check,))
    assert v.outcome.verdict == "PASS" and v.judgement.kind == "out"
    assert v.outcome.pooled["X"]["scale_error_ppm"] == pytest.approx(18000 - 5.5 * 581, abs=100)
    assert v.extra_failed == ("X:scale_error_ppm(k2 fit)",)


def test_known_limit_linear_drift_fails_the_chi_square() -> None:
    """A linear drift of 0.12 mg per run (0.48 mg over the acceptance, half the 1 mg spread
    limit) FAILs an ideal unit on the chi-square repeatability test alone."""
    extra = {"X": {"drift_mps2_per_s": 0.12 * MG / RUN_S}}
    v = evaluate(scenario(IDEAL, 0, extra))
    assert v.judgement.kind == "in" and v.outcome.failed == ["X:repeatability_chi2_bias_mps2"]


def test_known_limit_repeating_ramp_is_invisible_on_a_monotonic_sweep() -> None:
    """A 1.5 mg offset ramp repeating in every run (150 % of the 1 mg stability allowed) PASSes
    the paper's sweep, aliased (0.50, −0.48, −0.48)·D into bias, scale error and misalignment;
    the up-and-down sweep FAILs it on the residual check."""
    v = evaluate(_ramp(IDEAL, 0, (1500, 0), "sweep"))
    assert v.outcome.verdict == "PASS" and v.judgement.kind == "out"
    pooled = v.outcome.pooled["X"]
    d = 1.5e-3 * 0.979  # the ramp over the sample windows of a run, g
    assert pooled["bias_mps2"] == pytest.approx(0.50 * d * G, abs=0.0006)
    assert pooled["scale_error_ppm"] == pytest.approx(-0.48 * d * 1e6, abs=60)
    assert pooled["misalignment_deg"] == pytest.approx(-0.48 * d * 57.2958, abs=0.004)
    up_down = evaluate(_ramp(IDEAL, 0, (1500, 0), "up-down"))
    assert "X:residual_rms_mps2" in up_down.outcome.failed


def test_known_limit_table_zero_error_goes_into_misalignment() -> None:
    """A table zero error adds to the misalignment one for one (by design: one mounting
    measures table zero + face + sensor): 45′ FAILs a unit at 80 % of the 3.5° limit."""
    base = {"X": _axis(misalignment_deg=0.8 * LIMITS["misalignment_deg"]), "Y": _axis()}
    v = evaluate(scenario(base, 0, table=TableAngleError(offset_deg=0.75)))
    assert v.judgement.kind == "in" and v.outcome.failed == ["X:misalignment_deg"]
    assert v.outcome.pooled["X"]["misalignment_deg"] == pytest.approx(2.8 + 0.75, abs=0.01)


def test_known_limit_periodic_table_error_fails_the_residual_check() -> None:
    """A periodic table error of 2.5′ amplitude (7° period) FAILs an ideal unit on the residual
    and compensation checks: the station's error is charged to the unit."""
    v = evaluate(scenario(IDEAL, 0, table=TableAngleError(periodic_deg=2.5 / 60, period_deg=7.0)))
    assert v.judgement.kind == "in"
    assert {"X:residual_rms_mps2", "Y:residual_rms_mps2"} <= set(v.outcome.failed)


def test_known_limit_noise_bursts_fail_a_good_unit() -> None:
    """Noise 6 × the datasheet's through one run FAILs an ideal unit on the residual check, a
    burst of 20 × on the last position of a run on the convergence check; the proposed
    disturbance check flags both (a retest, not a FAIL)."""
    whole = evaluate(scenario(IDEAL, 0, bursts=(NoiseBurst(0, 0, 91, 6.0),)),
                     retest_checks=(disturbance_check,))
    assert whole.judgement.kind == "in" and "X:residual_rms_mps2" in whole.outcome.failed
    assert whole.retest and not whole.false_fail
    last = evaluate(scenario(IDEAL, 0, bursts=(NoiseBurst(0, 90, 1, 20.0),)),
                    retest_checks=(disturbance_check,))
    assert "X:convergence" in last.outcome.failed and last.retest


def test_known_limit_stuck_bit_2_passes_without_the_bit_check() -> None:
    """Bit 2 stuck at 0 (readings up to 4 LSB = 0.6 mg wrong) PASSes: the residual RMS stays
    at 55 % of its limit. The proposed adc_bits_toggle check FAILs it."""
    v = evaluate(scenario(IDEAL, 0, stuck=(StuckBit("X", 2, 0),)), (stuck_bits_check,))
    assert v.outcome.verdict == "PASS" and v.judgement.kind == "out"
    assert v.extra_failed == ("X:adc_bits_toggle",)


def test_known_limit_stuck_bit_outside_the_swept_codes() -> None:
    """Bit 14 stuck at 0 corrupts only negative codes (below −16384 LSB … ) — which a unit with
    a positive bias never produces on the 0…90° sweep: it PASSes, and no check on these codes
    can see it."""
    base = {"X": _axis(bias_mps2=0.1), "Y": _axis(bias_mps2=0.1)}
    stuck = StuckBit("X", 14, 0)
    s = scenario(base, 0, stuck=(stuck,))
    assert not sweep_sees(s, stuck)
    v = evaluate(s, (stuck_bits_check,))
    assert v.outcome.verdict == "PASS" and v.judgement.kind == "out" and not v.extra_failed
