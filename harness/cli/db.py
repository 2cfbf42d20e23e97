"""``harness db``: the results database (docs/results.md). ``init`` migrates it to the
schema's head, ``ingest`` verifies and adds passports, ``sync`` uploads what waits in the lots'
queues, ``query`` and ``export`` read attempts back. Every sub-command takes ``--db URL``
(default: ``HARNESS_DB``, else the station file's ``[results] url``, else the SQLite file of
``--reports-dir``, itself defaulting as ``harness accept`` does: the station file's
``reports_dir``, else ``./reports``) and the station file as ``--station-file FILE``
(``--station FILE`` too where ``--station`` is not the station-id filter of ``query`` and
``export``)."""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from harness.core.errors import HarnessError, InputError


class DatabaseError(HarnessError):
    """The results database could not be reached or written (exit 2)."""


def register(sub: Any) -> None:
    p = sub.add_parser("db", help="the results database: init, ingest, sync, query, export",
                       description="Every sealed attempt as rows of one database (an SQLite "
                                   "file by default, PostgreSQL for a line of stations). "
                                   "Exit 0 done, 1 a passport refused or still waiting, 2 a "
                                   "usage error or a database not reached.")
    cmds = p.add_subparsers(dest="db_command", required=True, metavar="COMMAND")

    i = cmds.add_parser("init", help="create or migrate the schema (alembic upgrade head)",
                        description="Create the results schema, or migrate it to the newest "
                                    "revision; a database at the newest revision is left as "
                                    "it is.")
    _common(i)
    _station_file(i)
    i.set_defaults(func=run_init)

    g = cmds.add_parser("ingest", help="verify passports and add them",
                        description="Verify each passport (signature, seal, names, verdict "
                                    "and spec, as harness verify does) and add it; refuse "
                                    "what does not verify (one line each). A passport in the "
                                    "database already is left as it is. Exit 1 when any is "
                                    "refused.")
    g.add_argument("paths", nargs="+", type=Path, metavar="PATH",
                   help="a passport, a lot folder or a reports root (their passports)")
    _common(g)
    _station_file(g)
    _trusted_keys(g)
    g.set_defaults(func=run_ingest)

    s = cmds.add_parser("sync", help="upload the passports waiting in the lots' queues",
                        description="Upload every passport waiting in the results.queue.jsonl "
                                    "of the reports root's lots (written by harness accept "
                                    "while the database was away); each uploaded entry is "
                                    "marked done. Exit 1 when any is refused or still waits.")
    _common(s)
    _station_file(s)
    _trusted_keys(s)
    s.set_defaults(func=run_sync)

    q = cmds.add_parser("query", help="attempts as a table, CSV or JSON",
                        description="The attempts that match every filter given, by start "
                                    "time: a table, --csv (one row per attempt and axis) or "
                                    "--json (a list of attempt records, docs/results.md).")
    _common(q)
    _station_file(q, filtered=True)
    _filters(q)
    out = q.add_mutually_exclusive_group()
    out.add_argument("--csv", action="store_true", help="CSV, one row per attempt and axis")
    out.add_argument("--json", action="store_true", help="a JSON list of attempt records")
    q.set_defaults(func=run_query)

    e = cmds.add_parser("export", help="attempts for MES import (CSV or JSON)",
                        description="Every matching attempt for MES import: --format csv "
                                    "(one row per attempt and axis) or json (the attempt "
                                    "records); columns in docs/results.md.")
    _common(e)
    _station_file(e, filtered=True)
    _filters(e)
    e.add_argument("--format", choices=("csv", "json"), default="csv",
                   help="csv (default) or json")
    e.add_argument("-o", "--output", type=Path, metavar="FILE",
                   help="write there (atomically) instead of standard output")
    e.set_defaults(func=run_export)


def _common(p: Any) -> None:
    p.add_argument("--db", metavar="URL",
                   help="sqlite:///FILE or postgresql+psycopg://USER@HOST/DB (default: "
                        "HARNESS_DB, else the station file's [results] url, else "
                        "<reports>/results.sqlite)")
    p.add_argument("--reports-dir", type=Path, metavar="DIR",
                   help="reports root (default: the station file's reports_dir, else "
                        "./reports, as harness accept)")


def _station_file(p: Any, *, filtered: bool = False) -> None:
    """``--station-file FILE`` (and ``--station FILE`` where ``--station`` is free: ``query``
    and ``export`` filter by station id with it)."""
    names = ("--station-file",) if filtered else ("--station", "--station-file")
    p.add_argument(*names, dest="station_file", type=Path, metavar="FILE",
                   help="station file (TOML, as harness accept --station): its reports_dir "
                        "and [results] url are the defaults; nothing is opened")


def _trusted_keys(p: Any) -> None:
    p.add_argument("--trusted-keys", type=Path, metavar="KEYS",
                   help="public keys the passports must verify under (else "
                        "HARNESS_TRUSTED_KEYS); a simulated reports root trusts its own "
                        "simulated key")


def _filters(p: Any) -> None:
    for name, what in (("unit", "SERIAL"), ("lot", "NAME"), ("product", "NAME"),
                       ("station", "ID"), ("verdict", "VERDICT")):
        p.add_argument(f"--{name}", metavar=what, help=f"only this {name}")
    p.add_argument("--since", metavar="DATE", help="started at or after (ISO 8601, UTC)")
    p.add_argument("--until", metavar="DATE", help="started at or before (ISO 8601, UTC; a "
                                                    "date: to its end)")


