"""A sealed passport into the results database, after its signature and seal verify.

:func:`ingest_passport` verifies the file as ``harness verify`` does (the trust store given,
merged with the reports root's simulated key), refuses what does not verify, and inserts the
attempt with its axes and checks in one transaction. The passport's digest is UNIQUE: the
insert is ``INSERT … ON CONFLICT (passport_sha256) DO NOTHING``, so a re-ingest, a retry after a
lost reply, or two stations racing leave exactly one row.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from harness.station.attempts import file_name, parse_file_name
from harness.station.keys import TrustStore
from harness.station.results.record import attempt_record

INGESTED, PRESENT, REFUSED = "ingested", "present", "refused"


@dataclass(frozen=True)
class IngestResult:
    """What became of one passport: ``status`` ingested, present (already in the database:
    nothing done) or refused (``why`` says what does not verify)."""

    path: Path
    status: str
    passport_sha256: str = ""
    why: str = ""

    def line(self) -> str:
        if self.status == REFUSED:
            return f"{self.path}: refused: {self.why}"
        if self.status == PRESENT:
            return f"{self.path}: already in the database (nothing done)"
        return f"{self.path}: ingested"


def station_time_s(passport: Path, doc: dict[str, Any]) -> float | None:
    """The end ``t_s`` (station-clock seconds) of the journal beside ``passport``: its last
    ``end`` record; None without a journal or an end."""
    unit, attempt = doc.get("unit"), doc.get("attempt")
    if not isinstance(unit, str) or type(attempt) is not int:
        return None
    journal = passport.parent / file_name(unit, attempt, "journal")
    try:
        with open(journal, "rb") as fh:
            fh.seek(0, 2)
            size = fh.tell()
            fh.seek(max(0, size - 8192))
            tail = fh.read().split(b"\n")
    except OSError:
        return None
    for raw in reversed(tail):
        try:
            rec = json.loads(raw)
        except ValueError:
            continue
        if isinstance(rec, dict) and rec.get("type") == "end":
            t = rec.get("t_s")
            return float(t) if isinstance(t, int | float) and not isinstance(t, bool) else None
    return None


def verified_record(path: Path, trust: TrustStore) -> tuple[dict[str, Any] | None, str,
                                                             str]:
    """(record, passport JSON text, "") of a passport that verifies; (None, "", why) of one
    that does not."""
    from harness.station.verify import verify_passport

    if parse_file_name(path.name) is None or not path.name.endswith(".passport.json"):
        return None, "", "not a passport file name (<unit>[.attempt-N].passport.json)"
    found = verify_passport(path, trust)
    if found.code != 0:
        return None, "", "; ".join(found.problems) or "does not verify"
    try:
        text = path.read_text(encoding="utf-8")
        doc = json.loads(text)
    except (OSError, ValueError) as exc:  # changed since it was verified
        return None, "", f"cannot read ({exc.__class__.__name__})"
    return attempt_record(doc, str(path.resolve()), station_time_s(path, doc)), text, ""


def insert_record(conn: Any, record: dict[str, Any], passport_json: str) -> bool:
    """Insert ``record`` and its axes and checks on ``conn`` (inside its transaction); False
    when a row with its passport digest exists already (nothing written)."""
    from harness.station.results.models import Attempt, AttemptAxis, AttemptCheck

    values = {k: record[k] for k in (
        "unit", "attempt", "resumed", "lot", "product", "spec_sha256", "station_id",
        "simulated", "key_id", "operator", "started_utc_ms", "finished_utc_ms", "verdict",
        "reason", "station_time_s", "retries", "passport_sha256", "passport_path")}
    values.update(limits_json=json.dumps(record["limits"], sort_keys=True),
                  passport_json=passport_json, ingested_utc_ms=int(time.time() * 1000))
    from sqlalchemy import insert
    from sqlalchemy.dialects import postgresql, sqlite

    dialect_insert = postgresql.insert if conn.dialect.name == "postgresql" else sqlite.insert
    stmt = dialect_insert(Attempt).values(**values).on_conflict_do_nothing(
        index_elements=["passport_sha256"]).returning(Attempt.id)
    attempt_id = conn.execute(stmt).scalar_one_or_none()
    if attempt_id is None:
        return False
    axes = []
    for name, a in record["axes"].items():
        d = a["direction"] or [None, None, None]
        axes.append({"attempt_id": attempt_id, "axis": name,
                     **{k: a[k] for k in a if k != "direction"},
                     "direction_x": d[0], "direction_y": d[1], "direction_z": d[2]})
    if axes:
        conn.execute(insert(AttemptAxis), axes)
    checks = [{"attempt_id": attempt_id, "seq": i, **c}
              for i, c in enumerate(record["checks"])]
    if checks:
        conn.execute(insert(AttemptCheck), checks)
    return True


def ingest_passport(engine: Any, path: Path, trust: TrustStore) -> IngestResult:
    """Verify ``path`` and insert it (see the module's docstring). Database errors propagate
    (the caller queues or reports them); what does not verify is refused."""
    record, text, why = verified_record(path, trust)
    if record is None:
        return IngestResult(path, REFUSED, why=why)
    with engine.begin() as conn:
        new = insert_record(conn, record, text)
    return IngestResult(path, INGESTED if new else PRESENT, record["passport_sha256"])


def passport_paths(paths: list[Path]) -> list[Path]:
    """Files as given; a folder as its passports (a reports root as its lots')."""
    out: list[Path] = []
    for p in paths:
        if p.is_dir():
            out += sorted(f for f in p.rglob("*.passport.json")
                          if parse_file_name(f.name) is not None)
        else:
            out.append(p)
    return out
