"""The acquisition procedure: step the table through the plan for each run, read every channel of
every unit on the plate at each position (multi-up: one sweep serves the whole plate), and append
each unit's samples to its journal as they arrive, fsynced at every position.

The procedure talks only to the interfaces of :mod:`drivers.base` (a Positioner, Channels, an
Operator, a Clock); which drivers stand behind them is the registry's business.
"""

from __future__ import annotations

import contextlib
import dataclasses
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from drivers.base import (
    PROMPT_REMOUNT,
    Channel,
    Clock,
    Identity,
    Operator,
    Positioner,
    Prompt,
    Samples,
)
from drivers.errors import DeviceError, OperatorAbort
from harness.core.errors import HarnessError
from harness.core.stationtime import REMOUNT_S, channels_per_bus, position_times_s
from harness.station.config import AxisConfig, StationConfig
from harness.station.journal import JournalWriter, channel_stats, sync_plate

ReadParallel = Callable[[Sequence[Channel], int], list[Samples]]


@dataclass
class PlateChannel:
    """One axis of one unit on the plate and the channel that reads it."""

    unit: str
    axis: AxisConfig
    channel: Channel
    #: the I2C bus the channel's ADC is on (each bus is read by its own worker)
    bus: int = 0


@dataclass
class Station:
    """A built station: what the procedure needs, however it was built (real or simulated).

    ``read_parallel`` reads n samples from several channels, the ADCs of each bus in lockstep
    and the buses side by side (the ADCs convert in parallel); ``on_position(run, index)``
    tells a simulated world where the acquisition is, so its noise streams are keyed by it (a
    no-op on real hardware); ``close`` releases everything.
    """

    config: StationConfig
    positioner: Positioner
    channels: list[PlateChannel]
    clock: Clock
    read_parallel: ReadParallel
    operator: Operator | None = None
    operator_name: str = ""
    on_position: Callable[[int, int], None] = lambda run, index: None
    on_mounting: Callable[[str], None] = lambda mounting: None
    closers: list[Callable[[], None]] = field(default_factory=list)
    retry_counters: list[Callable[[], int]] = field(default_factory=list)

    def instruments(self, unit: str | None = None) -> list[dict[str, str]]:
        """Identities of the stage and of the ADCs (of one unit's axes, if given)."""
        seen: list[Identity] = [self.positioner.identity()]
        seen += [c.channel.identity() for c in self.channels if unit in (None, c.unit)]
        return [i.to_dict() for i in seen]

    def units(self) -> list[str]:
        return list(dict.fromkeys(c.unit for c in self.channels))

    def retries(self) -> int:
        return sum(f() for f in self.retry_counters)

    def close(self) -> None:
        for close in reversed(self.closers):
            with contextlib.suppress(Exception):  # closing must go on for the rest
                close()


class AcquisitionError(HarnessError):
    """The acquisition stopped; ``status`` is the journals' end status ("error"/"aborted")."""

    def __init__(self, message: str, status: str) -> None:
        super().__init__(message)
        self.status = status


@dataclass(frozen=True)
class Progress:
    """Where the acquisition is, for the operator's display: reported after every position.

    ``run`` and ``position`` count from 1. Station times (s, the station's clock): ``elapsed_s``
    since the acquisition began, ``position_s`` the position just measured (move, settling and
    reads; an operator's remounting before it excluded). The predictions come from the plan
    (:func:`harness.core.stationtime.position_times_s`) and are None when the station file has no
    ``[table]``: ``position_predicted_s`` of the position just measured, ``predicted_left_s`` of
    every position still to measure plus :data:`harness.core.stationtime.REMOUNT_S` per remounting
    still to come.
    """

    run: int
    runs: int
    position: int
    positions: int
    angle_deg: float
    mounting: str
    n_units: int
    elapsed_s: float
    position_s: float
    position_predicted_s: float | None
    predicted_left_s: float | None


ProgressFn = Callable[[Progress], None]


