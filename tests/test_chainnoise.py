"""The planner's noise model (harness.core.chainnoise) against the simulated chain read through the
real ADS1100 driver: the scatter of position means of n samples, with the conversions'
correlation and the ADC's rounding (which does not average out at 128 SPS)."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from drivers.ads1100 import Ads1100
from drivers.base import VirtualClock
from drivers.sim.adxl203 import Adxl203Spec
from drivers.sim.i2c_bus import SimI2cBus
from drivers.sim.units import SimUnit, attach_units
from drivers.sim.world import World
from harness.core.chainnoise import position_mean_sigma_codes, rounding_floor, sample_noise_v
from harness.core.model import ADS1100_MIN_CODE


def test_one_sample_is_the_documented_noise_plus_quantisation() -> None:
    lsb_v = 5.0 / 32768
    documented = sample_noise_v(110e-6, 32e3 * 1e-6, 1 / 8)
    assert documented == pytest.approx(190.4e-6, rel=1e-3)
    expected = math.hypot(documented, lsb_v / math.sqrt(12)) / lsb_v
    assert position_mean_sigma_codes(8, 1) == pytest.approx(expected, rel=1e-9)
    assert position_mean_sigma_codes(8, 1) * lsb_v == pytest.approx(195.4e-6, rel=2e-3)


def test_fast_filter_gives_independent_samples() -> None:
    # 10 nF: τ = 0.32 ms against 125 ms conversions, samples nearly independent
    one = position_mean_sigma_codes(8, 1, capacitance_f=10e-9)
    assert position_mean_sigma_codes(8, 100, capacitance_f=10e-9) == pytest.approx(
        one / 10, rel=0.01)


def test_correlated_samples_average_down_more_slowly() -> None:
    one = position_mean_sigma_codes(128, 1)
    assert position_mean_sigma_codes(32, 64) > position_mean_sigma_codes(32, 1) / 8
    # at 128 SPS the samples are strongly correlated and rounding does not average out
    assert position_mean_sigma_codes(128, 256) > 3 * one / 16


def test_rounding_floor_limits() -> None:
    assert rounding_floor(0.0) == pytest.approx(1 / 12, rel=1e-6)
    assert rounding_floor(1.0) < 1e-15
    values = [rounding_floor(s) for s in np.linspace(0, 0.6, 13)]
    assert all(b < a for a, b in itertools.pairwise(values))


def test_bad_arguments_are_refused() -> None:
    with pytest.raises(ValueError, match="data_rate_sps"):
        position_mean_sigma_codes(10, 16)
    with pytest.raises(ValueError, match="samples"):
        position_mean_sigma_codes(8, 0)


@pytest.mark.parametrize(("rate", "samples"), [(8, 16), (32, 20), (128, 64)])
def test_scatter_of_position_means_through_the_driver_matches_the_model(rate: int,
                                                                        samples: int) -> None:
    clock = VirtualClock()
    world = World(clock, seed=11)
    angle = [0.0]
    world.attach_table(lambda _t: angle[0])
    bus = SimI2cBus(1)
    rig = attach_units(world, bus, [SimUnit("SN0001")], spec=Adxl203Spec())[0]
    channel = rig.channels[0]
    drv = Ads1100(bus, channel.address, clock, bus_number=1)
    drv.configure(data_rate_sps=rate, pga=1, single_shot=True)
    sensor = channel.sensor
    codes_per_v = -ADS1100_MIN_CODE[rate] / 5.0
    rng = np.random.default_rng(5)
    errors = []
    positions = 1500
    for k in range(positions):
        # angles spread over many LSB, so the rounding error's fixed part varies as on a sweep
        angle[0] = float(rng.uniform(0.0, 5.0))
        world.set_context(0, k)
        mean = float(np.mean(drv.read_codes(samples).codes))
        true_v = sensor.output_v(sensor.sensed_mps2(angle[0], clock.now())) - sensor.reference_v
        errors.append(mean - true_v * codes_per_v)
    measured = float(np.std(errors, ddof=1))
    model = position_mean_sigma_codes(rate, samples)
    # the sample sd of 1500 values scatters by 1/√(2·1500) ≈ 1.8 %
    assert measured == pytest.approx(model, rel=0.08)
    assert abs(float(np.mean(errors))) < 4 * model / math.sqrt(positions)
