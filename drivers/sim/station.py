"""The built-in simulated station (``--sim``): a virtual clock, one world, a plate of simulated
dual-axis units (ADXL203 + one ADS1100 per axis on simulated I2C buses), and a stage simulator
behind a real transport. It yields the station *table* (as a station file would) plus the
simulated buses and operator; the production registry builds the drivers on top.

Fault injection (``--sim-fault NAME[,KEY=VALUE...][@RUN:POSITION]``,
:meth:`SimStation.schedule_fault`): a station fault (:data:`STATION_FAULTS`: ADC NACKs, a
stopped converter, a saturated input, an operator abort or Ctrl-C) or one of the stage
simulator's own faults (:func:`stage_faults`) is injected when the acquisition reaches that
position, before the table moves there. ``count=N`` makes it transient, ``count=inf``
persistent; see docs/reliability.md for the campaign that injects every one of them.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from drivers.base import PROMPT_REMOUNT, Operator, Prompt, VirtualClock
from drivers.sim import smc100_sim, zaber_sim
from drivers.sim.cia402_sim import FAULT_NAMES as CIA402_FAULTS
from drivers.sim.cia402_sim import Cia402DriveSim, unique_channel
from drivers.sim.i2c_bus import SimI2cBus
from drivers.sim.operator_sim import SimOperator
from drivers.sim.serial_transport import REGISTRY, PtyServer
from drivers.sim.smc100_sim import Smc100Simulator
from drivers.sim.units import (
    SimUnit,
    SimUnitRig,
    attach_plate,
    draw_assembly_unit,
    draw_units,
    units_per_bus,
)
from drivers.sim.world import World
from drivers.sim.zaber_sim import DEFAULT_DEG_PER_STEP, ZaberSimulator
from drivers.smc100_codec import StateKind
from harness.core.assembly import Assembly
from harness.core.chainnoise import position_mean_sigma_codes
from harness.core.model import STANDARD_GRAVITY_MPS2, nominal_scale_mps2_per_code
from harness.core.mountplan import choose_mountings
from harness.core.stationtime import REMOUNT_S

SIM_STAGES: tuple[str, ...] = ("zaber-ascii", "smc100", "cia402", "manual")
SIM_PREFIX = "SIM-"
#: Sweep of the simulated station: the paper's plan, 16 samples (2 s at 8 SPS) per position.
SIM_SAMPLES = 16
SIM_SETTLE_S = 1.0
#: The simulated station's ``[plan]`` (the paper's 0…90° in 1° steps) and runs, unless replaced.
SIM_PLAN: Mapping[str, Any] = {"kind": "sweep", "start_deg": 0.0, "stop_deg": 90.0,
                               "step_deg": 1.0, "samples": SIM_SAMPLES, "settle_s": SIM_SETTLE_S}
SIM_RUNS = 4
SIM_ANGLES_DEG: tuple[float, ...] = tuple(float(a) for a in range(0, 91))
#: Where a 3-D assembly's held-out orientations come from on the simulated station: the first
#: two of these mountings that the plan does not use, at these angles.
SIM_HOLDOUT_MOUNTINGS: tuple[str, ...] = ("A", "tilt-x", "tilt-y", "B")
SIM_HOLDOUT_ANGLES_DEG: tuple[tuple[float, ...], ...] = ((15.0, 45.0, 75.0), (20.0, 50.0, 80.0))


def default_holdout_3d(mountings: Sequence[str]) -> list[dict[str, Any]]:
    """Held-out orientations for a plan with ``mountings``: two mountings it never uses, so the
    vector error is measured where the fit has seen nothing."""
    unused = [m for m in SIM_HOLDOUT_MOUNTINGS if m not in mountings]
    return [{"mounting": m, "angles_deg": list(a)}
            for m, a in zip(unused, SIM_HOLDOUT_ANGLES_DEG, strict=False)]
#: Real-time reply timeouts of the simulated station's stage drivers (the simulators answer in
#: microseconds; the margin is for a loaded machine, where a late ordinary reply would look like
#: an injected fault): serial stages, and the CiA 402 SDO client.
REPLY_TIMEOUT_S = 1.0
SDO_TIMEOUT_S = 0.6


def default_mountings_3d(assembly: Assembly, angles_deg: Sequence[float], *, runs: int,
                         samples: int = SIM_SAMPLES, data_rate_sps: int = 8) -> list[str]:
    """The simulated station's mountings for a 3-D assembly, run by run: the planner's
    fewest mountings identifying every axis (:func:`harness.core.mountplan.choose_mountings`,
    for the chain's noise at this data rate and these samples per position), cycled over
    the runs."""
    per_mounting = max(1, runs // 2)
    plan = choose_mountings(
        assembly, list(angles_deg),
        noise_code_std=position_mean_sigma_codes(data_rate_sps, samples),
        k0_mps2_per_code=nominal_scale_mps2_per_code(vdd_v=5.0, sensitivity_v_per_g=1.0,
                                                     data_rate_sps=data_rate_sps, pga=1),
        g_mps2=STANDARD_GRAVITY_MPS2, runs_per_mounting=per_mounting)
    return [plan.mountings[r % len(plan.mountings)] for r in range(runs)]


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
    #: the ``[table]`` of the station file: travel and motion of the simulated stage
    table_limits: dict[str, float] = field(default_factory=dict)
    closers: list[Callable[[], None]] = field(default_factory=list)
    #: the units' 3-D assembly (None: today's two-axis unit)
    assembly: Assembly | None = None

    def station_table(self, *, product_spec: str, reports_dir: str, runs: int = SIM_RUNS,
                      plan: dict[str, Any] | None = None, data_rate_sps: int = 8,
                      mountings: Sequence[str] | None = None,
                      holdout: Sequence[Mapping[str, Any]] | None = None) -> dict[str, Any]:
        """A station file's content for this plate (the embedded default station); ``plan``
        (a ``[plan]`` table), ``data_rate_sps``, ``mountings`` and ``holdout`` (``[[holdout]]``
        tables) replace the defaults. A 3-D assembly's plate gets its ``assembly`` table and,
        by default, the planner's mountings (:func:`default_mountings_3d`) and held-out
        orientations in two others (:func:`default_holdout_3d`).
        An in-plane axis at phase φ reads at phase −φ in the reversals B and C (the unit is
        turned half about up), which its ``phase_deg`` table says."""
        if self.assembly is not None and mountings is None:
            if plan is not None:
                raise ValueError("a 3-D assembly on another plan needs its mountings given "
                                 "(default_mountings_3d for that plan's angles)")
            mountings = default_mountings_3d(self.assembly, SIM_ANGLES_DEG, runs=runs,
                                             data_rate_sps=data_rate_sps)
        if self.assembly is not None and holdout is None:
            holdout = default_holdout_3d(mountings or ())
        used = list(dict.fromkeys(mountings or ["A"]))
        slots = []
        for rig in self.rigs:
            axes = []
            for c in rig.channels:
                axis: dict[str, Any] = {"name": c.axis, "address": c.address,
                                        "data_rate_sps": data_rate_sps, "pga": 1,
                                        "vdd_v": 5.0, "sensitivity_v_per_g": 1.0}
                if self.assembly is None:
                    phi = c.sensor.errors.phase_deg
                    axis["phase_deg"] = {m: -phi if m in ("B", "C") and phi else phi
                                         for m in used}
                axes.append(axis)
            slots.append({"unit": rig.unit.serial, "bus": rig.bus_number, "axis": axes})
        table: dict[str, Any] = {
            "station_id": "sim",
            "stage": dict(self.stage_table),
            "table": dict(self.table_limits),
            "runs": runs,
            "plan": dict(plan if plan is not None else SIM_PLAN),
            "slot": slots,
            "product_spec": product_spec,
            "reports_dir": reports_dir,
        }
        if mountings is not None:
            table["mountings"] = list(mountings)
        if holdout:
            table["holdout"] = [dict(h) for h in holdout]
        if self.assembly is not None:
            table["assembly"] = {"name": self.assembly.name, "axis": [
                {"name": a.name, "channel": a.channel, "direction": list(a.direction)}
                for a in self.assembly.axes]}
        return table

    def bus(self, number: int) -> SimI2cBus:
        return self.buses[number]

    scheduled: list[ScheduledFault] = field(default_factory=list)

    def schedule_fault(self, spec: str) -> ScheduledFault:
        """Schedule ``NAME[,KEY=VALUE...][@RUN:POSITION]`` (1-based run and position; default
        @1:1): fault NAME is injected when the acquisition reaches that position, before the
        table is moved there. NAME is a station fault (:data:`STATION_FAULTS`) or one of the
        stage simulator's own (:func:`stage_faults`), options after commas. ``count=N`` makes
        a fault transient (N replies, requests, messages or moves, whatever the fault counts),
        ``count=inf`` persistent; stage faults are persistent unless a count is given,
        ``adc-nack`` is transient (2 NACKs) unless ``count=inf``. Raises ValueError for a
        spec this station cannot inject."""
        fault = self.parse_fault(spec)
        self.scheduled.append(fault)
        return fault

    def parse_fault(self, spec: str) -> ScheduledFault:
        """The :class:`ScheduledFault` of a spec (see :meth:`schedule_fault`), not scheduled."""
        return parse_fault(spec, self.stage_table["driver"])

    def _inject(self, fault: ScheduledFault) -> None:
        if fault.target == "stage":
            if self.stage_table["driver"] == "cia402":
                kind, params = fault.payload
                if kind == "limit" and "max_deg" not in params:
                    # just beyond where the table stands: the next move runs into it
                    params = {"min_deg": -180.0, **params,
                              "max_deg": self.stage_sim.true_angle_deg() + 0.5}
                self.stage_sim.inject(kind, **params)
            else:
                self.stage_sim.inject(fault.payload)
            return
        options: dict[str, Any] = fault.payload
        rig = self.rigs[0].channels[0]
        if fault.name == "adc-nack":
            self.buses[rig.bus_number].inject_nack(rig.address, options["count"],
                                                   errno_code=options["errno"])
        elif fault.name == "adc-stuck-busy":
            rig.chip.stuck_busy = True
        elif fault.name == "input-saturated":
            rig.chip.input_override_v = options["volts"]
        elif fault.name == "operator-abort" and isinstance(self.operator, _StationOperator) \
                and self.operator.asked:
            # the manual stage's simulated operator (it was asked to home before position 1;
            # one never asked stands idle beside a scripted operator)
            self.operator.abort_at_next_prompt()
        else:  # interrupt, or an abort where no simulated operator is asked
            raise KeyboardInterrupt(f"simulated {fault.name} at run {fault.run + 1}, "
                                    f"position {fault.position + 1}")

    def on_position(self, run: int, index: int) -> None:
        self.world.set_context(run, index)
        for fault in self.scheduled:
            if (fault.run, fault.position) == (run, index):
                self._inject(fault)

    def stage_moving(self) -> bool:
        """Whether the stage simulator's table is moving at the clock's present time (after a
        fault the acquisition must have left it at rest). A manual fixture never moves."""
        now = self.clock.now()
        sim = self.stage_sim
        driver = self.stage_table["driver"]
        if driver == "zaber-ascii":
            return bool(sim.motion.state(now).moving)
        if driver == "smc100":
            return sim.state.kind in (StateKind.MOVING, StateKind.HOMING, StateKind.JOGGING)
        if driver == "cia402":
            return bool(sim.true_angle_deg(now) != sim.true_angle_deg(now + 0.01))
        return False

    def close(self) -> None:
        for close in reversed(self.closers):
            with contextlib.suppress(Exception):
                close()


@dataclass(frozen=True)
class ScheduledFault:
    """One scheduled fault: the ``spec`` as given, the fault ``name``, where (0-based ``run``
    and ``position``), whether it is ``persistent`` (no count: it lasts until the end) or
    transient, its ``target`` ("station": ADC or operator; "stage": the stage simulator) and
    the parsed ``payload`` the simulator takes."""

    spec: str
    name: str
    run: int
    position: int
    persistent: bool
    target: str
    payload: Any


#: Faults of the station itself (every stage), name → what it does. The ADC faults act on the
#: plate's first ADC (the first unit's first axis).
STATION_FAULTS: dict[str, str] = {
    "adc-nack": "the ADC NACKs its next `count` I2C messages (default 2, recovered by the "
                "driver's bounded retries; count=inf: every message; errno=121|6|5)",
    "adc-nack-persistent": "the same as adc-nack,count=inf",
    "adc-stuck-busy": "the ADC's converter stops: in single-shot mode ST/BSY never clears; in "
                      "continuous mode the output register keeps the last conversion",
    "input-saturated": "the ADC's input is driven to `volts` (default 6 V, beyond full scale) "
                       "for the rest of the plan",
    "operator-abort": "the operator aborts: on the manual stage the simulated operator at its "
                      "next prompt, on the others Ctrl-C at that position",
    "interrupt": "Ctrl-C (KeyboardInterrupt) at that position",
}
_STATION_FAULTS: tuple[str, ...] = tuple(STATION_FAULTS)
_NACK_ERRNOS = (121, 6, 5)


def stage_faults(stage: str) -> tuple[str, ...]:
    """The stage simulator's fault names that ``--sim-fault`` takes for ``stage``."""
    if stage == "zaber-ascii":
        return tuple(zaber_sim.FAULTS)
    if stage == "smc100":
        return tuple(k.value for k in smc100_sim.FaultKind)
    if stage == "cia402":
        return tuple(k for k in CIA402_FAULTS if k not in _CIA402_NOT_AT_A_POSITION)
    return ()


def parse_fault(spec: str, stage: str) -> ScheduledFault:
    """The :class:`ScheduledFault` of ``NAME[,KEY=VALUE...][@RUN:POSITION]`` on the simulated
    ``stage`` (see :meth:`SimStation.schedule_fault`), without a station: ``harness accept``
    checks every fault before anything starts. Raises ValueError naming what is wrong."""
    text, _, where = spec.strip().partition("@")
    run, position = 1, 1
    if where:
        r, sep, p = where.partition(":")
        try:
            run, position = int(r), int(p) if sep else 1
        except ValueError:
            raise ValueError(f"fault {spec!r}: expected NAME@RUN:POSITION") from None
    if run < 1 or position < 1:
        raise ValueError(f"fault {spec!r}: run and position count from 1")
    name = text.split(",", 1)[0].strip()
    if name in STATION_FAULTS:
        kind, persistent, payload = _station_fault(text)
        return ScheduledFault(spec, kind, run - 1, position - 1, persistent, "station", payload)
    persistent, payload = _stage_fault(text, stage)
    return ScheduledFault(spec, name, run - 1, position - 1, persistent, "stage", payload)


def _stage_fault(text: str, driver: str) -> tuple[bool, Any]:
    name = text.split(",", 1)[0].strip()
    known = stage_faults(driver)
    if known and name not in known and name not in _ALSO_KNOWN.get(driver, ()):
        raise ValueError(f"fault {name!r}: expected one of {', '.join(known)} (the {driver} "
                         f"simulator's) or a station fault ({', '.join(STATION_FAULTS)})")
    if driver == "zaber-ascii":
        zspec = zaber_sim.parse_fault(text, default_count=None)
        return zspec.count is None, zspec
    if driver == "smc100":
        sfault = smc100_sim.parse_fault(text, default_count=None)
        return sfault.count is None, sfault
    if driver == "cia402":
        return _cia402_fault(text)
    raise ValueError(f"fault {text!r}: the manual stage has only the station faults "
                     f"({', '.join(STATION_FAULTS)})")


def _options(text: str, allowed: Sequence[str]) -> dict[str, str]:
    name, *pairs = [p.strip() for p in text.split(",")]
    out: dict[str, str] = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep:
            raise ValueError(f"fault option {pair!r}: expected key=value")
        if key not in allowed:
            expected = ", ".join(allowed) if allowed else "no options"
            raise ValueError(f"fault {name!r}: option {key!r}: expected {expected}")
        out[key] = value.strip()
    return out


def _count(text: str) -> int | None:
    if text in ("inf", "persistent"):
        return None
    try:
        value = int(text)
    except ValueError:
        raise ValueError(f"count {text!r}: expected a positive integer or inf") from None
    if value < 1:
        raise ValueError(f"count {value}: expected >= 1 or inf")
    return value


def _station_fault(text: str) -> tuple[str, bool, dict[str, Any]]:
    """(fault name, persistent, options) of a station fault."""
    name = text.split(",", 1)[0].strip()
    if name in ("adc-nack", "adc-nack-persistent"):
        opts = _options(text, ("count", "errno"))
        default = "inf" if name == "adc-nack-persistent" else "2"
        count = _count(opts.get("count", default))
        code = int(_number(opts.get("errno", "121")))
        if code not in _NACK_ERRNOS:
            raise ValueError(f"fault {name!r}: errno {code}: expected 121, 6 or 5")
        return "adc-nack", count is None, {"count": count, "errno": code}
    if name == "input-saturated":
        opts = _options(text, ("volts",))
        volts = float(opts.get("volts", "6.0"))
        if not math.isfinite(volts):
            raise ValueError(f"fault {name!r}: volts must be finite")
        return name, True, {"volts": volts}
    opts = _options(text, ("count",))
    if "count" in opts and _count(opts["count"]) is not None:
        raise ValueError(f"fault {name!r} has no count: it lasts until the end of the plan")
    return name, True, {}


#: CiA 402 faults that act on homing only, which the acquisition runs before its first position.
_CIA402_NOT_AT_A_POSITION = ("homing_error",)
#: Names a simulator takes beyond :func:`stage_faults`: the SMC100's aliases (the Zaber
#: simulator's names for the same faults), the CiA 402 faults refused with their reason.
_ALSO_KNOWN: dict[str, tuple[str, ...]] = {"smc100": ("truncate", "limit_switch"),
                                           "cia402": _CIA402_NOT_AT_A_POSITION}
#: CiA 402 faults counted in SDO requests, and those whose count is "this move" vs "every move".
_CIA402_REQUESTS = ("silent", "slow", "abort")
_CIA402_ONCE_OR_ALWAYS = ("fault", "stall")
#: Defaults the station gives the drive's faults (the simulator's own defaults suit unit
#: tests): a late answer beyond all three attempts of the SDO timeout (3 × 0.6 s), an abort of
#: the statusword (read first at every position), a stall half-way through the next 1° move.
_CIA402_DEFAULTS: dict[str, dict[str, Any]] = {
    "slow": {"delay_s": 2.0}, "abort": {"index": 0x6041}, "stall": {"after_deg": 0.5},
}
_CIA402_OPTIONS: dict[str, tuple[str, ...]] = {
    "silent": ("count",), "slow": ("count", "delay_s"), "abort": ("count", "index", "code"),
    "fault": ("count", "error_code"), "stall": ("count", "after_deg"),
    "no_ack": ("count",), "mode_ignored": ("count",), "limit": ("min_deg", "max_deg"),
}


def _cia402_fault(text: str) -> tuple[bool, tuple[str, dict[str, Any]]]:
    """(persistent, (drive fault name, ``Cia402DriveSim.inject`` keywords))."""
    kind = text.split(",", 1)[0].strip()
    if kind in _CIA402_NOT_AT_A_POSITION:
        raise ValueError(f"fault {kind!r} acts on homing, which the acquisition runs only "
                         "before its first position: not injectable at a position")
    opts = _options(text, _CIA402_OPTIONS[kind])
    params: dict[str, Any] = dict(_CIA402_DEFAULTS.get(kind, {}))
    count = _count(opts.pop("count", "inf"))
    for key, value in opts.items():
        params[key] = _number(value)
    if kind in _CIA402_REQUESTS:
        params["requests"] = count
    elif kind in _CIA402_ONCE_OR_ALWAYS:
        params["persistent"] = count is None
    elif count is not None:
        raise ValueError(f"fault {kind!r} has no count: it lasts until the end of the plan")
    return count is None, (kind, params)


def _number(text: str) -> float | int:
    try:
        return int(text, 0)
    except ValueError:
        pass
    try:
        return float(text)
    except ValueError:
        raise ValueError(f"fault option value {text!r}: expected a number") from None


class _StationOperator(SimOperator):
    """The simulated operator of the station's manual stage, with the station's abort hook."""

    def abort_at_next_prompt(self) -> None:
        """The person aborts at the next prompt (the operator's own fault injection)."""
        self._abort_at = len(self.asked) + 1


def _serve(device: Any, prefix: str, use_pty: bool, closers: list[Callable[[], None]]) -> str:
    """Serve a serial stage simulator on a pty (the real tty path) or as ``simserial://``;
    returns the port or URL the driver opens."""
    if use_pty:
        server = PtyServer(device).start()
        closers.append(server.stop)
        return server.port
    name = f"{prefix}-{id(device):x}"
    url = REGISTRY.add(name, device)
    closers.append(lambda: REGISTRY.remove(name))
    return url


def build_sim_station(*, n_units: int = 2, seed: int = 0, stage: str = "zaber-ascii",
                      faulty: Sequence[str] = (), time_scale: float | None = None,
                      use_pty: bool = True, motion: Mapping[str, Any] | None = None,
                      assembly: Assembly | None = None) -> SimStation:
    """A simulated plate of ``n_units`` units (SIM-0001…) on ``stage``; ``faulty`` serials get
    errors outside the product limits. ``motion`` (a station file's ``[table]``: ``min_deg``,
    ``max_deg``, ``max_speed_deg_s``, ``accel_deg_s2``, ``in_position_s``) replaces the
    simulated table's travel and the motorised stages' motion (the manual stage's operator
    keeps their own pace). ``assembly``: units of that 3-D assembly (None or ``two-axis``:
    today's unit). A simulated person remounts the plate when asked (``REMOUNT_S`` each)."""
    if assembly is not None and assembly.name == "two-axis":
        assembly = None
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
    if assembly is None:
        units = draw_units(n_units, seed, prefix=SIM_PREFIX,
                           faulty=[serials.index(s) for s in faulty])
    else:
        units = [draw_assembly_unit(s, seed, assembly, in_spec=s not in faulty)
                 for s in serials]
    per_bus = units_per_bus(units)
    buses = {n: SimI2cBus(n, clock=clock)
             for n in range(1, (n_units - 1) // per_bus + 2)}
    rigs = attach_plate(world, list(buses.values()), units)
    closers: list[Callable[[], None]] = []
    operator: Operator | None = None
    stage_sim: Any
    # the paper's tilt table: 0…90°; the motion is the stage simulator's own unless given
    limits: dict[str, Any] = {"min_deg": 0.0, "max_deg": 90.0}
    given = dict(motion or {})
    if stage == "zaber-ascii":
        m = {"max_speed_deg_s": 30.0, "accel_deg_s2": 120.0, "in_position_s": 0.05, **given}
        stage_sim = ZaberSimulator(clock, world, speed_deg_s=m["max_speed_deg_s"],
                                   accel_deg_s2=m.get("accel_deg_s2"),
                                   settle_s=m["in_position_s"])
        url = _serve(stage_sim, "zaber", use_pty, closers)
        table: dict[str, Any] = {"driver": "zaber-ascii", "url": url, "device": 1, "axis": 1,
                                 "deg_per_step": DEFAULT_DEG_PER_STEP, "timeout_s": REPLY_TIMEOUT_S}
    elif stage == "smc100":
        m = {"max_speed_deg_s": 20.0, "accel_deg_s2": 80.0, "in_position_s": 0.05, **given}
        stage_sim = Smc100Simulator(clock, world, velocity_deg_s=m["max_speed_deg_s"],
                                    acceleration_deg_s2=m.get("accel_deg_s2") or 1e6,
                                    settle_s=m["in_position_s"])
        url = _serve(stage_sim, "smc100", use_pty, closers)
        table = {"driver": "smc100", "url": url, "address": 1, "timeout_s": REPLY_TIMEOUT_S}
    elif stage == "cia402":
        channel = unique_channel()
        # PDOs stay unmapped here: the fault campaign's request faults (silent, slow, abort)
        # are those of an SDO-only drive (docs/hardware-clients.md); the driver's PDO
        # path is tested against the mapped drive
        stage_sim = Cia402DriveSim.start(channel, clock=clock, world=world, node_id=5,
                                         counts_per_deg=1000.0)
        closers.append(stage_sim.close)
        m = {"max_speed_deg_s": 30.0, "accel_deg_s2": 120.0, "in_position_s": 0.0, **given}
        table = {"driver": "cia402", "interface": "virtual", "channel": channel, "node_id": 5,
                 "counts_per_deg": 1000.0, "sdo_timeout_s": SDO_TIMEOUT_S,
                 "velocity_deg_s": m["max_speed_deg_s"],
                 "acceleration_deg_s2": m.get("accel_deg_s2") or 1e6}
    else:
        stage_sim = _StationOperator(world, settle_s=5.0,
                                     inclinometer_resolution_deg=0.001)
        operator = stage_sim
        stage_sim.remount_s = REMOUNT_S
        # a person takes the operator's 5 s per setting, whatever the distance
        m = {**given, "max_speed_deg_s": 1000.0, "in_position_s": 5.0}
        m.pop("accel_deg_s2", None)
        table = {"driver": "manual", "mode": "read-back", "tolerance_deg": 0.2,
                 "model": "simulated manual tilt fixture"}
    if operator is None:  # a motorised stage: the person only remounts the plate
        operator = RemountingOperator(world, remount_s=REMOUNT_S)
    limits.update({k: v for k, v in m.items() if v is not None})
    return SimStation(clock, world, units, rigs, buses, table, operator, stage_sim, limits,
                      closers, assembly=assembly)


class RemountingOperator(SimOperator):
    """The simulated person beside a motorised stage: remounts the plate when asked."""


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
        elif prompt.id == PROMPT_REMOUNT:
            self._world.set_mounting(str(prompt.params.get("mounting")))
        return self._inner.ask(prompt)

    def tell(self, text: str) -> None:
        self._inner.tell(text)
