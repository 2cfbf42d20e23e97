"""Benchmark: station time of an acceptance on the simulated station against the physical minimum
of its plan and against the harness's prediction (:mod:`harness.core.stationtime`).

Usage, from the repository root::

    python benchmarks/bench_station.py [--quick] [--json] [--check] [--seed S]

Every row acquires a 4-run acceptance in-process through the real drivers — the Zaber ASCII
driver against the stage simulator (in-memory serial transport), ADS1100 drivers on the
simulated I2C buses, whose transfers take their bit time at 100 kHz — with journals written in a
temporary folder, and reads the station time back from the journals (``t_s`` of the end record:
the virtual clock starts at 0 when the simulated station is built, so homing and the ADCs'
configuration count too). Designs on the simulated 0…90° table:

- ``paper``: 0…90° in 1° steps (91 positions);
- ``up-down``: 0→90→0° in 1° steps (181 positions);
- ``sparse``: 0…90° in 3° steps (31 positions);
- ``d-optimal``: 0°, 45°, 90°, each dwelling as long as 30 paper positions (90 dwells against
  the paper's 91, since a plan has one sample count for all positions). It would fail the
  acceptance's convergence check; it is only timed.

Every position samples for the same 2 s at every data rate (16 samples at 8 SPS, 32 at 16, 64 at
32, 256 at 128), after 1.0 s of settling; the ADCs run single-shot, and the paper's plan at
8 SPS is also timed in continuous mode to show what single-shot saves. Plates of 1, 4 and 8
units (two channels each; four units per simulated bus).

Figures (every one a ratio of times measured in the same run): ``overhead_ratio`` — station
time over physical minimum of the default acceptance (paper plan, 8 SPS, single-shot, 1 unit),
target ≤ 1.05 (``--check`` exits with status 1 when it is missed); ``overhead_ratio_worst`` over
all single-shot rows; ``plate8_over_plate1`` — station time of 8 units over 1 unit (paper,
8 SPS); ``continuous_over_single_shot`` (paper, 8 SPS, 1 unit). Each row also splits the
station time into *positioning* (from the end of a position's reads, or the run's start, to
the plate's first conversion of the next position: move, in-position time, settling, read-back
and the first conversion), *sampling* (first conversion to the end of the position's reads)
and *other* (homing, configuration, between runs), each beside its physical minimum.

Every I2C bus is read by a worker of its own (:func:`drivers.ads1100.read_parallel`), so
the 8-unit plate's two buses overlap and the busiest bus paces a position; the prediction
takes the channels per bus (``channels_per_bus`` in each row).

Measured (seed 1, full matrix): the default acceptance 1.0053 (1192.0 s against 1185.6 s);
8 units at 8 SPS 1.0064 and plate of 8 / plate of 1 = 1.0011; at 128 SPS with 8 units the
paper's plan 1.0492, up-down 1.0495, sparse 1.0485 (one reader for both buses: 1.12–1.18),
the same as 4 units on one bus; the D-optimal plan 1.071 with 1, 4 or 8 units (the start and
poll of every conversion are 7 % of its 7.8 ms period — not a bus limit); continuous over
single-shot 1.0705; every row within 0.20 % of the prediction.

``--quick`` (a few seconds) times the paper's plan at 8 SPS with 1 and 8 units and its
continuous variant with 1 unit; the full matrix (4 designs × 4 data rates × 3 plates + 1)
takes about 7–10 minutes of wall time, most of it the 128 SPS rows (16 times the I2C
transfers of 8 SPS). The journals' fsync is skipped (:mod:`benchmarks.nofsync`): it changes no
station time, only the wall time.

``run(quick)`` returns the figures as a JSON-ready dict and :func:`markdown` renders them, for
``benchmarks/run.py``.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import platform
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

if __package__ in (None, ""):  # run as a script: make the repository's packages importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks.nofsync import no_fsync
from drivers.sim.station import build_sim_station
from harness.core.stationtime import (
    StationTime,
    channels_per_bus,
    predicted,
    station_minimum,
)
from harness.station.accept import start_record
from harness.station.acquisition import run_acquisition
from harness.station.build import build_station
from harness.station.canonical import canonical_bytes, sha256_hex
from harness.station.config import load_product_spec, parse_station
from harness.station.journal import Journal, JournalWriter, read_journal
from harness.station.keys import sim_signer
from harness.station.preflight import SIM_SPEC

SEED = 1
RUNS = 4
DWELL_S = 2.0
SETTLE_S = 1.0
DATA_RATES_SPS: tuple[int, ...] = (8, 16, 32, 128)
PLATES: tuple[int, ...] = (1, 4, 8)
DESIGNS: tuple[str, ...] = ("paper", "up-down", "sparse", "d-optimal")
#: the d-optimal design's three positions each dwell as long as this many paper positions
D_OPTIMAL_DWELLS = 30
TARGET_OVERHEAD_RATIO = 1.05
LOT = "BENCH"
#: a factory of the context the journals are written in (with or without fsync)
FsyncContext = Callable[[], contextlib.AbstractContextManager[None]]


@dataclass(frozen=True)
class Case:
    """One row of the matrix: a design at a data rate on a plate of ``units`` units."""

    design: str
    data_rate_sps: int
    units: int
    adc_mode: str = "single-shot"


def plan_table(design: str, data_rate_sps: int, adc_mode: str = "single-shot") -> dict[str, Any]:
    """The ``[plan]`` table of ``design``: ``DWELL_S`` of sampling per position (per paper
    position for the d-optimal design) at ``data_rate_sps``, ``SETTLE_S`` settling."""
    samples = round(DWELL_S * data_rate_sps)
    common: dict[str, Any] = {"samples": samples, "settle_s": SETTLE_S, "adc_mode": adc_mode}
    if design == "paper":
        return {"kind": "sweep", "start_deg": 0.0, "stop_deg": 90.0, "step_deg": 1.0, **common}
    if design == "up-down":
        return {"kind": "up-down", "start_deg": 0.0, "stop_deg": 90.0, "step_deg": 1.0,
                **common}
    if design == "sparse":
        return {"kind": "sweep", "start_deg": 0.0, "stop_deg": 90.0, "step_deg": 3.0, **common}
    if design == "d-optimal":
        return {"kind": "list", "angles_deg": [0.0, 45.0, 90.0],
                **common, "samples": D_OPTIMAL_DWELLS * samples}
    raise ValueError(f"design {design!r}: expected one of {', '.join(DESIGNS)}")


def _fsync_skipper() -> tuple[FsyncContext, str]:
    """Skip the journals' fsync: what is measured is station time, which it does not change."""
    return no_fsync, "skipped (benchmarks.nofsync)"


