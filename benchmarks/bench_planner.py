"""Benchmark: the planner's proposals on the built-in simulated station against the paper's plan,
confirmed by simulated acceptances through the real drivers.

Usage, from the repository root::

    python benchmarks/bench_planner.py [--quick] [--json] [--check]

Target sets (pooled standard uncertainties, every axis of the 2-unit plate, confidence 0.9 that
every targeted number of the plate meets its target):

- ``paper-precision``: the paper's plan's own predicted uncertainties (the planner's default:
  the same passport precision in the least station time);
- ``line``: a twentieth of the simulated product's limits (0.03 m/s², 750 ppm, 0.175°): what a
  line needs for a guard band that costs 10 % of each limit;
- ``twice-paper``: half the paper's uncertainties, which the paper's plan misses; it is
  compared with the paper's sweep given the samples that meet them.

For each: the proposal, predicted and simulated station time and uncertainties, and
``speedup_vs_paper`` = station time of the paper's plan / the proposal's, predicted and
simulated (the same simulated plate, seed and drivers for both). The headline figure is the
simulated speedup for ``paper-precision``. ``--quick`` simulates only that set. ``--check``
exits 1 when a simulated proposal misses its targets or does not beat the paper's plan.

``run(quick)`` returns the figures as a dict for ``benchmarks/run.py``.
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

from harness.cli.plan import sim_station_config
from harness.core.planner import NUMBERS, Targets, plan
from harness.station.config import load_product_spec
from harness.station.plansim import simulate

UNITS = 2
SEED = 1


def _target_sets(paper_u: dict[str, float], limits: dict[str, float]
                 ) -> dict[str, Targets | None]:
    return {
        "paper-precision": None,
        "line": Targets(**{n: limits[n] / 20.0 for n in NUMBERS}),
        "twice-paper": Targets(**{n: paper_u[n] / 2.0 for n in NUMBERS}),
    }


def run(quick: bool = False, *, seed: int = SEED) -> dict[str, Any]:
    """Plan and confirm each target set; returns a JSON-ready dict."""
    cfg = sim_station_config(UNITS)
    spec = load_product_spec(cfg.product_spec)
    limits = {n: spec.limits[n].limit for n in NUMBERS}
    base = plan(cfg, spec)
    rows: list[dict[str, Any]] = []
    for name, targets in _target_sets(base.paper.u, limits).items():
        start = time.perf_counter()
        r = base if targets is None else plan(cfg, spec, targets)
        plan_s = time.perf_counter() - start
        row: dict[str, Any] = {
            "targets_name": name, "targets": r.targets.to_dict(),
            "proposal": r.proposal.to_dict(), "paper": r.paper.to_dict(),
            "paper_is_published_plan": r.paper.design.family == "paper",
            "predicted_speedup_vs_paper": r.speedup_vs_paper,
            "predicted_speedup_vs_paper_dwell_fitted": r.speedup_vs_paper_fitted,
            "plan_wall_s": plan_s,
        }
        if not quick or name == "paper-precision":
            start = time.perf_counter()
            prop = simulate(cfg, spec, r.proposal, seed=seed)
            paper = simulate(cfg, spec, r.paper, seed=seed)
            row["simulated"] = {
                "proposal": prop.to_dict(), "paper": paper.to_dict(),
                "speedup_vs_paper": paper.station_s / prop.station_s,
                "proposal_meets_targets": prop.meets(dict(r.targets.items())),
                "proposal_all_pass": all(v == "PASS" for v in prop.verdicts.values()),
                "station_time_prediction_error": prop.station_s
                / r.proposal.station_time.total_s - 1.0,
                "wall_s": time.perf_counter() - start,
            }
        rows.append(row)
    head = rows[0]
    sim = head.get("simulated", {})
    return {
        "benchmark": "planner", "station": "built-in simulated station", "units": UNITS,
        "seed": seed, "quick": quick, "rows": rows,
        "speedup_vs_paper": sim.get("speedup_vs_paper", head["predicted_speedup_vs_paper"]),
        "predicted_speedup_vs_paper": head["predicted_speedup_vs_paper"],
        "all_confirmed": all(r["simulated"]["proposal_meets_targets"]
                             and r["simulated"]["proposal_all_pass"]
                             and r["simulated"]["speedup_vs_paper"] > 1.0
                             for r in rows if "simulated" in r),
    }


def _u(d: dict[str, float]) -> str:
    return " / ".join(f"{d[n]:.3g}" for n in NUMBERS)


def markdown(result: dict[str, Any]) -> str:
    """Markdown table of the target sets: plan, uncertainties, station time, speedup."""
    lines = [
        f"Planner on the built-in simulated station ({result['units']} units, seed "
        f"{result['seed']}); uncertainties bias m/s² / scale ppm / misalignment °, worst axis.",
        "",
        "| targets | proposal | planned u | simulated u | station time predicted / "
        "simulated (s) | paper's plan (s) | speedup predicted / simulated | simulated "
        "verdicts |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in result["rows"]:
        p = r["proposal"]
        sim = r.get("simulated")
        plan_text = (f"{p['family']} {p['positions']} pos., {p['samples']} × "
                     f"{p['data_rate_sps']} SPS")
        paper_name = "" if r["paper_is_published_plan"] else " (paper's sweep, dwell fitted)"
        sim_u = _u(sim["proposal"]["u"]) if sim else "—"
        t_sim = f"{sim['proposal']['station_s']:.0f}" if sim else "—"
        paper_t = f"{r['paper']['station_time_s']:.0f}{paper_name}"
        speed_sim = f"{sim['speedup_vs_paper']:.2f}" if sim else "—"
        verdicts = ", ".join(sorted(set(sim["proposal"]["verdicts"].values()))) if sim else "—"
        lines.append(
            f"| {r['targets_name']}: {_u({n: r['targets'][n + '_u'] for n in NUMBERS})} | "
            f"{plan_text} | {_u(p['predicted_u'])} | {sim_u} | "
            f"{p['station_time_s']:.0f} / {t_sim} | {paper_t} | "
            f"{r['predicted_speedup_vs_paper']:.2f} / {speed_sim} | {verdicts} |")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0] if __doc__ else None)
    parser.add_argument("--quick", action="store_true", help="simulate only paper-precision")
    parser.add_argument("--json", action="store_true", help="print the figures as JSON")
    parser.add_argument("--seed", type=int, default=SEED, help="simulation seed")
    parser.add_argument("--check", action="store_true",
                        help="exit 1 when a simulated proposal is not confirmed")
    args = parser.parse_args(argv)
    result = run(args.quick, seed=args.seed)
    print(json.dumps(result, indent=2) if args.json else markdown(result))
    return 1 if args.check and not result["all_confirmed"] else 0


if __name__ == "__main__":
    sys.exit(main())