def _samples_record(s: Samples) -> dict[str, Any]:
    mean, std = channel_stats(s.codes)
    return {"codes": list(s.codes), "mean": mean, "std": std, "n": len(s.codes),
            "saturated": s.saturated, "t_first_s": s.t_first_s, "t_last_s": s.t_last_s}


def run_acquisition(station: Station, writers: Mapping[str, JournalWriter], *,
                    completed_runs: Mapping[str, Sequence[int]] | None = None,
                    progress: ProgressFn | None = None, home: bool = True,
                    stage_timeout_s: float = 120.0) -> None:
    """Acquire every run of the plan for the units in ``writers``; runs listed in
    ``completed_runs`` for every unit (a resumed journal) are skipped.

    On a device fault every journal gets an ``event`` and an ``end`` with status "error", on an
    operator abort or interrupt status "aborted"; then :class:`AcquisitionError` is raised. The
    stage is stopped whatever happens.
    """
    cfg = station.config
    plan = cfg.plan
    done = {u: set(completed_runs.get(u, ())) for u in writers} if completed_runs else {
        u: set() for u in writers}
    chans = [c for c in station.channels if c.unit in writers]
    if not chans:
        raise HarnessError("acquisition: no channels for the units to measure")
    todo = [r for r in range(cfg.total_runs) if not all(r in done[u] for u in writers)]
    t0 = station.clock.now()
    distinct = len({cfg.mounting_of_run(r) for r in range(cfg.total_runs)})
    remounts = _remount_flags([cfg.mounting_of_run(r) for r in todo], distinct)
    predicted = _position_predictions(cfg, todo, chans) if progress else None
    status, message = "complete", ""
    retries_seen = station.retries()
    try:
        if home and todo:
            station.positioner.home(timeout_s=stage_timeout_s)
        for n_run, run in enumerate(todo):
            mounting = cfg.mounting_of_run(run)
            if remounts[n_run]:
                _remount(station, mounting, run)
            for c in chans:
                c.channel.configure(data_rate_sps=c.axis.data_rate_sps, pga=c.axis.pga,
                                    single_shot=plan.single_shot)
            angles = cfg.angles_of_run(run)
            for w in writers.values():
                if run >= cfg.runs:  # a held-out block: measured, kept out of the fit
                    w.append("run_start", run=run, mounting=mounting, t_s=station.clock.now(),
                             holdout=True)
                else:
                    w.append("run_start", run=run, mounting=mounting, t_s=station.clock.now())
            sync_plate(list(writers.values()))
            for i, angle in enumerate(angles):
                t_pos = station.clock.now()
                station.on_position(run, i)
                station.positioner.move_to(angle, timeout_s=stage_timeout_s)
                station.clock.sleep(plan.settle_s)
                readback = station.positioner.position()
                samples = station.read_parallel([c.channel for c in chans], plan.samples)
                t_s = station.clock.now()
                by_unit: dict[str, dict[str, Any]] = {}
                for c, s in zip(chans, samples, strict=True):
                    by_unit.setdefault(c.unit, {})[c.axis.name] = _samples_record(s)
                retries = station.retries()
                for u, w in writers.items():
                    if retries > retries_seen:
                        w.append("event", kind="retry", device="station",
                                 message=f"{retries - retries_seen} bounded retries recovered",
                                 t_s=t_s, run=run, index=i)
                    w.append("position", run=run, index=i, commanded_deg=angle,
                             readback_deg=readback, t_s=t_s, channels=by_unit[u])
                # one signature for the plate's journals at this position, each fsynced
                sync_plate(list(writers.values()))
                retries_seen = retries
                if progress is not None:
                    t_end = station.clock.now()  # the journals' fsync is station time too
                    left_s = None if predicted is None else (
                        sum(predicted[n_run][i + 1:]) + sum(map(sum, predicted[n_run + 1:]))
                        + REMOUNT_S * sum(remounts[n_run + 1:]))
                    progress(Progress(
                        run + 1, cfg.total_runs, i + 1, len(angles), angle, mounting,
                        len(writers), t_end - t0, t_end - t_pos,
                        None if predicted is None else predicted[n_run][i], left_s))
            for w in writers.values():
                w.append("run_end", run=run, t_s=station.clock.now())
            sync_plate(list(writers.values()))
    except DeviceError as exc:
        status, message = "error", str(exc)
        _event_all(writers, "fault", exc.device, str(exc), station.clock.now())
    except (OperatorAbort, KeyboardInterrupt) as exc:
        status, message = "aborted", str(exc) or "interrupted"
        _event_all(writers, "abort", "operator", message, station.clock.now())
    except HarnessError as exc:
        status, message = "error", str(exc)
        _event_all(writers, "fault", "harness", str(exc), station.clock.now())
    except Exception as exc:  # a driver bug or an OS error: never a "complete" journal
        status = "error"
        message = f"internal error: {exc.__class__.__name__}: {exc}".splitlines()[0][:300]
        _event_all(writers, "fault", "harness", message, station.clock.now())
    finally:
        _stop_quietly(station.positioner)
        utc = int(time.time() * 1000)
        for w in writers.values():
            w.append("end", status=status, message=message, t_s=station.clock.now(),
                     utc_ms=utc, retries=station.retries())
            w.close()
    if status != "complete":
        raise AcquisitionError(message, status)


