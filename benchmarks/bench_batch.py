"""Benchmark: exact fits per second of 91-point sweeps with :func:`harness.core.batch.fit_batch`.

Usage, from the repository root::

    python benchmarks/bench_batch.py [--sweeps N] [--repeats R] [--loop-sweeps M] [--quick]
                                     [--json] [--check]

Synthetic sweeps are seeded: the paper's plan (0…90° in 1° steps), an ADXL203 at 1 V/g read by
an ADS1100 at 8 SPS (k0 ≈ 1.5e-3 (m/s²)/code), each sweep with its own bias (σ 0.1 m/s²), scale
error (σ 1 %) and misalignment (σ 0.5°) plus 1 code of white noise. The headline figure is the
best of ``R`` timings of one ``fit_batch`` call on ``N`` sweeps sharing one angle vector; the
per-sweep-angle and per-sweep-weight layouts are timed too. The baseline is the per-sweep
``harness.core.fit.fit(method="exact")`` loop on ``M`` of the same sweeps, which also checks that
both agree. The target is 100 000 sweeps per second on one core, so BLAS and OpenMP are held to
one thread. ``--check`` exits with status 1 when the headline misses the target.

``run(quick)`` returns the same figures as a dict for a script that runs every benchmark.
"""

from __future__ import annotations

import os
import sys

_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "BLIS_NUM_THREADS",
                "VECLIB_MAXIMUM_THREADS", "NUMEXPR_NUM_THREADS")
# BLAS reads its thread count once, when numpy loads; later changes would not take effect.
_THREADS_FROM_ENV = "numpy" not in sys.modules
if _THREADS_FROM_ENV:
    for _var in _THREAD_VARS:
        os.environ[_var] = "1"

import argparse  # noqa: E402
import contextlib  # noqa: E402
import importlib  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import platform  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable, Iterator, Sequence  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402
import numpy.typing as npt  # noqa: E402

from harness.core.batch import BatchFitResult, fit_batch  # noqa: E402
from harness.core.fit import fit  # noqa: E402
from harness.core.model import STANDARD_GRAVITY_MPS2, nominal_scale_mps2_per_code  # noqa: E402

FloatArray = npt.NDArray[np.float64]

TARGET_SWEEPS_PER_S = 100_000
ANGLES_DEG = np.arange(0.0, 91.0)  # the paper's plan: 0…90° in 1° steps
K0 = nominal_scale_mps2_per_code(vdd_v=5.0, sensitivity_v_per_g=1.0, data_rate_sps=8, pga=1)
DEFAULTS = {"sweeps": 200_000, "repeats": 5, "loop_sweeps": 500}
QUICK = {"sweeps": 20_000, "repeats": 3, "loop_sweeps": 100}
SEED = 20_240_611


def synthetic_sweeps(n_sweeps: int, seed: int = SEED) -> dict[str, FloatArray]:
    """Seeded codes (n_sweeps, 91) at the paper's angles, plus jittered angles and code_std.

    ``angle_jitter_deg`` adds σ 0.01° table-angle errors per position (the per-sweep-angle
    layout); ``code_std`` is a per-position standard deviation in codes between 0.5 and 2.
    """
    rng = np.random.default_rng(seed)
    bias = rng.normal(0.0, 0.1, (n_sweeps, 1))  # m/s²
    k = K0 * (1.0 + rng.normal(0.0, 1e-2, (n_sweeps, 1)))  # (m/s²)/code
    mis = rng.normal(0.0, 0.5, (n_sweeps, 1))  # degrees
    theta = np.radians(ANGLES_DEG + mis)
    code = (STANDARD_GRAVITY_MPS2 * np.sin(theta) + bias) / k
    code += rng.normal(0.0, 1.0, code.shape)
    jitter = ANGLES_DEG + rng.normal(0.0, 0.01, code.shape)
    std = rng.uniform(0.5, 2.0, code.shape)
    return {"code": code, "angle_jitter_deg": jitter, "code_std": std}


@contextlib.contextmanager
def _one_thread() -> Iterator[str]:
    """Hold BLAS to one thread; yields how that was done (or why it could not be)."""
    try:  # optional: it may not be installed, and it ships no type information
        threadpoolctl: Any = importlib.import_module("threadpoolctl")
    except ImportError:
        threadpoolctl = None
    if threadpoolctl is not None:
        with threadpoolctl.threadpool_limits(limits=1):
            yield "threadpoolctl"
        return
    if _THREADS_FROM_ENV:
        yield "environment (set before numpy was imported)"
    else:
        yield ("not enforced: numpy was imported before this module and threadpoolctl is "
               "missing; set OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1")


def _best_time(call: Callable[[], object], repeats: int) -> float:
    best = math.inf
    for _ in range(repeats):
        start = time.perf_counter()
        call()
        best = min(best, time.perf_counter() - start)
    return best