def _plate_first_last(journals: Sequence[Journal]) -> list[tuple[int, float, float]]:
    """(run, earliest first conversion, end of reads) of every position, over the plate."""
    out: dict[tuple[int, int], list[float]] = {}
    for j in journals:
        for rec in j.of_type("position"):
            key = (int(rec["run"]), int(rec["index"]))
            firsts = [float(c["t_first_s"]) for c in rec["channels"].values()]
            slot = out.setdefault(key, [math.inf, -math.inf])
            slot[0] = min(slot[0], *firsts)
            slot[1] = max(slot[1], float(rec["t_s"]))
    return [(run, first, last) for (run, _), (first, last) in sorted(out.items())]


def _split(journals: Sequence[Journal], station_s: float) -> tuple[dict[str, float], list[float]]:
    """Station time split into positioning, sampling and other (module docstring), and the
    station time of each run (run_start to run_end)."""
    j = journals[0]  # one clock for the whole plate: every journal has the same run records
    starts = {int(r["run"]): float(r["t_s"]) for r in j.of_type("run_start")}
    ends = {int(r["run"]): float(r["t_s"]) for r in j.of_type("run_end")}
    positioning = sampling = 0.0
    previous: dict[int, float] = dict(starts)
    for run, first, last in _plate_first_last(journals):
        positioning += first - previous[run]
        sampling += last - first
        previous[run] = last
    split = {"positioning_s": positioning, "sampling_s": sampling,
             "other_s": station_s - positioning - sampling}
    return split, [ends[r] - starts[r] for r in sorted(starts) if r in ends]


def _minimum_split(minimum: StationTime, positions: int, samples: int,
                   data_rate_sps: int) -> dict[str, float]:
    """The physical minimum split like :func:`_split`: the first conversion of a position is
    part of its positioning, the other ``samples − 1`` are its sampling."""
    period_s = 1.0 / data_rate_sps
    return {"positioning_s": (minimum.moves_s + minimum.in_position_s + minimum.settle_s
                              + positions * period_s),
            "sampling_s": positions * (samples - 1) * period_s,
            "other_s": minimum.remount_s}


