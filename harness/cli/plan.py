"""``harness plan``: the sweep that meets target uncertainties in the least station time.

The planner (:mod:`harness.core.planner`) predicts from the noise model and the table's motion;
unless ``--no-simulate``, the proposal and the paper's plan are then run as simulated
acceptances (:mod:`harness.station.plansim`) and predicted and simulated figures are printed side by
side. Exit 0 when the simulation confirms the proposal (every unit PASS, every targeted
uncertainty met), 1 when it does not, 2 for bad input.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

from harness.core.assembly import Assembly
from harness.core.errors import InputError
from harness.core.planner import DATA_RATES_SPS, NUMBERS, PlanResult, Proposal, Targets, plan
from harness.station.config import (
    StationConfig,
    load_assembly,
    load_product_spec,
    load_station,
    parse_station,
    plan_file_text,
)


def _positive(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a number") from None
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"{text!r}: expected a positive number")
    return v


def _probability(text: str) -> float:
    v = _positive(text)
    if not v < 1:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a probability in (0, 1)")
    return v


def _rates(text: str) -> list[int]:
    try:
        rates = [int(p) for p in text.split(",") if p.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected rates like 8,16") from None
    if not rates or any(r not in DATA_RATES_SPS for r in rates):
        raise argparse.ArgumentTypeError(f"{text!r}: the ADS1100 runs at 8, 16, 32 or 128 SPS")
    return rates


def register(sub: Any) -> None:
    p = sub.add_parser("plan", help="propose the sweep that meets target uncertainties fastest",
                       description=__doc__.split("\n\n")[0] if __doc__ else None)
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--station", metavar="FILE", help="station configuration (TOML)")
    src.add_argument("--sim", action="store_true", help="the built-in simulated station")
    p.add_argument("--target-bias-u", type=_positive, metavar="X_MPS2",
                   help="standard uncertainty of the pooled bias, m/s²")
    p.add_argument("--target-scale-u", type=_positive, metavar="Y_PPM",
                   help="standard uncertainty of the pooled scale error, ppm")
    p.add_argument("--target-misalignment-u", type=_positive, metavar="Z_DEG",
                   help="standard uncertainty of the pooled misalignment, degrees")
    p.add_argument("--confidence", type=_probability, default=0.9,
                   help="probability that every targeted number of the plate meets its "
                        "target (default 0.9)")
    p.add_argument("--data-rates", type=_rates, default=list(DATA_RATES_SPS), metavar="LIST",
                   help="data rates to consider (default 8,16,32,128)")
    p.add_argument("--sim-units", type=int, default=2, metavar="N",
                   help="units on the simulated plate with --sim (default 2)")
    p.add_argument("--sim-seed", type=int, default=0, metavar="S",
                   help="simulation seed, as harness accept --sim-seed (default 0)")
    p.add_argument("--sim-assembly", metavar="NAME|FILE",
                   help="with --sim: units of a 3-D assembly (orthogonal-4, paper-optimum or a "
                        "TOML file); the plan is then the mountings (a station file names its "
                        "assembly itself)")
    p.add_argument("--no-simulate", action="store_true",
                   help="only predict; do not confirm by simulation")
    p.add_argument("--write-plan", metavar="FILE",
                   help="write the proposal as a plan file (for harness accept --sim "
                        "--sim-plan, or to copy into the station file)")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.set_defaults(func=run_plan)


def sim_station_config(n_units: int) -> StationConfig:
    """The built-in simulated station's configuration (what ``harness accept --sim`` runs)."""
    from drivers.registry import build_sim_station
    from harness.station.preflight import SIM_SPEC

    if not 1 <= n_units <= 32:
        raise InputError(f"--sim-units {n_units}: expected 1..32")
    sim = build_sim_station(n_units=n_units, use_pty=False)
    try:
        table = sim.station_table(product_spec=str(SIM_SPEC), reports_dir=str(Path.cwd()))
    finally:
        sim.close()
    return parse_station(table, "simulated station", "0" * 64, Path.cwd())


