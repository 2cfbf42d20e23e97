"""Benchmark: ``spc_from_records`` over 10⁵ attempt records.

Usage, from the repository root::

    python benchmarks/bench_spc.py [--quick] [--json] [--check]

The records are generated (:func:`simulated_records`, seeded): one product, one station, lots
of 50 units with three axes each (bias, scale error, misalignment, residual RMS and table zero
per axis), 3 % of the units retested once, so 10⁵ records hold about 97 000 units. The time is
the wall time of :func:`harness.station.spc.spc_from_records` on the list already in memory
(validation, current attempts, 9 parameter groups with I-MR, X̄–S, Western Electric rules and
capability, yield, station health with four CUSUMs), best of three (one with ``--quick``),
plus the time of ``to_dict`` and ``json.dumps`` of the result (what ``harness spc --json``
adds). Target: at most :data:`TARGET_S` (10 s) for 10⁵ records. ``--check`` exits with status
1 when it is missed.

``run(quick)`` returns the figures as a dict.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

if __package__ in (None, ""):  # run as a script: make the repository importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np

from harness.station.spc import spc_from_records

#: The issue's target for 10⁵ records, seconds.
TARGET_S = 10.0
N_RECORDS = 100_000
LIMITS: dict[str, float] = {"bias_mps2": 0.6, "scale_error_ppm": 15000.0,
                            "misalignment_deg": 3.5}


def simulated_records(n_records: int, *, seed: int = 1, lot_size: int = 50,
                      retest_fraction: float = 0.03, product: str = "ADXL203-cube",
                      station: str = "sim", axes: Sequence[str] = ("X", "Y", "Z"),
                      table_zero_creep_deg_per_lot: float = 0.0,
                      table_zero_sd_deg: float = 0.01,
                      table_zero_lot_sd_deg: float = 0.0,
                      start_ms: int = 1_766_000_000_000) -> list[dict[str, Any]]:
    """Attempt records shaped as ``harness db query --json`` prints them: normal numbers well
    inside :data:`LIMITS`, a retest (attempt 2, after a FAIL) for ``retest_fraction`` of the
    units, and the table zero creeping by ``table_zero_creep_deg_per_lot`` each lot, with a
    lot-to-lot scatter of ``table_zero_lot_sd_deg`` and a unit-to-unit one of
    ``table_zero_sd_deg``."""
    rng = np.random.default_rng(seed)
    out: list[dict[str, Any]] = []
    t = start_ms
    unit_no = 0
    lot_no = 0
    while len(out) < n_records:
        lot_no += 1
        lot = f"L{lot_no:04d}"
        tz_lot = (table_zero_creep_deg_per_lot * (lot_no - 1)
                  + (rng.normal(0.0, table_zero_lot_sd_deg) if table_zero_lot_sd_deg else 0.0))
        for _ in range(lot_size):
            if len(out) >= n_records:
                break
            unit_no += 1
            unit = f"SN{unit_no:06d}"
            retest = rng.random() < retest_fraction and len(out) + 1 < n_records
            for attempt in ((1, 2) if retest else (1,)):
                verdict = "FAIL" if retest and attempt == 1 else "PASS"
                axes_out: dict[str, Any] = {}
                for axis in axes:
                    bias, scale, mis = (rng.normal(0.02, 0.08), rng.normal(-500.0, 2000.0),
                                        rng.normal(0.1, 0.5))
                    axes_out[axis] = {
                        "bias_mps2": bias, "bias_mps2_u": 0.004,
                        "scale_error_ppm": scale, "scale_error_ppm_u": 80.0,
                        "misalignment_deg": mis, "misalignment_deg_u": 0.02,
                        "residual_rms_mps2": abs(rng.normal(0.01, 0.001)),
                        "table_zero_deg": tz_lot + rng.normal(0.0, table_zero_sd_deg),
                        "direction": None, "direction_error_deg": None,
                        "direction_u_deg": None}
                out.append({
                    "unit": unit, "attempt": attempt, "resumed": 0, "lot": lot,
                    "product": product, "spec_sha256": "0" * 64, "station_id": station,
                    "simulated": True, "key_id": "ed25519:sim", "operator": "simulated operator",
                    "started_utc_ms": t, "finished_utc_ms": t + 1_192_300,
                    "verdict": verdict,
                    "reason": "every check passed" if verdict == "PASS" else "a check failed",
                    "station_time_s": float(1192.3 + rng.normal(0.0, 2.0)),
                    "retries": int(rng.random() < 0.02),
                    "passport_sha256": f"{len(out):064x}",
                    "passport_path": f"reports/{lot}/{unit}"
                                     f"{'' if attempt == 1 else f'.attempt-{attempt}'}"
                                     ".passport.json",
                    "limits": dict(LIMITS), "axes": axes_out, "checks": []})
                t += 60_000
    return out


def run(quick: bool = False) -> dict[str, Any]:
    """Time spc_from_records over :data:`N_RECORDS` generated records."""
    records = simulated_records(N_RECORDS)
    best = float("inf")
    report = None
    for _ in range(1 if quick else 3):
        t0 = time.perf_counter()
        report = spc_from_records(records)
        best = min(best, time.perf_counter() - t0)
    assert report is not None
    t0 = time.perf_counter()
    text = json.dumps(report.to_dict())
    json_s = time.perf_counter() - t0
    return {"n_records": len(records), "n_units": report.n_units,
            "groups": len(report.parameters), "spc_s": best, "json_s": json_s,
            "json_bytes": len(text), "target_s": TARGET_S, "ok": best <= TARGET_S}


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="time one run instead of three")
    parser.add_argument("--json", action="store_true", help="print the figures as JSON")
    parser.add_argument("--check", action="store_true", help="exit 1 when the target is missed")
    args = parser.parse_args(argv)
    result = run(args.quick)
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        print(f"spc_from_records over {result['n_records']} records ({result['n_units']} "
              f"units, {result['groups']} groups): {result['spc_s']:.2f} s "
              f"(target ≤ {TARGET_S:.0f} s); to_dict + json.dumps {result['json_s']:.2f} s, "
              f"{result['json_bytes'] / 1e6:.1f} MB")
    return 0 if result["ok"] or not args.check else 1


if __name__ == "__main__":
    sys.exit(main())
