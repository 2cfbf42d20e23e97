"""Driver registry: the station file names a stage driver and its parameters; this builds it.

The simulated station uses the same entries with simulated transports (a pty or ``simserial://``
URL, python-can's ``virtual`` bus, a simulated I2C bus, a simulated operator) — never other
driver classes.

The station application (``harness.station``) imports drivers only through this module,
:mod:`drivers.base` and :mod:`drivers.errors`, so what it needs of a concrete driver or
simulator is here: the I2C buses (:func:`open_bus`, :func:`require_addresses`), parallel reads
of the plate, and at the end the simulated station, its plan and faults, and the operator
script reader. Those import the simulators only when called (a real station never loads them).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from drivers.ads1100 import Ads1100, read_parallel
from drivers.base import Channel, Clock, Operator, Positioner, Samples
from drivers.i2c import open_bus as open_bus
from drivers.i2c import require_addresses as require_addresses
from drivers.transport import open_serial
from harness.core.assembly import Assembly
from harness.core.errors import InputError

if TYPE_CHECKING:
    from drivers.sim.station import ScheduledFault as ScheduledFault
    from drivers.sim.station import SimStation as SimStation
    from harness.core.configtypes import SlotConfig


@dataclass
class BuiltStage:
    """A stage driver with what the station must call to release it and to count its retries."""

    positioner: Positioner
    close: Callable[[], None]
    retries: Callable[[], int]
    move_timeout_s: float = 120.0
    extra_closers: list[Callable[[], None]] = field(default_factory=list)


class _Params:
    """Strict reading of one driver's parameters from the ``[stage]`` table."""

    def __init__(self, table: Mapping[str, Any], source: str) -> None:
        self.data = {k: v for k, v in table.items() if k != "driver"}
        self.source = source
        self.used: set[str] = set()

    def fail(self, key: str, what: str) -> InputError:
        return InputError(f"{self.source}: stage.{key}: {what}")

    def get(self, key: str, kind: type, default: Any = ...) -> Any:
        self.used.add(key)
        if key not in self.data:
            if default is ...:
                raise self.fail(key, "missing")
            return default
        v = self.data[key]
        if kind is float:
            try:
                ok = not isinstance(v, bool) and isinstance(v, int | float) and math.isfinite(v)
            except OverflowError:
                ok = False
            if not ok:
                raise self.fail(key, f"expected a finite number, got {str(v)[:40]}")
            return float(v)
        if kind is int:
            if isinstance(v, bool) or not isinstance(v, int):
                raise self.fail(key, f"expected an integer, got {v!r}")
            return v
        if not isinstance(v, kind) or (kind is str and not v):
            raise self.fail(key, f"expected {kind.__name__}, got {v!r}")
        return v

    def done(self) -> None:
        unknown = sorted(set(self.data) - self.used)
        if unknown:
            raise self.fail(unknown[0], "unknown key for this driver")


def _parse(driver: Any, p: _Params, source: str) -> dict[str, Any]:
    """Every parameter of ``driver`` from the ``[stage]`` table, checked before anything is
    opened: a typo must not move a table."""
    if driver == "zaber-ascii":
        return {"url": p.get("url", str), "baudrate": p.get("baudrate", int, 115200),
                "timeout_s": p.get("timeout_s", float, 0.5), "device": p.get("device", int, 1),
                "axis": p.get("axis", int, 1), "deg_per_step": p.get("deg_per_step", float),
                "poll_interval_s": p.get("poll_interval_s", float, 0.02),
                "max_retries": p.get("max_retries", int, 2),
                "tolerance_steps": p.get("tolerance_steps", int, 0)}
    if driver == "smc100":
        return {"url": p.get("url", str), "baudrate": p.get("baudrate", int, 57600),
                "timeout_s": p.get("timeout_s", float, 0.5), "address": p.get("address", int, 1),
                "units_per_deg": p.get("units_per_deg", float, 1.0),
                "tolerance_deg": p.get("tolerance_deg", float, 0.01),
                "poll_interval_s": p.get("poll_interval_s", float, 0.02),
                "max_retries": p.get("max_retries", int, 2)}
    if driver == "cia402":
        from drivers.cia402 import Cia402Config

        try:
            config = Cia402Config(node_id=p.get("node_id", int),
                                  counts_per_deg=p.get("counts_per_deg", float),
                                  tolerance_deg=p.get("tolerance_deg", float, 0.01),
                                  velocity_deg_s=p.get("velocity_deg_s", float, None),
                                  acceleration_deg_s2=p.get("acceleration_deg_s2", float,
                                                            None),
                                  sdo_timeout_s=p.get("sdo_timeout_s", float, 0.3))
        except ValueError as exc:
            raise InputError(f"{source}: stage: {exc}") from None
        return {"config": config, "interface": p.get("interface", str, "socketcan"),
                "channel": p.get("channel", str, "can0"), "bitrate": p.get("bitrate", int, None)}
    if driver == "manual":
        from drivers.manual import ManualStageConfig

        rest = {k: v for k, v in p.data.items() if k != "move_timeout_s"}
        p.used.update(rest)
        return {"config": ManualStageConfig.from_mapping(rest, source=f"{source}: stage")}
    raise InputError(f"{source}: stage.driver: unknown driver {driver!r}")


