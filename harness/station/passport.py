"""A unit's passport, computed from its journal alone (live runs and ``harness replay`` call the
same function, so their numbers are identical by construction)."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from harness import __version__
from harness.core.analysis import AxisAnalysis, FitOptions, RunData, analyze_axis
from harness.core.errors import HarnessError
from harness.station.assembly_passport import assembly_outcome, journal_assembly
from harness.station.config import ProductSpec, spec_from_text
from harness.station.decision import (
    ON_TARGET_TOLERANCE_DEG,
    Check,
    RunCompleteness,
    analysis_checks,
    compensation_checks,
    completeness_checks,
    leave_one_out,
)
from harness.station.journal import Journal, JournalError

SCHEMA_VERSION = "2.0"
VERDICTS = ("PASS", "FAIL", "ERROR", "INCOMPLETE")


@dataclass(frozen=True)
class AxisData:
    """One axis's rows of every run, rebuilt from the journal."""

    runs: tuple[RunData, ...]
    completeness: tuple[RunCompleteness, ...]


def axis_data(journal: Journal) -> dict[str, AxisData]:
    """Per axis, the mean codes of each position of each completed run (the last attempt of a
    run after a resume), at the read-back table angle."""
    start = journal.start
    axes = start["axes"]
    planned = len(start["plan"]["angles_deg"])
    # held-out blocks (runs after the plan's) are the assembly's, never an axis's fit data
    done = {run: positions for run, (_, positions) in journal.run_positions().items()
            if run < int(start["plan"]["runs"])}
    mountings = start["plan"]["mountings"]
    out: dict[str, AxisData] = {}
    for name, ax in axes.items():
        runs: list[RunData] = []
        comp: list[RunCompleteness] = []
        for run, positions in done.items():
            mounting = mountings[run % len(mountings)]
            angles, codes, stds, ts = [], [], [], []
            saturated = off = 0
            for p in positions:
                ch = p["channels"][name]
                angles.append(float(p["readback_deg"]))
                codes.append(float(ch["mean"]))
                stds.append(float(ch["std"]) / math.sqrt(ch["n"]) if ch["n"] > 1 else 0.0)
                ts.append(float(p["t_s"]))
                saturated += int(ch["saturated"])
                off += abs(float(p["readback_deg"]) - float(p["commanded_deg"])) > \
                    ON_TARGET_TOLERANCE_DEG
            comp.append(RunCompleteness(run + 1, planned, len(positions), saturated, off))
            runs.append(RunData(run=run + 1, angle_deg=angles, code=codes,
                                phase_deg=float(ax["phase_deg"][mounting]),
                                t_s=[t - ts[0] for t in ts] if ts else None,
                                mounting=mounting))
        out[name] = AxisData(tuple(runs), tuple(comp))
    return out


def spec_from_journal(journal: Journal) -> ProductSpec:
    """The product spec parsed from the journal's copy of its text, the hash recomputed: a
    journal whose text and hashes disagree does not yield a passport."""
    start = journal.start
    text = start["spec"].get("text")
    if not isinstance(text, str):
        raise JournalError(journal.path, 1, "the start record has no product spec text")
    try:
        spec = spec_from_text(text, "the journal's product spec")
    except HarnessError as exc:
        raise JournalError(journal.path, 1, str(exc)) from None
    if spec.sha256 != start["hashes"].get("product_spec") or \
            spec.sha256 != start["spec"].get("sha256"):
        raise JournalError(journal.path, 1, "the product spec's text does not match its hash "
                           "(edited limits?)")
    return spec


def verdict_from_checks(doc: Mapping[str, Any]) -> str | None:
    """What a sealed passport's own checks allow its verdict to be; None when consistent. A
    PASS needs every axis fitted and every check passed; a FAIL a failed check or an axis
    the fit refused; ERROR and INCOMPLETE claim nothing about the unit."""
    verdict = doc.get("verdict")
    if verdict not in ("PASS", "FAIL"):
        return None
    axes = doc.get("axes")
    if not isinstance(axes, dict) or not axes:
        return f"verdict {verdict} without axes"
    failed = [f"{name}:{c.get('name')}" for name, ax in axes.items()
              for c in (ax.get("checks") or [])
              if isinstance(c, dict) and c.get("verdict") != "pass"]
    block = doc.get("assembly")
    if isinstance(block, dict):
        failed += [f"assembly:{c.get('name')}" for c in (block.get("checks") or [])
                   if not isinstance(c, dict) or c.get("verdict") != "pass"]
    unfitted = [name for name, ax in axes.items()
                if "compensation" not in ax and "fit3d" not in ax]
    if verdict == "PASS" and failed:
        return f"verdict PASS contradicts failed check {failed[0]}"
    if verdict == "PASS" and unfitted:
        return f"verdict PASS, but axis {unfitted[0]} has no fit"
    if verdict == "PASS" and any(not ax.get("checks") for ax in axes.values()):
        return "verdict PASS, but an axis has no checks"
    if verdict == "FAIL" and not failed and not unfitted:
        return "verdict FAIL, but every check passed"
    return None


