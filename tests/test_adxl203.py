"""The simulated ADXL203 + ADS1100 chain against the datasheets (calibration.md §5.4, §6, §7):
sensitivity and ratiometry, codes per g, noise over the documented effective bandwidth, sample
correlation, the true-error model, determinism of the noise, and the unit population/wiring."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from scipy import integrate

from drivers.ads1100 import Ads1100, read_parallel
from drivers.base import VirtualClock
from drivers.sim.adxl203 import (
    Adxl203Axis,
    Adxl203Spec,
    AxisErrors,
    enbw_hz,
    filter_f3db_hz,
    lag_correlation,
    sample_noise_v,
    sensitivity_v_per_g,
)
from drivers.sim.i2c_bus import SimI2cBus
from drivers.sim.units import (
    PopulationSpec,
    SimUnit,
    SimUnitRig,
    attach_plate,
    attach_units,
    draw_unit,
    draw_units,
    equivalent_linear,
)
from drivers.sim.world import World
from harness.core.model import STANDARD_GRAVITY_MPS2, nominal_scale_mps2_per_code, predict_codes

G = STANDARD_GRAVITY_MPS2
QUIET = Adxl203Spec(noise_density_v_per_rthz=0.0)


def station(unit: SimUnit | None = None, *, spec: Adxl203Spec | None = None, seed: int = 7,
            angle_deg: float = 0.0,
            ) -> tuple[VirtualClock, World, list[float], SimI2cBus, list[SimUnitRig]]:
    clock = VirtualClock()
    world = World(clock, seed=seed)
    angle = [angle_deg]
    world.attach_table(lambda _t: angle[0])
    bus = SimI2cBus(1)
    rigs = attach_units(world, bus, [unit or SimUnit("SN0001")], spec=spec)
    return clock, world, angle, bus, rigs


# --- datasheet facts ------------------------------------------------------------------------


def test_sensitivity_is_1000_mv_per_g_at_5v_and_560_at_3v() -> None:
    assert sensitivity_v_per_g(5.0) == pytest.approx(1.0, rel=1e-12)
    assert sensitivity_v_per_g(3.0) == pytest.approx(0.560, rel=1e-12)
    s = [sensitivity_v_per_g(v) for v in np.linspace(3.0, 6.0, 31)]
    assert all(b > a for a, b in itertools.pairwise(s))
    assert sensitivity_v_per_g(4.0) == pytest.approx(0.78, abs=0.01)  # ≈ 0.22 V/g per volt


@pytest.mark.parametrize(("f_hz", "c_uf"), [(1, 4.7), (10, 0.47), (50, 0.10), (100, 0.05),
                                            (200, 0.027), (500, 0.01)])
def test_filter_bandwidth_matches_the_datasheet_table(f_hz: float, c_uf: float) -> None:
    assert filter_f3db_hz(c_uf * 1e-6) == pytest.approx(f_hz, rel=0.09)
    assert filter_f3db_hz(c_uf * 1e-6) == pytest.approx(5e-6 / (c_uf * 1e-6), rel=0.01)


@pytest.mark.parametrize("c_f", [0.01e-6, 0.1e-6, 1e-6, 4.7e-6, 47e-6])
@pytest.mark.parametrize("rate", [8, 16, 32, 128])
def test_enbw_closed_form_equals_the_integral_of_rc_times_sinc_squared(c_f: float,
                                                                        rate: int) -> None:
    tau = 32e3 * c_f
    window = 1.0 / rate

    def integrand(f: float) -> float:
        return float(np.sinc(f * window) ** 2 / (1.0 + (2 * math.pi * f * tau) ** 2))

    # integrate lobe by lobe of the sinc² (zeros at k·rate) up to K lobes; beyond, sin² averages
    # to 1/2: ∫_F^∞ |H|²/(2π²f²T²) df = (1/(2π²T²))·(1/F − b·(π/2 − atan(b·F))), b = 2πτ
    lobes = 300
    edges = [k * rate for k in range(0, lobes + 1)]
    total = sum(integrate.quad(integrand, a, b, limit=100)[0]
                for a, b in itertools.pairwise(edges))
    f_end, b = edges[-1], 2 * math.pi * tau
    total += (1 / f_end - b * (math.pi / 2 - math.atan(b * f_end))) / (2 * math.pi**2 * window**2)
    assert enbw_hz(tau, window) == pytest.approx(total, rel=1e-5)


def test_enbw_limits() -> None:
    assert enbw_hz(0.0, 0.125) == 4.0  # boxcar only: DR/2
    tau = 1.0
    assert enbw_hz(tau, 1e-4) == pytest.approx(1 / (4 * tau), rel=1e-3)  # RC only: π/2·f−3dB


def test_output_is_vs_over_2_at_0g_and_clips_near_the_rails() -> None:
    world = World(VirtualClock())
    ax = Adxl203Axis(world, unit="U", axis="X", spec=QUIET)
    assert ax.output_v(0.0) == 2.5
    assert ax.output_v(1.7 * G) == pytest.approx(4.2)  # inside the specified range: linear
    assert ax.output_v(3.0 * G) == pytest.approx(4.95)  # beyond it: near the rail
    assert ax.output_v(-3.0 * G) == pytest.approx(0.05)
    assert ax.mean_v(0.0, 0.125) == 0.0  # Vin− at Vs/2: 0 g is differential 0


# --- the chain: codes per g, noise ----------------------------------------------------------


@pytest.mark.parametrize(("rate", "vs_v", "codes_per_g"),
                         [(8, 5.0, 6553.6), (16, 5.0, 3276.8), (32, 5.0, 1638.4),
                          (128, 5.0, 409.6), (8, 3.0, 32768 * 0.56 / 3.0)])
def test_codes_per_g_match_the_formula(rate: int, vs_v: float, codes_per_g: float) -> None:
    clock, _, angle, bus, _ = station(spec=Adxl203Spec(vs_v=vs_v, noise_density_v_per_rthz=0.0))
    drv = Ads1100(bus, 0x48, clock, bus_number=1)
    drv.configure(data_rate_sps=rate, pga=1, single_shot=True)
    angles = np.linspace(-90.0, 90.0, 181)
    codes = []
    for a in angles:
        angle[0] = float(a)
        codes.append(drv.read_code())
    slope, _ = np.polyfit(np.sin(np.radians(angles)), codes, 1)
    assert slope == pytest.approx(codes_per_g, abs=0.1)


def test_tilt_beyond_the_pga_full_scale_saturates_and_is_counted() -> None:
    clock, _, angle, bus, _ = station()
    drv = Ads1100(bus, 0x48, clock, bus_number=1)
    drv.configure(data_rate_sps=8, pga=8)  # full scale ±0.625 V = ±0.625 g at 5 V
    angle[0] = 90.0
    s = drv.read_codes(20)
    assert s.codes == (32767,) * 20 and s.saturated == 20
    angle[0] = -30.0  # −0.5 g: inside the range again
    s = drv.read_codes(20)
    assert s.saturated == 0 and abs(sum(s.codes) / 20 - (-0.5 * 8 * 32768 / 5)) < 5


def test_noise_at_0g_5v_8sps_matches_110ug_per_rthz_over_the_documented_enbw() -> None:
    spec = Adxl203Spec()  # 5 V, 1 µF: f−3dB 4.97 Hz
    clock, _, _, bus, _ = station(spec=spec)
    drv = Ads1100(bus, 0x48, clock, bus_number=1)
    drv.configure(data_rate_sps=8, pga=1)
    s = drv.read_codes(10_000)  # ≈ 22 station minutes
    lsb_v = 5.0 / 32768
    sigma_v = float(np.std(s.codes, ddof=1)) * lsb_v
    window = 1.0 / 8
    enbw = spec.enbw_hz(window)
    assert enbw == pytest.approx(2.9966, rel=1e-4)
    documented = spec.sample_noise_v(window)
    assert documented == pytest.approx(190.4e-6, rel=1e-3)
    # quantisation (LSB/√12 = 44 µV) adds in quadrature; remove it to estimate the density
    density = math.sqrt(sigma_v**2 - lsb_v**2 / 12) / math.sqrt(enbw)
    assert density == pytest.approx(110e-6, rel=0.10)
    assert sigma_v == pytest.approx(math.hypot(documented, lsb_v / math.sqrt(12)), rel=0.05)
    assert abs(float(np.mean(s.codes))) < 0.1  # 0 g reads ≈ code 0


@pytest.mark.parametrize(("c_f", "rate"), [(1e-6, 8), (1e-6, 128), (4.7e-6, 32), (0.01e-6, 8)])
def test_window_averaged_noise_has_the_documented_sigma_and_correlation(c_f: float,
                                                                        rate: int) -> None:
    spec = Adxl203Spec(filter_capacitance_f=c_f)
    world = World(VirtualClock(), seed=3)
    ax = Adxl203Axis(world, unit="U", axis="X", spec=spec)
    window = 1.0 / rate
    v = np.array([ax.mean_v(k * window, window) for k in range(20_000)])
    rho = lag_correlation(spec.tau_s, window)
    # the sample std of correlated data scatters more: allow for the effective sample size
    n_eff = 20_000 * (1 - rho) / (1 + rho)
    tol = 4 / math.sqrt(2 * n_eff)
    assert float(np.std(v, ddof=1)) == pytest.approx(spec.sample_noise_v(window), rel=tol)
    assert float(np.corrcoef(v[:-1], v[1:])[0, 1]) == pytest.approx(rho, abs=0.03)


def test_slow_filter_decorrelates_across_gaps_with_exact_gaps() -> None:
    spec = Adxl203Spec(filter_capacitance_f=4.7e-6)  # τ = 150 ms
    world = World(VirtualClock(), seed=5)
    ax = Adxl203Axis(world, unit="U", axis="X", spec=spec, exact_gaps=True)
    w = 1 / 128
    # pairs of back-to-back windows separated by 2 s pauses: pairs correlate, pairs do not
    pairs = np.array([[ax.mean_v(k * 2.0, w), ax.mean_v(k * 2.0 + w, w)] for k in range(4000)])
    assert float(np.corrcoef(pairs[:, 0], pairs[:, 1])[0, 1]) == pytest.approx(
        lag_correlation(spec.tau_s, w), abs=0.03)
    assert abs(float(np.corrcoef(pairs[:-1, 1], pairs[1:, 0])[0, 1])) < 0.06
    assert float(np.std(pairs)) == pytest.approx(spec.sample_noise_v(w), rel=0.06)


def test_noise_is_constant_in_volts_so_larger_in_g_at_3v() -> None:
    s5, s3 = Adxl203Spec(vs_v=5.0), Adxl203Spec(vs_v=3.0)
    assert s5.sample_noise_v(0.125) == s3.sample_noise_v(0.125)
    density_3v_ug = 110.0 / s3.sensitivity_v_per_g
    assert density_3v_ug == pytest.approx(196.4, abs=0.5)  # the notes' "190 µg/√Hz at 3 V"


def test_sample_noise_helper() -> None:
    assert sample_noise_v(110e-6, 0.0, 0.125) == pytest.approx(110e-6 * 2.0)


# --- true errors ----------------------------------------------------------------------------


def test_axis_errors_reproduce_the_harness_model() -> None:
    x = AxisErrors(phase_deg=0.0, bias_mps2=0.31, scale_error=-4.2e-3, misalignment_deg=1.7,
                   k2_per_mps2=2e-4)
    y = AxisErrors(phase_deg=90.0, bias_mps2=-0.12, scale_error=7e-3, misalignment_deg=-2.2)
    unit = SimUnit("SN0042", x=x, y=y)
    clock, _, angle, bus, rigs = station(unit, spec=QUIET)
    assert rigs[0].addresses == {"X": 0x48, "Y": 0x49}
    k0 = nominal_scale_mps2_per_code(vdd_v=5.0, sensitivity_v_per_g=1.0, data_rate_sps=8, pga=1)
    chans = [Ads1100(bus, a, clock, bus_number=1) for a in (0x48, 0x49)]
    for c in chans:
        c.configure(data_rate_sps=8, pga=1)
    for a in np.linspace(0.0, 360.0, 25):
        angle[0] = float(a)
        got = [s.codes[0] for s in read_parallel(chans, 1)]
        for code, e in zip(got, (x, y), strict=True):
            want = float(predict_codes(a, bias_mps2=e.bias_mps2,
                                       scale_mps2_per_code=k0 * (1 + e.scale_error),
                                       misalignment_deg=e.misalignment_deg, phase_deg=e.phase_deg,
                                       k2_per_mps2=e.k2_per_mps2))
            assert abs(code - want) <= 0.5 + 1e-6


def test_cross_axis_folds_into_misalignment_and_scale() -> None:
    e = AxisErrors(bias_mps2=0.2, scale_error=3e-3, misalignment_deg=0.5, cross_axis=0.015)
    world = World(VirtualClock())
    ax = Adxl203Axis(world, unit="U", axis="X", errors=e, spec=QUIET)
    lin = equivalent_linear(e)
    k0 = G * 5.0 / 32768
    for a in np.linspace(0, 360, 13):
        model = float(predict_codes(a, bias_mps2=lin.bias_mps2,
                                    scale_mps2_per_code=k0 * (1 + lin.scale_error),
                                    misalignment_deg=lin.misalignment_deg))
        sensed_v = ax.output_v(ax.sensed_mps2(float(a), 0.0)) - 2.5
        assert sensed_v * 32768 / 5.0 == pytest.approx(model, abs=1e-6)


def test_linear_drift_and_temperature_coefficient() -> None:
    e = AxisErrors(drift_mps2_per_s=1e-4, tempco_mps2_per_degc=0.98e-3)
    world = World(VirtualClock())
    ax = Adxl203Axis(world, unit="U", axis="X", errors=e, spec=QUIET,
                     temperature_c=lambda t: 25.0 + 0.01 * t)
    assert ax.sensed_mps2(0.0, 0.0) == 0.0
    assert ax.sensed_mps2(0.0, 100.0) == pytest.approx(1e-2 + 0.98e-3 * 1.0)
    # the conversion evaluates time-dependent terms at the middle of its window
    assert ax.mean_v(100.0, 0.25) == pytest.approx(
        ax.output_v(ax.sensed_mps2(0.0, 100.125)) - 2.5)


# --- determinism ----------------------------------------------------------------------------


def _codes(seed: int, context: tuple[int, ...], *, serial: str = "SN0001",
           detour: bool = False) -> tuple[int, ...]:
    clock, world, _, bus, _ = station(SimUnit(serial), seed=seed)
    drv = Ads1100(bus, 0x48, clock, bus_number=1)
    drv.configure(data_rate_sps=128, pga=8)
    if detour:  # read another context first: must not change this one
        world.set_context(9, 9)
        drv.read_codes(37)
        clock.sleep(12.3)
    world.set_context(*context)
    return drv.read_codes(200).codes


def test_noise_replays_per_context_whatever_was_read_before() -> None:
    a = _codes(11, (2, 5))
    assert a == _codes(11, (2, 5), detour=True)  # a resumed run replays identically
    assert a != _codes(11, (2, 6))
    assert a != _codes(12, (2, 5))
    assert a != _codes(11, (2, 5), serial="SN0002")
    assert len(set(a)) >= 4  # noisy codes, not a constant


def test_axes_of_one_unit_have_independent_noise() -> None:
    world = World(VirtualClock(), seed=1)
    x = Adxl203Axis(world, unit="U", axis="X")
    y = Adxl203Axis(world, unit="U", axis="Y")
    vx = np.array([x.mean_v(k / 8, 1 / 8) for k in range(3000)])
    vy = np.array([y.mean_v(k / 8, 1 / 8) for k in range(3000)])
    assert abs(float(np.corrcoef(vx, vy)[0, 1])) < 0.06


# --- units: population and wiring -----------------------------------------------------------


def test_population_draw_is_seeded_and_of_the_papers_magnitudes() -> None:
    units = draw_units(50, seed=4)
    assert units == draw_units(50, seed=4)
    assert units != draw_units(50, seed=5)
    assert draw_unit("SN0007", 4) == units[6]  # a function of (seed, serial) alone
    spec = PopulationSpec()
    for u in units:
        assert u.in_spec
        for name, e in u.axes.items():
            assert e.phase_deg == {"X": 0.0, "Y": 90.0}[name]
            assert abs(e.bias_mps2) <= spec.bias_max_mps2
            assert spec.scale_error_min <= abs(e.scale_error) <= spec.scale_error_max
            assert abs(e.misalignment_deg) <= spec.misalignment_max_deg
            assert abs(e.cross_axis) <= spec.cross_axis_max
    biases = [abs(u.x.bias_mps2) for u in units]
    assert max(biases) > 0.3  # the draw spans the range, not a corner of it


def test_faulty_units_have_one_parameter_well_out_of_spec() -> None:
    spec = PopulationSpec()
    units = draw_units(30, seed=8, faulty=range(30))
    for u in units:
        assert not u.in_spec
        ratios = [max(abs(e.bias_mps2) / spec.bias_max_mps2,
                      abs(e.scale_error) / spec.scale_error_max,
                      abs(e.misalignment_deg) / spec.misalignment_max_deg)
                  for e in u.axes.values()]
        assert max(ratios) >= spec.fault_factor_min
        assert sorted(r > 1 for r in ratios) == [False, True]


def test_units_are_wired_in_plate_order_four_per_bus() -> None:
    clock = VirtualClock()
    world = World(clock)
    buses = [SimI2cBus(1), SimI2cBus(4)]
    units = draw_units(6, seed=1)
    rigs = attach_plate(world, buses, units)
    assert [(r.unit.serial, r.bus_number, r.addresses) for r in rigs[:2]] == [
        ("SN0001", 1, {"X": 0x48, "Y": 0x49}), ("SN0002", 1, {"X": 0x4A, "Y": 0x4B})]
    assert rigs[4].bus_number == 4 and rigs[4].addresses == {"X": 0x48, "Y": 0x49}
    assert buses[0].addresses == tuple(range(0x48, 0x50))
    assert buses[1].addresses == (0x48, 0x49, 0x4A, 0x4B)
    assert rigs[0].channel("Y").chip is buses[0].device(0x49)
    with pytest.raises(ValueError, match="at most 4"):
        attach_units(world, SimI2cBus(2), draw_units(5, seed=1))
    with pytest.raises(ValueError, match="buses"):
        attach_plate(world, [SimI2cBus(3)], draw_units(5, seed=1))
