"""Station time of an acceptance: the physical minimum of a plan and the time the harness is
predicted to take for it.

The **physical minimum** is what the hardware cannot do faster: every move at the table's top
speed and acceleration (a trapezoidal profile; a triangle when the move is too short to reach
top speed), the controller's in-position time after each move, the plan's settling time at
each position, and the samples at the ADC's nominal data rate. Between runs the table returns
to the first angle; a change of mounting adds the operator's remounting time. Homing and
interpreter start are not part of it (the stage is at its home, 0°, when the first run starts).

The **predicted** station time adds what the harness's drivers spend on top of that: the I2C
transfers of each conversion (single-shot: a one-byte start and a three-byte poll per sample
and channel; continuous: the discarded first conversion after a configuration, the "fresh"
conversion rule of two periods at the start of each position and the pacing margin), the stage
driver's status polling (half a poll interval per move on average) and the position read-back.
The channels of one bus take their transfers in turn; every bus has its own reader and the
buses' transfers overlap, so the bus with the most channels paces a position
(``channels_per_bus``; without it, all channels are taken to share one bus). The benchmark
``benchmarks/bench_station.py`` measures how close the simulated station (the same drivers)
comes to both.

All times in station seconds.
"""

from __future__ import annotations

import itertools
import math
from collections import Counter
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

from harness.core.configtypes import PlanConfig, StationConfig, TableConfig
from harness.core.errors import InputError

#: I2C standard mode, the ADS1100's one-byte write and three-byte read (START, address and
#: bytes of 9 bits with acknowledge, STOP).
I2C_BITRATE_HZ = 100_000.0
I2C_WRITE_BITS = 2 + 9 * 2
I2C_READ_BITS = 2 + 9 * 4
#: The ADS1100 driver's continuous-mode pacing margin (reads at (1 + margin)/DR).
CONTINUOUS_RATE_MARGIN = 0.05
#: Typical stage-driver status poll interval and the cost of a position read-back (a query
#: and its reply on a serial link at 115200 Bd, about 20 bytes each way).
STAGE_POLL_INTERVAL_S = 0.02
READBACK_S = 0.004
#: Operator time for taking a unit off the plate and putting it back in another orientation.
REMOUNT_S = 60.0


def move_time_s(distance_deg: float, max_speed_deg_s: float,
                accel_deg_s2: float | None) -> float:
    """Shortest rest-to-rest move over ``distance_deg`` (either sign): a trapezoid at
    ``accel_deg_s2`` up to ``max_speed_deg_s``, a triangle if the move is too short, constant
    speed if the acceleration is None (instant start and stop)."""
    d = abs(float(distance_deg))
    if not max_speed_deg_s > 0:
        raise InputError(f"max_speed_deg_s {max_speed_deg_s!r}: expected a positive speed")
    if d == 0.0:
        return 0.0
    if accel_deg_s2 is None:
        return d / max_speed_deg_s
    if not accel_deg_s2 > 0:
        raise InputError(f"accel_deg_s2 {accel_deg_s2!r}: expected a positive acceleration")
    ramp_deg = max_speed_deg_s ** 2 / accel_deg_s2  # accelerating and braking together
    if d <= ramp_deg:
        return 2.0 * math.sqrt(d / accel_deg_s2)
    return d / max_speed_deg_s + max_speed_deg_s / accel_deg_s2


@dataclass(frozen=True)
class StationTime:
    """Station time of an acceptance of one plate, split by what it is spent on (s)."""

    moves_s: float
    in_position_s: float
    settle_s: float
    sampling_s: float
    remount_s: float
    overhead_s: float = 0.0

    @property
    def total_s(self) -> float:
        return (self.moves_s + self.in_position_s + self.settle_s + self.sampling_s
                + self.remount_s + self.overhead_s)

    def to_dict(self) -> dict[str, float]:
        return {"moves_s": self.moves_s, "in_position_s": self.in_position_s,
                "settle_s": self.settle_s, "sampling_s": self.sampling_s,
                "remount_s": self.remount_s, "overhead_s": self.overhead_s,
                "total_s": self.total_s}


