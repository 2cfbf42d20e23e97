"""Confirming a plan by simulation: a full acceptance of a simulated plate under the plan,
through the real drivers, the journals, the analysis and the passports (what ``harness plan``
prints beside its predictions; it lives with the station builders, which the hardware-free
core does not import).

The simulated plate has the station's number of slots (dual-axis units, as the built-in
simulated station has) on the station's stage kind, with the station's ``[table]`` motion, so
the station time and the passports' pooled uncertainties can be set beside the planner's
predictions.
"""

from __future__ import annotations

import math
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from drivers.registry import build_sim_station
from harness.core.errors import InputError
from harness.core.planner import NUMBERS, Proposal
from harness.core.stationtime import station_minimum
from harness.station.accept import run_plate
from harness.station.build import build_station
from harness.station.canonical import canonical_bytes, sha256_hex
from harness.station.config import ProductSpec, StationConfig, parse_station
from harness.station.journal import read_journal
from harness.station.keys import sim_signer

SIM_STAGE_DRIVERS = ("zaber-ascii", "smc100", "cia402", "manual")
#: (VDD, sensitivity, PGA) of the built-in simulated units' axes
SIM_CHAIN = (5.0, 1.0, 1)
LOT = "PLAN"


@dataclass(frozen=True)
class Simulated:
    """What a simulated acceptance under a plan gave."""

    station_s: float
    minimum_s: float
    #: pooled uncertainty per number, worst axis of the plate, and per "UNIT/AXIS"
    u: dict[str, float]
    u_per_axis: dict[str, dict[str, float]]
    #: the same before the Birge inflation: 1/√Σ(1/uᵢ²) over the runs, what the noise model
    #: and the CRB predict directly
    u_internal_per_axis: dict[str, dict[str, float]]
    verdicts: dict[str, str]
    seed: int
    units: int
    failed_checks: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    def meets(self, targets: dict[str, float]) -> bool:
        return all(self.u[name] <= t for name, t in targets.items())

    def to_dict(self) -> dict[str, Any]:
        return {"station_s": self.station_s, "minimum_s": self.minimum_s,
                "overhead_ratio": self.station_s / self.minimum_s, "u": dict(self.u),
                "u_per_axis": {k: dict(v) for k, v in self.u_per_axis.items()},
                "u_internal_per_axis": {k: dict(v)
                                        for k, v in self.u_internal_per_axis.items()},
                "verdicts": dict(self.verdicts), "seed": self.seed, "units": self.units,
                "failed_checks": list(self.failed_checks), "notes": list(self.notes)}


def simulate(cfg: StationConfig, spec: ProductSpec, proposal: Proposal, *, seed: int = 0,
             units: int | None = None) -> Simulated:
    """Run the acceptance of a simulated plate (``units``, default: the station's slots)
    under ``proposal`` and collect station time, uncertainties and verdicts."""
    n = units if units is not None else len(cfg.slots)
    if not 1 <= n <= 32:
        raise InputError(f"simulated units {n}: expected 1..32")
    notes = []
    chains = {(a.vdd_v, a.sensitivity_v_per_g, a.pga) for s in cfg.slots for a in s.axes}
    if chains - {SIM_CHAIN}:
        notes.append("the simulated units are the built-in ones (5 V, 1 V/g, PGA 1); the "
                     "station's axes differ, so the simulated uncertainties are those of the "
                     "built-in chain")
    driver = str(cfg.stage.get("driver", ""))
    stage = driver if driver in SIM_STAGE_DRIVERS else "zaber-ascii"
    motion = None if cfg.table is None else {
        "min_deg": cfg.table.min_deg, "max_deg": cfg.table.max_deg,
        "max_speed_deg_s": cfg.table.max_speed_deg_s, "accel_deg_s2": cfg.table.accel_deg_s2,
        "in_position_s": cfg.table.in_position_s}
    sim = build_sim_station(n_units=n, seed=seed, stage=stage, use_pty=False, motion=motion)
    serials = [u.serial for u in sim.units]
    try:
        with tempfile.TemporaryDirectory(prefix="harness_plan_") as tmp:
            root = Path(tmp)
            mountings = list(proposal.mountings) if len(set(proposal.mountings)) > 1 else None
            table = sim.station_table(product_spec=str(spec.source), reports_dir=str(root),
                                      runs=proposal.runs, plan=proposal.plan_table(),
                                      data_rate_sps=proposal.design.data_rate_sps,
                                      mountings=mountings)
            sim_cfg = parse_station(table, "simulated station",
                                    sha256_hex(canonical_bytes(table)), root)
            station = build_station(sim_cfg, serials, operator=sim.operator,
                                    operator_name="simulated operator", sim=sim)
            try:
                outcomes = run_plate(station, spec, serials, LOT, root,
                                     signer=sim_signer(root))
            finally:
                station.close()
            ends = []
            for o in outcomes:
                end = read_journal(o.paths.journal).end
                if end is None or end["status"] != "complete":
                    raise InputError(f"simulated acceptance of {o.unit} did not complete: "
                                     f"{o.error}")
                ends.append(float(end["t_s"]))
            minimum = station_minimum(sim_cfg).total_s
    finally:
        sim.close()
    worst = dict.fromkeys(NUMBERS, 0.0)
    per_axis: dict[str, dict[str, float]] = {}
    internal: dict[str, dict[str, float]] = {}
    verdicts: dict[str, str] = {}
    failed: list[str] = []
    for o in outcomes:
        doc = o.passport
        verdicts[o.unit] = str(doc["verdict"])
        for axis, entry in doc["axes"].items():
            pooled = entry["pooled"]
            vals = {name: float(pooled[name + "_u"]) for name in NUMBERS}
            per_axis[f"{o.unit}/{axis}"] = vals
            reps = entry["repeatability"]["parameters"]
            internal[f"{o.unit}/{axis}"] = {
                name: 1.0 / math.sqrt(sum(1.0 / u**2 for u in reps[name]["uncertainties"]))
                for name in NUMBERS}
            for name, v in vals.items():
                worst[name] = max(worst[name], v)
            failed += [f"{o.unit}/{axis}:{c['name']}" for c in entry["checks"]
                       if c["verdict"] != "pass"]
    return Simulated(max(ends), minimum, worst, per_axis, internal, verdicts, seed, n, failed,
                     notes)