def _verdict(journal: Journal, checks: Sequence[Check], error: str | None) -> tuple[str, str]:
    end = journal.end
    if end is None:
        return "INCOMPLETE", "run interrupted (journal has no end record)"
    if end["status"] == "aborted":
        return "INCOMPLETE", str(end.get("message") or "run aborted")
    if end["status"] == "error":
        return "ERROR", str(end.get("message") or "hardware or software fault")
    failed = [f"{c.axis}:{c.name}" for c in checks if not c.passed]
    if failed:  # the named checks first: they say what is wrong with the unit
        tail = f"; {error}" if error is not None else ""
        return "FAIL", "failed checks: " + ", ".join(failed) + tail
    if error is not None:
        return "FAIL", error
    return "PASS", "every check passed"


def build_passport(journal: Journal, *, journal_sha256: str, finished_utc_ms: int,
                   extra_events: Sequence[Mapping[str, Any]] = ()) -> dict[str, Any]:
    """The unsealed passport document of the unit whose journal this is."""
    start = journal.start
    spec = spec_from_journal(journal)
    g = float(start["station"]["g_mps2"])
    data = axis_data(journal)
    axes_out: dict[str, Any] = {}
    all_checks: list[Check] = []
    error: str | None = None
    complete = journal.end is not None and journal.end["status"] == "complete"
    assembly = journal_assembly(journal)
    block: dict[str, Any] | None = None
    if assembly is not None:
        outcome = assembly_outcome(journal, assembly, spec, g, complete)
        axes_out, all_checks, error, block = (outcome.axes, outcome.checks, outcome.error,
                                              outcome.block)
    for name, ax in ({} if assembly is not None else start["axes"]).items():
        d = data[name]
        checks = completeness_checks(name, d.completeness, int(start["plan"]["runs"]))
        entry: dict[str, Any] = {"k0_mps2_per_code": ax["k0_mps2_per_code"]}
        if d.runs and complete:
            opts = FitOptions(k0_mps2_per_code=float(ax["k0_mps2_per_code"]), g_mps2=g,
                              tolerance_u=spec.convergence_tolerance_u)
            try:
                analysis = analyze_axis(name, d.runs, opts)
            except HarnessError as exc:
                error = str(exc)  # names the axis and run already
            else:
                checks += analysis_checks(name, analysis, spec)
                loo = leave_one_out(d.runs, analysis, opts)
                checks += compensation_checks(name, loo, spec)
                entry.update(_axis_entry(analysis, opts))
                for run_entry, rd in zip(entry["runs"], d.runs, strict=True):
                    run_entry["angle_deg"] = [float(x) for x in rd.angle_deg]
                    # the per-position mean codes: a report plots the raw data it was fitted to
                    run_entry["code"] = [float(x) for x in rd.code]
                entry["compensation"]["leave_one_out"] = [c.to_dict() for c in loo]
        entry["checks"] = [c.to_dict() for c in checks]
        axes_out[name] = entry
        all_checks += checks
    verdict, reason = _verdict(journal, all_checks, error)
    events = [r for r in journal.records if r["type"] == "event"] + list(extra_events)
    return _clean_doc({
        "schema_version": SCHEMA_VERSION,
        "unit": start["unit"],
        "lot": start["lot"],
        "attempt": start["attempt"],
        # a continued journal's passports are named by it (<unit>.resumed-K.passport.json)
        "resumed": sum(1 for r in journal.records
                       if r["type"] == "event" and r.get("kind") == "resume"),
        "product": spec.product,
        "verdict": verdict,
        "verdict_reason": reason,
        "axes": axes_out,
        **({} if block is None else {"assembly": block}),
        "station": {
            "id": start["station"]["id"],
            "g_mps2": g,
            "g_source": start["station"]["g_source"],
            "instruments": start["station"]["instruments"],
            "operator": start["station"]["operator"],
            "simulated": bool(start["station"].get("simulated", False)),
        },
        "plan": start["plan"],
        "spec": {**spec.to_dict(), "text": spec.text},
        "events": events,
        "traceability": {
            "software_version": start["software"]["version"],
            "git_revision": start["software"]["git_revision"],
            "replayed_by": __version__,
            "station_config_sha256": start["hashes"]["station_config"],
            "product_spec_sha256": spec.sha256,
            "journal_sha256": journal_sha256,
            "journal_records": len(journal.records),
            # bounded retries the drivers recovered over the whole acquisition
            "retries": None if journal.end is None else journal.end.get("retries"),
            "started_utc_ms": start["utc_ms"],
            "finished_utc_ms": finished_utc_ms,
            "method": "exact",
        },
    })


def _clean_doc(doc: dict[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = _clean(doc)
    return out


def _clean(obj: Any) -> Any:
    """JSON-safe copy: numpy scalars to Python, non-finite floats to None."""
    if isinstance(obj, dict):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_clean(v) for v in obj]
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def _axis_entry(a: AxisAnalysis, opts: FitOptions) -> dict[str, Any]:
    d = a.to_dict(traces=True)
    pooled = a.pooled
    return _clean_doc({
        "runs": d["runs"],
        "pooled": d["pooled"],
        "repeatability": d["repeatability"],
        "convergence": d["convergence"],
        "design": d["design"],
        "misalignment_measures": a.fits[0].misalignment_measures,
        # the joint fit of a reversal plan: table zero, face and sensor as far as identified
        **({"reversal": d["reversal"]} if "reversal" in d else {}),
        "compensation": {
            "model": "a = g·sin(asin((k·N − bias)/g) − misalignment)",
            "bias_mps2": pooled["bias_mps2"],
            "scale_mps2_per_code": pooled["scale_mps2_per_code"],
            "misalignment_deg": pooled["misalignment_deg"],
            "g_mps2": opts.g_mps2,
        },
    })
