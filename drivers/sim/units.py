"""Simulated units on the fixture plate: their true errors, seeded population draws, and the
wiring of their ADXL203 axes to ADS1100 chip models on simulated I2C buses.

A unit is a dual-axis ADXL203: axis X has nominal phase 0°, axis Y 90° in the tilt plane, so at
table angle α axis X senses g·sin(α + Δα_X) and Y senses g·cos(α + Δα_Y) (plus the errors of
:class:`~drivers.sim.adxl203.AxisErrors`). Each axis is read by its own ADS1100; on a bus the
addresses are handed out from 0x48 in plate order (unit 0 X, unit 0 Y, unit 1 X, ...), so one bus
carries up to 4 units; :func:`attach_plate` spreads a larger plate over several buses.

A unit of a 3-D assembly (:mod:`harness.core.assembly`: orthogonal-4, paper-optimum, or one
described in TOML) has one ADXL203 axis per assembly axis, in channel order, each with a true
3-D direction near its nominal one (:func:`draw_assembly_unit`); a bus then carries
8 // axes units. :func:`truth` gives the true numbers a passport should find, as JSON.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Collection, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from drivers.sim.ads1100_chip import Ads1100Chip
from drivers.sim.adxl203 import Adxl203Axis, Adxl203Spec, AxisErrors
from drivers.sim.i2c_bus import SimI2cBus
from drivers.sim.noise import stream
from drivers.sim.world import World
from harness.core.assembly import Assembly
from harness.core.model import STANDARD_GRAVITY_MPS2

AXIS_PHASES_DEG: dict[str, float] = {"X": 0.0, "Y": 90.0}
FIRST_ADDRESS = 0x48
ADDRESSES_PER_BUS = 8


@dataclass(frozen=True)
class SimUnit:
    """A simulated dual-axis unit: serial number and the true errors of each axis.
    ``in_spec`` records how it was drawn (False: a deliberately faulty unit)."""

    serial: str
    x: AxisErrors = field(default_factory=lambda: AxisErrors(phase_deg=0.0))
    y: AxisErrors = field(default_factory=lambda: AxisErrors(phase_deg=90.0))
    in_spec: bool = True
    #: a 3-D assembly's axes (name, true errors with a ``direction``) in channel order; when
    #: given they replace X and Y
    assembly_axes: tuple[tuple[str, AxisErrors], ...] = ()
    assembly: str = "two-axis"

    @property
    def axes(self) -> dict[str, AxisErrors]:
        """Axis name → true errors, in plate (address) order."""
        if self.assembly_axes:
            return dict(self.assembly_axes)
        return {"X": self.x, "Y": self.y}

    def axis(self, name: str) -> AxisErrors:
        try:
            return self.axes[name]
        except KeyError:
            raise KeyError(f"unit {self.serial}: no axis {name!r} "
                           f"({', '.join(self.axes)})") from None


@dataclass(frozen=True)
class LinearTruth:
    """What the exact 3-parameter fit N = (g·sin(α + φ + Δα) + δa)/(k0·(1 + e)) should find
    for an axis (cross-axis sensitivity folded in; K2, drift and temperature not)."""

    bias_mps2: float
    scale_error: float
    misalignment_deg: float


def equivalent_linear(errors: AxisErrors) -> LinearTruth:
    """Fold cross-axis sensitivity c into the sinusoid: sin x + c·cos x = √(1+c²)·sin(x + atan c),
    so Δα gains atan c, the scale factor shrinks by √(1+c²) and the bias with it."""
    r = math.hypot(1.0, errors.cross_axis)
    return LinearTruth(bias_mps2=errors.bias_mps2 / r,
                       scale_error=(1.0 + errors.scale_error) / r - 1.0,
                       misalignment_deg=errors.misalignment_deg
                       + math.degrees(math.atan(errors.cross_axis)))


@dataclass(frozen=True)
class PopulationSpec:
    """Magnitudes of the true errors in a drawn population (the paper's orders: bias up to
    ~0.4 m/s², scale error 1e-3…1e-2, misalignment up to ~2.5°). A faulty unit has one
    parameter of one axis at ``fault_factor`` (drawn in the range) times its in-spec limit."""

    bias_max_mps2: float = 0.4
    scale_error_min: float = 1e-3
    scale_error_max: float = 1e-2
    misalignment_max_deg: float = 2.5
    cross_axis_max: float = 0.005
    k2_max_per_mps2: float = 0.0
    drift_max_mps2_per_s: float = 0.0
    tempco_max_mps2_per_degc: float = 0.0
    fault_factor_min: float = 2.0
    fault_factor_max: float = 4.0


def draw_unit(serial: str, seed: int, *, in_spec: bool = True,
              spec: PopulationSpec | None = None) -> SimUnit:
    """A unit whose errors are a function of (seed, serial) only."""
    s = spec if spec is not None else PopulationSpec()
    rng = stream(seed, "population", serial)

    def sym(limit: float) -> float:
        return float(rng.uniform(-limit, limit)) if limit > 0 else 0.0

    axes: dict[str, AxisErrors] = {}
    for name, phase in AXIS_PHASES_DEG.items():
        log_lo, log_hi = math.log(s.scale_error_min), math.log(s.scale_error_max)
        scale = math.copysign(math.exp(float(rng.uniform(log_lo, log_hi))),
                              float(rng.uniform(-1.0, 1.0)))
        axes[name] = AxisErrors(
            phase_deg=phase, bias_mps2=sym(s.bias_max_mps2), scale_error=scale,
            misalignment_deg=sym(s.misalignment_max_deg), cross_axis=sym(s.cross_axis_max),
            k2_per_mps2=sym(s.k2_max_per_mps2), drift_mps2_per_s=sym(s.drift_max_mps2_per_s),
            tempco_mps2_per_degc=sym(s.tempco_max_mps2_per_degc))
    if not in_spec:
        name = ("X", "Y")[int(rng.integers(2))]
        which = ("bias_mps2", "scale_error", "misalignment_deg")[int(rng.integers(3))]
        limit = {"bias_mps2": s.bias_max_mps2, "scale_error": s.scale_error_max,
                 "misalignment_deg": s.misalignment_max_deg}[which]
        value = math.copysign(limit * float(rng.uniform(s.fault_factor_min, s.fault_factor_max)),
                              float(rng.uniform(-1.0, 1.0)))
        old = axes[name]
        axes[name] = AxisErrors(**{**_fields(old), which: value})
    return SimUnit(serial=serial, x=axes["X"], y=axes["Y"], in_spec=in_spec)


def _fields(e: AxisErrors) -> dict[str, Any]:
    return {k: getattr(e, k) for k in AxisErrors.__dataclass_fields__}


def _tilted(nominal: np.ndarray, angle_rad: float, azimuth_rad: float) -> np.ndarray:
    """``nominal`` turned by ``angle_rad`` towards the perpendicular at ``azimuth_rad``."""
    helper = np.eye(3)[int(np.argmin(np.abs(nominal)))]
    e1 = np.cross(nominal, helper)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(nominal, e1)
    perp = math.cos(azimuth_rad) * e1 + math.sin(azimuth_rad) * e2
    v = math.cos(angle_rad) * nominal + math.sin(angle_rad) * perp
    return np.asarray(v / np.linalg.norm(v), dtype=np.float64)


def draw_assembly_unit(serial: str, seed: int, assembly: Assembly, *, in_spec: bool = True,
                       spec: PopulationSpec | None = None) -> SimUnit:
    """A unit of a 3-D ``assembly`` whose errors are a function of (seed, assembly, serial):
    per axis a bias and a scale error as :func:`draw_unit` draws them, and a true direction
    tilted from the nominal one by up to ``misalignment_max_deg`` (uniform in that angle,
    towards a uniform azimuth). A faulty unit has one of one axis's bias, scale error or
    direction tilt at ``fault_factor`` × its in-spec limit."""
    s = spec if spec is not None else PopulationSpec()
    rng = stream(seed, "population-3d", assembly.name, serial)
    log_lo, log_hi = math.log(s.scale_error_min), math.log(s.scale_error_max)
    drawn: list[dict[str, float]] = []
    for _ in assembly.axes:
        drawn.append({
            "bias_mps2": float(rng.uniform(-s.bias_max_mps2, s.bias_max_mps2)),
            "scale_error": math.copysign(math.exp(float(rng.uniform(log_lo, log_hi))),
                                         float(rng.uniform(-1.0, 1.0))),
            "tilt_deg": float(rng.uniform(0.0, s.misalignment_max_deg)),
            "azimuth_rad": float(rng.uniform(0.0, 2.0 * math.pi)),
            "k2_per_mps2": float(rng.uniform(-s.k2_max_per_mps2, s.k2_max_per_mps2))
            if s.k2_max_per_mps2 > 0 else 0.0,
        })
    if not in_spec:
        i = int(rng.integers(len(drawn)))
        which = ("bias_mps2", "scale_error", "tilt_deg")[int(rng.integers(3))]
        limit = {"bias_mps2": s.bias_max_mps2, "scale_error": s.scale_error_max,
                 "tilt_deg": s.misalignment_max_deg}[which]
        factor = float(rng.uniform(s.fault_factor_min, s.fault_factor_max))
        sign = 1.0 if which == "tilt_deg" else math.copysign(1.0, float(rng.uniform(-1, 1)))
        drawn[i][which] = sign * limit * factor
    axes = []
    for nominal, d in zip(assembly.axes, drawn, strict=True):
        v = _tilted(nominal.vector, math.radians(d["tilt_deg"]), d["azimuth_rad"])
        axes.append((nominal.name, AxisErrors(
            bias_mps2=d["bias_mps2"], scale_error=d["scale_error"],
            k2_per_mps2=d["k2_per_mps2"],
            direction=(float(v[0]), float(v[1]), float(v[2])))))
    return SimUnit(serial=serial, in_spec=in_spec, assembly_axes=tuple(axes),
                   assembly=assembly.name)


def truth(units: Sequence[SimUnit]) -> dict[str, dict[str, dict[str, Any]]]:
    """The simulated units' true numbers, ``{unit: {axis: {"bias_mps2", "scale_error_ppm",
    "direction": [x, y, z], ...}}}`` (m/s², ppm of k0, unit vector in the unit's frame; an
    in-plane axis also gives its ``misalignment_deg`` and ``phase_deg``, and every axis its
    ``k2_per_mps2`` and ``cross_axis``)."""
    out: dict[str, dict[str, dict[str, Any]]] = {}
    for u in units:
        axes: dict[str, dict[str, Any]] = {}
        for name, e in u.axes.items():
            s_vec, _ = e.vectors()
            entry: dict[str, Any] = {"bias_mps2": e.bias_mps2,
                                     "scale_error_ppm": e.scale_error * 1e6,
                                     "direction": list(s_vec),
                                     "k2_per_mps2": e.k2_per_mps2,
                                     "cross_axis": e.cross_axis}
            if e.direction is None:
                entry["phase_deg"] = e.phase_deg
                entry["misalignment_deg"] = e.misalignment_deg
            axes[name] = entry
        out[u.serial] = axes
    return out


def draw_units(n: int, seed: int, *, prefix: str = "SN", first: int = 1,
               faulty: Collection[int] = (), spec: PopulationSpec | None = None) -> list[SimUnit]:
    """``n`` units ``SN0001``…; the positions (0-based) in ``faulty`` are drawn out of spec."""
    return [draw_unit(f"{prefix}{first + i:04d}", seed, in_spec=i not in faulty, spec=spec)
            for i in range(n)]


@dataclass(frozen=True)
class SimAxisChannel:
    """One axis wired to its ADS1100: where the driver finds it, and the models behind it."""

    serial: str
    axis: str
    bus_number: int
    address: int
    sensor: Adxl203Axis
    chip: Ads1100Chip


@dataclass(frozen=True)
class SimUnitRig:
    """A unit on the plate: its truth and its wired axes, in address order."""

    unit: SimUnit
    bus_number: int
    channels: tuple[SimAxisChannel, ...]

    @property
    def addresses(self) -> dict[str, int]:
        """Axis name → ADS1100 address reading it."""
        return {c.axis: c.address for c in self.channels}

    def channel(self, axis: str) -> SimAxisChannel:
        for c in self.channels:
            if c.axis == axis:
                return c
        raise KeyError(f"unit {self.unit.serial}: no axis {axis!r}")


def attach_units(world: World, bus: SimI2cBus, units: Sequence[SimUnit], *,
                 first_address: int = FIRST_ADDRESS, spec: Adxl203Spec | None = None,
                 vdd_v: float | None = None, g_mps2: float = STANDARD_GRAVITY_MPS2,
                 temperature_c: Callable[[float], float] | None = None,
                 rate_error: float = 0.0) -> list[SimUnitRig]:
    """Build each unit's ADXL203 axes and ADS1100 chips and attach the chips to ``bus`` at
    consecutive addresses from ``first_address`` (unit order, X before Y). ``vdd_v`` is the ADC
    supply (default: the sensor supply, a shared rail, so the chain is ratiometric)."""
    s = spec if spec is not None else Adxl203Spec()
    vdd = s.vs_v if vdd_v is None else vdd_v
    needed = sum(len(u.axes) for u in units)
    if first_address < FIRST_ADDRESS or first_address + needed > FIRST_ADDRESS + ADDRESSES_PER_BUS:
        raise ValueError(f"{bus.name}: {needed} axes from 0x{first_address:02x} do not fit the "
                         "ADS1100 addresses 0x48–0x4F (at most 8 axes per bus: at most 4 "
                         "dual-axis units)")
    rigs: list[SimUnitRig] = []
    address = first_address
    for unit in units:
        channels = []
        for axis, errors in unit.axes.items():
            sensor = Adxl203Axis(world, unit=unit.serial, axis=axis, errors=errors, spec=s,
                                 g_mps2=g_mps2, temperature_c=temperature_c)
            chip = Ads1100Chip(world.clock, sensor, vdd_v=vdd, rate_error=rate_error)
            bus.attach(address, chip)
            channels.append(SimAxisChannel(serial=unit.serial, axis=axis, bus_number=bus.number,
                                           address=address, sensor=sensor, chip=chip))
            address += 1
        rigs.append(SimUnitRig(unit=unit, bus_number=bus.number, channels=tuple(channels)))
    return rigs


def units_per_bus(units: Sequence[SimUnit]) -> int:
    """How many of these units (all of one kind) one bus's 8 ADS1100 addresses carry."""
    axes = max((len(u.axes) for u in units), default=len(AXIS_PHASES_DEG))
    if axes > ADDRESSES_PER_BUS:
        raise ValueError(f"a unit with {axes} axes does not fit one bus's "
                         f"{ADDRESSES_PER_BUS} ADS1100 addresses")
    return ADDRESSES_PER_BUS // axes


def attach_plate(world: World, buses: Sequence[SimI2cBus], units: Sequence[SimUnit], *,
                 spec: Adxl203Spec | None = None, vdd_v: float | None = None,
                 g_mps2: float = STANDARD_GRAVITY_MPS2,
                 temperature_c: Callable[[float], float] | None = None,
                 rate_error: float = 0.0) -> list[SimUnitRig]:
    """Spread ``units`` over ``buses`` in order, as many per bus from 0x48 as their axes fit
    (4 two-axis units; other arguments as for :func:`attach_units`)."""
    per_bus = units_per_bus(units)
    if len(units) > per_bus * len(buses):
        raise ValueError(f"{len(units)} units need {math.ceil(len(units) / per_bus)} buses, "
                         f"got {len(buses)}")
    rigs: list[SimUnitRig] = []
    for i, bus in enumerate(buses):
        chunk = units[i * per_bus:(i + 1) * per_bus]
        if chunk:
            rigs += attach_units(world, bus, chunk, spec=spec, vdd_v=vdd_v, g_mps2=g_mps2,
                                 temperature_c=temperature_c, rate_error=rate_error)
    return rigs
