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
from harness.station.gcpause import collector_paused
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


#: ``direction`` is stored as three columns: x in its place among the axis numbers, y and z
#: after them
_AXIS_COLUMNS = tuple("direction_x" if n == "direction" else n for n in AXIS_NUMBERS)
_CHECK_FIELDS = ("axis", "name", "value", "limit", "verdict")


#: rows fetched at a time: far cheaper than one by one, and only a chunk's row objects are
#: held at once beside the records they become
_CHUNK_ROWS = 10_000


def _rows(conn: Any, query: Any) -> Iterator[Any]:
    """The query's rows, fetched :data:`_CHUNK_ROWS` at a time."""
    for chunk in conn.execute(query).partitions(_CHUNK_ROWS):
        yield from chunk


def _filtered(filters: Filters) -> bool:
    return filters != Filters()


def _attempt_records(conn: Any, filters: Filters) -> dict[int, dict[str, Any]]:
    """The matching attempts' records by row id (axes and checks still empty), in the query's
    order."""
    from sqlalchemy import select

    from harness.station.results.models import Attempt

    c = Attempt.__table__.c
    # the stored passport stays in the database: a query reads the record's numbers
    q = select(c.id, c.limits_json, *(c[k] for k in ATTEMPT_FIELDS))
    if _filtered(filters):
        q = q.where(c.id.in_(select(_select(filters).subquery().c.id)))
    q = q.order_by(c.started_utc_ms, c.unit, c.attempt, c.resumed, c.id)
    i_sim = ATTEMPT_FIELDS.index("simulated")
    # every attempt of a spec carries the same limits text: parse each text once; each record
    # gets its own copy (a record is the caller's to change), a flat object's by one dict copy
    parsed: dict[str, tuple[Any, bool]] = {}
    records: dict[int, dict[str, Any]] = {}
    for row in _rows(conn, q):
        rec = dict(zip(ATTEMPT_FIELDS, row[2:], strict=True))
        rec["simulated"] = bool(row[2 + i_sim])
        text = row[1]
        known = parsed.get(text)
        if known is None:
            value = json.loads(text)
            known = parsed[text] = (value, isinstance(value, dict) and not any(
                isinstance(v, (dict, list)) for v in value.values()))
        rec["limits"] = dict(known[0]) if known[1] else json.loads(text)
        rec["axes"], rec["checks"] = {}, []
        records[row[0]] = rec
    return records


def _add_axes(conn: Any, filters: Filters, records: dict[int, dict[str, Any]]) -> None:
    """Each attempt's axes, in the order they were stored."""
    from sqlalchemy import select

    from harness.station.results.models import AttemptAxis

    c = AttemptAxis.__table__.c
    q = select(c.attempt_id, c.axis, *(c[n] for n in _AXIS_COLUMNS), c.direction_y,
               c.direction_z)
    if _filtered(filters):
        q = q.where(c.attempt_id.in_(select(_select(filters).subquery().c.id)))
    # the primary key's order: no sort in the database, and within an attempt the same order
    # as (attempt_id, id)
    q = q.order_by(c.id)
    axes_of = {aid: rec["axes"] for aid, rec in records.items()}
    for row in _rows(conn, q):
        axes = axes_of.get(row[0])
        if axes is None:  # a row of an attempt the selection does not hold
            continue
        # the names end before direction_y and _z: they join direction_x below
        entry = dict(zip(AXIS_NUMBERS, row[2:], strict=False))
        dx = entry["direction"]
        if dx is not None:
            entry["direction"] = [dx, row[-2], row[-1]]
        axes[row[1]] = entry


def _add_checks(conn: Any, filters: Filters, records: dict[int, dict[str, Any]]) -> None:
    """Each attempt's checks, in the passport's order."""
    from sqlalchemy import select

    from harness.station.results.models import AttemptCheck

    c = AttemptCheck.__table__.c
    q = select(c.attempt_id, *(c[k] for k in _CHECK_FIELDS))
    if _filtered(filters):
        q = q.where(c.attempt_id.in_(select(_select(filters).subquery().c.id)))
    q = q.order_by(c.attempt_id, c.seq)
    checks_of = {aid: rec["checks"] for aid, rec in records.items()}
    for row in _rows(conn, q):
        checks = checks_of.get(row[0])
        if checks is not None:
            checks.append(dict(zip(_CHECK_FIELDS, row[1:], strict=True)))


def query_attempts(engine: Any, filters: Filters = Filters()) -> list[dict[str, Any]]:
    """The attempt records that match, ordered by start time, unit and attempt. One query per
    table, joined here by the attempt's row id; without filters the axes and checks are read
    whole (a selection by the attempts' ids would cost a lookup per row)."""
    with engine.connect() as conn, collector_paused():
        records = _attempt_records(conn, filters)
        _add_axes(conn, filters, records)
        _add_checks(conn, filters, records)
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
