"""The built-in simulated station (``--sim``): a virtual clock, one world, a plate of simulated
dual-axis units (ADXL203 + one ADS1100 per axis on simulated I2C buses), and a stage simulator
behind a real transport. It yields the station *table* (as a station file would) plus the
simulated buses and operator; the production registry builds the drivers on top.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from drivers.base import Operator, Prompt, VirtualClock
from drivers.sim import smc100_sim, zaber_sim
from drivers.sim.cia402_sim import FAULT_NAMES as CIA402_FAULTS
from drivers.sim.cia402_sim import Cia402DriveSim, unique_channel
from drivers.sim.i2c_bus import SimI2cBus
from drivers.sim.operator_sim import SimOperator
from drivers.sim.serial_transport import REGISTRY, PtyServer
from drivers.sim.smc100_sim import Smc100Simulator
from drivers.sim.units import SimUnit, SimUnitRig, attach_plate, draw_units
from drivers.sim.world import World
from drivers.sim.zaber_sim import DEFAULT_DEG_PER_STEP, ZaberSimulator

SIM_STAGES: tuple[str, ...] = ("zaber-ascii", "smc100", "cia402", "manual")
UNITS_PER_BUS = 4
SIM_PREFIX = "SIM-"
#: Sweep of the simulated station: the paper's plan, 16 samples (2 s at 8 SPS) per position.
SIM_SAMPLES = 16
SIM_SETTLE_S = 1.0


def sim_serial(i: int) -> str:
    """Simulated units are named SIM-0001, SIM-0002, … in plate order."""
    return f"{SIM_PREFIX}{i + 1:04d}"


@dataclass
class SimStation:
    """Everything the simulation owns; :meth:`close` stops the simulators."""

    clock: VirtualClock
    world: World
    units: list[SimUnit]
    rigs: list[SimUnitRig]
    buses: dict[int, SimI2cBus]
    stage_table: dict[str, Any]
    operator: Operator | None
    stage_sim: Any
    closers: list[Callable[[], None]] = field(default_factory=list)

    def station_table(self, *, product_spec: str, reports_dir: str, runs: int = 4,
                      plan: dict[str, Any] | None = None) -> dict[str, Any]:
        """A station file's content for this plate (the embedded default station)."""
        slots = []
        for rig in self.rigs:
            slots.append({
                "unit": rig.unit.serial, "bus": rig.bus_number,
                "axis": [{"name": c.axis, "address": c.address, "data_rate_sps": 8, "pga": 1,
                          "vdd_v": 5.0, "sensitivity_v_per_g": 1.0,
                          "phase_deg": c.sensor.errors.phase_deg} for c in rig.channels],
            })
        return {
            "station_id": "sim",
            "stage": dict(self.stage_table),
            "runs": runs,
            "plan": plan if plan is not None else {"kind": "sweep", "start_deg": 0.0,
                                                   "stop_deg": 90.0, "step_deg": 1.0,
                                                   "samples": SIM_SAMPLES,
                                                   "settle_s": SIM_SETTLE_S},
            "slot": slots,
            "product_spec": product_spec,
            "reports_dir": reports_dir,
        }

    def bus(self, number: int) -> SimI2cBus:
        return self.buses[number]

    scheduled: list[tuple[str, int, int]] = field(default_factory=list)

    def schedule_fault(self, spec: str) -> None:
        """``NAME[@RUN:POSITION]`` (1-based run and position; default @1:1): inject fault NAME
        when the acquisition reaches that position. Names: the stage simulator's own (e.g.
        ``drop``, ``stall``, ``flag,flag=FQ``; options after commas), ``adc-nack`` (transient:
        two NACKs, recovered by the driver's retries), ``adc-nack-persistent``,
        ``input-saturated``, ``operator-abort``/``interrupt`` (Ctrl-C at that position)."""
        name, _, where = spec.partition("@")
        run, position = 1, 1
        if where:
            r, sep, p = where.partition(":")
            try:
                run, position = int(r), int(p) if sep else 1
            except ValueError:
                raise ValueError(f"fault {spec!r}: expected NAME@RUN:POSITION") from None
        if run < 1 or position < 1:
            raise ValueError(f"fault {spec!r}: run and position count from 1")
        self._check_fault_name(name)
        self.scheduled.append((name, run - 1, position - 1))

    def _parse_stage_fault(self, name: str) -> Any:
        driver = self.stage_table["driver"]
        if driver == "zaber-ascii":
            return zaber_sim.parse_fault(name)
        if driver == "smc100":
            return smc100_sim.parse_fault(name)
        if driver == "cia402":
            kind, *pairs = name.split(",")
            if kind not in CIA402_FAULTS:
                raise ValueError(f"fault {name!r}: expected one of {', '.join(CIA402_FAULTS)} "
                                 f"or a station fault ({', '.join(_STATION_FAULTS)})")
            return kind, {k: _number(v) for k, _, v in (p.partition("=") for p in pairs)}
        raise ValueError(f"fault {name!r}: the manual stage has only the station faults "
                         f"({', '.join(_STATION_FAULTS)})")

    def _check_fault_name(self, name: str) -> None:
        if name not in _STATION_FAULTS:
            self._parse_stage_fault(name)

    def _inject(self, name: str) -> None:
        if name == "adc-nack" or name == "adc-nack-persistent":
            rig = self.rigs[0].channels[0]
            self.buses[rig.bus_number].inject_nack(
                rig.address, None if name.endswith("persistent") else 2)
        elif name == "input-saturated":
            self.rigs[0].channels[0].chip.input_override_v = 6.0
        elif name in ("operator-abort", "interrupt"):
            raise KeyboardInterrupt(f"simulated {name}")
        elif self.stage_table["driver"] == "cia402":
            kind, params = self._parse_stage_fault(name)
            self.stage_sim.inject(kind, **params)
        else:
            self.stage_sim.inject(self._parse_stage_fault(name))

    def on_position(self, run: int, index: int) -> None:
        self.world.set_context(run, index)
        for name, r, p in self.scheduled:
            if (r, p) == (run, index):
                self._inject(name)

    def close(self) -> None:
        for close in reversed(self.closers):
            with contextlib.suppress(Exception):
                close()