def check_stage(table: Mapping[str, Any], source: str = "station file") -> None:
    """Check every key of a ``[stage]`` table as :func:`build_stage` would, opening nothing."""
    p = _Params(table, source)
    p.get("move_timeout_s", float, 120.0)
    _parse(table.get("driver"), p, source)
    p.done()


def stage_port(table: Mapping[str, Any]) -> str:
    """Where the stage is connected, for messages: the serial URL, ``interface:channel`` of
    the CAN bus, or ``terminal`` for the manual stage (the operator's prompts)."""
    driver = table.get("driver")
    if driver in ("zaber-ascii", "smc100"):
        return str(table.get("url", "?"))
    if driver == "cia402":
        return f"{table.get('interface', 'socketcan')}:{table.get('channel', 'can0')}"
    return "terminal"


def build_stage(table: Mapping[str, Any], *, clock: Clock, operator: Operator | None,
                source: str = "station file") -> BuiltStage:
    """Build the stage driver named by ``table["driver"]``."""
    driver = table.get("driver")
    p = _Params(table, source)
    timeout = p.get("move_timeout_s", float, 120.0)
    a = _parse(driver, p, source)
    p.done()
    if driver == "zaber-ascii":
        from drivers.zaber import ZaberAsciiStage

        link = open_serial(a["url"], baudrate=a["baudrate"], timeout_s=a["timeout_s"],
                           device="zaber-ascii")
        try:
            zaber = ZaberAsciiStage(link, a["device"], a["axis"], a["deg_per_step"], clock=clock,
                                    poll_interval_s=a["poll_interval_s"],
                                    max_retries=a["max_retries"],
                                    tolerance_steps=a["tolerance_steps"])
        except ValueError as exc:
            link.close()
            raise InputError(f"{source}: stage: {exc}") from None
        return BuiltStage(zaber, zaber.close, lambda: int(zaber.retries), timeout)
    if driver == "smc100":
        from drivers.smc100 import Smc100Stage

        link = open_serial(a["url"], baudrate=a["baudrate"], timeout_s=a["timeout_s"],
                           xonxoff=True, device="smc100")
        try:
            smc = Smc100Stage(link, a["address"], clock=clock, units_per_deg=a["units_per_deg"],
                              tolerance_deg=a["tolerance_deg"],
                              poll_interval_s=a["poll_interval_s"], max_retries=a["max_retries"])
        except ValueError as exc:
            link.close()
            raise InputError(f"{source}: stage: {exc}") from None
        return BuiltStage(smc, smc.close, lambda: int(smc.retries), timeout)
    if driver == "cia402":
        from drivers.cia402 import Cia402Stage

        cia = Cia402Stage.open(a["config"], clock=clock, interface=a["interface"],
                               channel=a["channel"], bitrate=a["bitrate"])
        return BuiltStage(cia, cia.close, lambda: int(cia.retries), timeout)
    from drivers.manual import ManualStage

    if operator is None:
        raise InputError(f"{source}: stage.driver: manual needs an operator")
    manual = ManualStage(operator, a["config"])
    return BuiltStage(manual, manual.close, lambda: 0, timeout)


