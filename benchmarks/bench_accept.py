"""Benchmark: wall time and simulated station time of the simulated acceptance of a plate.

Usage, from the repository root::

    python benchmarks/bench_accept.py [--quick] [--json] [--check] [--profile]

Each measurement runs the whole command ``harness accept --sim --sim-units N`` (the paper's
plan: 0…90° in 1° steps, 4 runs, 16 samples per position at 8 SPS, through the real drivers) as
a subprocess with a fresh reports folder in a temporary directory, for plates of 1 and 8 units.
The wall time is that of the whole command (interpreter start, pytest collection, acquisition,
passports, sealing, HTML reports); the station time is read back from the units' journals
(``t_s`` of the end record: the virtual clock starts at 0 when the station is built, so it covers
homing too). Targets: a plate of 8 takes at most 1.2 × the station time of a single unit (the
plate is read in parallel) and at most 10 s of wall time.

Without ``--quick`` each plate size is timed three times and the best wall time is kept (the
station time is deterministic); ``--quick`` times each once. ``--profile`` also runs the
8-unit acceptance in-process under cProfile and lists the top costs; ``--check`` exits with
status 1 when a target is missed.

``run(quick)`` returns the figures as a dict for a script that runs every benchmark.
"""

from __future__ import annotations

import argparse
import cProfile
import io
import json
import math
import os
import platform
import pstats
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from harness.station.journal import read_journal

SIZES = (1, 8)
REPEATS = 3
QUICK_REPEATS = 1
SEED = 1
TARGET_WALL_S = 10.0
TARGET_PLATE_RATIO = 1.2
PROFILE_TOP = 25
LOT = "BENCH"


def _command(n_units: int, reports: Path, seed: int) -> list[str]:
    # ``-m harness.cli`` rather than the ``harness`` script: the interpreter running this
    # benchmark is the one whose installation is measured, whether or not a venv is active
    return [sys.executable, "-m", "harness.cli", "accept", "--sim", "--sim-units", str(n_units),
            "--sim-seed", str(seed), "--reports-dir", str(reports), "--lot", LOT]


def station_seconds(folder: Path) -> float:
    """Station time of a finished plate from its journals: the largest end-record ``t_s``
    (every unit of a plate shares one clock, so they agree; the largest is robust anyway)."""
    journals = sorted(folder.glob("*.journal.jsonl"))
    if not journals:
        raise RuntimeError(f"{folder}: no journals written")
    ends = []
    for path in journals:
        end = read_journal(path).end
        if end is None or end["status"] != "complete":
            raise RuntimeError(f"{path}: the acquisition did not complete")
        ends.append(float(end["t_s"]))
    return max(ends)


def measure(n_units: int, *, seed: int = SEED) -> dict[str, Any]:
    """One timed ``harness accept --sim`` run of ``n_units`` in a fresh temporary folder."""
    with tempfile.TemporaryDirectory(prefix="bench_accept_") as tmp:
        reports = Path(tmp) / "reports"
        reports.mkdir()
        start = time.perf_counter()
        proc = subprocess.run(_command(n_units, reports, seed), cwd=tmp, capture_output=True,
                              text=True, check=False)
        wall = time.perf_counter() - start
        if proc.returncode != 0:
            # the simulated plate is in spec: anything but exit 0 (all PASS) is a broken run,
            # and its timing would not be the acceptance's
            raise RuntimeError(f"harness accept --sim --sim-units {n_units} exited with "
                               f"{proc.returncode}:\n{proc.stdout[-2000:]}{proc.stderr[-2000:]}")
        station = station_seconds(reports / LOT)
    return {"wall_s": wall, "station_s": station}


def profile_plate(n_units: int = 8, *, seed: int = SEED, top: int = PROFILE_TOP
                  ) -> list[dict[str, Any]]:
    """Run the acceptance in-process under cProfile; the ``top`` functions by own time, each
    with its cumulative time too (``module:function`` as ``file:line(function)``)."""
    from harness.cli import main as harness_main

    with tempfile.TemporaryDirectory(prefix="bench_accept_prof_") as tmp:
        reports = Path(tmp) / "reports"
        reports.mkdir()
        argv = _command(n_units, reports, seed)[3:]  # drop "python -m harness.cli"
        profiler = cProfile.Profile()
        cwd = os.getcwd()
        os.chdir(tmp)
        try:
            profiler.enable()
            code = harness_main(argv)
            profiler.disable()
        finally:
            os.chdir(cwd)
        if code != 0:
            raise RuntimeError(f"profiled acceptance exited with {code}")
    stats = pstats.Stats(profiler, stream=io.StringIO())
    rows: list[dict[str, Any]] = []
    # pstats keeps (file, line, name) -> (primitive calls, calls, own time, cumulative, callers)
    raw: dict[tuple[str, int, str], tuple[Any, ...]] = stats.stats  # type: ignore[attr-defined]
    for (file, line, name), (_, calls, own, cum, _) in raw.items():
        rows.append({"function": f"{_short(file)}:{line}({name})", "calls": calls,
                     "tottime_s": own, "cumtime_s": cum})
    rows.sort(key=lambda r: r["tottime_s"], reverse=True)
    return rows[:top]