def _remount_flags(mountings: Sequence[str], distinct: int) -> list[bool]:
    """Whether the operator remounts before each of the runs acquired in ``mountings`` order:
    a reversal sequence (``distinct`` > 1 mountings) asks for every mounting, the first one
    included."""
    return [distinct > 1 and (n == 0 or m != mountings[n - 1]) for n, m in enumerate(mountings)]


def _position_predictions(cfg: StationConfig, todo: Sequence[int],
                          chans: Sequence[PlateChannel]) -> list[list[float]] | None:
    """Predicted station time of each position of the runs ``todo`` to acquire, from home (0°)
    and then each from where the one before ended; None without a ``[table]``. The slowest
    data rate paces a plate read in lockstep."""
    if cfg.table is None or not todo:
        return None
    rate = min(c.axis.data_rate_sps for c in chans)
    per_bus = channels_per_bus(c.bus for c in chans)
    fit_runs = sum(1 for r in todo if r < cfg.runs)
    out: list[list[float]] = []
    start = 0.0
    if fit_runs:
        out = position_times_s(cfg.plan, runs=fit_runs, data_rate_sps=rate, table=cfg.table,
                               channels=len(chans), channels_per_bus=per_bus)
        start = cfg.plan.angles_deg[-1]
    for run in (r for r in todo if r >= cfg.runs):
        plan = dataclasses.replace(cfg.plan, angles_deg=cfg.angles_of_run(run))
        out += position_times_s(plan, runs=1, data_rate_sps=rate, table=cfg.table,
                                channels=len(chans), start_deg=start,
                                channels_per_bus=per_bus)
        start = plan.angles_deg[-1]
    return out


def _remount(station: Station, mounting: str, run: int) -> None:
    if station.operator is None:
        raise HarnessError(f"run {run} needs mounting {mounting}, but the station has no operator")
    prompt = Prompt(id=PROMPT_REMOUNT, params={"mounting": mounting, "run": run},
                    text=f"Remount the units in mounting {mounting} for run {run + 1}, "
                         "then confirm (ok).", expect="confirm")
    answer = station.operator.ask(prompt).strip().lower()
    if answer not in ("ok", "y", "yes", "done"):
        raise OperatorAbort(f"remount to {mounting} not confirmed (answer {answer!r})")
    station.on_mounting(mounting)


def _event_all(writers: Mapping[str, JournalWriter], kind: str, device: str, message: str,
               t_s: float) -> None:
    for w in writers.values():
        w.append("event", kind=kind, device=device, message=message, t_s=t_s)


def _stop_quietly(positioner: Positioner) -> None:
    with contextlib.suppress(Exception):  # a stop after a fault must not hide the fault
        positioner.stop()
