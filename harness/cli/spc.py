"""``harness spc``: statistical process control over attempt records — capability (Cp, Cpk,
Ppk with 95 % intervals), I-MR and X̄–S charts with Western Electric rules, yield and
first-pass yield, station health with drift alarms — as JSON or a static HTML dashboard (the
numbers are :mod:`harness.station.spc`'s, the page :mod:`harness.station.dashboard`'s).

The records are the results database's attempts (``--db URL``, default ``HARNESS_DB``, else the
``[results] url`` of ``--station-file``, else the SQLite file of ``--reports-dir`` or of the
station file's ``reports_dir``, as every ``harness db`` command), or a JSON list of attempt
objects as ``harness db query --json`` prints them, read from ``--records FILE`` (``-`` for
standard input). ``--station`` is the station-id filter, as in ``harness db query``."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from harness.core.errors import InputError


def register(sub: Any) -> None:
    p: argparse.ArgumentParser = sub.add_parser(
        "spc", help="SPC over attempt records: capability, control charts, yield, station health",
        description="Statistical process control over attempt records: per product, station, "
                    "axis and parameter the I-MR and X̄–S charts with Western Electric rules "
                    "and Cp, Cpk, Ppk with 95 % intervals against the spec's limits (each "
                    "unit's current, latest attempt), yield and first-pass yield per product, "
                    "and station health lot by lot (table zero, residual RMS, station time per "
                    "unit, retries) with CUSUM drift alarms. Prints a summary, or JSON with "
                    "--json; -o writes the HTML dashboard. Exit 0 done, 1 a station-health "
                    "drift alarm fired, 2 bad input.")
    src = p.add_mutually_exclusive_group()
    src.add_argument("--records", type=Path, metavar="FILE",
                     help="a JSON list of attempt records (as 'harness db query --json' prints "
                          "them) instead of the database; - reads standard input")
    src.add_argument("--db", metavar="URL",
                     help="sqlite:///FILE or postgresql+psycopg://USER@HOST/DB (default: "
                          "HARNESS_DB, else <reports>/results.sqlite)")
    p.add_argument("--reports-dir", type=Path, metavar="DIR",
                   help="reports root whose results.sqlite is the default database (default: "
                        "the station file's reports_dir, else ./reports, as harness accept)")
    p.add_argument("--station-file", type=Path, metavar="FILE",
                   help="station file (TOML, as harness accept --station): its [results] url "
                        "and reports_dir are the database's defaults; nothing is opened")
    p.add_argument("--product", metavar="P", help="only this product")
    p.add_argument("--station", metavar="S", help="only this station id")
    p.add_argument("--since", metavar="DATE",
                   help="only attempts started at or after DATE (ISO date or date-time, UTC "
                        "unless it says otherwise)")
    p.add_argument("-o", "--output", type=Path, metavar="FILE",
                   help="write the HTML dashboard here")
    p.add_argument("--json", action="store_true",
                   help="print the numbers as JSON (per product, station, axis and parameter: "
                        "n, mean, sd, cp, cpk, cpk_ci95, ppk, alarms; yield; station health)")
    p.set_defaults(func=run)


def load_records(path: Path) -> list[Any]:
    """The JSON list of attempt records in ``path`` (``-``: standard input)."""
    name = "standard input" if str(path) == "-" else str(path)
    try:
        text = sys.stdin.read() if str(path) == "-" else path.read_text(encoding="utf-8")
    except OSError as exc:
        raise InputError(f"--records {name}: cannot read it ({exc.strerror or exc})") from None
    except UnicodeDecodeError:
        raise InputError(f"--records {name}: not UTF-8 text (expected a JSON list of attempt "
                         "records)") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise InputError(f"--records {name}: not JSON (line {exc.lineno}, column {exc.colno}: "
                         f"{exc.msg})") from None
    if not isinstance(data, list):
        raise InputError(f"--records {name}: expected a JSON list of attempt records, got a "
                         f"{type(data).__name__}")
    return data


def _from_db(args: argparse.Namespace) -> list[Any]:
    """Every attempt of the results database (filtered by spc itself, as for --records)."""
    from harness.cli.db import engine_for
    from harness.station.results.query import query_attempts

    return list(query_attempts(engine_for(args)))


def _summary(report: Any) -> str:
    lines = [f"{report.n_records} attempt records, {report.n_units} units "
             "(capability from each unit's current attempt)"]
    lines.append(f"{'product':<16} {'station':<10} {'axis':<4} {'parameter':<20} {'n':>6} "
                 f"{'mean':>11} {'sd':>10} {'Cp':>6} {'Cpk':>6} {'Cpk 95 %':>15} {'Ppk':>6} "
                 f"{'alarms':>6}")

    def f(v: float | None, spec: str) -> str:
        return "—" if v is None else format(v, spec)

    for p in report.parameters:
        c = p.capability
        ci = "—" if c.cpk_ci95 is None else f"{c.cpk_ci95[0]:.2f}…{c.cpk_ci95[1]:.2f}"
        lines.append(f"{p.product:<16} {p.station:<10} {p.axis:<4} {p.parameter:<20} {c.n:>6} "
                     f"{f(c.mean, '.4g'):>11} {f(c.sd, '.4g'):>10} {f(c.cp, '.2f'):>6} "
                     f"{f(c.cpk, '.2f'):>6} {ci:>15} {f(c.ppk, '.2f'):>6} {len(p.alarms):>6}")
    for y in report.yields:
        s = y.summary
        lines.append(f"yield {y.product}: {s.n_pass}/{s.n_units} PASS now"
                     f", first-pass {s.n_first_pass}/{s.n_first_units}")
    for station, series in report.drift_alarms:
        first = series.drift.first_alarm
        lines.append(f"DRIFT station {station}: {series.name} "
                     f"{'up' if series.drift.direction > 0 else 'down'} from lot "
                     f"{series.labels[first]}")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    from harness.station.spc import spc_from_records

    if args.records is not None and args.station_file is not None:
        raise InputError(f"--station-file {args.station_file}: not with --records (the "
                         "records are read from the file, not from a database)")
    records = load_records(args.records) if args.records is not None else _from_db(args)
    report = spc_from_records(records, product=args.product, station=args.station,
                              since=args.since)
    if args.output is not None:
        from harness.station.dashboard import write_dashboard

        try:
            write_dashboard(report, args.output)
        except OSError as exc:
            raise InputError(f"-o {args.output}: cannot write it "
                             f"({exc.strerror or exc})") from None
    if args.json:
        print(json.dumps(report.to_dict(), indent=1, allow_nan=False))
    else:
        print(_summary(report))
        if args.output is not None:
            print(f"dashboard: {args.output}")
    return 1 if report.drift_alarms else 0
