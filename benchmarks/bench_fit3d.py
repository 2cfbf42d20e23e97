"""Benchmark: the exact 3-D fit of an assembly's axes against its Cramér–Rao bound, and the
station time of the mountings a 3-D plan needs against the paper's one axis at a time.

Usage, from the repository root::

    python benchmarks/bench_fit3d.py [--quick] [--json] [--seed S] [--units N]

Sections (keys of :func:`run`'s dict):

1. ``efficiency`` — for the ``orthogonal-4`` and ``paper-optimum`` assemblies on the mountings
   :func:`harness.core.mountplan.choose_mountings` picks (tilt-y + B, run order tilt-y, B,
   tilt-y, B), each run the paper's sweep 0…90° in 1° steps with the 8 SPS position-mean noise of
   16 samples (:func:`harness.core.chainnoise.position_mean_sigma_codes`), Monte Carlo over
   seeded units (bias σ 0.1 m/s², scale error σ 1 %, direction σ 0.5° per tilt around nominal),
   every axis fitted by :func:`harness.core.fit3d.fit_axis_3d`. ``efficiency[assembly][number]``
   is the achieved standard deviation over the bound: the sample standard deviation, over units
   and the assembly's axes, of (error / that axis's CRB at its true parameters), for the bias,
   the scale error and the direction's two tilts (perpendicular to the true direction, one of
   them in the plane of the direction and Oy). Every ratio must lie in 0.95–1.05 (the script
   exits 1 otherwise); ``efficiency_detail`` adds each ratio's Monte Carlo standard error and
   the mean error in standard errors (an unbiased estimator stays within ±3).
2. ``station_time`` — the predicted station time and physical minimum
   (:mod:`harness.core.stationtime`) on the simulated station's table (the Zaber stage of
   ``drivers/sim/station.py``: 0…90°, 30 °/s, 120 °/s², 0.05 s in position; 16 samples at
   8 SPS, 1 s settling, single-shot) of the mounting plan (2 runs per mounting, every channel
   read in every run) against :func:`harness.core.mountplan.one_axis_at_a_time` (the paper:
   each axis in its own tilt plane, 4 runs each, that axis's channel read), remounts at
   ``stationtime.REMOUNT_S`` (60 s) each.

Measured on this project's 2-core machine with ``python benchmarks/bench_fit3d.py`` (seed 0,
2000 units per assembly, 7 s), achieved standard deviation / CRB:

=============  =====  ===========  ======  ======
assembly       bias   scale error  tilt 1  tilt 2
=============  =====  ===========  ======  ======
orthogonal-4   0.996  1.009        0.995   0.999
paper-optimum  0.995  0.997        0.996   0.984
=============  =====  ===========  ======  ======

Each ratio's Monte Carlo standard error is 0.008 and every mean error is within 0.9 standard
errors of zero; the four ratios of an assembly move together (the same noise drives them).
On A + tilt-x (the planner's choice before it broke ties by the bounds) seed 0 gave
0.994–1.013. Station time, predicted (physical minimum in brackets):

=============  ===================================  ====================================  =====
assembly       mounting plan tilt-y, B × 2          one axis at a time                    ratio
=============  ===================================  ====================================  =====
two-axis       1434 s (1426 s), 4 runs, 4 remounts  2391 s (2375 s), 8 runs, 0 remounts   1.67
orthogonal-4   1435 s (1426 s), 4 runs, 4 remounts  4966 s (4932 s), 16 runs, 3 remounts  3.46
paper-optimum  1435 s (1426 s), 4 runs, 4 remounts  4966 s (4932 s), 16 runs, 3 remounts  3.46
=============  ===================================  ====================================  =====

The mounting plan identifies every axis in 3-D in 29 % of the paper's station time for four
axes (61 % for two), while the paper's procedure identifies none of them in 3-D (one tilt
plane each). ``--quick``: 1000 units (standard error 0.011 per ratio, 3.5 s; still checked
against 0.95–1.05 — 400 units put one ratio of seed 0 at 1.056).

``run(quick)`` returns the figures as a JSON-ready dict. Everything is seeded.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

if __package__ in (None, ""):  # run as a script: make the repository importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from harness.core import fit3d as F3
from harness.core.assembly import Assembly, named_assembly
from harness.core.chainnoise import position_mean_sigma_codes
from harness.core.configtypes import PlanConfig, TableConfig
from harness.core.frames import plan_up_vectors
from harness.core.model import STANDARD_GRAVITY_MPS2, nominal_scale_mps2_per_code
from harness.core.mountplan import choose_mountings, one_axis_at_a_time
from harness.core.planner import PAPER_ANGLES_DEG, PAPER_DATA_RATE_SPS, PAPER_SAMPLES
from harness.core.stationtime import REMOUNT_S, physical_minimum, predicted

FloatArray = npt.NDArray[np.float64]
ASSEMBLIES = ("orthogonal-4", "paper-optimum")
NUMBERS = ("bias", "scale_error", "tilt1", "tilt2")
RATIO_RANGE = (0.95, 1.05)
UNITS_FULL = 2000
UNITS_QUICK = 1000
#: The simulated station's Zaber stage (drivers/sim/station.py) and plan (SIM_SETTLE_S).
SIM_TABLE = TableConfig(min_deg=0.0, max_deg=90.0, max_speed_deg_s=30.0, accel_deg_s2=120.0,
                        in_position_s=0.05)
SIM_SETTLE_S = 1.0
G = STANDARD_GRAVITY_MPS2
K0 = nominal_scale_mps2_per_code(vdd_v=5.0, sensitivity_v_per_g=1.0,
                                 data_rate_sps=PAPER_DATA_RATE_SPS, pga=1)
NOISE = position_mean_sigma_codes(PAPER_DATA_RATE_SPS, PAPER_SAMPLES)


def _tilts(s: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Two unit vectors perpendicular to s (and to each other)."""
    ref = np.array([0.0, 1.0, 0.0]) if abs(s[1]) < 0.9 else np.array([1.0, 0.0, 0.0])
    t1 = np.cross(s, ref)
    t1 /= np.linalg.norm(t1)
    return t1, np.cross(s, t1)


