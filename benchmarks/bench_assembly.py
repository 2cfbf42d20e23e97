"""Benchmark: the assembly passport against the simulated truth, over many simulated assemblies.

Usage, from the repository root::

    python benchmarks/bench_assembly.py [--quick] [--json] [--check] [--workers N]

Runs plates of 8 simulated assemblies (half orthogonal-4, half paper-optimum plates, seeds from
1000 on) through the simulated station — the real drivers, the simulated person's remounts, the
planner's mountings (A, tilt-x, twice), the held-out orientations, the passport computed from
the journal (``tests/assembly_station.py``) — and sets every passport against its units' truth:

- **coverage**: the fraction of |estimate − truth| ≤ 2u over every axis's bias, scale error and
  the two tilts of its direction (each tilt with its own u from the axis's covariance), 16
  numbers per four-axis assembly; target 95 % ± 2 % (:data:`COVERAGE_BAND`);
- **vector error**: the passport's matrix and offset applied to noise-free codes of the true
  axes at 100 orientations uniform on the sphere: RMS |f̂ − f| against the nominal
  compensation's (k0, nominal directions, no bias) — the ratio before/after, smallest over the
  units (target ≥ 10) — and against the passport's own predicted RMS (the realised RMS over all
  units ÷ the predicted one, target within 25 %: :data:`PREDICTION_BAND`).

200 assemblies (25 plates) without ``--quick``, 48 with. The journals are written without fsync
(durability is not measured here; ``benchmarks/nofsync.py``), in worker processes (``--workers``,
default the CPU count, at most 4). ``--check`` exits 1 when a target is missed.

``run(quick)`` returns the figures as a dict for ``benchmarks/run.py``.

Measured (2 cores, ``python benchmarks/bench_assembly.py``): see docs/robustness.md, "The
assembly passport against the truth".
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

UNITS_PER_PLATE = 8
FIRST_SEED = 1000
COVERAGE_BAND = (0.93, 0.97)
PREDICTION_BAND = (0.75, 1.25)
MIN_IMPROVEMENT = 10.0
ORIENTATIONS = 100


def plate(args: tuple[str, int]) -> dict[str, Any]:
    """One plate in a worker: its z-scores and vector errors."""
    import numpy as np

    from benchmarks.nofsync import no_fsync
    from harness.core.frames import uniform_directions
    from tests.assembly_station import run_assembly_plate, truth_codes, z_scores

    assembly, seed = args
    with tempfile.TemporaryDirectory(prefix="bench_assembly_") as tmp, no_fsync():
        run = run_assembly_plate(Path(tmp), assembly=assembly, n_units=UNITS_PER_PLATE,
                                 seed=seed)
    realized2, predicted2, improvement, verdicts = [], [], [], []
    for unit, outcome in zip(run.sim.units, run.outcomes, strict=True):
        doc = outcome.passport
        verdicts.append(doc["verdict"])
        block = doc["assembly"]
        order = block["axes_order"]
        k0 = {n: block["axes"][n]["k0_mps2_per_code"] for n in order}
        f = uniform_directions(ORIENTATIONS, seed=seed) * block["g_mps2"]
        codes = truth_codes(unit.axes, order, k0, f)
        m = np.array(block["compensation"]["matrix"])
        o = np.array(block["compensation"]["offset_mps2"])
        after2 = float(np.mean(np.sum((codes @ m.T + o - f) ** 2, axis=1)))
        nominal = np.array([block["axes"][n]["nominal_direction"] for n in order]) \
            / np.array([k0[n] for n in order])[:, None]
        before2 = float(np.mean(np.sum((codes @ np.linalg.pinv(nominal).T - f) ** 2, axis=1)))
        realized2.append(after2)
        predicted2.append(block["vector_error"]["predicted_rms_mps2"] ** 2)
        improvement.append(math.sqrt(before2 / after2))
    return {"z": z_scores(run), "realized2": realized2, "predicted2": predicted2,
            "improvement": improvement, "verdicts": verdicts}


def run(quick: bool = False, workers: int | None = None) -> dict[str, Any]:
    plates = 6 if quick else 25
    jobs = [("orthogonal-4" if i % 2 == 0 else "paper-optimum", FIRST_SEED + i)
            for i in range(plates)]
    n_workers = workers or min(4, os.cpu_count() or 1)
    t0 = time.perf_counter()
    import multiprocessing

    with ProcessPoolExecutor(max_workers=n_workers,
                             mp_context=multiprocessing.get_context("spawn")) as pool:
        results = list(pool.map(plate, jobs))
    wall = time.perf_counter() - t0
    z = [v for r in results for v in r["z"]]
    inside = sum(1 for v in z if abs(v) <= 2.0) / len(z)
    realized = sum(v for r in results for v in r["realized2"])
    predicted = sum(v for r in results for v in r["predicted2"])
    ratio = math.sqrt(realized / predicted)
    improvement = min(v for r in results for v in r["improvement"])
    mean = sum(z) / len(z)
    sd = math.sqrt(sum((v - mean) ** 2 for v in z) / (len(z) - 1))
    verdicts = [v for r in results for v in r["verdicts"]]
    return {
        "assemblies": len(verdicts), "numbers": len(z),
        "coverage_2u": inside, "z_mean": mean, "z_sd": sd,
        "vector_ratio_realized_over_predicted": ratio,
        "min_improvement_over_nominal": improvement,
        "pass_fraction": verdicts.count("PASS") / len(verdicts),
        "wall_s": wall, "workers": n_workers,
        "ok": (COVERAGE_BAND[0] <= inside <= COVERAGE_BAND[1]
               and PREDICTION_BAND[0] <= ratio <= PREDICTION_BAND[1]
               and improvement >= MIN_IMPROVEMENT),
    }


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true")
    p.add_argument("--json", action="store_true")
    p.add_argument("--check", action="store_true")
    p.add_argument("--workers", type=int, default=None)
    args = p.parse_args()
    r = run(args.quick, args.workers)
    if args.json:
        print(json.dumps(r, indent=1))
    else:
        print(f"{r['assemblies']} assemblies, {r['numbers']} numbers: "
              f"|estimate − truth| ≤ 2u for {100 * r['coverage_2u']:.1f} % "
              f"(target {100 * COVERAGE_BAND[0]:.0f}–{100 * COVERAGE_BAND[1]:.0f} %), "
              f"z mean {r['z_mean']:+.3f}, sd {r['z_sd']:.3f}")
        print(f"vector error of noise-free truth codes, {ORIENTATIONS} orientations: realised "
              f"÷ predicted {r['vector_ratio_realized_over_predicted']:.3f} (target "
              f"{PREDICTION_BAND[0]}–{PREDICTION_BAND[1]}); nominal ÷ passport ≥ "
              f"{r['min_improvement_over_nominal']:.0f} (target ≥ {MIN_IMPROVEMENT:.0f})")
        print(f"PASS {100 * r['pass_fraction']:.1f} %, {r['wall_s']:.0f} s on "
              f"{r['workers']} workers")
    return 1 if args.check and not r["ok"] else 0


if __name__ == "__main__":
    sys.exit(main())