def _moves(angles_deg: Sequence[float], runs: int, table: TableConfig, start_deg: float
           ) -> tuple[float, int]:
    """Time of every move of the acceptance and how many moves there are."""
    total = 0.0
    count = 0
    here = start_deg
    for _ in range(runs):
        for a in angles_deg:
            if a != here:
                total += move_time_s(a - here, table.max_speed_deg_s, table.accel_deg_s2)
                count += 1
            here = a
    return total, count


def _remounts(mountings: Sequence[str], runs: int) -> int:
    order = [mountings[r % len(mountings)] for r in range(runs)]
    if len(set(order)) <= 1:
        return 0
    # the first mounting of a reversal sequence is asked for too (the acquisition prompts it)
    return 1 + sum(1 for a, b in itertools.pairwise(order) if a != b)


def physical_minimum(angles_deg: Sequence[float], *, runs: int, samples: int,
                     data_rate_sps: float, settle_s: float, table: TableConfig,
                     mountings: Sequence[str] = ("A",), start_deg: float = 0.0,
                     remount_s: float = REMOUNT_S) -> StationTime:
    """The physical minimum of ``runs`` runs of the sweep ``angles_deg`` (see the module
    docstring); ``samples`` conversions per position at ``data_rate_sps``."""
    return _minimum(angles_deg, runs=runs, samples=samples, data_rate_sps=data_rate_sps,
                    settle_s=settle_s, table=table, mountings=mountings, start_deg=start_deg,
                    remount_s=remount_s)[0]


def _minimum(angles_deg: Sequence[float], *, runs: int, samples: int, data_rate_sps: float,
             settle_s: float, table: TableConfig, mountings: Sequence[str], start_deg: float,
             remount_s: float) -> tuple[StationTime, int]:
    """The physical minimum and the number of moves in it."""
    if runs < 1 or samples < 1 or not data_rate_sps > 0 or not angles_deg:
        raise InputError("physical_minimum: expected runs ≥ 1, samples ≥ 1, a positive data "
                         "rate and at least one angle")
    moves, n_moves = _moves(angles_deg, runs, table, start_deg)
    positions = runs * len(angles_deg)
    return StationTime(
        moves_s=moves, in_position_s=n_moves * table.in_position_s,
        settle_s=positions * settle_s, sampling_s=positions * samples / data_rate_sps,
        remount_s=_remounts(mountings, runs) * remount_s), n_moves


def channels_per_bus(bus_numbers: Iterable[int]) -> int:
    """Channels on the busiest bus, given each plate channel's bus number (0 for none)."""
    counts = Counter(bus_numbers)
    return max(counts.values(), default=0)


def _per_bus(channels: int, per_bus: int | None) -> int:
    """The channels one bus's reader serves: ``per_bus`` (at most ``channels``), or all."""
    if channels < 1:
        raise InputError("predicted station time: expected at least one channel")
    if per_bus is None:
        return channels
    if isinstance(per_bus, bool) or not isinstance(per_bus, int) or per_bus < 1:
        raise InputError(f"channels_per_bus {per_bus!r}: expected a positive integer")
    return min(channels, per_bus)


def _sampling_overhead_s(samples: int, data_rate_sps: float, channels: int,
                         single_shot: bool, bitrate_hz: float) -> float:
    """Time the ADC reads of one position take beyond ``samples / data_rate_sps``, with
    ``channels`` on the busiest bus (the other buses' transfers overlap with its)."""
    period = 1.0 / data_rate_sps
    write_s = I2C_WRITE_BITS / bitrate_hz
    read_s = I2C_READ_BITS / bitrate_hz
    if single_shot:
        # each conversion starts after its own write and is polled when due: a cycle is the
        # period plus a start and a poll, unless the channels' transfers fill the period
        cycle = max(period + write_s + read_s, channels * (write_s + read_s))
        # the channels' conversions start one after the other: the last ends that much later
        return samples * cycle - samples * period + (channels - 1) * (write_s + read_s)
    paced = period * (1.0 + CONTINUOUS_RATE_MARGIN)
    # first read ≥ two paced periods after the call, then one every paced period
    return (samples + 1) * paced + channels * read_s - samples * period