def _efficiency(asm: Assembly, units: int, seed: int) -> dict[str, Any]:
    plan = choose_mountings(asm, PAPER_ANGLES_DEG, noise_code_std=NOISE, k0_mps2_per_code=K0,
                            g_mps2=G)
    f = G * plan_up_vectors((m, PAPER_ANGLES_DEG) for m in plan.orientations
                            * plan.runs_per_mounting)
    rng = np.random.default_rng([seed, len(asm.axes), len(asm.name)])
    # the CRB of (w, c) does not depend on the axis (the design is the same): once
    cov_wc, _ = F3.design_crb_3d(f, w=asm.axes[0].vector / K0, c=0.0, noise_code_std=NOISE,
                                 k0_mps2_per_code=K0)
    z: dict[str, list[float]] = {n: [] for n in NUMBERS}
    for _ in range(units):
        for axis in asm.axes:
            t1, t2 = _tilts(axis.vector)
            s = (axis.vector + math.radians(0.5) * (rng.standard_normal() * t1
                                                    + rng.standard_normal() * t2))
            s /= np.linalg.norm(s)
            k = K0 * (1.0 + 0.01 * rng.standard_normal())
            b = 0.1 * rng.standard_normal()
            w, c = F3.linear_parameters(s, k, b)
            codes = F3.predict_codes_3d(w, c, f) + NOISE * rng.standard_normal(f.shape[0])
            r = F3.fit_axis_3d(f, codes, k0_mps2_per_code=K0, noise_code_std=NOISE,
                               axis=axis.name)
            crb, cov_s = F3.derived_uncertainty(w, c, cov_wc, K0)
            u1, u2 = _tilts(s)
            z["bias"].append((r.bias_mps2 - b) / crb.bias_mps2)
            z["scale_error"].append((r.scale_error_ppm - (k / K0 - 1.0) * 1e6)
                                    / crb.scale_error_ppm)
            z["tilt1"].append(float(r.direction @ u1) / math.sqrt(float(u1 @ cov_s @ u1)))
            z["tilt2"].append(float(r.direction @ u2) / math.sqrt(float(u2 @ cov_s @ u2)))
    ratios: dict[str, float] = {}
    detail: dict[str, dict[str, float]] = {}
    for name, values in z.items():
        arr = np.array(values)
        sd = float(np.std(arr, ddof=1))
        ratios[name] = sd
        detail[name] = {"ratio": sd, "mc_standard_error": sd / math.sqrt(2.0 * (arr.size - 1)),
                        "mean_error_in_standard_errors": float(np.mean(arr)) / sd
                        * math.sqrt(arr.size), "samples": float(arr.size)}
    return {"mountings": list(plan.mountings), "runs": list(plan.runs), "ratios": ratios,
            "detail": detail}


