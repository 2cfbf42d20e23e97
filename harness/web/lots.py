"""The lots of a reports folder as the operator station lists them: the interrupted ones it can
resume, read from each lot's signed manifest and its files (the same reading ``harness accept
--resume`` makes), and the recent ones with their units' current verdicts, from the results
database when there is one (every station of a line that shares it), else from the
manifests."""

from __future__ import annotations

import datetime as dt
from collections import Counter
from pathlib import Path
from typing import Any

from harness.core.errors import HarnessError
from harness.station.attempts import plan_unit
from harness.station.manifest import MANIFEST_NAME, ManifestError, read_manifest

#: Recent lots listed.
RECENT = 10


def _lot_folders(reports: Path) -> list[Path]:
    try:
        folders = [p for p in reports.iterdir() if p.is_dir() and (p / MANIFEST_NAME).exists()]
    except OSError:
        return []
    return sorted(folders, key=lambda p: p.stat().st_mtime, reverse=True)


def resumable_lots(reports: Path) -> list[dict[str, Any]]:
    """Lots whose units' latest attempts ``--resume`` would continue or seal, newest first:
    ``lot`` and ``units`` (plate order, as the manifest first lists them)."""
    out = []
    for folder in _lot_folders(reports):
        try:
            manifest = read_manifest(folder)
            units = list(dict.fromkeys(str(e["unit"]) for e in manifest.lines))
        except (ManifestError, OSError, KeyError):
            continue
        pending = []
        for unit in units:
            try:
                start = plan_unit(folder, folder.name, unit, True, manifest.latest(unit))
            except (HarnessError, OSError):
                continue
            if start.action in ("resume", "seal"):
                pending.append(unit)
        if pending:
            out.append({"lot": folder.name, "units": pending})
    return out


def recent_lots(reports: Path, most: int = RECENT) -> list[dict[str, Any]]:
    """The latest lots with the count of their units' current verdicts, newest first."""
    out = []
    for folder in _lot_folders(reports)[:most]:
        try:
            manifest = read_manifest(folder)
        except (ManifestError, OSError):
            continue
        latest: dict[str, tuple[int, str]] = {}
        for e in manifest.lines:
            if e.get("event") == "sealed":
                key = (int(e["attempt"]), str(e["passport"]))
                if str(e["unit"]) not in latest or key[0] >= latest[str(e["unit"])][0]:
                    latest[str(e["unit"])] = (key[0], str(e.get("verdict", "")))
        counts = Counter(v for _, v in latest.values())
        stamp = dt.datetime.fromtimestamp(folder.stat().st_mtime, dt.UTC)
        out.append({"lot": folder.name, "started_utc": stamp.strftime("%Y-%m-%dT%H:%M:%SZ"),
                    "units": len({str(e["unit"]) for e in manifest.lines}),
                    "pass": counts["PASS"], "fail": counts["FAIL"], "error": counts["ERROR"],
                    "incomplete": counts["INCOMPLETE"],
                    "page": f"/reports/{folder.name}/index.html"
                    if (folder / "index.html").exists() else None})
    return out


def recent_lots_db(url: str, station_id: str, most: int = RECENT) -> list[dict[str, Any]] | None:
    """The station's latest lots in the results database at ``url`` with the count of their
    units' current verdicts (each unit's highest attempt, its latest passport), newest first;
    None when there is no database to read (an SQLite file not made yet, a server away)."""
    if url.startswith("sqlite:///") and not Path(url.removeprefix("sqlite:///")).is_file():
        return None
    from sqlalchemy import func, select

    from harness.station.results.db import make_engine
    from harness.station.results.models import Attempt

    engine = make_engine(url)
    try:
        with engine.connect() as conn:
            started = func.max(Attempt.started_utc_ms)
            lots = conn.execute(select(Attempt.lot, started)
                                .where(Attempt.station_id == station_id)
                                .group_by(Attempt.lot).order_by(started.desc())
                                .limit(most)).all()
            rows = conn.execute(select(Attempt.lot, Attempt.unit, Attempt.attempt,
                                       Attempt.resumed, Attempt.verdict)
                                .where(Attempt.station_id == station_id,
                                       Attempt.lot.in_([lot for lot, _ in lots]))).all()
    except Exception:  # any database failure: the manifests still say it
        return None
    finally:
        engine.dispose()
    current: dict[tuple[str, str], tuple[int, int, str]] = {}
    for lot, unit, attempt, resumed, verdict in rows:
        key = (int(attempt), int(resumed))
        if (lot, unit) not in current or key >= current[(lot, unit)][:2]:
            current[(lot, unit)] = (*key, str(verdict))
    out = []
    for lot, ms in lots:
        counts = Counter(v for (lt, _), (_, _, v) in current.items() if lt == lot)
        out.append({"lot": lot, "started_utc": None if ms is None else dt.datetime.fromtimestamp(
                        ms / 1000, dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
                    "units": sum(counts.values()), "pass": counts["PASS"],
                    "fail": counts["FAIL"], "error": counts["ERROR"],
                    "incomplete": counts["INCOMPLETE"], "page": None, "source": "database"})
    return out