_STATION_FAULTS: tuple[str, ...] = ("adc-nack", "adc-nack-persistent", "input-saturated",
                                    "operator-abort", "interrupt")


def _number(text: str) -> float | int | None:
    if text in ("inf", "persistent"):
        return None
    try:
        return int(text)
    except ValueError:
        return float(text)


def build_sim_station(*, n_units: int = 2, seed: int = 0, stage: str = "zaber-ascii",
                      faulty: Sequence[str] = (), time_scale: float | None = None,
                      use_pty: bool = True) -> SimStation:
    """A simulated plate of ``n_units`` units (SIM-0001…) on ``stage``; ``faulty`` serials get
    errors outside the product limits."""
    if stage not in SIM_STAGES:
        raise ValueError(f"sim stage {stage!r}: expected one of {', '.join(SIM_STAGES)}")
    if not 1 <= n_units <= 32:
        raise ValueError(f"sim units {n_units}: expected 1..32")
    serials = [sim_serial(i) for i in range(n_units)]
    unknown = [s for s in faulty if s not in serials]
    if unknown:
        raise ValueError(f"faulty unit {unknown[0]!r}: not on the simulated plate "
                         f"({serials[0]}…{serials[-1]})")
    clock = VirtualClock(time_scale=time_scale)
    world = World(clock, seed=seed)
    units = draw_units(n_units, seed, prefix=SIM_PREFIX,
                       faulty=[serials.index(s) for s in faulty])
    buses = {n: SimI2cBus(n) for n in range(1, (n_units - 1) // UNITS_PER_BUS + 2)}
    rigs = attach_plate(world, list(buses.values()), units)
    closers: list[Callable[[], None]] = []
    operator: Operator | None = None
    stage_sim: Any
    if stage == "zaber-ascii":
        stage_sim = ZaberSimulator(clock, world, speed_deg_s=30.0)
        if use_pty:
            server = PtyServer(stage_sim).start()
            closers.append(server.stop)
            url = server.port
        else:
            name = f"zaber-{id(stage_sim):x}"
            url = REGISTRY.add(name, stage_sim)
            closers.append(lambda: REGISTRY.remove(name))
        table: dict[str, Any] = {"driver": "zaber-ascii", "url": url, "device": 1, "axis": 1,
                                 "deg_per_step": DEFAULT_DEG_PER_STEP, "timeout_s": 0.5}
    elif stage == "smc100":
        stage_sim = Smc100Simulator(clock, world)
        if use_pty:
            server = PtyServer(stage_sim).start()
            closers.append(server.stop)
            url = server.port
        else:
            name = f"smc100-{id(stage_sim):x}"
            url = REGISTRY.add(name, stage_sim)
            closers.append(lambda: REGISTRY.remove(name))
        table = {"driver": "smc100", "url": url, "address": 1, "timeout_s": 0.5}
    elif stage == "cia402":
        channel = unique_channel()
        stage_sim = Cia402DriveSim.start(channel, clock=clock, world=world, node_id=5,
                                         counts_per_deg=1000.0)
        closers.append(stage_sim.close)
        table = {"driver": "cia402", "interface": "virtual", "channel": channel, "node_id": 5,
                 "counts_per_deg": 1000.0}
    else:
        stage_sim = SimOperator(world, settle_s=5.0, inclinometer_resolution_deg=0.001)
        operator = stage_sim
        table = {"driver": "manual", "mode": "read-back", "tolerance_deg": 0.2,
                 "model": "simulated manual tilt fixture"}
    return SimStation(clock, world, units, rigs, buses, table, operator, stage_sim, closers)


class WorldFollowingOperator(Operator):
    """A scripted (or any) operator on the simulated station: the answers come from ``inner``,
    and the simulated fixture is set to each angle the operator is asked to set — what the
    person does with their hands before typing the answer."""

    def __init__(self, inner: Operator, world: World) -> None:
        self._inner = inner
        self._world = world

    def ask(self, prompt: Prompt) -> str:
        if prompt.id in ("set_angle", "home"):
            deg = float(prompt.params.get("deg", 0.0))
            self._world.attach_table(lambda _t_s: deg)
        return self._inner.ask(prompt)

    def tell(self, text: str) -> None:
        self._inner.tell(text)
