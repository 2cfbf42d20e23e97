"""``harness fit``: passport numbers from a recorded sweep CSV."""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from harness.core.errors import DesignError, InputError
from harness.core.fit import LOSSES, METHODS
from harness.core.model import (
    STANDARD_GRAVITY_MPS2,
    nominal_scale_mps2_per_code,
    normal_gravity_mps2,
)
from harness.core.sweepcsv import SweepTable, read_sweep

if TYPE_CHECKING:  # the estimators load scipy: only when a fit runs, not for every command
    from harness.core.analysis import AxisAnalysis, FitOptions, RunData


def register(sub: Any) -> None:
    p: argparse.ArgumentParser = sub.add_parser(
        "fit", help="fit error coefficients to a recorded sweep CSV",
        description="Fit bias, scale factor and misalignment per axis and run, then pool runs.")
    p.add_argument("sweep", type=Path, help="sweep CSV (columns angle_deg, code, ...)")
    p.add_argument("--method", default="exact", help=f"one of {', '.join(METHODS)}")
    p.add_argument("--loss", default="linear", help=f"nonlinear only: one of {', '.join(LOSSES)}")
    p.add_argument("--k2", action="store_true", help="fit a second-order (sin²) term")
    p.add_argument("--drift", action="store_true", help="fit a linear bias drift in t_s")
    p.add_argument("--k0", type=float, help="nominal scale factor, (m/s²)/code")
    p.add_argument("--vdd", type=float, help="ADC and sensor supply, V")
    p.add_argument("--sensitivity", type=float, help="sensor sensitivity, V/g")
    p.add_argument("--data-rate", type=int, help="ADS1100 data rate, samples/s")
    p.add_argument("--pga", type=int, help="ADS1100 gain (1, 2, 4, 8)")
    p.add_argument("--g", type=float, help=f"local gravity, m/s² (default {STANDARD_GRAVITY_MPS2})")
    p.add_argument("--latitude", type=float, help="latitude, degrees (normal gravity)")
    p.add_argument("--height", type=float, default=0.0, help="height above the ellipsoid, m")
    p.add_argument("--tolerance-u", type=float, default=1.0,
                   help="convergence band in final standard uncertainties (default 1)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--traces", action="store_true", help="with --json: include convergence traces")
    p.set_defaults(func=run)


def local_g(args: argparse.Namespace) -> float:
    if args.g is not None and args.latitude is not None:
        raise InputError("give either --g or --latitude/--height, not both")
    if args.latitude is not None:
        return normal_gravity_mps2(args.latitude, args.height)
    return STANDARD_GRAVITY_MPS2 if args.g is None else float(args.g)


def nominal_k0(args: argparse.Namespace) -> float:
    chain = {"--vdd": args.vdd, "--sensitivity": args.sensitivity,
             "--data-rate": args.data_rate, "--pga": args.pga}
    given = [k for k, v in chain.items() if v is not None]
    if args.k0 is not None:
        if given:
            raise InputError(f"give either --k0 or {', '.join(chain)}, not both")
        if not (math.isfinite(args.k0) and args.k0 > 0):
            raise InputError(f"--k0 {args.k0!r}: expected a positive number")
        return float(args.k0)
    if len(given) != len(chain):
        missing = [k for k in chain if k not in given]
        raise InputError(f"nominal scale: give --k0, or all of {', '.join(chain)} "
                         f"(missing {', '.join(missing)})")
    return nominal_scale_mps2_per_code(vdd_v=args.vdd, sensitivity_v_per_g=args.sensitivity,
                                       data_rate_sps=args.data_rate, pga=args.pga)


def _run_data(table: SweepTable, run: int, rows: npt.NDArray[np.intp]) -> RunData:
    """One run's columns, picked out of the table by row index (views, not copies, when the
    run's rows are consecutive in the file, as they usually are)."""
    from harness.core.analysis import RunData

    pick: slice | npt.NDArray[np.intp] = rows
    if rows.size and int(rows[-1]) - int(rows[0]) + 1 == rows.size:
        pick = slice(int(rows[0]), int(rows[-1]) + 1)
    return RunData(
        run=run, angle_deg=table.angle_deg[pick], code=table.code[pick],
        phase_deg=0.0 if table.phase_deg is None else table.phase_deg[pick],
        t_s=None if table.t_s is None else table.t_s[pick],
        code_std=None if table.code_std is None else table.code_std[pick],
        mounting=table.mounting.at(rows))


