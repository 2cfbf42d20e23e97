"""Attempts back out of the results database: filtered, as attempt records (the list
``harness db query --json`` prints), as a text table, or as the CSV of docs/results.md (one row
per attempt and axis, for MES import)."""

from __future__ import annotations

import csv
import datetime as dt
import io
import json
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

from harness.core.errors import InputError
from harness.station.results.record import ATTEMPT_FIELDS, AXIS_NUMBERS

#: CSV columns: the attempt's fields, the axis, its numbers (direction as three columns).
CSV_COLUMNS: tuple[str, ...] = (
    *ATTEMPT_FIELDS, "axis",
    *(n for n in AXIS_NUMBERS if n != "direction"), "direction_x", "direction_y",
    "direction_z", "checks_failed")


@dataclass(frozen=True)
class Filters:
    """What ``harness db query`` selects; None: any. ``since_utc_ms``/``until_utc_ms`` bound
    the attempt's start (inclusive), UTC milliseconds."""

    unit: str | None = None
    lot: str | None = None
    product: str | None = None
    station: str | None = None
    verdict: str | None = None
    since_utc_ms: int | None = None
    until_utc_ms: int | None = None


def parse_date_ms(value: str, option: str, *, end: bool = False) -> int:
    """An ISO 8601 date or date-time as UTC milliseconds (a time without zone is UTC; a bare
    date with ``end`` is the end of that day)."""
    try:
        if len(value) == 10:
            day = dt.datetime.combine(dt.date.fromisoformat(value), dt.time(),
                                      tzinfo=dt.UTC)
            t = day + dt.timedelta(days=1) - dt.timedelta(milliseconds=1) if end else day
        else:
            t = dt.datetime.fromisoformat(value.replace("Z", "+00:00"))
            if t.tzinfo is None:
                t = t.replace(tzinfo=dt.UTC)
    except ValueError:
        raise InputError(f"{option} {value!r}: expected an ISO 8601 date (2026-12-18) or "
                         "date-time (2026-12-18T08:00:00Z)") from None
    return int(t.timestamp() * 1000)


def _select(filters: Filters) -> Any:
    from sqlalchemy import select

    from harness.station.results.models import Attempt

    q = select(Attempt.id)
    for column, value in ((Attempt.unit, filters.unit), (Attempt.lot, filters.lot),
                          (Attempt.product, filters.product),
                          (Attempt.station_id, filters.station),
                          (Attempt.verdict, filters.verdict)):
        if value is not None:
            q = q.where(column == value)
    if filters.since_utc_ms is not None:
        q = q.where(Attempt.started_utc_ms >= filters.since_utc_ms)
    if filters.until_utc_ms is not None:
        q = q.where(Attempt.started_utc_ms <= filters.until_utc_ms)
    return q


def query_attempts(engine: Any, filters: Filters = Filters()) -> list[dict[str, Any]]:
    """The attempt records that match, ordered by start time, unit and attempt."""
    from sqlalchemy import select

    from harness.station.results.models import Attempt, AttemptAxis, AttemptCheck

    ids = _select(filters).subquery()
    with engine.connect() as conn:
        # the stored passport stays in the database: a query reads the record's numbers
        columns = [c for c in Attempt.__table__.c if c.name != "passport_json"]
        rows = conn.execute(select(*columns).where(Attempt.id.in_(select(ids.c.id)))
                            .order_by(Attempt.started_utc_ms, Attempt.unit,
                                      Attempt.attempt, Attempt.resumed, Attempt.id)).mappings()
        records: dict[int, dict[str, Any]] = {}
        for r in rows:
            rec = {k: r[k] for k in ATTEMPT_FIELDS}
            rec["simulated"] = bool(rec["simulated"])
            rec["limits"] = json.loads(r["limits_json"])
            rec["axes"], rec["checks"] = {}, []
            records[r["id"]] = rec
        for a in conn.execute(select(AttemptAxis.__table__)
                              .where(AttemptAxis.attempt_id.in_(select(ids.c.id)))
                              .order_by(AttemptAxis.attempt_id, AttemptAxis.id)).mappings():
            d = [a["direction_x"], a["direction_y"], a["direction_z"]]
            records[a["attempt_id"]]["axes"][a["axis"]] = {
                n: (None if d[0] is None else d) if n == "direction" else a[n]
                for n in AXIS_NUMBERS}
        for c in conn.execute(select(AttemptCheck.__table__)
                              .where(AttemptCheck.attempt_id.in_(select(ids.c.id)))
                              .order_by(AttemptCheck.attempt_id, AttemptCheck.seq)).mappings():
            records[c["attempt_id"]]["checks"].append(
                {k: c[k] for k in ("axis", "name", "value", "limit", "verdict")})
    return list(records.values())


def count_attempts(engine: Any) -> int:
    from sqlalchemy import func, select

    from harness.station.results.models import Attempt

    with engine.connect() as conn:
        return int(conn.execute(select(func.count()).select_from(Attempt)).scalar_one())


def _utc(ms: int | None) -> str:
    if ms is None:
        return "-"
    return dt.datetime.fromtimestamp(ms / 1000, dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ")


def table_lines(records: list[dict[str, Any]]) -> Iterator[str]:
    """A text table, one line per attempt."""
    head = ("unit", "attempt", "lot", "station", "verdict", "started (UTC)", "station time",
            "passport")
    rows = [(r["unit"], str(r["attempt"]) + (f" (resumed {r['resumed']})" if r["resumed"]
                                             else ""),
             r["lot"], r["station_id"], r["verdict"], _utc(r["started_utc_ms"]),
             "-" if r["station_time_s"] is None else f"{r['station_time_s']:.1f} s",
             r["passport_path"]) for r in records]
    widths = [max(len(h), *(len(row[i]) for row in rows)) if rows else len(h)
              for i, h in enumerate(head)]
    for row in (head, *rows):
        yield "  ".join(v.ljust(w) for v, w in zip(row, widths, strict=True)).rstrip()
    yield f"{len(rows)} attempt{'s' if len(rows) != 1 else ''}"


def csv_rows(records: list[dict[str, Any]]) -> Iterator[dict[str, Any]]:
    """One row per attempt and axis (an attempt without axes: one row, axis empty)."""
    for r in records:
        failed = ";".join(f"{c['axis'] or 'assembly'}:{c['name']}" for c in r["checks"]
                          if c["verdict"] != "pass")
        base = {k: r[k] for k in ATTEMPT_FIELDS}
        for name, a in (r["axes"].items() or [("", dict.fromkeys(AXIS_NUMBERS))]):
            d = a.get("direction") or [None, None, None]
            yield {**base, "axis": name, **{k: a.get(k) for k in AXIS_NUMBERS
                                            if k != "direction"},
                   "direction_x": d[0], "direction_y": d[1], "direction_z": d[2],
                   "checks_failed": failed}


def csv_text(records: list[dict[str, Any]]) -> str:
    out = io.StringIO()
    w = csv.DictWriter(out, fieldnames=list(CSV_COLUMNS), lineterminator="\n")
    w.writeheader()
    for row in csv_rows(records):
        w.writerow({k: "" if v is None else str(v).lower() if isinstance(v, bool) else
                    repr(v) if isinstance(v, float) else v for k, v in row.items()})
    return out.getvalue()


def json_text(records: list[dict[str, Any]]) -> str:
    return json.dumps(records, indent=1, allow_nan=False) + "\n"
