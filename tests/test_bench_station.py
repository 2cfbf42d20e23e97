"""The station-time benchmark on one small acquisition: the simulated station is never faster
than physics, lands within a few % of the prediction, and continuous mode costs more time than
single-shot for the same plan (``benchmarks/bench_station.py``)."""

from __future__ import annotations

from typing import Any

import pytest

from benchmarks.bench_station import TARGET_OVERHEAD_RATIO, Case, measure, plan_table

#: a small plan: the sparse design (31 positions) twice, on one unit at 8 SPS
RUNS = 2


@pytest.fixture(scope="module")
def rows() -> dict[str, dict[str, Any]]:
    return {mode: measure(Case("sparse", 8, 1, mode), runs=RUNS)
            for mode in ("single-shot", "continuous")}


@pytest.mark.parametrize("mode", ["single-shot", "continuous"])
def test_station_time_is_at_least_the_physical_minimum(rows: dict[str, dict[str, Any]],
                                                       mode: str) -> None:
    r = rows[mode]
    assert r["positions"] == RUNS * 31
    assert r["station_s"] >= r["minimum_s"] > 0
    # each part on its own, too: no position moves, settles or samples faster than physics
    for part in ("positioning_s", "sampling_s"):
        assert r["split_s"][part] >= r["split_minimum_s"][part]
    assert r["overhead_ratio"] == pytest.approx(r["station_s"] / r["minimum_s"])


@pytest.mark.parametrize("mode", ["single-shot", "continuous"])
def test_station_time_is_within_a_few_percent_of_the_prediction(
        rows: dict[str, dict[str, Any]], mode: str) -> None:
    r = rows[mode]
    assert abs(r["predicted_error"]) < 0.03
    assert r["predicted_error"] == pytest.approx(r["station_s"] / r["predicted_s"] - 1.0)
    # the runs are split out of the journal, and they make up nearly all of the station time
    assert len(r["run_s"]) == RUNS
    assert sum(r["run_s"]) <= r["station_s"] < sum(r["run_s"]) + 5.0


def test_continuous_mode_takes_longer_than_single_shot(rows: dict[str, dict[str, Any]]) -> None:
    single, continuous = rows["single-shot"], rows["continuous"]
    assert single["minimum_s"] == pytest.approx(continuous["minimum_s"])
    # continuous mode waits for a fresh conversion at every position and paces its reads with
    # a 5 % margin: at least one extra period per position
    extra_s = continuous["station_s"] - single["station_s"]
    assert extra_s > single["positions"] / 8.0


def test_the_d_optimal_design_samples_as_long_as_thirty_paper_positions() -> None:
    for rate in (8, 16, 32, 128):
        paper, d_opt = plan_table("paper", rate), plan_table("d-optimal", rate)
        assert paper["samples"] / rate == pytest.approx(2.0)
        assert d_opt["samples"] == 30 * paper["samples"]
        assert d_opt["angles_deg"] == [0.0, 45.0, 90.0]
    with pytest.raises(ValueError, match="design"):
        plan_table("tumble", 8)


def test_a_plate_of_eight_units_on_two_buses_at_128_sps_is_within_the_target() -> None:
    # 16 channels: one reader for both buses would be bus-limited (1.12 × the minimum); with
    # a reader per bus the busiest bus (8 channels) paces a position and the prediction says so
    r = measure(Case("sparse", 128, 8), runs=1)
    assert r["channels"] == 16 and r["channels_per_bus"] == 8
    assert r["minimum_s"] <= r["station_s"] <= TARGET_OVERHEAD_RATIO * r["minimum_s"]
    assert abs(r["predicted_error"]) < 0.005