def _station_time(asm: Assembly) -> dict[str, Any]:
    sweep = PlanConfig("sweep", PAPER_ANGLES_DEG, PAPER_SAMPLES, SIM_SETTLE_S, "single-shot")
    mplan = choose_mountings(asm, PAPER_ANGLES_DEG, noise_code_std=NOISE, k0_mps2_per_code=K0,
                             g_mps2=G)
    paper = one_axis_at_a_time(asm)
    out: dict[str, Any] = {}
    for label, runs, remounts, channels in (
            ("mounting_plan", mplan.runs, mplan.remounts, len(asm.axes)),
            ("one_axis_at_a_time", paper.runs, paper.remounts, 1)):
        t = predicted(sweep, runs=len(runs), data_rate_sps=PAPER_DATA_RATE_SPS,
                      table=SIM_TABLE, channels=channels, mountings=runs)
        m = physical_minimum(sweep.angles_deg, runs=len(runs), samples=sweep.samples,
                             data_rate_sps=PAPER_DATA_RATE_SPS, settle_s=sweep.settle_s,
                             table=SIM_TABLE, mountings=runs)
        # the station-time model counts the remounts itself: the two must agree
        if round(t.remount_s / REMOUNT_S) != remounts:
            raise AssertionError(f"{asm.name} {label}: remounts {remounts} against the station "
                                 f"time's {t.remount_s / REMOUNT_S:g}")
        out[label] = {"runs": len(runs), "remounts": remounts, "predicted_s": t.total_s,
                      "minimum_s": m.total_s, "predicted": t.to_dict()}
    out["ratio"] = (out["one_axis_at_a_time"]["predicted_s"]
                    / out["mounting_plan"]["predicted_s"])
    return out


def run(quick: bool = False, *, seed: int = 0, units: int | None = None) -> dict[str, Any]:
    """Both sections; returns a JSON-ready dict with ``ok`` (every ratio in range)."""
    n = units if units is not None else (UNITS_QUICK if quick else UNITS_FULL)
    t0 = time.perf_counter()
    eff = {name: _efficiency(named_assembly(name), n, seed) for name in ASSEMBLIES}
    st = {name: _station_time(named_assembly(name)) for name in ("two-axis", *ASSEMBLIES)}
    outside = [f"{a} {k} {v:.4f}" for a, e in eff.items() for k, v in e["ratios"].items()
               if not RATIO_RANGE[0] <= v <= RATIO_RANGE[1]]
    return {"units": n, "seed": seed, "noise_code_std": NOISE, "k0_mps2_per_code": K0,
            "efficiency": {a: e["ratios"] for a, e in eff.items()},
            "efficiency_detail": {a: {"mountings": e["mountings"], "runs": e["runs"],
                                      **e["detail"]} for a, e in eff.items()},
            "station_time": st, "outside_range": outside, "ok": not outside,
            "duration_s": time.perf_counter() - t0}


def markdown(result: dict[str, Any]) -> str:
    """The two tables of the result."""
    lines = [f"3-D fit achieved/CRB ({result['units']} units, seed {result['seed']}, noise "
             f"{result['noise_code_std']:.4f} code per position mean)", "",
             "| assembly | bias | scale error | tilt 1 | tilt 2 |", "|---|---|---|---|---|"]
    for a, r in result["efficiency"].items():
        lines.append(f"| {a} | " + " | ".join(f"{r[k]:.3f}" for k in NUMBERS) + " |")
    lines += ["", "Station time, predicted (physical minimum)", "",
              "| assembly | mounting plan | one axis at a time | ratio |", "|---|---|---|---|"]
    for a, s in result["station_time"].items():
        mp, oa = s["mounting_plan"], s["one_axis_at_a_time"]
        lines.append(f"| {a} | {mp['predicted_s']:.0f} s ({mp['minimum_s']:.0f} s; "
                     f"{mp['runs']} runs, {mp['remounts']} remounts) | "
                     f"{oa['predicted_s']:.0f} s ({oa['minimum_s']:.0f} s; {oa['runs']} runs, "
                     f"{oa['remounts']} remounts) | {s['ratio']:.2f} |")
    if result["outside_range"]:
        lines += ["", "OUTSIDE 0.95–1.05: " + "; ".join(result["outside_range"])]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0] if __doc__ else None)
    p.add_argument("--quick", action="store_true", help=f"{UNITS_QUICK} units instead of "
                   f"{UNITS_FULL}")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--units", type=int, default=None, help="Monte Carlo units per assembly")
    args = p.parse_args(argv)
    result = run(args.quick, seed=args.seed, units=args.units)
    print(json.dumps(result, indent=2) if args.json else markdown(result))
    return 0 if result["ok"] else 1


if __name__ == "__main__":
    raise SystemExit(main())