def measure(case: Case, *, seed: int = SEED, runs: int = RUNS,
            skip_fsync: FsyncContext | None = None) -> dict[str, Any]:
    """Acquire ``case`` on a fresh simulated station and return its row: station time (s) from
    the journals, the plan's physical minimum and predicted station time (s), their ratios, the
    split of both (s) and the wall time of the acquisition (s)."""
    plan = plan_table(case.design, case.data_rate_sps, case.adc_mode)
    wall0 = time.perf_counter()
    sim = build_sim_station(n_units=case.units, seed=seed, stage="zaber-ascii", use_pty=False)
    serials = [rig.unit.serial for rig in sim.rigs]
    fsync_ctx = skip_fsync if skip_fsync is not None else contextlib.nullcontext
    with tempfile.TemporaryDirectory(prefix="bench_station_") as tmp, fsync_ctx():
        root = Path(tmp)
        table = sim.station_table(product_spec=str(SIM_SPEC), reports_dir=tmp, runs=runs,
                                  plan=plan, data_rate_sps=case.data_rate_sps)
        cfg = parse_station(table, "simulated station", sha256_hex(canonical_bytes(table)), root)
        spec = load_product_spec(cfg.product_spec)
        station = build_station(cfg, serials, operator=sim.operator,
                                operator_name="simulated operator", sim=sim)
        writers: dict[str, JournalWriter] = {}
        signer = sim_signer(root)
        try:
            for u in serials:
                writers[u] = JournalWriter.create(
                    root / f"{u}.journal.jsonl",
                    start_record(station, u, LOT, spec, attempt=1, signer=signer), signer)
            # raises AcquisitionError on any fault: a faulted run has no station time to report
            run_acquisition(station, writers)
        finally:
            for w in writers.values():
                w.close()
            station.close()
        journals = [read_journal(root / f"{u}.journal.jsonl") for u in serials]
    wall_s = time.perf_counter() - wall0
    ends = [j.end for j in journals]
    if any(e is None or e["status"] != "complete" for e in ends):
        raise RuntimeError(f"{case}: the acquisition did not complete")
    station_s = max(float(e["t_s"]) for e in ends if e is not None)
    channels = sum(len(slot.axes) for slot in cfg.slots)
    # every bus has its own reader: the busiest one paces a position
    per_bus = channels_per_bus(slot.bus for slot in cfg.slots for _ in slot.axes)
    assert cfg.table is not None  # the simulated station's table always has its [table]
    minimum = station_minimum(cfg)
    pred = predicted(cfg.plan, runs=cfg.runs, data_rate_sps=case.data_rate_sps,
                     table=cfg.table, channels=channels, mountings=cfg.mountings,
                     channels_per_bus=per_bus)
    positions = cfg.runs * len(cfg.plan.angles_deg)
    split, run_s = _split(journals, station_s)
    return {
        "design": case.design, "data_rate_sps": case.data_rate_sps, "units": case.units,
        "adc_mode": case.adc_mode, "runs": cfg.runs, "positions": positions,
        "samples": cfg.plan.samples, "channels": channels, "channels_per_bus": per_bus,
        "station_s": station_s, "minimum_s": minimum.total_s, "predicted_s": pred.total_s,
        "overhead_ratio": station_s / minimum.total_s,
        "predicted_error": station_s / pred.total_s - 1.0,
        "run_s": run_s,
        "split_s": split,
        "split_minimum_s": _minimum_split(minimum, positions, cfg.plan.samples,
                                          case.data_rate_sps),
        "minimum": minimum.to_dict(), "predicted": pred.to_dict(),
        "wall_s": wall_s,
    }


def cases(quick: bool) -> list[Case]:
    """The matrix of rows (module docstring)."""
    if quick:
        return [Case("paper", 8, 1), Case("paper", 8, 8), Case("paper", 8, 1, "continuous")]
    out = [Case(d, r, n) for d in DESIGNS for r in DATA_RATES_SPS for n in PLATES]
    out.append(Case("paper", 8, 1, "continuous"))
    return out


def _row(rows: Sequence[dict[str, Any]], design: str, rate: int, units: int,
         mode: str = "single-shot") -> dict[str, Any]:
    for r in rows:
        if (r["design"], r["data_rate_sps"], r["units"], r["adc_mode"]) == (design, rate, units,
                                                                              mode):
            return r
    raise KeyError(f"no row {design} {rate} SPS {units} units {mode}")


