"""Benchmark: ``harness fit`` on a large recorded sweep CSV — rows per second and peak memory.

Usage, from the repository root::

    python benchmarks/bench_csv.py [--rows N] [--quick] [--json] [--check]

Writes a seeded, valid sweep CSV into a temporary folder: three axes (X, Y, Z) × four runs
(1…4), each run a 0…90° sweep with columns ``axis, run, angle_deg, t_s, code, code_std, n``
(an ADXL203 at 5 V and 1 V/g read by an ADS1100 at 8 SPS, 16 samples per row). The full file
has 1.5 million rows (about 55 MB); ``--quick`` writes 300 000.

Two child processes are measured, each with ``os.wait4`` (its own wall time and peak RSS):

- the parse alone: a child that imports the project, then times
  :func:`harness.core.sweepcsv.read_sweep` on the file (wall and CPU time) and reports its peak RSS
  less its resident memory after the imports;
- the whole command: ``python -m harness.cli fit FILE --k0 K --json``, wall time and peak
  RSS, less the peak RSS of the same command on a 12-row file (the baseline after imports).

Memory is reported as a multiple of the file size. The headline figures are the parse's:
``parse_rows_per_s`` and ``memory_over_file``; ``--check`` exits 1 when the parse reads fewer
than :data:`TARGET_ROWS_PER_S` rows per second (wall time) or its memory growth exceeds
:data:`TARGET_MEMORY_OVER_FILE` times the file size. The whole command's figures are reported
beside them (its memory also holds what the fit keeps per row, such as convergence traces).

``run(quick)`` returns the figures as a dict for ``benchmarks/run.py``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

if __package__ in (None, ""):  # run as a script: make the repository importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np

from harness.core.model import nominal_scale_mps2_per_code, predict_codes

ROOT = Path(__file__).resolve().parent.parent
TARGET_ROWS_PER_S = 1_000_000
TARGET_MEMORY_OVER_FILE = 3.0
ROWS = 1_500_000
QUICK_ROWS = 300_000
SEED = 20_251_217
AXES = {"X": (0.0, 0.402, 1.2e-3, 0.95), "Y": (90.0, 0.142, -0.8e-3, 2.39),
        "Z": (0.0, -0.215, 0.4e-3, -0.61)}  # nominal phase, bias m/s², scale error, Δα deg
RUNS = (1, 2, 3, 4)
SAMPLES = 16
DWELL_S = 0.125
K0 = nominal_scale_mps2_per_code(vdd_v=5.0, sensitivity_v_per_g=1.0, data_rate_sps=8, pga=1)
NOISE_CODE = 0.23e-3 * 9.80665 / K0  # one sample's white noise, codes
#: The parse-alone child: its resident memory after the imports is the baseline, so that its
#: peak's growth beyond it is the parse's (ru_maxrss alone would count import-time peaks).
_PARSE_CHILD = """
import json, os, resource, sys, time
from pathlib import Path
from harness.core.sweepcsv import read_sweep
with open("/proc/self/statm") as fh:
    before = int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") // 1024
start, cpu = time.perf_counter(), time.process_time()
table = read_sweep(Path(sys.argv[1]))
wall, cpu = time.perf_counter() - start, time.process_time() - cpu
after = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
print(json.dumps({"rows": table.n_rows, "wall_s": wall, "cpu_s": cpu,
                  "rss_growth_kib": after - before}))
"""


def write_sweep(path: Path, rows: int, seed: int = SEED) -> int:
    """Write a valid sweep of about ``rows`` rows (a multiple of 12) to ``path``; returns the
    number of rows written."""
    rng = np.random.default_rng(seed)
    positions = max(rows // (len(AXES) * len(RUNS)), 10)
    angles = np.round(np.linspace(0.0, 90.0, positions), 3)
    t_s = np.arange(positions) * DWELL_S
    with path.open("w", encoding="ascii", newline="") as fh:
        fh.write("axis,run,angle_deg,t_s,code,code_std,n\n")
        for axis, (phase, bias, scale_err, mis) in AXES.items():
            ideal = predict_codes(angles, bias_mps2=bias, scale_mps2_per_code=K0 * (1 + scale_err),
                                  misalignment_deg=mis, phase_deg=phase)
            for run in RUNS:
                mean = ideal + rng.normal(0.0, NOISE_CODE / np.sqrt(SAMPLES), positions)
                std = NOISE_CODE / np.sqrt(SAMPLES) * rng.uniform(0.8, 1.2, positions)
                fh.writelines(f"{axis},{run},{a:.3f},{t:.3f},{c:.2f},{s:.3f},{SAMPLES}\n"
                              for a, t, c, s in zip(angles.tolist(), t_s.tolist(),
                                                    mean.tolist(), std.tolist(), strict=True))
    return positions * len(AXES) * len(RUNS)


def _measured(argv: Sequence[str]) -> tuple[str, float, int]:
    """Run ``argv`` as a child; returns its stdout, wall time (s) and peak RSS (bytes).

    ``os.wait4`` gives this child's own usage (RUSAGE_CHILDREN would be the largest child so
    far). Fails with the child's stderr when it exits non-zero."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(
        p for p in (str(ROOT), os.environ.get("PYTHONPATH", "")) if p)}
    with tempfile.TemporaryFile("w+") as out, tempfile.TemporaryFile("w+") as err:
        start = time.perf_counter()
        proc = subprocess.Popen(list(argv), cwd=ROOT, env=env, stdout=out, stderr=err)
        _, status, usage = os.wait4(proc.pid, 0)
        wall = time.perf_counter() - start
        proc.returncode = os.waitstatus_to_exitcode(status)
        out.seek(0)
        err.seek(0)
        if proc.returncode != 0:
            raise RuntimeError(f"{' '.join(argv[:4])} ...: exit {proc.returncode}: "
                               f"{err.read().strip()[-500:]}")
        return out.read(), wall, int(usage.ru_maxrss) * 1024  # Linux: KiB