def _loop_baseline(res: BatchFitResult, angle: FloatArray, code: FloatArray,
                  count: int) -> tuple[float, float]:
    """Seconds per sweep of the fit() loop on ``count`` sweeps and the largest disagreement.

    Values that can be near zero are compared relative to their full scale (g, one radian,
    k/k0), the rest relative to themselves.
    """
    full = {"bias_mps2": STANDARD_GRAVITY_MPS2, "residual_rms_mps2": STANDARD_GRAVITY_MPS2,
            "misalignment_deg": math.degrees(1.0)}
    start = time.perf_counter()
    refs = [fit(angle, code[i], k0_mps2_per_code=K0).parameters() for i in range(count)]
    loop_s = (time.perf_counter() - start) / count
    worst = 0.0
    for i, ref in enumerate(refs):
        got = res.item(i)
        for key, want in ref.items():
            scale = full.get(key, 1e6 * ref["scale_mps2_per_code"] / K0
                             if key == "scale_error_ppm" else 0.0)
            worst = max(worst, abs(got[key] - want) / max(abs(want), scale, 1e-300))
    return loop_s, worst


def run(quick: bool = False, *, sweeps: int | None = None, repeats: int | None = None,
        loop_sweeps: int | None = None, seed: int = SEED) -> dict[str, Any]:
    """Time fit_batch and the fit() loop; returns a JSON-ready dict of the figures.

    ``quick`` uses a smaller problem (for a run-all script or CI); explicit arguments override.
    Rates are sweeps per second; times are seconds.
    """
    cfg = dict(QUICK if quick else DEFAULTS)
    for key, value in (("sweeps", sweeps), ("repeats", repeats), ("loop_sweeps", loop_sweeps)):
        if value is not None:
            if value < 1:
                raise ValueError(f"{key} must be at least 1, got {value}")
            cfg[key] = value
    n, reps = cfg["sweeps"], cfg["repeats"]
    n_loop = min(cfg["loop_sweeps"], n)
    data = synthetic_sweeps(n, seed)
    code = data["code"]
    layouts: dict[str, Callable[[], BatchFitResult]] = {
        "shared_angles": lambda: fit_batch(ANGLES_DEG, code, k0_mps2_per_code=K0),
        "per_sweep_angles": lambda: fit_batch(data["angle_jitter_deg"], code,
                                              k0_mps2_per_code=K0),
        "per_sweep_weights": lambda: fit_batch(ANGLES_DEG, code, k0_mps2_per_code=K0,
                                               code_std=data["code_std"]),
    }
    with _one_thread() as threads:
        fit_batch(ANGLES_DEG, code[:1000], k0_mps2_per_code=K0)  # warm caches and imports
        variants: dict[str, dict[str, float]] = {}
        for name, call in layouts.items():
            seconds = _best_time(call, reps)
            variants[name] = {"seconds": seconds, "sweeps_per_s": n / seconds}
        loop_s, worst = _loop_baseline(layouts["shared_angles"](), ANGLES_DEG, code, n_loop)
    headline = variants["shared_angles"]["sweeps_per_s"]
    return {
        "benchmark": "batch_fit",
        "points_per_sweep": int(ANGLES_DEG.size),
        "sweeps": n,
        "repeats": reps,
        "seed": seed,
        "threads": threads,
        "sweeps_per_s": headline,
        "variants": variants,
        "loop_sweeps": n_loop,
        "loop_sweeps_per_s": 1.0 / loop_s,
        "speedup": headline * loop_s,
        "max_rel_diff_vs_loop": worst,
        "target_sweeps_per_s": TARGET_SWEEPS_PER_S,
        "meets_target": headline >= TARGET_SWEEPS_PER_S,
        "numpy": np.__version__,
        "python": platform.python_version(),
        "machine": platform.machine(),
    }


def _report(r: dict[str, Any]) -> str:
    lines = [
        f"fit_batch, {r['points_per_sweep']}-point sweeps, {r['sweeps']} sweeps, best of "
        f"{r['repeats']} (threads: {r['threads']})",
    ]
    for name, v in r["variants"].items():
        lines.append(f"  {name:<18} {v['sweeps_per_s']:>12,.0f} sweeps/s  ({v['seconds']:.4f} s)")
    lines += [
        f"  fit() loop         {r['loop_sweeps_per_s']:>12,.0f} sweeps/s  "
        f"(on {r['loop_sweeps']} sweeps)",
        f"  speedup (shared angles vs loop): {r['speedup']:,.0f}x",
        f"  max relative difference vs loop: {r['max_rel_diff_vs_loop']:.2e}",
        f"  target {r['target_sweeps_per_s']:,} sweeps/s: "
        f"{'met' if r['meets_target'] else 'NOT met'}",
    ]
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0] if __doc__ else None)
    parser.add_argument("--sweeps", type=int, help=f"sweeps per call (default "
                        f"{DEFAULTS['sweeps']}, quick {QUICK['sweeps']})")
    parser.add_argument("--repeats", type=int, help="timings per layout; the best is kept")
    parser.add_argument("--loop-sweeps", type=int, help="sweeps for the fit() loop baseline")
    parser.add_argument("--seed", type=int, default=SEED)
    parser.add_argument("--quick", action="store_true", help="a small problem, for smoke runs")
    parser.add_argument("--json", action="store_true", help="print the figures as JSON")
    parser.add_argument("--check", action="store_true",
                        help="exit with status 1 when the target is not met")
    args = parser.parse_args(argv)
    try:
        result = run(args.quick, sweeps=args.sweeps, repeats=args.repeats,
                     loop_sweeps=args.loop_sweeps, seed=args.seed)
    except ValueError as exc:
        parser.error(str(exc))
    print(json.dumps(result, indent=2) if args.json else _report(result))
    return 1 if args.check and not result["meets_target"] else 0


if __name__ == "__main__":
    sys.exit(main())