def run(quick: bool = False, *, seed: int = SEED) -> dict[str, Any]:
    """Time the matrix (``quick``: three rows); returns a JSON-ready dict (module docstring).
    Times in station seconds, ``wall_s`` in wall-clock seconds."""
    skip_fsync, fsync = _fsync_skipper()
    wall0 = time.perf_counter()
    rows = [measure(c, seed=seed, skip_fsync=skip_fsync) for c in cases(quick)]
    wall_s = time.perf_counter() - wall0
    default = _row(rows, "paper", 8, 1)
    single = [r for r in rows if r["adc_mode"] == "single-shot"]
    worst = max(single, key=lambda r: r["overhead_ratio"])
    continuous = _row(rows, "paper", 8, 1, "continuous")
    return {
        "benchmark": "station_time",
        "stage": "zaber-ascii (simulated, 30 deg/s, 120 deg/s², 0.05 s in position)",
        "runs": RUNS, "dwell_s": DWELL_S, "settle_s": SETTLE_S, "seed": seed, "quick": quick,
        "rows": rows,
        "overhead_ratio": default["overhead_ratio"],
        "overhead_ratio_worst": worst["overhead_ratio"],
        "overhead_ratio_worst_row": {k: worst[k] for k in ("design", "data_rate_sps", "units",
                                                           "adc_mode")},
        "plate8_over_plate1": _row(rows, "paper", 8, 8)["station_s"] / default["station_s"],
        "continuous_over_single_shot": continuous["station_s"] / default["station_s"],
        "predicted_error_max_abs": max(abs(r["predicted_error"]) for r in rows),
        "rows_over_target": [{k: r[k] for k in ("design", "data_rate_sps", "units", "adc_mode",
                                                "overhead_ratio")}
                             for r in rows if r["overhead_ratio"] > TARGET_OVERHEAD_RATIO],
        "target_overhead_ratio": TARGET_OVERHEAD_RATIO,
        "meets_overhead": default["overhead_ratio"] <= TARGET_OVERHEAD_RATIO,
        "fsync": fsync,
        "wall_s": wall_s,
        "python": platform.python_version(),
        "machine": platform.machine(),
        "cpus": os.cpu_count(),
    }


def markdown(result: dict[str, Any]) -> str:
    """The rows as a Markdown table and the figures under it."""
    lines = [
        f"### Station time against the physical minimum ({result['runs']} runs, "
        f"{result['dwell_s']:g} s sampling and {result['settle_s']:g} s settling per position, "
        f"{result['stage']})",
        "",
        "| design | SPS | units | ADC mode | station s | minimum s | predicted s | station/min "
        "| station/pred − 1 | positioning over min s | sampling over min s | other over min s |",
        "|---|---:|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in result["rows"]:
        s, m = r["split_s"], r["split_minimum_s"]
        lines.append(
            f"| {r['design']} | {r['data_rate_sps']} | {r['units']} | {r['adc_mode']} "
            f"| {r['station_s']:.1f} | {r['minimum_s']:.1f} | {r['predicted_s']:.1f} "
            f"| {r['overhead_ratio']:.4f} | {100 * r['predicted_error']:+.2f} % "
            f"| {s['positioning_s'] - m['positioning_s']:.2f} "
            f"| {s['sampling_s'] - m['sampling_s']:.2f} | {s['other_s'] - m['other_s']:.2f} |")
    w = result["overhead_ratio_worst_row"]
    target = result["target_overhead_ratio"]
    lines += [
        "",
        f"- default acceptance (paper, 8 SPS, single-shot, 1 unit): station/minimum "
        f"**{result['overhead_ratio']:.4f}** (target ≤ {target:g}: "
        f"{'met' if result['meets_overhead'] else 'NOT met'})",
        f"- worst single-shot row: {result['overhead_ratio_worst']:.4f} ({w['design']}, "
        f"{w['data_rate_sps']} SPS, {w['units']} units)",
        f"- plate of 8 over 1 unit (paper, 8 SPS): {result['plate8_over_plate1']:.4f}",
        f"- continuous over single-shot (paper, 8 SPS, 1 unit): "
        f"{result['continuous_over_single_shot']:.4f}",
        f"- largest |station/predicted − 1|: {100 * result['predicted_error_max_abs']:.2f} %",
        f"- rows over the {target:g} target: "
        + (", ".join(f"{r['design']} {r['data_rate_sps']} SPS {r['units']}u {r['adc_mode']} "
                     f"({r['overhead_ratio']:.3f})" for r in result["rows_over_target"])
           or "none"),
        f"- wall time {result['wall_s']:.1f} s; journal fsync {result['fsync']}",
    ]
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0] if __doc__ else None)
    parser.add_argument("--quick", action="store_true",
                        help="the paper's plan at 8 SPS only (1 and 8 units, and continuous)")
    parser.add_argument("--json", action="store_true", help="print the figures as JSON")
    parser.add_argument("--seed", type=int, default=SEED, help="simulation seed")
    parser.add_argument("--check", action="store_true",
                        help="exit with status 1 when the overhead target is not met")
    args = parser.parse_args(argv)
    result = run(args.quick, seed=args.seed)
    print(json.dumps(result, indent=2) if args.json else markdown(result))
    return 1 if args.check and not result["meets_overhead"] else 0


if __name__ == "__main__":
    sys.exit(main())