def analyze_table(table: SweepTable, opts: FitOptions) -> dict[str, AxisAnalysis]:
    from harness.core.analysis import analyze_axis

    out: dict[str, AxisAnalysis] = {}
    if opts.drift and table.t_s is None:
        raise InputError(f"{table.source}: --drift needs a t_s column")
    for axis in table.axes():
        runs = [_run_data(table, run, rows) for run, rows in table.runs(axis).items()]
        try:
            # a valid sweep never overflows; numbers a float cannot carry through the fit
            # (huge codes, weights from a tiny code_std) are bad input: one line, not a flood
            # of RuntimeWarnings on stderr followed by NaNs or a traceback
            with np.errstate(over="raise", divide="raise", invalid="raise"):
                out[axis] = analyze_axis(axis, runs, opts)
        except (InputError, DesignError) as exc:  # name the file, as the CSV reader does
            raise type(exc)(f"{table.source}: {exc}") from None
        except (ArithmeticError, np.linalg.LinAlgError) as exc:  # FloatingPointError too
            raise InputError(f"{table.source}: axis {axis}: the numbers cannot be fitted "
                             f"({exc.__class__.__name__}: {exc})") from None
    return out


def run(args: argparse.Namespace) -> int:
    if args.method not in METHODS:
        raise InputError(f"--method {args.method!r}: expected one of {', '.join(METHODS)}")
    from harness.core.analysis import FitOptions

    g = local_g(args)
    k0 = nominal_k0(args)
    opts = FitOptions(k0_mps2_per_code=k0, g_mps2=g, method=args.method, k2=args.k2,
                      drift=args.drift, loss=args.loss, tolerance_u=args.tolerance_u)
    table = read_sweep(args.sweep)
    axes = analyze_table(table, opts)
    if args.json:
        doc = {"axes": {name: a.to_dict(traces=args.traces) for name, a in axes.items()},
               "g_mps2": g, "k0_mps2_per_code": k0, "method": args.method,
               "source": str(args.sweep)}
        json.dump(doc, sys.stdout, indent=2, allow_nan=False)
        sys.stdout.write("\n")
    else:
        sys.stdout.write(render_table(axes, g, k0, args.method))
    return 0


def render_table(axes: dict[str, AxisAnalysis], g: float, k0: float, method: str) -> str:
    lines = [f"method {method}, g = {g:.6f} m/s², k0 = {k0:.6g} (m/s²)/code", ""]
    head = (f"{'axis':<5} {'run':>6} {'bias mg':>16} {'scale err ppm':>18} "
            f"{'misalign deg':>20} {'rms mg':>8} {'n':>5} {'conv@':>6}")
    lines.append(head)
    lines.append("-" * len(head))
    mg = 1e3 / g
    for name, a in axes.items():
        rows: list[tuple[str, dict[str, float], Any]] = [
            (str(r), f.parameters(), c.converged_at)
            for r, f, c in zip(a.runs, a.fits, a.convergence, strict=True)]
        rows.append(("pooled", a.pooled, a.converged_at))
        for label, p, conv in rows:
            lines.append(
                f"{name:<5} {label:>6} "
                f"{p['bias_mps2'] * mg:>8.3f}±{p['bias_mps2_u'] * mg:<7.3f} "
                f"{p['scale_error_ppm']:>9.0f}±{p['scale_error_ppm_u']:<8.0f} "
                f"{p['misalignment_deg']:>10.4f}±{p['misalignment_deg_u']:<9.4f} "
                f"{p['residual_rms_mps2'] * mg:>8.3f} {int(p['n']):>5} "
                f"{'-' if conv is None else conv:>6}")
        rep = a.repeatability.parameters
        lines.append(
            f"{name:<5} {'repeat':>6} chi² p-values: bias {rep['bias_mps2'].p_value:.2f}, "
            f"scale {rep['scale_error_ppm'].p_value:.2f}, "
            f"misalignment {rep['misalignment_deg'].p_value:.2f}")
        if a.joint is not None:
            parts = ", ".join(f"{c.label} {c.value_deg:.4f}±{c.u_deg:.4f}°"
                              for c in a.joint.components)
            lines.append(f"{name:<5} {'revers':>6} {parts}")
        for w in a.fits[0].design.warnings:
            lines.append(f"{name:<5} warning: {w}")
        lines.append("")
    return "\n".join(lines)