def build_channel(bus: Any, bus_number: int, address: int, clock: Clock) -> Ads1100:
    """One ADS1100 channel on an open bus."""
    return Ads1100(bus, address, clock, bus_number=bus_number)


def read_plate(channels: Sequence[Channel], n: int) -> list[Samples]:
    """``n`` samples of every plate channel in the order given, converted in parallel, each
    I2C bus read by a worker of its own (ADS1100s only; :func:`drivers.ads1100.read_parallel`)."""
    ads = [c for c in channels if isinstance(c, Ads1100)]
    if len(ads) != len(channels):
        raise InputError("read_parallel: every plate channel must be an ADS1100")
    return read_parallel(ads, n)


# --- the simulated station ---------------------------------------------------------------------


def simulated_plate(slots: Sequence[SlotConfig], stage: Positioner, clock: Clock
                    ) -> tuple[dict[int, Any], Positioner]:
    """A station file's own plate simulated (``[i2c] simulated = true``): one simulated bus per
    bus number with a simulated unit at every configured address, and ``stage`` wrapped so that
    the units see the angle it was last sent to."""
    from drivers.sim.mixed import StageFollowingWorld, simulated_buses
    from drivers.sim.world import World

    world = World(clock)
    buses: dict[int, Any] = dict(simulated_buses(slots, world))
    return buses, StageFollowingWorld(stage, world)


def build_sim_station(*, n_units: int = 2, seed: int = 0, stage: str = "zaber-ascii",
                      faulty: Sequence[str] = (), time_scale: float | None = None,
                      use_pty: bool = True, motion: Mapping[str, Any] | None = None,
                      assembly: Assembly | None = None) -> SimStation:
    """The built-in simulated station (:func:`drivers.sim.station.build_sim_station`, whose
    defaults these are)."""
    # looked up when called, so that a test replacing the simulator's factory reaches every
    # caller
    from drivers.sim import station

    return station.build_sim_station(n_units=n_units, seed=seed, stage=stage, faulty=faulty,
                                     time_scale=time_scale, use_pty=use_pty, motion=motion,
                                     assembly=assembly)


def sim_truth(sim: SimStation) -> dict[str, Any]:
    """The simulated units' true numbers as JSON (:func:`drivers.sim.units.truth`)."""
    from drivers.sim.units import truth

    return truth(sim.units)


def sim_mountings_3d(assembly: Assembly, angles_deg: Sequence[float], *, runs: int,
                     samples: int, data_rate_sps: int) -> list[str]:
    """The simulated station's mountings for a 3-D assembly on a plan, run by run (the
    planner's; :func:`drivers.sim.station.default_mountings_3d`)."""
    from drivers.sim.station import default_mountings_3d

    return default_mountings_3d(assembly, angles_deg, runs=runs, samples=samples,
                                data_rate_sps=data_rate_sps)


def sim_serial(index: int) -> str:
    """The simulated unit at plate place ``index`` (0-based): SIM-0001, SIM-0002, …"""
    from drivers.sim.station import sim_serial

    return sim_serial(index)


def sim_plan() -> Mapping[str, Any]:
    """The simulated station's ``[plan]`` table (the paper's 0…90° in 1° steps)."""
    from drivers.sim.station import SIM_PLAN

    return SIM_PLAN


def sim_runs() -> int:
    """The simulated station's runs per unit."""
    from drivers.sim.station import SIM_RUNS

    return SIM_RUNS


def parse_sim_fault(spec: str, stage: str) -> ScheduledFault:
    """A ``--sim-fault`` spec on the simulated ``stage``, parsed, not scheduled; raises
    ValueError naming what is wrong."""
    from drivers.sim.station import parse_fault

    return parse_fault(spec, stage)


def load_operator_script(path: str | Path) -> dict[str, Any]:
    """An operator script (JSON or TOML), read and parsed: prompt key → answer(s); raises
    InputError for the first problem."""
    from drivers.operators import load_script

    return dict(load_script(path))
