"""One axis of an Analog Devices ADXL203 (±1.7 g, dual axis) as the ADS1100 sees it.

Datasheet behaviour modelled (calibration.md §6):

- **output** ``Vout = Vs/2 + S·a/g_n`` (0 g at Vs/2), clipped ``swing_margin_v`` from the rails.
  The specified range is ±1.7 g (:attr:`Adxl203Spec.range_g`); beyond it the output keeps
  rising until it clips near the rails;
- **sensitivity** ``S`` = 1.000 V/g at Vs = 5 V and the measured 0.560 V/g at 3 V: the part is
  only approximately ratiometric, so ``S(Vs) = S5·(Vs/5 V)^p`` with
  ``p = ln(0.560)/ln(0.6) ≈ 1.135``, the power law through both datasheet points (monotonic,
  exact at 3 and 5 V, ≈ 0.2 V/g per volt in between);
- **noise** 110 µg/√Hz at 5 V, constant *in volts* (110 µV/√Hz, so ≈ 196 µg/√Hz at 3 V), white
  at the sensor and low-passed by the internal 32 kΩ and the external filter capacitor:
  ``f−3dB = 1/(2π·32 kΩ·C) ≈ 5 µF/C`` (time constant τ = R·C);
- **per-unit errors** (:class:`AxisErrors`): bias, scale error, misalignment, cross-axis
  sensitivity, second-order nonlinearity K2, a linear offset drift in time and an offset
  temperature coefficient with a temperature function of time.

Sensed acceleration along an axis of nominal phase φ at table angle α (x = α + φ + Δα)::

    a = g·sin(x) + c·g·cos(x) + K2·(g·sin x)² + δa + D·t + TC·(T(t) − 25 °C)

That is the in-plane axis of the two-axis unit in mounting A. In general the axis has a true
unit direction s in the unit's frame (:attr:`AxisErrors.direction`; for an in-plane axis
(cos(φ + Δα), sin(φ + Δα), 0), with the cross-axis direction p = (−sin, cos, 0) of the same
angle) and the world's mounting gives gravity's direction u (:mod:`harness.core.frames`), so
``g·sin x`` is ``g·s·u`` and ``g·cos x`` is ``g·p·u`` — the same numbers in mounting A.

and ``Vout = Vs/2 + a·S/((1 + e)·g_n)``: with the ADS1100 this gives exactly the harness model
``N = (g·sin(α + φ + Δα) + δa)/(k0·(1 + e))`` when c = K2 = D = TC = 0, i.e. ``scale_error`` e
is the passport's dk/k0 (k0 from the nominal sensitivity at the unit's supply, g_n = 9.80665).

**Noise per sample.** The ADS1100 averages its input over each conversion (a boxcar of length
T = 1/DR), so the per-sample noise is ``σ = n·√ENBW_eff`` with ::

    ENBW_eff = ∫₀^∞ |H_RC(f)|²·sinc²(f·T) df = 1/(2T) − τ·(1 − e^(−T/τ))/(2T²)

(one-sided density n; → 1/(2T) = DR/2 for a fast filter, → 1/(4τ) = π/2·f−3dB for a slow one).
At 8 SPS with the default 1 µF (f−3dB = 4.97 Hz, τ = 32 ms) ENBW_eff = 2.997 Hz and
σ = 190.4 µV = 190.4 µg at 5 V; quantisation adds LSB/√12 = 44 µV in quadrature.

The filtered noise is an Ornstein–Uhlenbeck process, simulated *exactly*: per conversion window
the pair (filter state at the end, integral over the window) is drawn from its conditional
Gaussian given the state at the start. Consecutive samples are therefore correlated when τ is
not small against T (lag-1 correlation ``(1 − a)²/(2(T/τ − 1 + a))``, a = e^(−T/τ): 0.16 at
8 SPS, 0.85 at 128 SPS with 1 µF), as on the real chain.

**Determinism.** Noise comes from ``drivers.sim.noise.stream(seed, unit, axis, *context)``:
the k-th conversion evaluated in an acquisition context uses normals 3k … 3k+2 of that stream,
and every context starts with a fresh stationary filter state. By default the k-th sample is
the k-th window of a *back-to-back* sequence, whatever pauses lie between the conversions that
were actually read (a conversion skipped by the driver's pacing, the poll overhead of
single-shot mode), because those pauses depend on the phase of the converter against the
reads, which a resumed run cannot reproduce; so a context replays bit-identically — after a
resume, or with other contexts read in between. This slightly overstates the correlation
across a pause. ``exact_gaps=True`` decays the filter state exactly across pauses instead (for
noise studies; replay is then exact only for identical timing).

**Noise bursts** (a fault for robustness tests, e.g. vibration from a passing forklift or a
noisy supply): :class:`NoiseBurst` multiplies the noise density by ``factor`` during a range of
positions of one run (keyed by the World's context, as the noise streams are), so the burst
draws the same normals as the quiet run and scales them: a position's noise σ becomes
``factor``·σ, exactly what a ``factor``-fold density over the whole position gives.

Simplifications: the deterministic part uses the table angle at the time the conversion is
evaluated (the World exposes the angle *now*; acquisitions read a settled table) and ignores the
RC lag of the signal; the ADS1100's own 4 µVp-p noise is neglected.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from drivers.sim.noise import stream
from drivers.sim.world import World

# the chain's noise model is shared with the planner (re-exported for the simulator's users)
from harness.core.chainnoise import NOISE_DENSITY_V_PER_RTHZ as NOISE_DENSITY_V_PER_RTHZ
from harness.core.chainnoise import R_FILTER_OHM as R_FILTER_OHM
from harness.core.chainnoise import enbw_hz as enbw_hz
from harness.core.chainnoise import filter_f3db_hz as filter_f3db_hz
from harness.core.chainnoise import lag_correlation as lag_correlation
from harness.core.chainnoise import sample_noise_v as sample_noise_v
from harness.core.frames import Mounting3D
from harness.core.model import STANDARD_GRAVITY_MPS2

_BLOCK_SAMPLES = 1024  # conversions per block of pre-drawn normals
_GAP_EPS_S = 1e-9  # float noise in back-to-back window times is not a gap


def sensitivity_v_per_g(vs_v: float, *, at_5v_v_per_g: float = 1.000,
                        at_3v_v_per_g: float = 0.560) -> float:
    """Sensitivity at supply ``vs_v``: the power law through (3 V, 0.560) and (5 V, 1.000)."""
    if not (math.isfinite(vs_v) and vs_v > 0):
        raise ValueError(f"vs_v {vs_v!r}: expected a positive voltage")
    p = math.log(at_3v_v_per_g / at_5v_v_per_g) / math.log(3.0 / 5.0)
    return float(at_5v_v_per_g * (vs_v / 5.0) ** p)


@dataclass(frozen=True)
class Adxl203Spec:
    """Electrical configuration and datasheet constants of one ADXL203 on the plate."""

    vs_v: float = 5.0
    filter_capacitance_f: float = 1.0e-6
    r_filter_ohm: float = R_FILTER_OHM
    noise_density_v_per_rthz: float = NOISE_DENSITY_V_PER_RTHZ
    sensitivity_at_5v_v_per_g: float = 1.000
    sensitivity_at_3v_v_per_g: float = 0.560
    range_g: float = 1.7
    swing_margin_v: float = 0.05

    def __post_init__(self) -> None:
        if not 2.5 <= self.vs_v <= 6.5:
            raise ValueError(f"vs_v {self.vs_v!r}: the ADXL203 runs on 3–6 V")
        if not self.filter_capacitance_f >= 2000e-12:
            raise ValueError("filter_capacitance_f: the datasheet asks for C ≥ 2000 pF")
        if not (self.r_filter_ohm > 0 and self.noise_density_v_per_rthz >= 0):
            raise ValueError("r_filter_ohm must be > 0 and the noise density ≥ 0")

    @property
    def sensitivity_v_per_g(self) -> float:
        """Nominal sensitivity at :attr:`vs_v`, V per g_n."""
        return sensitivity_v_per_g(self.vs_v, at_5v_v_per_g=self.sensitivity_at_5v_v_per_g,
                                   at_3v_v_per_g=self.sensitivity_at_3v_v_per_g)

    @property
    def tau_s(self) -> float:
        """Output filter time constant R·C, seconds."""
        return self.r_filter_ohm * self.filter_capacitance_f

    @property
    def f3db_hz(self) -> float:
        return filter_f3db_hz(self.filter_capacitance_f, self.r_filter_ohm)

    @property
    def zero_g_v(self) -> float:
        """Nominal 0 g output, Vs/2."""
        return self.vs_v / 2.0

    def sample_noise_v(self, window_s: float) -> float:
        """Per-conversion noise σ for a conversion window, volts (see the module doc)."""
        return sample_noise_v(self.noise_density_v_per_rthz, self.tau_s, window_s)

    def enbw_hz(self, window_s: float) -> float:
        return enbw_hz(self.tau_s, window_s)


@dataclass(frozen=True)
class AxisErrors:
    """True error coefficients of one axis (the simulation's truth).

    ``phase_deg`` nominal phase in the tilt plane (X 0°, Y 90°); ``bias_mps2`` δa;
    ``scale_error`` e = dk/k0 (relative; the true sensitivity is S_nom/(1 + e));
    ``misalignment_deg`` Δα; ``cross_axis`` c (fraction of g·cos x); ``k2_per_mps2`` K2 in
    (m/s²)/(m/s²)²; ``drift_mps2_per_s`` linear offset drift D in station time;
    ``tempco_mps2_per_degc`` offset temperature coefficient (0.1 mg/°C ≈ 0.00098 m/s²/°C).
    """

    phase_deg: float = 0.0
    bias_mps2: float = 0.0
    scale_error: float = 0.0
    misalignment_deg: float = 0.0
    cross_axis: float = 0.0
    k2_per_mps2: float = 0.0
    drift_mps2_per_s: float = 0.0
    tempco_mps2_per_degc: float = 0.0
    direction: tuple[float, float, float] | None = None

    def __post_init__(self) -> None:
        for name in ("phase_deg", "bias_mps2", "scale_error", "misalignment_deg", "cross_axis",
                     "k2_per_mps2", "drift_mps2_per_s", "tempco_mps2_per_degc"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"{name}: expected a finite number")
        if not self.scale_error > -0.5:
            raise ValueError(f"scale_error {self.scale_error!r}: expected > −0.5")
        d = self.direction
        if d is not None:
            if len(d) != 3 or not all(math.isfinite(c) for c in d) \
                    or abs(math.sqrt(sum(c * c for c in d)) - 1.0) > 1e-9:
                raise ValueError(f"direction {d!r}: expected a unit vector of 3 finite numbers")
            if self.cross_axis or self.misalignment_deg:
                raise ValueError("direction: a 3-D direction already holds the misalignment "
                                 "and the cross-axis sensitivity; give them as 0")

    def vectors(self) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        """The true sensitivity direction s and the cross-axis direction p (unit frame): a 3-D
        ``direction`` with no cross-axis term, or the in-plane pair at φ + Δα."""
        if self.direction is not None:
            return (float(self.direction[0]), float(self.direction[1]),
                    float(self.direction[2])), (0.0, 0.0, 0.0)
        x = math.radians(self.phase_deg + self.misalignment_deg)
        return (math.cos(x), math.sin(x), 0.0), (-math.sin(x), math.cos(x), 0.0)


@dataclass(frozen=True)
class NoiseBurst:
    """Noise ``factor`` times the datasheet density during ``positions`` positions of ``run``
    from ``first_position`` on (0-based, as the World's context (run, position) counts them)."""

    run: int
    first_position: int
    positions: int = 1
    factor: float = 10.0

    def __post_init__(self) -> None:
        if self.run < 0 or self.first_position < 0 or self.positions < 1:
            raise ValueError("run and first_position must be ≥ 0 and positions ≥ 1")
        if not (math.isfinite(self.factor) and self.factor >= 0):
            raise ValueError(f"factor {self.factor!r}: expected a finite number ≥ 0")

    def covers(self, context: tuple[int, ...]) -> bool:
        """True if the acquisition context (run, position, ...) lies inside the burst."""
        if len(context) < 2:
            return False
        run, position = context[0], context[1]
        return run == self.run and \
            self.first_position <= position < self.first_position + self.positions


def burst_factor(bursts: Sequence[NoiseBurst], context: tuple[int, ...]) -> float:
    """Noise multiplier in ``context``: the largest factor of the bursts covering it (1 where
    none does)."""
    covering = [b.factor for b in bursts if b.covers(context)]
    return max(covering) if covering else 1.0


class _WindowCoefficients:
    """Exact one-window transition of the OU noise (σ_x = 1): state decay, the Cholesky factor
    of (end state, window integral), and the window length."""

    __slots__ = ("a", "b", "c21", "s1", "s2", "window_s")

    def __init__(self, tau_s: float, window_s: float) -> None:
        u = window_s / tau_s
        em = -math.expm1(-u)  # 1 − a
        em2 = -math.expm1(-2.0 * u)  # 1 − a²
        if u < 1e-2:  # u − 2(1 − a) + (1 − a²)/2 cancels to O(u³): use its series
            bracket = u**3 / 3.0 - u**4 / 4.0 + 7.0 * u**5 / 60.0
        else:
            bracket = u - 2.0 * em + em2 / 2.0
        self.a = 1.0 - em
        self.s1 = math.sqrt(em2)
        self.b = tau_s * em  # integral of the decaying initial state
        self.c21 = tau_s * em * em / self.s1
        self.s2 = tau_s * math.sqrt(max(0.0, 2.0 * bracket - em**4 / em2))
        self.window_s = window_s


class Adxl203Axis:
    """One axis of one unit; implements the ADS1100 model's ``AnalogInput``.

    ``unit`` (serial) and ``axis`` (name) key the noise stream together with the World's seed
    and context. ``g_mps2`` is the true local gravity magnitude; ``temperature_c(t_s)`` the
    sensor temperature (default: 25 °C, no temperature drift). The differential input is
    ``Vout − reference_v`` with the reference at Vs/2 unless given (calibration.md §6.4).
    ``exact_gaps``: decay the noise state across pauses between conversions (see the module
    doc; off by default so that contexts replay whatever the read timing). ``noise_bursts``:
    :class:`NoiseBurst` faults (the attribute may also be set later, between contexts).
    """

    def __init__(self, world: World, *, unit: str, axis: str,
                 errors: AxisErrors | None = None, spec: Adxl203Spec | None = None,
                 g_mps2: float = STANDARD_GRAVITY_MPS2,
                 temperature_c: Callable[[float], float] | None = None,
                 reference_temperature_c: float = 25.0,
                 reference_v: float | None = None, exact_gaps: bool = False,
                 noise_bursts: Sequence[NoiseBurst] = ()) -> None:
        self.world = world
        self.unit = str(unit)
        self.axis = str(axis)
        self.spec = spec if spec is not None else Adxl203Spec()
        self.errors = errors if errors is not None else AxisErrors()
        if not 9.0 < g_mps2 < 10.5:
            raise ValueError(f"g_mps2 {g_mps2!r}: expected local gravity")
        self.g_mps2 = float(g_mps2)
        self.temperature_c = temperature_c
        self.reference_temperature_c = float(reference_temperature_c)
        self.reference_v = self.spec.zero_g_v if reference_v is None else float(reference_v)
        self._v_low = self.spec.swing_margin_v
        self._v_high = self.spec.vs_v - self.spec.swing_margin_v
        self._tau_s = self.spec.tau_s
        self._noisy = self.spec.noise_density_v_per_rthz > 0
        self._exact_gaps = bool(exact_gaps)
        self.noise_bursts: tuple[NoiseBurst, ...] = tuple(noise_bursts)
        self._burst = 1.0
        # stationary σ of the RC-filtered noise: n²·(1/(4τ))
        self._sigma_x_v = self.spec.noise_density_v_per_rthz / math.sqrt(4.0 * self._tau_s)
        self._coefficients: dict[float, _WindowCoefficients] = {}
        self._context: tuple[int, ...] | None = None
        self._gen: np.random.Generator | None = None
        self._normals: list[float] = []
        self._pos = 0
        self._index = 0
        self._x = 0.0
        self._t_end_s = -math.inf

    @property
    def errors(self) -> AxisErrors:
        """The axis's true errors (settable, e.g. to give a built station's unit other errors)."""
        return self._errors

    @errors.setter
    def errors(self, errors: AxisErrors) -> None:
        self._errors = errors
        self._v_per_mps2 = (self.spec.sensitivity_v_per_g
                            / ((1.0 + errors.scale_error) * STANDARD_GRAVITY_MPS2))
        self._projections: dict[Mounting3D, tuple[float, float, float, float]] = {}

    # --- deterministic part --------------------------------------------------------------

    def _projection(self, m: Mounting3D) -> tuple[float, float, float, float]:
        """(s·e_up, s·e_side, p·e_up, p·e_side) in mounting m: u(α)·s = cos α·s·e_up +
        sin α·s·e_side, computed once per mounting (a conversion needs only two products)."""
        got = self._projections.get(m)
        if got is None:
            s, p = self.errors.vectors()
            up, side = m.e_up.tolist(), m.e_side.tolist()

            def dot(a: tuple[float, float, float], b: list[float]) -> float:
                return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
            got = self._projections[m] = (dot(s, up), dot(s, side), dot(p, up), dot(p, side))
        return got

    def sensed_mps2(self, angle_deg: float, t_s: float,
                    mounting: Mounting3D | None = None) -> float:
        """Noise-free acceleration the axis senses with the unit turned ``angle_deg`` about the
        tilt axis in ``mounting`` (default: the world's), at time ``t_s``."""
        e = self.errors
        s_up, s_side, p_up, p_side = self._projection(
            self.world.mounting if mounting is None else mounting)
        a_rad = math.radians(angle_deg)
        ca, sa = math.cos(a_rad), math.sin(a_rad)
        along = self.g_mps2 * (ca * s_up + sa * s_side)
        a = along + e.k2_per_mps2 * along * along
        if e.cross_axis:
            a += e.cross_axis * self.g_mps2 * (ca * p_up + sa * p_side)
        a += e.bias_mps2 + e.drift_mps2_per_s * t_s
        if e.tempco_mps2_per_degc and self.temperature_c is not None:
            a += e.tempco_mps2_per_degc * (self.temperature_c(t_s) - self.reference_temperature_c)
        return a

    def output_v(self, sensed_mps2: float, noise_v: float = 0.0) -> float:
        """Output pin voltage for a sensed acceleration (plus filtered noise), clipped near the
        rails."""
        v = self.spec.zero_g_v + sensed_mps2 * self._v_per_mps2 + noise_v
        return min(max(v, self._v_low), self._v_high)

    # --- AnalogInput ---------------------------------------------------------------------

    def mean_output_v(self, t_start_s: float, duration_s: float) -> float:
        """Mean output voltage over a conversion window (signal at the current table angle,
        time-dependent terms at the window's middle, noise averaged exactly)."""
        mounting, angle = self.world.orientation()
        sensed = self.sensed_mps2(angle, t_start_s + duration_s / 2.0, mounting)
        noise = self._noise_mean_v(t_start_s, duration_s) if self._noisy else 0.0
        return self.output_v(sensed, noise)

    def mean_v(self, t_start_s: float, duration_s: float) -> float:
        """Differential input of the ADS1100: mean output minus the Vs/2 reference."""
        return self.mean_output_v(t_start_s, duration_s) - self.reference_v

    # --- noise ---------------------------------------------------------------------------

    @property
    def samples_in_context(self) -> int:
        """Conversions drawn so far in the current context (the next one's index)."""
        return self._index

    def sample_noise_v(self, window_s: float) -> float:
        """Documented per-conversion noise σ, volts."""
        return self.spec.sample_noise_v(window_s)

    def _start_context(self, context: tuple[int, ...]) -> None:
        self._context = context
        self._gen = stream(self.world.seed, self.unit, self.axis, *context)
        self._burst = burst_factor(self.noise_bursts, context)
        self._normals = []
        self._pos = 0
        self._index = 0
        self._x = 0.0
        self._t_end_s = -math.inf  # infinite gap: the first state is drawn stationary

    def _noise_mean_v(self, t_start_s: float, duration_s: float) -> float:
        context = self.world.context
        if context != self._context:
            self._start_context(context)
        if self._pos >= len(self._normals):
            # fixed-size blocks keep the stream → sample mapping independent of read pattern
            assert self._gen is not None
            self._normals = self._gen.standard_normal(3 * _BLOCK_SAMPLES).tolist()
            self._pos = 0
        z1, z2, z3 = self._normals[self._pos:self._pos + 3]
        self._pos += 3
        self._index += 1
        sigma = self._sigma_x_v
        x = self._x
        if self._index == 1:  # first conversion of the context: a stationary state
            x = sigma * z3
        elif self._exact_gaps:
            gap = t_start_s - self._t_end_s
            if gap > _GAP_EPS_S:
                decay = math.exp(-gap / self._tau_s)
                x = decay * x + sigma * math.sqrt(1.0 - decay * decay) * z3
        c = self._coefficients.get(duration_s)
        if c is None:
            c = self._coefficients[duration_s] = _WindowCoefficients(self._tau_s, duration_s)
        self._x = c.a * x + sigma * c.s1 * z1
        integral = c.b * x + sigma * (c.c21 * z1 + c.s2 * z2)
        self._t_end_s = t_start_s + duration_s
        return self._burst * integral / duration_s
