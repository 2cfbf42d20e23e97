"""Station time: the physical minimum of a plan, the harness's predicted time, and the
simulated station (real drivers) between the two."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from drivers.sim.station import build_sim_station
from harness.core.errors import InputError
from harness.core.stationtime import (
    channels_per_bus,
    move_time_s,
    physical_minimum,
    position_times_s,
    predicted,
    station_minimum,
)
from harness.station.acquisition import run_acquisition
from harness.station.build import build_station
from harness.station.config import PlanConfig, TableConfig, parse_station
from harness.station.journal import JournalWriter
from harness.station.preflight import SIM_SPEC
from tests.journal_helpers import new_signer

TABLE = TableConfig(min_deg=0.0, max_deg=90.0, max_speed_deg_s=30.0, accel_deg_s2=120.0,
                    in_position_s=0.05)


def test_move_time_triangle_trapezoid_and_constant_speed() -> None:
    # 1° at 120 °/s² never reaches 30 °/s: a triangle, 2·√(d/a)
    assert move_time_s(1.0, 30.0, 120.0) == pytest.approx(2 * math.sqrt(1 / 120))
    # 90°: ramps of 0.25 s each way cover 7.5°, the rest at 30 °/s
    assert move_time_s(90.0, 30.0, 120.0) == pytest.approx(90 / 30 + 30 / 120)
    assert move_time_s(-90.0, 30.0, 120.0) == move_time_s(90.0, 30.0, 120.0)
    assert move_time_s(90.0, 30.0, None) == pytest.approx(3.0)
    assert move_time_s(0.0, 30.0, 120.0) == 0.0
    with pytest.raises(InputError, match="max_speed_deg_s"):
        move_time_s(1.0, 0.0, 120.0)


@given(st.floats(0.0, 720.0), st.floats(0.1, 100.0), st.floats(0.1, 1000.0))
def test_move_time_is_continuous_monotonic_and_never_beats_top_speed(d: float, v: float,
                                                                     a: float) -> None:
    t = move_time_s(d, v, a)
    assert t >= d / v - 1e-12
    assert move_time_s(d * 1.01 + 1e-6, v, a) >= t
    ramp = v * v / a  # where triangle and trapezoid meet
    assert move_time_s(ramp, v, a) == pytest.approx(move_time_s(ramp * (1 + 1e-12), v, a),
                                                    rel=1e-6)


def test_physical_minimum_by_hand() -> None:
    angles = [0.0, 45.0, 90.0]
    m = physical_minimum(angles, runs=2, samples=8, data_rate_sps=8, settle_s=1.0, table=TABLE)
    move45 = 45 / 30 + 30 / 120
    move90 = 90 / 30 + 30 / 120
    # from home (0°) the first position needs no move; each run 0→45→90, then back to 0
    assert m.moves_s == pytest.approx(4 * move45 + move90)
    assert m.in_position_s == pytest.approx(5 * 0.05)
    assert m.settle_s == 6.0 and m.sampling_s == 6.0 and m.remount_s == 0.0
    assert m.total_s == pytest.approx(4 * move45 + move90 + 0.25 + 12.0)


def test_remounting_costs_one_prompt_per_mounting_change_and_the_first() -> None:
    m = physical_minimum([0.0, 90.0, 45.0], runs=4, samples=1, data_rate_sps=8, settle_s=0.0,
                         table=TABLE, mountings=("A", "B"), remount_s=60.0)
    assert m.remount_s == 4 * 60.0
    one = physical_minimum([0.0, 90.0, 45.0], runs=4, samples=1, data_rate_sps=8,
                           settle_s=0.0, table=TABLE, mountings=("A",), remount_s=60.0)
    assert one.remount_s == 0.0


def test_predicted_adds_driver_overheads_and_continuous_costs_more() -> None:
    plan = PlanConfig("sweep", tuple(float(a) for a in range(91)), 16, 1.0, "single-shot")
    m = physical_minimum(plan.angles_deg, runs=4, samples=16, data_rate_sps=8, settle_s=1.0,
                         table=TABLE)
    single = predicted(plan, runs=4, data_rate_sps=8, table=TABLE, channels=2)
    cont = predicted(dataclasses.replace(plan, adc_mode="continuous"), runs=4, data_rate_sps=8,
                     table=TABLE, channels=2)
    assert m.total_s < single.total_s < 1.02 * m.total_s
    # continuous mode: two paced periods before the first fresh conversion, 5 % pacing margin
    assert cont.total_s > 1.05 * m.total_s
    # a plate whose transfers fill the conversion period is bus-limited at 128 SPS
    fast = dataclasses.replace(plan, samples=256)
    assert (predicted(fast, runs=1, data_rate_sps=128, table=TABLE, channels=16).total_s
            > predicted(fast, runs=1, data_rate_sps=128, table=TABLE, channels=2).total_s)


def test_every_bus_has_its_own_reader_so_the_busiest_bus_paces_a_position() -> None:
    plan = PlanConfig("sweep", tuple(float(a) for a in range(0, 91, 3)), 256, 1.0,
                      "single-shot")

    def pred(channels: int, per_bus: int | None = None) -> float:
        return predicted(plan, runs=1, data_rate_sps=128, table=TABLE, channels=channels,
                         channels_per_bus=per_bus).total_s

    # 16 channels on one bus outlast the 7.8 ms conversion; 8 per bus do not
    assert pred(16, 8) == pytest.approx(pred(8))
    assert pred(16) > 1.05 * pred(16, 8)
    minimum = physical_minimum(plan.angles_deg, runs=1, samples=256, data_rate_sps=128,
                               settle_s=1.0, table=TABLE)
    assert pred(16, 8) < 1.05 * minimum.total_s
    # the positions' times say the same, and a bus never carries more than the plate
    times = position_times_s(plan, runs=1, data_rate_sps=128, table=TABLE, channels=16,
                             channels_per_bus=8)
    assert sum(map(sum, times)) == pytest.approx(pred(16, 8))
    assert pred(2, 8) == pred(2)
    for bad in (0, -1, True, 2.0):
        with pytest.raises(InputError, match="channels_per_bus"):
            pred(16, bad)  # type: ignore[arg-type]


def test_channels_per_bus_counts_the_busiest_bus() -> None:
    assert channels_per_bus([1, 1, 2, 1, 2]) == 3
    assert channels_per_bus([4] * 8 + [5] * 8) == 8
    assert channels_per_bus([]) == 0


def _sim_plate(units: int, plan: dict[str, object], rate: int, tmp: Path, runs: int = 1
               ) -> tuple[float, float, float]:
    """Simulated station time of one plate (real drivers), its minimum and prediction."""
    sim = build_sim_station(n_units=units, seed=3, use_pty=False)
    table = sim.station_table(product_spec=str(SIM_SPEC), reports_dir=str(tmp), runs=runs,
                              plan=plan, data_rate_sps=rate)
    cfg = parse_station(table, "simulated station", "0" * 64, tmp)
    serials = [u.serial for u in sim.units]
    station = build_station(cfg, serials, operator=sim.operator, sim=sim)
    signer = new_signer(simulated=True)
    writers = {s: JournalWriter.create(tmp / f"{s}.journal.jsonl", {"unit": s}, signer)
               for s in serials}
    try:
        run_acquisition(station, writers)
        end_s = station.clock.now()  # the virtual clock started at 0 with the station
    finally:
        station.close()
    assert cfg.table is not None
    pred = predicted(cfg.plan, runs=runs, data_rate_sps=rate, table=cfg.table,
                     channels=2 * units,
                     channels_per_bus=channels_per_bus(s.bus for s in cfg.slots
                                                       for _ in s.axes))
    return end_s, station_minimum(cfg).total_s, pred.total_s


@pytest.mark.parametrize(("mode", "rate", "units"), [("single-shot", 8, 1),
                                                     ("continuous", 8, 1),
                                                     ("single-shot", 128, 4),
                                                     ("single-shot", 128, 8)])
def test_simulated_station_lies_between_the_minimum_and_close_to_the_prediction(
        tmp_path: Path, mode: str, rate: int, units: int) -> None:
    plan = {"kind": "sweep", "start_deg": 0.0, "stop_deg": 90.0, "step_deg": 3.0,
            "samples": 4 if rate == 8 else 32, "settle_s": 0.5, "adc_mode": mode}
    station_s, minimum_s, predicted_s = _sim_plate(units, plan, rate, tmp_path)
    assert station_s >= minimum_s  # a station faster than physics would be a bug
    assert station_s == pytest.approx(predicted_s, rel=0.01)


def test_a_plate_on_two_buses_takes_the_time_of_one_bus(tmp_path: Path) -> None:
    plan = {"kind": "list", "angles_deg": [0.0, 45.0, 90.0], "samples": 128, "settle_s": 0.5,
            "adc_mode": "single-shot"}
    (tmp_path / "four").mkdir()
    (tmp_path / "eight").mkdir()
    four, _, _ = _sim_plate(4, plan, 128, tmp_path / "four")    # 8 channels on bus 1
    eight, _, _ = _sim_plate(8, plan, 128, tmp_path / "eight")  # and 8 more on bus 2
    # the second bus's transfers overlap the first's (one reader for both: +7 % here); only
    # its eight channels' probes at bring-up and configuration before the run add up (1 ms
    # each: a probe read, a configuration write and its read-back)
    assert eight - four == pytest.approx(8 * (38 + 20 + 38) / 100_000.0, rel=1e-6)


def test_station_minimum_needs_the_table(tmp_path: Path) -> None:
    sim = build_sim_station(n_units=1, use_pty=False)
    try:
        table = sim.station_table(product_spec=str(SIM_SPEC), reports_dir=str(tmp_path))
    finally:
        sim.close()
    del table["table"]
    cfg = parse_station(table, "simulated station", "0" * 64, tmp_path)
    with pytest.raises(InputError, match="table: missing"):
        station_minimum(cfg)