def run_plan(args: argparse.Namespace) -> int:
    if args.sim_assembly is not None and not args.sim:
        raise InputError("--sim-assembly: only with --sim (a station file names its assembly)")
    cfg = sim_station_config(args.sim_units) if args.sim else load_station(Path(args.station))
    assembly = cfg.assembly if args.sim_assembly is None else load_assembly(
        args.sim_assembly, Path.cwd(), "--sim-assembly")
    if assembly is not None:
        return _plan_mountings(args, cfg, assembly)
    if cfg.table is None:
        # the planner's own message names the keys; this one also says where to get a table
        raise InputError(f"{cfg.source}: table: missing (the planner needs the table's travel "
                         "and motion: add [table] with min_deg, max_deg, max_speed_deg_s, "
                         "accel_deg_s2, in_position_s; `harness station init` writes a "
                         "commented one)")
    spec = load_product_spec(cfg.product_spec)
    targets = Targets(bias_mps2=args.target_bias_u, scale_error_ppm=args.target_scale_u,
                      misalignment_deg=args.target_misalignment_u)
    result = plan(cfg, spec, targets, confidence=args.confidence, rates=args.data_rates)
    out: dict[str, Any] = {"station": cfg.station_id, **result.to_dict()}
    if args.write_plan:
        _write_plan(Path(args.write_plan), result)
    code = 0
    if not args.no_simulate:
        from harness.station.plansim import simulate

        units = args.sim_units if args.sim else None
        prop = simulate(cfg, spec, result.proposal, seed=args.sim_seed, units=units)
        paper = simulate(cfg, spec, result.paper, seed=args.sim_seed, units=units)
        target_u = dict(result.targets.items())
        confirmed = prop.meets(target_u) and all(v == "PASS" for v in prop.verdicts.values())
        out["simulated"] = {"proposal": prop.to_dict(), "paper": paper.to_dict(),
                            "speedup_vs_paper": paper.station_s / prop.station_s,
                            "proposal_meets_targets": prop.meets(target_u),
                            "confirmed": confirmed}
        code = 0 if confirmed else 1
    if args.json:
        print(json.dumps(out, indent=2, allow_nan=False))
    else:
        print(_text(result, out))
    return code


