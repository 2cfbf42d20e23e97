"""A mixed station (``[i2c] simulated = true``): the production ADS1100 driver reads simulated
units at the station file's own addresses, and the units see the angle the stage was sent to."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from drivers.base import VirtualClock
from drivers.sim.serial_transport import REGISTRY
from drivers.sim.zaber_sim import ZaberSimulator
from harness.cli.station import station_text
from harness.station.build import build_station
from harness.station.config import load_station


@pytest.fixture
def station_file(tmp_path: Path) -> Iterator[tuple[Path, VirtualClock]]:
    clock = VirtualClock()
    name = f"mixed-{id(clock):x}"
    url = REGISTRY.add(name, ZaberSimulator(clock, homed=True))
    text = station_text("zaber-ascii").replace('url = "/dev/ttyUSB0"', f'url = "{url}"')
    path = tmp_path / "station.toml"
    path.write_text(text.replace("simulated = false", "simulated = true"), encoding="utf-8")
    yield path, clock
    REGISTRY.remove(name)


def test_simulated_units_follow_the_stage(station_file: tuple[Path, VirtualClock]) -> None:
    path, clock = station_file
    cfg = load_station(path)
    assert cfg.simulated_i2c
    station = build_station(cfg, ["SN0001"], clock=clock)
    try:
        x, y = (p.channel for p in station.channels)
        assert [p.axis.address for p in station.channels] == [0x48, 0x49]
        for ch in (x, y):
            ch.configure(data_rate_sps=8, pga=1, single_shot=True)
        codes = {}
        for angle in (0.0, 30.0):
            station.positioner.move_to(angle)
            codes[angle] = (x.read_code(), y.read_code())
    finally:
        station.close()
    # 1 V/g at 5 V on a 16-bit converter: 32768/5 codes per g, within the units' errors
    per_g = 32768 / 5.0
    assert codes[30.0][0] - codes[0.0][0] == pytest.approx(per_g * 0.5, rel=0.05)
    # Y senses g·cos(α + Δα): 1 − cos 30° = 0.134 g, about 0.11…0.16 g for |Δα| ≤ 3°
    drop_g = (codes[0.0][1] - codes[30.0][1]) / per_g
    assert 0.09 < drop_g < 0.17
