"""``harness layout``: place sensitivity axes (the paper's second part).

``evaluate`` scores one layout for given per-axis errors under every criterion (optionally against
another layout, as a loss in percent); ``optimize`` searches for the best layout; ``list`` prints
the named layouts. Errors come from ``--errors`` (m/s²) or from unit passports. A value that
starts with a minus sign must be attached with ``=``, e.g. ``--axes=-24,86;...``.

``evaluate --passport FILE`` takes the layout and the errors from a 3-D passport's ``assembly``
block instead: the measured directions, and per axis the error left after compensation
(:func:`harness.core.layout.measured_axis_error_mps2`); it prints the paper's vector-error
figure, checks it against the block's ``vector_error.paper_figure_mps2`` (exit 1 when they
differ) and suggests the layout that would lower it for axes of the measured quality. It reads
the passport without verifying its signature (``harness verify`` does that).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from harness.core.errors import InputError
from harness.core.layout import (
    CRITERIA,
    DEFAULT_CRITERION,
    ESTIMATORS,
    FAMILIES,
    NAMED_LAYOUTS,
    AxisErrors,
    Comparison,
    Layout,
    LayoutEvaluation,
    OptimizeResult,
    assembly_vector_error,
    axis_errors,
    compare,
    evaluate,
    load_passport_errors,
    measured_axis_error_mps2,
    named_layout,
    optimize,
)
from harness.station.seal import SealState, read_passport_file


def register(sub: Any) -> None:
    p: argparse.ArgumentParser = sub.add_parser(
        "layout", help="place sensitivity axes",
        description="Evaluate or optimise the orientation of m ≥ 3 sensitivity axes: how "
                    "per-axis errors become the error of the estimated acceleration vector.")
    lsub = p.add_subparsers(dest="layout_command", required=True,
                            metavar="{evaluate,optimize,list}")

    ev = lsub.add_parser("evaluate", help="errors of one layout under every criterion",
                         description="Errors of one layout under the signed, rms and worst "
                                     "criteria, with the condition number. With --passport, the "
                                     "layout and errors of a measured 3-D assembly.")
    _add_error_options(ev, required=False)
    ev.add_argument("--passport", metavar="FILE",
                    help="take the measured directions and per-axis errors from a passport's "
                         "assembly block (instead of --errors/--from-passport and the layout), "
                         "print the paper's vector-error figure, check it against the block's "
                         "and suggest a better layout; the passport's signature is NOT verified "
                         "(use harness verify)")
    ev.add_argument("--suggest-criterion", default="rms",
                    help="with --passport: the criterion the suggested layout is optimised for "
                         f"(one of {', '.join(CRITERIA)}; default rms: the measured errors are "
                         "uncertainties of unknown sign, which the signed criterion would let "
                         "cancel)")
    lay = ev.add_mutually_exclusive_group()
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
    ev.set_defaults(func=run_evaluate, parser=ev)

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


def _add_error_options(p: argparse.ArgumentParser, required: bool = True) -> None:
    src = p.add_mutually_exclusive_group(required=required)
    src.add_argument("--errors", metavar="E1,E2,...",
                     help="per-axis errors δa, m/s², in axis order (signs count for 'signed')")
    src.add_argument("--from-passport", action="append", metavar="FILE",
                     help="take each axis's pooled bias and its uncertainty from a unit passport "
                          "(repeatable; axes in file order)")
    p.add_argument("--std", metavar="S1,S2,...",
                   help="with --errors: standard deviations for 'rms' and WLS, m/s² "
                        "(default |errors|)")


def _add_common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--criterion", default=DEFAULT_CRITERION,
                   help=f"one of {', '.join(CRITERIA)} (default {DEFAULT_CRITERION}, the paper's)")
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
    parser: argparse.ArgumentParser = args.parser
    if args.passport is not None:
        given = [o for o, v in (("--errors", args.errors), ("--from-passport", args.from_passport),
                                ("--std", args.std), ("--axes", args.axes),
                                ("--vectors", args.vectors), ("--named", args.named),
                                ("--against", args.against),
                                ("--against-axes", args.against_axes)) if v is not None]
        if given:
            parser.error(f"argument --passport: not allowed with {given[0]} (the passport gives "
                         "the layout and the errors)")
        return run_evaluate_passport(args)
    # the groups are optional only for --passport: otherwise argparse's own usage errors
    if args.errors is None and args.from_passport is None:
        parser.error("one of the arguments --errors --from-passport --passport is required")
    if args.axes is None and args.vectors is None and args.named is None:
        parser.error("one of the arguments --axes --vectors --named is required")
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


@dataclass(frozen=True)
class _MeasuredAxis:
    """One axis of a passport's assembly block: its measured direction (cube frame) and the
    uncertainties (m/s², ppm, degrees) that make up its error after compensation (m/s²)."""

    name: str
    direction: tuple[float, float, float]
    bias_u_mps2: float
    scale_error_u_ppm: float
    direction_u_deg: float
    error_mps2: float


@dataclass(frozen=True)
class _MeasuredAssembly:
    name: str
    g_mps2: float
    axes: tuple[_MeasuredAxis, ...]
    paper_figure_mps2: float | None
    seal: str


def _field(where: str, block: Mapping[str, Any], key: str) -> Any:
    if key not in block:
        raise InputError(f"{where}.{key}: missing")
    return block[key]


def _num(where: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) \
            or not math.isfinite(value):
        raise InputError(f"{where}: expected a finite number, got {value!r}")
    return float(value)


def _read_measured_assembly(path: Path) -> _MeasuredAssembly:
    """The measured axes of a passport's ``assembly`` block; the seal is read, not verified."""
    check, doc = read_passport_file(path)
    seal = f"{check.state.value}: {check.message}"
    if check.state is SealState.UNREADABLE and check.message == "no seal":
        seal = "none: an unsealed passport"
    if doc is None:
        if check.state is not SealState.UNREADABLE or check.message != "no seal":
            raise InputError(f"passport {path}: {check.message}")
        # an unsealed passport (a draft, a test's): still readable for this figure
        try:
            doc = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            raise InputError(f"passport {path}: cannot read ({exc})") from None
    if not isinstance(doc, dict):
        raise InputError(f"passport {path}: expected a JSON object")
    block = doc.get("assembly")
    if block is None:
        raise InputError(f"passport {path}: no 'assembly' block (only passports of 3-D "
                         "assemblies carry one)")
    where = f"passport {path}: assembly"
    if not isinstance(block, dict):
        raise InputError(f"{where}: expected an object")
    order = _field(where, block, "axes_order")
    axes = _field(where, block, "axes")
    if not isinstance(order, list) or not order or not all(isinstance(a, str) for a in order):
        raise InputError(f"{where}.axes_order: expected a list of axis names")
    if not isinstance(axes, dict):
        raise InputError(f"{where}.axes: expected an object per axis")
    g = _num(f"{where}.g_mps2", _field(where, block, "g_mps2"))
    if not g > 0:
        raise InputError(f"{where}.g_mps2: expected a positive local gravity, got {g!r}")
    measured = []
    for name in order:
        axis = _field(f"{where}.axes", axes, name)
        at = f"{where}.axes.{name}"
        if not isinstance(axis, dict):
            raise InputError(f"{at}: expected an object")
        d = _field(at, axis, "direction")
        if not isinstance(d, list) or len(d) != 3:
            raise InputError(f"{at}.direction: expected 3 numbers, got {d!r}")
        vec = tuple(_num(f"{at}.direction", c) for c in d)
        us = [_num(f"{at}.{k}", _field(at, axis, k))
              for k in ("bias_mps2_u", "scale_error_ppm_u", "direction_u_deg")]
        for k, u in zip(("bias_mps2_u", "scale_error_ppm_u", "direction_u_deg"), us, strict=True):
            if u < 0:
                raise InputError(f"{at}.{k}: expected an uncertainty ≥ 0, got {u!r}")
        measured.append(_MeasuredAxis(name, (vec[0], vec[1], vec[2]), us[0], us[1], us[2],
                                      measured_axis_error_mps2(us[0], us[1], us[2], g)))
    figure: float | None = None
    ve = block.get("vector_error")
    if isinstance(ve, dict) and ve.get("paper_figure_mps2") is not None:
        figure = _num(f"{where}.vector_error.paper_figure_mps2", ve["paper_figure_mps2"])
    name = block.get("name")
    return _MeasuredAssembly(name if isinstance(name, str) else "?", g, tuple(measured),
                             figure, seal)