def run(quick: bool = False, *, rows: int | None = None) -> dict[str, Any]:
    """Write the sweep, measure the parse and the whole command; returns a JSON-ready dict."""
    wanted = rows if rows is not None else (QUICK_ROWS if quick else ROWS)
    with tempfile.TemporaryDirectory(prefix="bench-csv-") as folder:
        big = Path(folder) / "sweep.csv"
        small = Path(folder) / "small.csv"
        start = time.perf_counter()
        n_rows = write_sweep(big, wanted)
        write_s = time.perf_counter() - start
        write_sweep(small, 120)
        size = big.stat().st_size
        out, _, _ = _measured([sys.executable, "-c", _PARSE_CHILD, str(big)])
        parse = json.loads(out)
        fit_cmd = [sys.executable, "-m", "harness.cli", "fit", "--k0", repr(K0), "--json"]
        _, _, base_rss = _measured([*fit_cmd, str(small)])
        out, wall, rss = _measured([*fit_cmd, str(big)])
    doc = json.loads(out)
    if parse["rows"] != n_rows or len(doc["axes"]) != len(AXES):
        raise RuntimeError(f"read {parse['rows']} rows and {len(doc['axes'])} axes, wrote "
                           f"{n_rows} rows and {len(AXES)} axes")
    parse_growth = parse["rss_growth_kib"] * 1024
    result: dict[str, Any] = {
        "benchmark": "csv", "quick": quick, "seed": SEED, "rows": n_rows, "file_bytes": size,
        "columns": ["axis", "run", "angle_deg", "t_s", "code", "code_std", "n"],
        "axes": list(AXES), "runs": list(RUNS), "write_s": write_s,
        "parse_s": parse["wall_s"], "parse_rows_per_s": n_rows / parse["wall_s"],
        "parse_cpu_s": parse["cpu_s"], "parse_rows_per_cpu_s": n_rows / parse["cpu_s"],
        "parse_rss_growth_bytes": parse_growth, "parse_memory_over_file": parse_growth / size,
        "fit_wall_s": wall, "fit_rows_per_s": n_rows / wall, "fit_peak_rss_bytes": rss,
        "baseline_rss_bytes": base_rss, "fit_memory_over_file": (rss - base_rss) / size,
        "target_rows_per_s": TARGET_ROWS_PER_S,
        "target_memory_over_file": TARGET_MEMORY_OVER_FILE,
    }
    result["memory_over_file"] = result["parse_memory_over_file"]
    result["meets_rows_per_s"] = result["parse_rows_per_s"] >= TARGET_ROWS_PER_S
    result["meets_memory"] = result["memory_over_file"] <= TARGET_MEMORY_OVER_FILE
    return result


def markdown(result: dict[str, Any]) -> str:
    """Markdown table: parse alone and the whole command."""
    mib = 2.0 ** 20
    lines = [
        f"{result['rows']:,} rows, {result['file_bytes'] / mib:.1f} MiB "
        f"({len(result['axes'])} axes × {len(result['runs'])} runs, seed {result['seed']})", "",
        "| what | wall s | rows/s | memory growth MiB | memory / file |",
        "|---|---:|---:|---:|---:|",
        f"| parse (`read_sweep`) | {result['parse_s']:.2f} | {result['parse_rows_per_s']:,.0f} | "
        f"{result['parse_rss_growth_bytes'] / mib:.1f} | "
        f"{result['parse_memory_over_file']:.2f} |",
        f"| `harness fit --json` | {result['fit_wall_s']:.2f} | "
        f"{result['fit_rows_per_s']:,.0f} | "
        f"{(result['fit_peak_rss_bytes'] - result['baseline_rss_bytes']) / mib:.1f} | "
        f"{result['fit_memory_over_file']:.2f} |", "",
        f"- parse target {result['target_rows_per_s']:,} rows/s: "
        f"{'met' if result['meets_rows_per_s'] else 'NOT met'}",
        f"- memory target ≤ {result['target_memory_over_file']:g} × the file size: "
        f"{'met' if result['meets_memory'] else 'NOT met'}",
    ]
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0] if __doc__ else None)
    parser.add_argument("--rows", type=int, help=f"rows to write (default {ROWS:,})")
    parser.add_argument("--quick", action="store_true", help=f"{QUICK_ROWS:,} rows")
    parser.add_argument("--json", action="store_true", help="print the figures as JSON")
    parser.add_argument("--check", action="store_true",
                        help="exit 1 when a target on rows/s or memory is missed")
    args = parser.parse_args(argv)
    result = run(args.quick, rows=args.rows)
    print(json.dumps(result, indent=2) if args.json else markdown(result))
    return 1 if args.check and not (result["meets_rows_per_s"] and result["meets_memory"]) else 0


if __name__ == "__main__":
    sys.exit(main())
