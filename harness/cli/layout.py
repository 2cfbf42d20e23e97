"""``harness layout``: place sensitivity axes (the paper's second part).

``evaluate`` scores one layout for given per-axis errors under every criterion (optionally against
another layout, as a loss in percent); ``optimize`` searches for the best layout; ``list`` prints
the named layouts. Errors come from ``--errors`` (m/s²) or from unit passports. A value that
starts with a minus sign must be attached with ``=``, e.g. ``--axes=-24,86;...``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from typing import Any

from harness.core.errors import InputError
from harness.core.layout import (
    CRITERIA,
    ESTIMATORS,
    FAMILIES,
    NAMED_LAYOUTS,
    AxisErrors,
    Comparison,
    Layout,
    LayoutEvaluation,
    OptimizeResult,
    axis_errors,
    compare,
    evaluate,
    load_passport_errors,
    named_layout,
    optimize,
)


def register(sub: Any) -> None:
    p: argparse.ArgumentParser = sub.add_parser(
        "layout", help="place sensitivity axes",
        description="Evaluate or optimise the orientation of m ≥ 3 sensitivity axes: how "
                    "per-axis errors become the error of the estimated acceleration vector.")
    lsub = p.add_subparsers(dest="layout_command", required=True,
                            metavar="{evaluate,optimize,list}")

    ev = lsub.add_parser("evaluate", help="errors of one layout under every criterion",
                         description="Errors of one layout under the signed, rms and worst "
                                     "criteria, with the condition number.")
    _add_error_options(ev)
    lay = ev.add_mutually_exclusive_group(required=True)
    lay.add_argument("--axes", metavar="A1,T1;A2,T2;...",
                     help="axes as (alpha, theta) pairs in degrees")
    lay.add_argument("--vectors", metavar="X1,Y1,Z1;...", help="axes as direction vectors")
    lay.add_argument("--named", metavar="NAME", help=f"a named layout: {', '.join(NAMED_LAYOUTS)}")
    ag = ev.add_mutually_exclusive_group()
    ag.add_argument("--against", metavar="NAME",
                    help="also report the loss in percent against this named layout")
    ag.add_argument("--against-axes", metavar="A1,T1;...",
                    help="also report the loss against this layout, (alpha, theta) in degrees")
    _add_common(ev)
    ev.set_defaults(func=run_evaluate)

    op = lsub.add_parser("optimize", help="search the layout with the smallest error",
                         description="Multi-start global search over the 2m angles (or the cube "
                                     "family), deterministic for a seed.")
    _add_error_options(op)
    op.add_argument("--max-condition", metavar="C",
                    help="keep the condition number of A at or below C (≥ 1)")
    op.add_argument("--family", default="free", help=f"one of {', '.join(FAMILIES)} (default "
                    "free; cube: axes along cube face normals, edges or diagonals)")
    op.add_argument("--seed", default="0", help="seed of the random starts (default 0)")
    op.add_argument("--starts", default="16", help="random starts of the free search (default 16)")
    op.add_argument("--compare", action="append", metavar="NAME",
                    help="named layout to report the loss of (repeatable; default the orthogonal "
                         "triad with redundant Ox, and the paper's layout for 4 axes)")
    _add_common(op)
    op.set_defaults(func=run_optimize)

    ls = lsub.add_parser("list", help="print the named layouts",
                         description="Print the named layouts (for --named and --against) "
                                     "with their axes in degrees.")
    ls.add_argument("--json", action="store_true", help="print one JSON object")
    ls.set_defaults(func=run_list)


def _add_error_options(p: argparse.ArgumentParser) -> None:
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--errors", metavar="E1,E2,...",
                     help="per-axis errors δa, m/s², in axis order (signs count for 'signed')")
    src.add_argument("--from-passport", action="append", metavar="FILE",
                     help="take each axis's pooled bias and its uncertainty from a unit passport "
                          "(repeatable; axes in file order)")
    p.add_argument("--std", metavar="S1,S2,...",
                   help="with --errors: standard deviations for 'rms' and WLS, m/s² "
                        "(default |errors|)")


def _add_common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--criterion", default="signed", help=f"one of {', '.join(CRITERIA)} "
                   "(default signed, the paper's)")
    p.add_argument("--estimator", default="ols", help=f"one of {', '.join(ESTIMATORS)} "
                   "(default ols, the paper's A⁺)")
    p.add_argument("--json", action="store_true", help="print one JSON object")


# ---------------------------------------------------------------------------------------------
# Parsing
# ---------------------------------------------------------------------------------------------


def _number(token: str, option: str) -> float:
    try:
        value = float(token)
    except ValueError:
        raise InputError(f"{option}: {token.strip()!r} is not a number") from None
    if not math.isfinite(value):
        raise InputError(f"{option}: {token.strip()!r} is not finite")
    return value


def parse_numbers(text: str, option: str) -> tuple[float, ...]:
    """Comma-separated numbers, e.g. ``0.402,0.142,0.035``."""
    tokens = text.split(",")
    if not text.strip() or any(not t.strip() for t in tokens):
        raise InputError(f"{option}: expected comma-separated numbers, got {text!r}")
    return tuple(_number(t, option) for t in tokens)


def parse_groups(text: str, option: str, size: int) -> list[tuple[float, ...]]:
    """Semicolon-separated groups of ``size`` comma-separated numbers."""
    groups = [g for g in text.split(";") if g.strip()]
    if not groups:
        raise InputError(f"{option}: no axes given")
    out = []
    for i, g in enumerate(groups, start=1):
        nums = parse_numbers(g, option)
        if len(nums) != size:
            raise InputError(f"{option}: axis {i} has {len(nums)} numbers, expected {size} "
                             f"({g.strip()!r})")
        out.append(nums)
    return out


def _errors(args: argparse.Namespace) -> AxisErrors:
    if args.from_passport:
        if args.std is not None:
            raise InputError("--std goes with --errors; passports carry their own uncertainties")
        return load_passport_errors(args.from_passport)
    std = None if args.std is None else parse_numbers(args.std, "--std")
    return axis_errors(parse_numbers(args.errors, "--errors"), std)


def _layout(args: argparse.Namespace) -> Layout:
    if args.named is not None:
        return named_layout(args.named)
    if args.axes is not None:
        return Layout.from_angles(parse_groups(args.axes, "--axes", 2), name="given")
    return Layout.from_vectors(parse_groups(args.vectors, "--vectors", 3), name="given")


def _int(text: str, option: str, minimum: int) -> int:
    try:
        value = int(text)
    except ValueError:
        raise InputError(f"{option}: {text!r} is not an integer") from None
    if value < minimum:
        raise InputError(f"{option}: must be ≥ {minimum}, got {value}")
    return value


# ---------------------------------------------------------------------------------------------
# Commands
# ---------------------------------------------------------------------------------------------


def run_evaluate(args: argparse.Namespace) -> int:
    errs = _errors(args)
    layout = _layout(args)
    ev = evaluate(layout, errs, args.criterion, args.estimator)
    against: Comparison | None = None
    if args.against is not None or args.against_axes is not None:
        ref = (named_layout(args.against) if args.against is not None
               else Layout.from_angles(parse_groups(args.against_axes, "--against-axes", 2),
                                       name="against"))
        against = compare(ev, evaluate(ref, errs, args.criterion, args.estimator))
    if args.json:
        out = {"command": "evaluate", **ev.to_dict()}
        if against is not None:
            out["against"] = _against_dict(against)
        _print_json(out)
        return 0
    lines = _evaluation_lines(ev, f"layout {layout.name}")
    if against is not None:
        lines += _against_lines(against)
    print("\n".join(lines))
    return 0


def run_optimize(args: argparse.Namespace) -> int:
    errs = _errors(args)
    max_condition = (None if args.max_condition is None
                     else _number(args.max_condition, "--max-condition"))
    compare_with = (None if args.compare is None
                    else [named_layout(name) for name in args.compare])
    res = optimize(errs, args.criterion, estimator=args.estimator, family=args.family,
                   max_condition=max_condition, seed=_int(args.seed, "--seed", 0),
                   starts=_int(args.starts, "--starts", 0), compare_with=compare_with)
    if args.json:
        _print_json({"command": "optimize", **res.to_dict()})
        return 0
    print("\n".join(_optimize_lines(res)))
    return 0


def run_list(args: argparse.Namespace) -> int:
    layouts = [named_layout(name) for name in NAMED_LAYOUTS]
    if args.json:
        _print_json({"command": "list", "layouts": [lay.to_dict() for lay in layouts]})
        return 0
    for lay in layouts:
        axes = "; ".join(f"({a:.4g}, {t:.4g})" for a, t in lay.angles_deg)
        print(f"{lay.name:<15} {lay.m} axes  (alpha, theta) deg: {axes}")
    return 0


# ---------------------------------------------------------------------------------------------
# Output
# ---------------------------------------------------------------------------------------------


def _print_json(obj: dict[str, Any]) -> None:
    # allow_nan=False: the output stays strict JSON (unbounded losses are already null).
    json.dump(obj, sys.stdout, indent=2, allow_nan=False)
    sys.stdout.write("\n")


def _against_dict(c: Comparison) -> dict[str, Any]:
    ref = c.reference
    return {
        "name": ref.layout.name,
        "error_mps2": ref.error_mps2,
        "errors_by_criterion": dict(ref.errors_by_criterion),
        "condition_number": ref.condition_number,
        "axes_deg": [list(p) for p in ref.layout.angles_deg],
        "unit_vectors": [list(v) for v in ref.layout.vectors],
        "loss_percent": c.loss_percent,
        "loss_percent_by_criterion": dict(c.loss_percent_by_criterion),
    }


def _pct(value: float | None) -> str:
    return "unbounded" if value is None else f"{value:.2f}"


def _axis_lines(ev: LayoutEvaluation) -> list[str]:
    e = ev.errors
    lines = [f"{'axis':>4}  {'label':<12} {'alpha_deg':>9} {'theta_deg':>9} {'x':>8} {'y':>8} "
             f"{'z':>8} {'error_mps2':>11} {'std_mps2':>10}"]
    for i, ((a, t), v) in enumerate(zip(ev.layout.angles_deg, ev.layout.vectors, strict=True)):
        lines.append(f"{i + 1:>4}  {e.labels[i]:<12} {a:>9.3f} {t:>9.3f} {v[0]:>8.4f} "
                     f"{v[1]:>8.4f} {v[2]:>8.4f} {e.errors_mps2[i]:>11.6f} {e.std_mps2[i]:>10.6f}")
    return lines


def _evaluation_lines(ev: LayoutEvaluation, title: str) -> list[str]:
    lines = [f"{title}: {ev.layout.m} axes, condition number {ev.condition_number:.4f}, "
             f"criterion {ev.criterion}, estimator {ev.estimator}"]
    lines += _axis_lines(ev)
    lines.append(f"{'criterion':<10} {'ols_mps2':>10} {'wls_mps2':>10} {'wls_gain_%':>10}")
    for c in CRITERIA:
        mark = "*" if c == ev.criterion else " "
        wls = ev.wls_errors_by_criterion
        gain = ev.wls_gain_percent
        lines.append(f"{c + mark:<10} {ev.ols_errors_by_criterion[c]:>10.6f} "
                     f"{'n/a' if wls is None else f'{wls[c]:.6f}':>10} "
                     f"{'n/a' if gain is None else _pct(gain[c]):>10}")
    dx, dy, dz = ev.estimate_error_mps2
    lines.append(f"error {ev.criterion} ({ev.estimator}) = {ev.error_mps2:.6f} m/s²; "
                 f"dâ = M·δa = ({dx:.6f}, {dy:.6f}, {dz:.6f}) m/s²")
    if ev.wls_errors_by_criterion is None:
        lines.append("wls: n/a (some standard deviation is 0)")
    return lines


def _against_lines(c: Comparison) -> list[str]:
    ref = c.reference
    lines = [f"against {ref.layout.name} (condition number {ref.condition_number:.4f}, "
             f"estimator {ref.estimator}):",
             f"{'criterion':<10} {'this_mps2':>10} {'against_mps2':>12} {'loss_%':>10}"]
    for crit in CRITERIA:
        mark = "*" if crit == ref.criterion else " "
        lines.append(f"{crit + mark:<10} {c.evaluation.errors_by_criterion[crit]:>10.6f} "
                     f"{ref.errors_by_criterion[crit]:>12.6f} "
                     f"{_pct(c.loss_percent_by_criterion[crit]):>10}")
    lines.append("loss = (this/against − 1)·100 %; negative: this layout is the better one")
    return lines


def _optimize_lines(res: OptimizeResult) -> list[str]:
    cap = "none" if res.max_condition is None else f"{res.max_condition:g}"
    lines = _evaluation_lines(
        res.evaluation, f"optimum ({res.family} family, max condition {cap}, seed {res.seed})")
    lines.append(f"search: {res.message}")
    lines.append(f"loss against the optimum ({res.criterion}, {res.estimator}):")
    lines.append(f"{'layout':<16} {'error_mps2':>11} {'condition':>10} {'loss_%':>10}")
    for cmp in res.comparisons:
        ev = cmp.evaluation
        lines.append(f"{ev.layout.name:<16} {ev.error_mps2:>11.6f} {ev.condition_number:>10.4f} "
                     f"{_pct(cmp.loss_percent):>10}")
    if res.baseline not in {c.evaluation.layout.name for c in res.comparisons}:
        lines.append(f"{res.baseline:<16} loss {_pct(res.loss_percent)} %")
    lines += [f"warning: {w}" for w in res.warnings]
    return lines
