"""The lots of a reports folder as the operator station lists them: the interrupted ones it can
resume and the recent ones with their verdicts, read from each lot's signed manifest and its
files (the same reading ``harness accept --resume`` makes), or from the results database."""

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


def _plate(folder: Path) -> list[str]:
    manifest = read_manifest(folder)
    return list(dict.fromkeys(str(e["unit"]) for e in manifest.lines))


def resumable_lots(reports: Path) -> list[dict[str, Any]]:
    """Lots whose units' latest attempts ``--resume`` would continue or seal, newest first:
    ``lot`` and ``units`` (plate order, as the manifest first lists them)."""
    out = []
    for folder in _lot_folders(reports):
        try:
            units = _plate(folder)
        except (ManifestError, OSError, KeyError):
            continue
        pending = []
        for unit in units:
            try:
                start = plan_unit(folder, folder.name, unit, True,
                                  read_manifest(folder).latest(unit))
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
