"""Building a :class:`harness.station.acquisition.Station` from a station configuration, on
real buses or on the simulated station's (the drivers are the same either way).

Every driver is reached through :mod:`drivers.registry`: this module never names a concrete
driver or simulator."""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from drivers.base import Channel, Clock, MonotonicClock, Operator
from drivers.registry import (
    build_channel,
    build_stage,
    open_bus,
    read_plate,
    require_addresses,
    simulated_plate,
)
from harness.core.errors import InputError
from harness.station.acquisition import PlateChannel, Station
from harness.station.config import StationConfig

if TYPE_CHECKING:
    from drivers.registry import SimStation

BusFactory = Callable[[int], Any]


def assign_units(cfg: StationConfig, units: list[str]) -> list[str]:
    """Serials in slot order: a slot's own serial, else the next one given on the command line
    (in order); every given serial must find a slot."""
    given = list(units)
    out: list[str] = []
    for slot in cfg.slots:
        if slot.unit is not None:
            if slot.unit in given:
                given.remove(slot.unit)
            out.append(slot.unit)
        elif given:
            out.append(given.pop(0))
        else:
            out.append("")
    if given:
        raise InputError(f"unit {given[0]}: no free slot on the plate "
                         f"({len(cfg.slots)} slots)")
    return out


def build_station(cfg: StationConfig, units: list[str], *, clock: Clock | None = None,
                  operator: Operator | None = None, operator_name: str = "",
                  bus_factory: BusFactory | None = None, sim: SimStation | None = None
                  ) -> Station:
    """Open the stage and every ADS1100 of the occupied slots; on failure nothing stays open."""
    clock = clock if clock is not None else (sim.clock if sim is not None else MonotonicClock())
    serials = assign_units(cfg, units)
    if not any(serials):
        raise InputError("no units: give --unit SERIAL or put serials in the station's slots")
    closers: list[Callable[[], None]] = []
    try:
        stage = build_stage(cfg.stage, clock=clock, operator=operator, source=cfg.source)
        closers.append(stage.close)
        positioner = stage.positioner
        buses: dict[int, Any] = {}
        if cfg.simulated_i2c and sim is None:
            buses, positioner = simulated_plate(cfg.slots, stage.positioner, clock)
        plate: list[PlateChannel] = []
        for slot, serial in zip(cfg.slots, serials, strict=True):
            if not serial:
                continue
            if slot.bus not in buses:
                if sim is not None:
                    buses[slot.bus] = sim.bus(slot.bus)
                else:
                    factory = bus_factory if bus_factory is not None else open_bus
                    bus = factory(slot.bus)
                    buses[slot.bus] = bus
                    closers.append(bus.close)
            bus = buses[slot.bus]
            require_addresses(bus, [a.address for a in slot.axes], bus_number=slot.bus)
            for axis in slot.axes:
                plate.append(PlateChannel(serial, axis,
                                          build_channel(bus, slot.bus, axis.address, clock),
                                          bus=slot.bus))
    except BaseException:
        for close in reversed(closers):
            with contextlib.suppress(Exception):
                close()
        raise
    station = Station(
        config=cfg, positioner=positioner, channels=plate, clock=clock,
        read_parallel=read_plate, operator=operator, operator_name=operator_name,
        closers=closers,
        retry_counters=[stage.retries, *[_retries_of(c.channel) for c in plate]],
    )
    if sim is not None:
        station.on_position = sim.on_position
        station.closers.insert(0, sim.close)
    return station


def _retries_of(channel: Channel) -> Callable[[], int]:
    return lambda: int(getattr(channel, "retries", 0))
