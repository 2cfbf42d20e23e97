"""``harness check``: open every device of a station, read its identity and state, move nothing.

The stage is built by the registry exactly as for an acceptance, then asked only for its
identity and status (no homing, no move, no enable); each ADS1100 is read with one 3-byte read
and no write, so a configured converter keeps its configuration. Every device yields one
:class:`DeviceReport`: what it said, or the one-line error naming it and its port.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from smbus2 import i2c_msg

from drivers.ads1100 import decode_reply
from drivers.base import Clock, MonotonicClock, Positioner
from drivers.errors import DeviceNotAnswering
from drivers.i2c import I2cBus, describe_oserror, device_name, open_bus
from drivers.registry import build_stage, check_stage, stage_port
from harness.core.configtypes import StationConfig
from harness.core.errors import HarnessError


@dataclass(frozen=True)
class DeviceReport:
    """One device: ``kind`` (``stage smc100``, ``adc ADS1100``), ``where`` (port, bus and
    address), what it reported, and the error (None: the device is ok)."""

    kind: str
    where: str
    identity: str
    error: str | None = None

    @property
    def ok(self) -> bool:
        return self.error is None

    def line(self) -> str:
        if self.error is None:
            return f"{self.kind} {self.where}: {self.identity}: ok"
        return f"{self.kind} {self.where}: ERROR {self.error}"


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split())


def _state_text(positioner: Positioner) -> tuple[str, str | None]:
    """What the stage says about itself, and its fault (None when it has none)."""
    from drivers.cia402 import Cia402Stage
    from drivers.smc100 import Smc100Stage
    from drivers.zaber import ZaberAsciiStage

    ident = positioner.identity()
    status = positioner.status()
    if isinstance(positioner, ZaberAsciiStage):
        flags = " ".join(sorted(status.warnings))
        text = (f"device id {ident.model}, serial {ident.serial}, firmware {ident.firmware}; "
                f"{'BUSY' if status.busy else 'IDLE'}, "
                f"{'homed' if status.homed else 'not homed'}"
                + (f", flags {flags}" if flags else ""))
    elif isinstance(positioner, Smc100Stage):
        ts = positioner.last_ts
        state = f"state {ts.state.hex} {ts.state.description}" if ts is not None else "state ?"
        text = f"VE {ident.model} {ident.firmware}; {state}"
    elif isinstance(positioner, Cia402Stage):
        text = (f"{ident.model}, serial {ident.serial}, software {ident.firmware}; "
                f"statusword {positioner.state()}")
    else:
        text = ident.model
    return text, status.fault


def check_stage_device(table: Mapping[str, Any], *, source: str, clock: Clock) -> DeviceReport:
    """Open the stage of ``table`` (a station's ``[stage]``), read identity and state, close."""
    kind = f"stage {table.get('driver')}"
    where = stage_port(table)
    try:
        check_stage(table, source)
        if table.get("driver") == "manual":
            return DeviceReport(kind, where, "no device: the operator answers prompts on the "
                                "terminal")
        built = build_stage(table, clock=clock, operator=None, source=source)
    except HarnessError as exc:
        return DeviceReport(kind, where, "", _one_line(exc))
    try:
        text, fault = _state_text(built.positioner)
    except HarnessError as exc:
        return DeviceReport(kind, where, "", _one_line(exc))
    finally:
        built.close()
    return DeviceReport(kind, where, text, None if fault is None else f"fault: {fault}")


def _read_adc(bus: I2cBus, bus_number: int, address: int) -> str:
    """The configuration register and last code of one ADS1100, by a 3-byte read (no write)."""
    device = device_name(bus_number, address)
    msg = i2c_msg.read(address, 3)
    try:
        bus.i2c_rdwr(msg)
    except OSError as exc:
        raise DeviceNotAnswering(device, f"no answer ({describe_oserror(exc)}): check the "
                                 f"part's address (ADS1100A{address - 0x48} is 0x{address:02x})"
                                 ", its supply and SDA/SCL") from None
    data = bytes(msg)
    reading = decode_reply(data, device=device)
    c = reading.config
    mode = "single-shot" if c.single_shot else "continuous"
    return (f"config 0x{data[2]:02X} ({mode}, {c.data_rate_sps} SPS, PGA {c.pga}), "
            f"code {reading.code}")


def check_adcs(cfg: StationConfig, *, bus_factory: Callable[[int], Any] = open_bus
               ) -> list[DeviceReport]:
    """One report per ``[[slot.axis]]``; simulated units when ``[i2c] simulated = true``."""
    buses: dict[int, Any] = {}
    failed: dict[int, str] = {}
    if cfg.simulated_i2c:
        from drivers.sim.mixed import simulated_buses
        from drivers.sim.world import World

        buses.update(simulated_buses(cfg.slots, World(MonotonicClock())))
    reports: list[DeviceReport] = []
    try:
        for slot in cfg.slots:
            if slot.bus not in buses and slot.bus not in failed:
                try:
                    buses[slot.bus] = bus_factory(slot.bus)
                except HarnessError as exc:
                    failed[slot.bus] = _one_line(exc)
            for axis in slot.axes:
                where = (f"{device_name(slot.bus, axis.address)} slot {slot.index + 1} "
                         f"axis {axis.name}" + (" (simulated)" if cfg.simulated_i2c else ""))
                if slot.bus in failed:
                    reports.append(DeviceReport("adc ADS1100", where, "", failed[slot.bus]))
                    continue
                try:
                    text = _read_adc(buses[slot.bus], slot.bus, axis.address)
                except HarnessError as exc:
                    reports.append(DeviceReport("adc ADS1100", where, "", _one_line(exc)))
                else:
                    reports.append(DeviceReport("adc ADS1100", where, text))
    finally:
        for bus in buses.values():
            bus.close()
    return reports


def check_station(cfg: StationConfig, *, clock: Clock | None = None) -> list[DeviceReport]:
    """The stage first, then every ADC of the plate, in slot order."""
    stage = check_stage_device(cfg.stage, source=cfg.source,
                               clock=clock if clock is not None else MonotonicClock())
    return [stage, *check_adcs(cfg)]