def _plan_mountings(args: argparse.Namespace, cfg: StationConfig, assembly: Assembly) -> int:
    """A 3-D assembly: the fewest mountings (then remounts) with which every axis is identified
    and meets the targets (``--target-misalignment-u`` is the direction's u), on the station's
    sweep and chain; the runs are the station's, cycled over the mountings."""
    from harness.core.chainnoise import position_mean_sigma_codes
    from harness.core.mountplan import MountingTargets, choose_mountings

    axes = cfg.slots[0].axes if cfg.slots else ()
    rate = min((a.data_rate_sps for a in axes), default=8)
    k0 = [a.k0_mps2_per_code for a in axes] if len(axes) == len(assembly.axes) else \
        axes[0].k0_mps2_per_code if axes else 1.0
    targets = MountingTargets(bias_mps2=args.target_bias_u,
                              scale_error_ppm=args.target_scale_u,
                              direction_deg=args.target_misalignment_u)
    per_mounting = max(1, cfg.runs // 2)
    result = choose_mountings(
        assembly, cfg.plan.angles_deg,
        noise_code_std=position_mean_sigma_codes(rate, cfg.plan.samples),
        k0_mps2_per_code=k0, g_mps2=cfg.g_mps2, runs_per_mounting=per_mounting,
        targets=targets if targets.items() else None)
    out = {"station": cfg.station_id, "assembly": assembly.name, **result.to_dict()}
    if args.json:
        print(json.dumps(out, indent=2, allow_nan=False))
        return 0
    lines = [f"assembly {assembly.name}: mountings {', '.join(result.mountings)} "
             f"(runs {' '.join(result.runs)}, {result.remounts} remounts), on "
             f"{len(cfg.plan.angles_deg)} positions × {cfg.plan.samples} samples at {rate} SPS",
             "predicted standard uncertainties (Cramér–Rao bound over all runs):"]
    for name, u in result.crb.items():
        lines.append(f"  {name}: bias {u.bias_mps2:.3g} m/s², scale error "
                     f"{u.scale_error_ppm:.3g} ppm, direction {u.direction_deg:.3g}°")
    lines += [f"not taken: {r}" for r in result.reasons]
    lines.append(f'for the station file: mountings = [{", ".join(repr(m) for m in result.runs)}]'
                 .replace("'", '"'))
    if not args.no_simulate:
        lines.append("confirm by simulation: harness accept --sim --sim-assembly "
                     f"{args.sim_assembly or assembly.name}")
    print("\n".join(lines))
    return 0


def _write_plan(path: Path, result: PlanResult) -> None:
    p = result.proposal
    comment = (f"harness plan: {p.design.family} design for "
               + ", ".join(f"{n}_u <= {t:.4g}" for n, t in result.targets.items())
               + f"\npredicted station time {p.station_time.total_s:.1f} s "
               f"({result.speedup_vs_paper:.2f} x faster than the paper's plan)")
    text = plan_file_text(p.plan_table(), p.design.data_rate_sps, comment)
    try:
        path.write_text(text, encoding="utf-8")
    except OSError as exc:
        raise InputError(f"--write-plan {path}: cannot write ({exc.strerror})") from None


def _fmt(name: str, v: float) -> str:
    return f"{v:.3g} {NUMBERS[name]}"


def _design_line(p: Proposal) -> str:
    d = p.design
    a = d.angles_deg
    return (f"{d.family}: {d.positions} positions {a[0]:g}…{a[-1]:g}°, {d.samples} samples at "
            f"{d.data_rate_sps} SPS ({d.samples / d.data_rate_sps:g} s), settle {p.settle_s:g} s, "
            f"{p.runs} runs, mountings {''.join(p.mountings)}, {p.adc_mode}")


def _text(result: PlanResult, out: dict[str, Any]) -> str:
    sim = out.get("simulated")
    lines = [f"targets ({result.targets_from}, confidence {result.confidence:g} for the plate): "
             + ", ".join(f"{n}_u <= {_fmt(n, t)}" for n, t in result.targets.items()),
             f"proposal  {_design_line(result.proposal)}",
             f"paper     {_design_line(result.paper)}", ""]
    w = 16
    lines += [f"{'':22}{'proposal':>{3 * w}}{'paper':>{3 * w}}",
              f"{'':22}" + f"{'expected':>{w}}{'planned':>{w}}{'simulated':>{w}}" * 2]
    for name in NUMBERS:
        row = f"{name + '_u':22}"
        for key, p in (("proposal", result.proposal), ("paper", result.paper)):
            row += f"{_fmt(name, p.u_mean[name]):>{w}}{_fmt(name, p.u[name]):>{w}}"
            row += f"{_fmt(name, sim[key]['u'][name]) if sim else '-':>{w}}"
        lines.append(row)
    row = f"{'station time':22}"
    for key, p in (("proposal", result.proposal), ("paper", result.paper)):
        row += f"{p.station_time.total_s:>{w - 2}.1f} s{'':>{w}}"
        row += f"{sim[key]['station_s']:>{w - 2}.1f} s" if sim else f"{'-':>{w}}"
    lines.append(row)
    row = f"{'physical minimum':22}"
    for p in (result.proposal, result.paper):
        row += f"{p.minimum.total_s:>{w - 2}.1f} s{'':>{2 * w}}"
    lines.append(row)
    lines.append("")
    lines.append(f"speedup vs the paper's plan: {result.speedup_vs_paper:.2f} predicted"
                 + (f", {sim['speedup_vs_paper']:.2f} simulated" if sim else ""))
    lines.append("expected: the mean pooled uncertainty; planned: at the quantile "
                 f"{result.quantile:.4f} per number of the Birge inflation over "
                 f"{result.proposal.runs} runs (what the targets are held to); simulated: "
                 "the worst axis of the simulated plate")
    if sim:
        prop = sim["proposal"]
        verdicts = ", ".join(f"{u} {v}" for u, v in prop["verdicts"].items())
        lines.append(f"simulation (seed {prop['seed']}, {prop['units']} units): {verdicts}; "
                     + ("targets met" if sim["proposal_meets_targets"] else "targets NOT met"))
        if prop["failed_checks"]:
            lines.append("failed checks: " + ", ".join(prop["failed_checks"]))
        lines += [f"note: {n}" for n in prop["notes"]]
    lines.append("")
    lines.append("[plan] for the station file:")
    pt = result.proposal.plan_table()
    lines.append(f'kind = "list"\nangles_deg = [{", ".join(f"{a:g}" for a in pt["angles_deg"])}]')
    lines.append(f'samples = {pt["samples"]}\nsettle_s = {pt["settle_s"]:g}\n'
                 f'adc_mode = "{pt["adc_mode"]}"')
    lines.append(f"and data_rate_sps = {result.proposal.design.data_rate_sps} on every axis")
    return "\n".join(lines)
