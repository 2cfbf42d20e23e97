"""Simulated plates of 3-D assemblies run through the real drivers and the real plate run, and
the passports' numbers set against the simulated truth (shared by the assembly tests and
``benchmarks/bench_assembly.py``)."""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from drivers.registry import build_sim_station
from drivers.sim.station import SimStation
from harness.core.assembly import named_assembly
from harness.station.accept import UnitOutcome, run_plate
from harness.station.build import build_station
from harness.station.canonical import canonical_bytes, sha256_hex
from harness.station.config import load_product_spec, parse_station
from harness.station.preflight import SIM_ASSEMBLY_SPEC
from tests.journal_helpers import new_signer


@dataclass
class PlateRun:
    """One simulated plate: the simulation (its units carry the truth) and each unit's outcome."""

    sim: SimStation
    outcomes: list[UnitOutcome]


def run_assembly_plate(root: Path, *, assembly: str = "orthogonal-4", n_units: int = 2,
                       seed: int = 0, stage: str = "zaber-ascii", runs: int = 4,
                       mountings: Sequence[str] | None = None,
                       holdout: Sequence[Mapping[str, Any]] | None = None,
                       plan: Mapping[str, Any] | None = None,
                       spec: Path = SIM_ASSEMBLY_SPEC, lot: str = "LOT3D",
                       setup: Callable[[SimStation], None] | None = None) -> PlateRun:
    """Acquire one plate of simulated ``assembly`` units and compute their passports (not
    sealed). ``setup`` may change the simulated world before anything moves (a table zero, a
    seat error, the units' truth)."""
    sim = build_sim_station(n_units=n_units, seed=seed, stage=stage, use_pty=False,
                            assembly=named_assembly(assembly))
    if setup is not None:
        setup(sim)
    table = sim.station_table(product_spec=str(spec), reports_dir=str(root), runs=runs,
                              plan=None if plan is None else dict(plan),
                              mountings=mountings, holdout=holdout)
    cfg = parse_station(table, "simulated station", sha256_hex(canonical_bytes(table)), root)
    serials = [u.serial for u in sim.units]
    station = build_station(cfg, serials, operator=sim.operator,
                            operator_name="simulated operator", sim=sim)
    try:
        outcomes = run_plate(station, load_product_spec(cfg.product_spec), serials, lot, root,
                             signer=new_signer(simulated=True))
    finally:
        station.close()
    return PlateRun(sim, outcomes)


def _perpendiculars(s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    helper = np.eye(3)[int(np.argmin(np.abs(s)))]
    e1 = np.cross(s, helper)
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(s, e1)


def z_scores(run: PlateRun) -> list[float]:
    """(estimate − truth)/u of every axis's bias, scale error and the two tilts of its
    direction (the direction's error projected on two perpendiculars of the estimate, each
    with its own u from the axis's (w, c) covariance), over every unit of the plate."""
    z: list[float] = []
    for unit, outcome in zip(run.sim.units, run.outcomes, strict=True):
        block = outcome.passport["assembly"]
        for name, errors in unit.axes.items():
            a = block["axes"][name]
            truth_s = np.array(errors.vectors()[0])
            z.append((a["bias_mps2"] - errors.bias_mps2) / a["bias_mps2_u"])
            z.append((a["scale_error_ppm"] - errors.scale_error * 1e6) / a["scale_error_ppm_u"])
            w = np.array(a["w_code_per_mps2"])
            s = w / np.linalg.norm(w)
            jac = (np.eye(3) - np.outer(s, s)) / np.linalg.norm(w)
            cov_s = jac @ np.array(a["parameter_covariance"])[:3, :3] @ jac.T
            for e in _perpendiculars(s):
                z.append(float(e @ (s - truth_s)) / math.sqrt(float(e @ cov_s @ e)))
    return z


def truth_codes(unit_axes: Mapping[str, Any], order: Sequence[str], k0: Mapping[str, float],
                f_mps2: np.ndarray) -> np.ndarray:
    """Noise-free (unrounded) codes of the true axes at specific forces f (m, 3)."""
    cols = []
    for name in order:
        e = unit_axes[name]
        s = np.array(e.vectors()[0])
        along = f_mps2 @ s
        sensed = along + e.k2_per_mps2 * along**2 + e.bias_mps2
        cols.append(sensed / (k0[name] * (1.0 + e.scale_error)))
    return np.column_stack(cols)