@dataclass(frozen=True)
class Location:
    """Where the results are: the reports root (``named`` says by what, for messages) and the
    station file's ``[results] url`` (None: none given)."""

    reports: Path
    named: str
    station_url: str | None


def location(args: argparse.Namespace) -> Location:
    """The reports root and station database URL of ``--reports-dir`` and ``--station-file``:
    ``--reports-dir``, else the station file's ``reports_dir``, else ``./reports``. A station
    file is parsed as ``harness accept --station`` parses it (same one-line errors); no device
    is opened."""
    path: Path | None = getattr(args, "station_file", None)
    url: str | None = None
    station_reports: Path | None = None
    if path is not None:
        from harness.station.config import load_station

        cfg = load_station(path)
        station_reports = cfg.reports_dir
        url = cfg.extra.get("results_url")
    if args.reports_dir is not None:
        return Location(args.reports_dir, f"--reports-dir {args.reports_dir}", url)
    if station_reports is not None:
        return Location(station_reports, f"{path}: reports_dir {station_reports}", url)
    return Location(Path.cwd() / "reports", f"reports folder {Path.cwd() / 'reports'}", url)


def engine_for(args: argparse.Namespace, *, migrate: bool = True,
               where: Location | None = None) -> Any:
    """An engine for the database in force (``--db``, ``HARNESS_DB``, the station file's
    ``[results] url``, ``<reports>/results.sqlite``), migrated to head unless ``migrate`` is
    false."""
    from harness.station.results.db import init_db, make_engine, resolve_url, shown

    where = location(args) if where is None else where
    url = resolve_url(args.db, where.reports, where.station_url)
    if url.startswith("sqlite:///") and not Path(url.removeprefix("sqlite:///")).parent.is_dir():
        raise InputError(f"--db {shown(url)}: folder {Path(url[10:]).parent} does not exist")
    engine = make_engine(url)
    if migrate:
        try:
            init_db(engine)
        except Exception as exc:
            raise _unreached(url, exc) from None
    return engine


def _unreached(url: str, exc: BaseException) -> DatabaseError:
    from harness.station.results.db import shown

    why = " ".join(str(exc).split())[:300] or exc.__class__.__name__
    return DatabaseError(f"database {shown(url)}: not reached ({why})")


def run_init(args: argparse.Namespace) -> int:
    from harness.station.results.db import current_revision, shown

    engine = engine_for(args)
    print(f"{shown(str(engine.url))}: at revision {current_revision(engine)}")
    return 0


def run_ingest(args: argparse.Namespace) -> int:
    from harness.station.keys import trust_from
    from harness.station.results.ingest import REFUSED, ingest_passport, passport_paths

    where = location(args)  # a bad station file is named before any passport is looked at
    trust = trust_from(args.trusted_keys)
    paths = passport_paths(list(args.paths))
    missing = next((p for p in paths if not p.exists()), None)
    if missing is not None:
        raise InputError(f"{missing}: no such file")
    if not paths:
        raise InputError(f"{args.paths[0]}: no passport there")
    engine = engine_for(args, where=where)
    worst = 0
    for path in paths:
        try:
            result = ingest_passport(engine, path, trust)
        except Exception as exc:
            raise _unreached(str(engine.url), exc) from None
        print(result.line())
        worst = max(worst, int(result.status == REFUSED))
    return worst


def run_sync(args: argparse.Namespace) -> int:
    from harness.station.keys import trust_from
    from harness.station.results import queue
    from harness.station.results.ingest import ingest_passport

    trust = trust_from(args.trusted_keys)
    where = location(args)
    reports = where.reports
    if not reports.is_dir():
        raise InputError(f"{where.named}: not a folder")
    engine = engine_for(args, where=where)
    try:
        result = queue.sync(reports, lambda p: (
            (r := ingest_passport(engine, p, trust)).status, r.line()))
    except Exception as exc:
        raise _unreached(str(engine.url), exc) from None
    for line in result.lines:
        print(line)
    print(f"{result.ingested} uploaded, {result.present} in the database already, "
          f"{result.refused} refused, {result.waiting} waiting")
    return 1 if result.refused or result.waiting else 0


def _selected(args: argparse.Namespace) -> list[dict[str, Any]]:
    from harness.station.results.query import Filters, parse_date_ms, query_attempts

    filters = Filters(
        unit=args.unit, lot=args.lot, product=args.product, station=args.station,
        verdict=args.verdict,
        since_utc_ms=None if args.since is None else parse_date_ms(args.since, "--since"),
        until_utc_ms=None if args.until is None else parse_date_ms(args.until, "--until",
                                                                   end=True))
    engine = engine_for(args)
    try:
        return query_attempts(engine, filters)
    except Exception as exc:
        raise _unreached(str(engine.url), exc) from None


def run_query(args: argparse.Namespace) -> int:
    from harness.station.results.query import csv_text, json_text, table_lines

    records = _selected(args)
    if args.json:
        sys.stdout.write(json_text(records))
    elif args.csv:
        sys.stdout.write(csv_text(records))
    else:
        for line in table_lines(records):
            print(line)
    return 0


def run_export(args: argparse.Namespace) -> int:
    from harness.station.results.query import csv_text, json_text
    from harness.station.seal import write_atomic

    records = _selected(args)
    text = csv_text(records) if args.format == "csv" else json_text(records)
    if args.output is None:
        sys.stdout.write(text)
    else:
        write_atomic(args.output, text.encode("utf-8"))
        print(f"{args.output}: {len(records)} attempts", file=sys.stderr)
    return 0