def predicted(plan: PlanConfig, *, runs: int, data_rate_sps: float, table: TableConfig,
              channels: int, mountings: Sequence[str] = ("A",), start_deg: float = 0.0,
              remount_s: float = REMOUNT_S, bitrate_hz: float = I2C_BITRATE_HZ,
              poll_interval_s: float = STAGE_POLL_INTERVAL_S,
              channels_per_bus: int | None = None) -> StationTime:
    """Predicted station time of a plate with ``channels`` ADC channels under ``plan``, at
    most ``channels_per_bus`` of them on one bus (None: all on one): the physical minimum plus
    the drivers' overheads (module docstring)."""
    busiest = _per_bus(channels, channels_per_bus)
    base, n_moves = _minimum(plan.angles_deg, runs=runs, samples=plan.samples,
                             data_rate_sps=data_rate_sps, settle_s=plan.settle_s, table=table,
                             mountings=mountings, start_deg=start_deg, remount_s=remount_s)
    positions = runs * len(plan.angles_deg)
    per_position = (_sampling_overhead_s(plan.samples, data_rate_sps, busiest,
                                         plan.single_shot, bitrate_hz) + READBACK_S)
    overhead = positions * per_position + n_moves * poll_interval_s / 2.0
    if not plan.single_shot:
        overhead += runs * (1.0 + CONTINUOUS_RATE_MARGIN) / data_rate_sps  # discarded first
    return StationTime(base.moves_s, base.in_position_s, base.settle_s, base.sampling_s,
                       base.remount_s, overhead)


def position_times_s(plan: PlanConfig, *, runs: int, data_rate_sps: float, table: TableConfig,
                     channels: int, start_deg: float = 0.0, bitrate_hz: float = I2C_BITRATE_HZ,
                     poll_interval_s: float = STAGE_POLL_INTERVAL_S,
                     channels_per_bus: int | None = None) -> list[list[float]]:
    """Predicted station time of every position of ``runs`` runs (s, ``[run][position]``): its
    move from the previous position (or ``start_deg``), in-position time, status polling,
    settling, read-back and reads, and at a run's first position the continuous mode's
    discarded conversion. Their sum is :func:`predicted` without the remounting (operator
    time, between positions); ``channels_per_bus`` as there."""
    busiest = _per_bus(channels, channels_per_bus)
    reads_s = (plan.samples / data_rate_sps + READBACK_S + plan.settle_s
               + _sampling_overhead_s(plan.samples, data_rate_sps, busiest, plan.single_shot,
                                      bitrate_hz))
    discarded_s = 0.0 if plan.single_shot else (1.0 + CONTINUOUS_RATE_MARGIN) / data_rate_sps
    out: list[list[float]] = []
    here = start_deg
    for _ in range(runs):
        times: list[float] = []
        for i, a in enumerate(plan.angles_deg):
            t = reads_s + (discarded_s if i == 0 else 0.0)
            if a != here:
                t += (move_time_s(a - here, table.max_speed_deg_s, table.accel_deg_s2)
                      + table.in_position_s + poll_interval_s / 2.0)
            here = a
            times.append(t)
        out.append(times)
    return out


def station_minimum(cfg: StationConfig) -> StationTime:
    """Physical minimum of a station file's acceptance (its ``[table]`` is required)."""
    if cfg.table is None:
        raise InputError(f"{cfg.source}: table: missing (the station time needs the table's "
                         "travel, top speed and acceleration)")
    rates = {a.data_rate_sps for s in cfg.slots for a in s.axes}
    if len(rates) != 1:
        raise InputError(f"{cfg.source}: slot.axis.data_rate_sps: expected one data rate for "
                         f"the whole plate, got {sorted(rates)}")
    return physical_minimum(cfg.plan.angles_deg, runs=cfg.runs, samples=cfg.plan.samples,
                            data_rate_sps=rates.pop(), settle_s=cfg.plan.settle_s,
                            table=cfg.table, mountings=cfg.mountings)