def run_evaluate_passport(args: argparse.Namespace) -> int:
    if args.suggest_criterion not in CRITERIA:
        raise InputError(f"--suggest-criterion {args.suggest_criterion!r}: expected one of "
                         f"{', '.join(CRITERIA)}")
    path = Path(args.passport)
    asm = _read_measured_assembly(path)
    directions = [a.direction for a in asm.axes]
    errors = [a.error_mps2 for a in asm.axes]
    layout = Layout.from_vectors(directions, name=f"measured {asm.name}")
    errs = axis_errors(errors, labels=[a.name for a in asm.axes], source="passport")
    ev = evaluate(layout, errs, args.criterion, args.estimator)
    # the passport's figure is defined as the paper's (default criterion, OLS): recomputed by
    # the very function the station calls, which is evaluate's number for the same inputs
    comparable = args.criterion == DEFAULT_CRITERION and args.estimator == "ols"
    figure = assembly_vector_error(directions, errors) if comparable else ev.error_mps2
    matches: bool | None = None
    if comparable and asm.paper_figure_mps2 is not None:
        matches = math.isclose(figure, asm.paper_figure_mps2, rel_tol=1e-9, abs_tol=1e-15)
    # a layout for axes of the measured quality: every axis with the mean measured error
    mean = sum(errors) / len(errors)
    quality = axis_errors([mean] * len(errors), source="mean of the measured axis errors")
    opt = optimize(quality, args.suggest_criterion, estimator=args.estimator, seed=0)
    suggested_fig = evaluate(opt.layout, quality, args.criterion, args.estimator).error_mps2
    measured_q = evaluate(Layout.from_vectors(directions, name="measured"), quality,
                          args.suggest_criterion, args.estimator).error_mps2
    suggestion = {
        "criterion": args.suggest_criterion, "axis_error_mps2": mean,
        "layout": opt.layout.to_dict(), "condition_number": opt.evaluation.condition_number,
        "error_mps2": opt.fun, "measured_layout_error_mps2": measured_q,
        "figure_mps2": suggested_fig, "warnings": list(opt.warnings)}
    out = {"command": "evaluate", "source": "passport", "passport": str(path),
           "seal": asm.seal, "signature_verified": False, "assembly": asm.name,
           "g_mps2": asm.g_mps2, "criterion": ev.criterion, "estimator": ev.estimator,
           "figure_mps2": figure, "passport_figure_mps2": asm.paper_figure_mps2,
           "matches_passport": matches,
           "axes": [{"name": a.name, "direction": list(a.direction),
                     "bias_u_mps2": a.bias_u_mps2, "scale_error_u_ppm": a.scale_error_u_ppm,
                     "direction_u_deg": a.direction_u_deg, "axis_error_mps2": a.error_mps2}
                    for a in asm.axes],
           "evaluation": ev.to_dict(), "suggestion": suggestion}
    code = 1 if matches is False else 0
    if args.json:
        _print_json(out)
        return code
    lines = [f"passport {path}: assembly {asm.name}, {len(asm.axes)} axes, g {asm.g_mps2:g} "
             f"m/s²; seal {asm.seal} (signature not verified: harness verify does that)",
             f"{'axis':<8} {'x':>9} {'y':>9} {'z':>9} {'bias_u_mps2':>12} {'scale_u_ppm':>12} "
             f"{'dir_u_deg':>10} {'error_mps2':>11}"]
    for a in asm.axes:
        x, y, z = a.direction
        lines.append(f"{a.name:<8} {x:>9.6f} {y:>9.6f} {z:>9.6f} {a.bias_u_mps2:>12.3g} "
                     f"{a.scale_error_u_ppm:>12.3g} {a.direction_u_deg:>10.3g} "
                     f"{a.error_mps2:>11.4g}")
    lines.append("error per axis = √(bias_u² + (g·scale_u)² + (g·dir_u)²), at 1 g after "
                 "compensation")
    lines.append(f"vector error ({ev.criterion}, {ev.estimator}) = {figure:.6g} m/s², "
                 f"condition number {ev.condition_number:.4f}")
    if not comparable:
        lines.append(f"passport figure: not compared (it is the {DEFAULT_CRITERION}/ols one)")
    elif asm.paper_figure_mps2 is None:
        lines.append("passport figure: none in the assembly block")
    else:
        lines.append(f"passport figure vector_error.paper_figure_mps2 = "
                     f"{asm.paper_figure_mps2:.6g} m/s²: "
                     f"{'matches' if matches else 'DIFFERS from the recomputed figure'}")
    lines.append(f"suggested layout for axes of the measured quality ({mean:.4g} m/s² each, the "
                 f"mean), optimised for {args.suggest_criterion}: {opt.layout.name}, condition "
                 f"number {opt.evaluation.condition_number:.4f}")
    lines.append("  (alpha, theta) deg: " + "; ".join(f"({a:.4g}, {t:.4g})"
                                                     for a, t in opt.layout.angles_deg))
    cancel = suggested_fig <= 1e-9 * mean and ev.criterion == "signed"
    lines.append(f"  {args.suggest_criterion}: {opt.fun:.6g} m/s² (the measured layout with "
                 f"those errors: {measured_q:.6g}); {ev.criterion} figure "
                 + ("0 (equal errors of one sign cancel in this layout)" if cancel
                    else f"{suggested_fig:.6g} m/s²"))
    lines += [f"  warning: {w}" for w in opt.warnings]
    print("\n".join(lines))
    return code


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
