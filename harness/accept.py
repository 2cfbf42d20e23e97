"""One acceptance of a plate: journals, acquisition, passports. Used by the pytest plugin (and so
by ``harness accept``); ``harness replay`` uses :func:`passport_for_journal` alone."""

from __future__ import annotations

import subprocess
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from harness import __version__
from harness.acquisition import AcquisitionError, ProgressFn, Station, run_acquisition
from harness.canonical import file_sha256
from harness.config import ProductSpec, check_name
from harness.errors import HarnessError, InputError
from harness.journal import Journal, JournalError, JournalWriter, read_journal
from harness.passport import build_passport
from harness.seal import StorageError


@dataclass(frozen=True)
class UnitPaths:
    """Where a unit's records go: ``<reports>/<lot>/<unit>.{journal.jsonl,passport.json,html}``."""

    folder: Path
    unit: str

    @property
    def journal(self) -> Path:
        return self.folder / f"{self.unit}.journal.jsonl"

    @property
    def passport(self) -> Path:
        return self.folder / f"{self.unit}.passport.json"

    @property
    def html(self) -> Path:
        return self.folder / f"{self.unit}.html"


def unit_paths(reports_dir: Path, lot: str, unit: str) -> UnitPaths:
    """Checked paths: serial and lot match the strict pattern before anything touches the disk,
    and the result stays inside the reports folder."""
    check_name("unit serial", unit)
    check_name("lot", lot)
    root = reports_dir.resolve()
    folder = (root / lot).resolve()
    if folder.parent != root:
        raise InputError(f"lot {lot!r}: would leave the reports folder")
    return UnitPaths(folder, unit)


def git_revision() -> str:
    """The source tree's git revision, or "" outside a checkout (an installed package)."""
    here = Path(__file__).resolve().parent
    try:
        out = subprocess.run(["git", "-C", str(here), "rev-parse", "HEAD"], capture_output=True,
                             text=True, timeout=5, check=False)
    except (OSError, subprocess.SubprocessError):
        return ""
    return out.stdout.strip() if out.returncode == 0 else ""


def start_record(station: Station, unit: str, lot: str, spec: ProductSpec) -> dict[str, Any]:
    """Everything a replay needs besides the samples: station, chain, plan, spec content."""
    cfg = station.config
    axes = {c.axis.name: {
        "address": c.axis.address, "data_rate_sps": c.axis.data_rate_sps, "pga": c.axis.pga,
        "vdd_v": c.axis.vdd_v, "sensitivity_v_per_g": c.axis.sensitivity_v_per_g,
        "phase_deg": dict(c.axis.phase_deg), "k0_mps2_per_code": c.axis.k0_mps2_per_code,
    } for c in station.channels if c.unit == unit}
    return {
        "unit": unit,
        "lot": lot,
        "station": {"id": cfg.station_id, "g_mps2": cfg.g_mps2, "g_source": cfg.g_source,
                    "instruments": station.instruments(unit), "operator": station.operator_name},
        "software": {"version": __version__, "git_revision": git_revision()},
        "hashes": {"station_config": cfg.sha256, "product_spec": spec.sha256},
        "plan": {"kind": cfg.plan.kind, "angles_deg": list(cfg.plan.angles_deg),
                 "samples": cfg.plan.samples, "settle_s": cfg.plan.settle_s, "runs": cfg.runs,
                 "mountings": list(cfg.mountings)},
        "axes": axes,
        "spec": {"content": spec.content, "sha256": spec.sha256, "source": spec.source},
        "utc_ms": int(time.time() * 1000),
    }


@dataclass
class UnitOutcome:
    """What the acceptance produced for one unit (the passport not yet sealed)."""

    unit: str
    paths: UnitPaths
    passport: dict[str, Any]
    status: str
    error: str | None = None


def passport_for_journal(path: Path, *, allow_torn_tail: bool = False) -> dict[str, Any]:
    """Recompute a unit's (unsealed) passport from its journal file alone."""
    journal = read_journal(path, allow_torn_tail=allow_torn_tail)
    return build_passport(journal, journal_sha256=file_sha256(path),
                          finished_utc_ms=_finished_ms(journal))


def _finished_ms(journal: Journal) -> int:
    end = journal.end
    return int(end["utc_ms"]) if end is not None else int(journal.start["utc_ms"])


def _open_journal(station: Station, unit: str, paths: UnitPaths, lot: str, spec: ProductSpec,
                  resume: bool) -> tuple[JournalWriter, list[int]]:
    if resume and paths.journal.exists():
        writer, journal = JournalWriter.resume(paths.journal)
        start = journal.start
        if start["hashes"]["station_config"] != station.config.sha256:
            writer.close()
            raise InputError(f"{paths.journal}: station configuration changed since the "
                             "interrupted run; cannot resume")
        if start["hashes"]["product_spec"] != spec.sha256:
            writer.close()
            raise InputError(f"{paths.journal}: product spec changed; cannot resume")
        writer.append("event", kind="resume", device="harness",
                      message=f"resumed after {len(journal.completed_runs())} completed runs",
                      t_s=station.clock.now())
        writer.sync()
        return writer, journal.completed_runs()
    if paths.journal.exists():
        raise InputError(f"{paths.journal}: exists already; use --resume to continue it or "
                         "another lot")
    return JournalWriter.create(paths.journal, start_record(station, unit, lot, spec)), []


def run_plate(station: Station, spec: ProductSpec, units: Sequence[str], lot: str,
              reports_dir: Path, *, resume: bool = False, progress: ProgressFn | None = None
              ) -> list[UnitOutcome]:
    """Acquire every unit of the plate and compute its passport from its journal."""
    paths = {u: unit_paths(reports_dir, lot, u) for u in units}
    if not reports_dir.is_dir():
        raise StorageError(f"reports folder {reports_dir}: does not exist")
    folder = next(iter(paths.values())).folder
    try:
        folder.mkdir(exist_ok=True)
    except OSError as exc:
        raise StorageError(f"{folder}: cannot create ({exc.strerror})") from None
    writers: dict[str, JournalWriter] = {}
    completed: dict[str, list[int]] = {}
    try:
        for u in units:
            writers[u], completed[u] = _open_journal(station, u, paths[u], lot, spec, resume)
    except OSError as exc:
        for w in writers.values():
            w.close()
        raise StorageError(f"{folder}: cannot write journals ({exc.strerror})") from None
    except (HarnessError, JournalError):
        for w in writers.values():
            w.close()
        raise
    status, error = "complete", None
    try:
        run_acquisition(station, writers, completed_runs=completed, progress=progress)
    except AcquisitionError as exc:
        status, error = exc.status, str(exc)
    except OSError as exc:
        raise StorageError(f"{folder}: journal write failed ({exc.strerror})") from None
    outcomes = []
    for u in units:
        doc = passport_for_journal(paths[u].journal)
        outcomes.append(UnitOutcome(u, paths[u], doc, status, error))
    return outcomes