def _short(file: str) -> str:
    """A path relative to the repository (or site-packages), for readable profile rows."""
    root = str(Path(__file__).resolve().parent.parent) + os.sep
    if file.startswith(root):
        return file[len(root):]
    marker = "site-packages" + os.sep
    return file.split(marker, 1)[1] if marker in file else file


def run(quick: bool = False, *, seed: int = SEED, profile: bool = False) -> dict[str, Any]:
    """Time the simulated acceptance of 1 and 8 units; returns a JSON-ready dict.

    ``quick`` times each plate once instead of keeping the best of three; ``profile`` adds the
    top cProfile rows of an in-process 8-unit run (``profile`` key).
    """
    repeats = QUICK_REPEATS if quick else REPEATS
    plates: dict[str, dict[str, Any]] = {}
    for n in SIZES:
        runs = [measure(n, seed=seed) for _ in range(repeats)]
        walls = [r["wall_s"] for r in runs]
        plates[str(n)] = {"units": n, "wall_s": min(walls), "wall_runs_s": walls,
                          "station_s": runs[0]["station_s"]}
    one, eight = plates["1"], plates["8"]
    ratio = eight["station_s"] / one["station_s"] if one["station_s"] > 0 else math.inf
    out: dict[str, Any] = {
        "benchmark": "accept_sim",
        "plan": "0…90° in 1° steps, 4 runs, 16 samples at 8 SPS",
        "seed": seed,
        "repeats": repeats,
        "plates": plates,
        "wall_s_1": one["wall_s"],
        "wall_s_8": eight["wall_s"],
        "station_s_1": one["station_s"],
        "station_s_8": eight["station_s"],
        "plate8_over_plate1": ratio,
        "target_plate_ratio": TARGET_PLATE_RATIO,
        "meets_plate_ratio": ratio <= TARGET_PLATE_RATIO,
        "target_wall_s": TARGET_WALL_S,
        "meets_wall": eight["wall_s"] <= TARGET_WALL_S,
        "python": platform.python_version(),
        "machine": platform.machine(),
        "cpus": os.cpu_count(),
    }
    if profile:
        out["profile"] = profile_plate(8, seed=seed)
    return out


def _report(r: dict[str, Any]) -> str:
    lines = [f"harness accept --sim, {r['plan']} (seed {r['seed']}, best of {r['repeats']})"]
    for p in r["plates"].values():
        lines.append(f"  {p['units']:>2} unit(s): wall {p['wall_s']:6.2f} s   "
                     f"station {p['station_s']:8.1f} s")
    lines += [
        f"  station time 8 / 1 units: {r['plate8_over_plate1']:.3f} "
        f"(target <= {r['target_plate_ratio']:g}: "
        f"{'met' if r['meets_plate_ratio'] else 'NOT met'})",
        f"  wall time of 8 units: {r['wall_s_8']:.2f} s (target <= {r['target_wall_s']:g} s: "
        f"{'met' if r['meets_wall'] else 'NOT met'})",
    ]
    if "profile" in r:
        lines.append("  top costs of an in-process 8-unit run (own s, cumulative s, calls):")
        for row in r["profile"]:
            lines.append(f"    {row['tottime_s']:7.3f} {row['cumtime_s']:7.3f} "
                         f"{row['calls']:>9}  {row['function']}")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0] if __doc__ else None)
    parser.add_argument("--quick", action="store_true", help="time each plate once")
    parser.add_argument("--json", action="store_true", help="print the figures as JSON")
    parser.add_argument("--seed", type=int, default=SEED, help="simulation seed")
    parser.add_argument("--profile", action="store_true",
                        help="also profile an in-process 8-unit run (cProfile)")
    parser.add_argument("--check", action="store_true",
                        help="exit with status 1 when a target is not met")
    args = parser.parse_args(argv)
    result = run(args.quick, seed=args.seed, profile=args.profile)
    print(json.dumps(result, indent=2) if args.json else _report(result))
    missed = not (result["meets_wall"] and result["meets_plate_ratio"])
    return 1 if args.check and missed else 0


if __name__ == "__main__":
    sys.exit(main())
