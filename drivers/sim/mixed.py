"""Simulated ADCs for a station file's own plate (``[i2c] simulated = true``).

Bringing up a station, the stage is often wired before the plate is: with ``simulated = true``
every ``[[slot.axis]]`` of the station file gets a simulated ADXL203 axis and ADS1100 chip at
its configured bus and address, and the production ADS1100 driver reads them over
:class:`~drivers.sim.i2c_bus.SimI2cBus` with real ``smbus2.i2c_msg`` transfers. The units are
in-spec draws named ``SIM-0001``… in slot order; they see the angle the stage was last sent to
(:class:`StageFollowingWorld`), so an acceptance on a real table with simulated units runs the
same procedure end to end.
"""

from __future__ import annotations

import dataclasses
import threading
from collections.abc import Sequence

from drivers.base import Identity, Positioner, StageStatus
from drivers.sim.ads1100_chip import Ads1100Chip
from drivers.sim.adxl203 import Adxl203Axis, Adxl203Spec
from drivers.sim.i2c_bus import SimI2cBus
from drivers.sim.station import sim_serial
from drivers.sim.units import draw_unit
from drivers.sim.world import World
from harness.core.configtypes import SlotConfig


def simulated_buses(slots: Sequence[SlotConfig], world: World, *, seed: int = 0
                    ) -> dict[int, SimI2cBus]:
    """One simulated bus per bus number of ``slots``, with a simulated axis at every
    configured address (on the axis's supply; the phase of its first mounting)."""
    buses: dict[int, SimI2cBus] = {}
    for slot in slots:
        bus = buses.setdefault(slot.bus, SimI2cBus(slot.bus))
        unit = draw_unit(sim_serial(slot.index), seed)
        drawn = list(unit.axes.values())
        for i, axis in enumerate(slot.axes):
            phase = next(iter(axis.phase_deg.values()), 0.0)
            errors = dataclasses.replace(drawn[i % len(drawn)], phase_deg=phase)
            # the sensor runs on the ADC's supply (one rail: the chain is ratiometric)
            sensor = Adxl203Axis(world, unit=unit.serial, axis=axis.name, errors=errors,
                                 spec=Adxl203Spec(vs_v=axis.vdd_v))
            bus.attach(axis.address, Ads1100Chip(world.clock, sensor, vdd_v=axis.vdd_v))
    return buses


class StageFollowingWorld(Positioner):
    """A stage whose commanded angles the simulated units see: every call goes to ``inner``,
    and a move or homing that returned sets the world's table to that angle."""

    def __init__(self, inner: Positioner, world: World) -> None:
        self._inner = inner
        self._lock = threading.Lock()
        self._angle_deg = 0.0
        world.attach_table(self._angle)

    def _angle(self, _t_s: float) -> float:
        with self._lock:
            return self._angle_deg

    def _set(self, deg: float) -> None:
        with self._lock:
            self._angle_deg = deg

    def home(self, timeout_s: float = 60.0) -> None:
        self._inner.home(timeout_s)
        self._set(self._inner.position())

    def move_to(self, deg: float, timeout_s: float = 60.0) -> None:
        self._inner.move_to(deg, timeout_s)
        self._set(deg)

    def position(self) -> float:
        return self._inner.position()

    def status(self) -> StageStatus:
        return self._inner.status()

    def limits(self) -> tuple[float, float]:
        return self._inner.limits()

    def stop(self) -> None:
        self._inner.stop()

    def identity(self) -> Identity:
        return self._inner.identity()

    def close(self) -> None:
        self._inner.close()

