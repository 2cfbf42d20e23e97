"""Benchmark: the results database at a line's scale — 10⁵ units ingested, then ``harness spc``
over them.

Usage, from the repository root::

    python benchmarks/bench_results.py [--quick] [--json] [--check]

What is measured, on SQLite (a file in a temporary folder, WAL, as ``harness db`` opens it) and
— when Debian's ``postgresql`` binaries (``initdb``, ``pg_ctl``) are installed — on a PostgreSQL
server started for the run in a temporary data directory (its default, durable settings):

- **ingest**: attempts per second through the ingest's own insert function
  (:func:`harness.station.results.ingest.insert_record`: the attempt row with its digest's
  ``ON CONFLICT DO NOTHING``, its axes and checks). Signing and sealing 10⁵ passports through
  the simulated station would take hours, so the rows are built directly from generated
  attempt records (:func:`benchmarks.bench_spc.simulated_records`: lots of 50 units, three
  axes, 3 % of the units retested), each stored with its record's JSON (about 1.8 kB) as the
  passport text; the passports' signature check that ``harness db ingest`` adds is what
  ``bench_signing`` measures. The first :data:`SINGLE` attempts (quick: a tenth of it) go in
  one transaction each, as a station's upload and ``harness db sync`` do
  (``ingest_per_s_single``); the rest in transactions of :data:`BATCH` (``ingest_per_s``, the
  headline: the rate of a backfill).
- **spc**: what ``harness spc`` does over the database — :func:`query_attempts` of every
  attempt back into records (``query_s``), then :func:`harness.station.spc.spc_from_records`
  over them (``spc_only_s``); ``spc_s`` is their sum, without the interpreter's start-up and
  the JSON or HTML output (``bench_spc`` times those). Target: at most :data:`TARGET_S` (10 s)
  for :data:`N_UNITS` (10⁵) units, about 103 000 attempts. ``--check`` exits with status 1
  when it is missed on any backend.

- **full-size passports**: the same on SQLite for :data:`N_UNITS_QUICK` units with each
  passport text padded (JSON white space) to :data:`PASSPORT_BYTES`, a real sealed passport's
  size (10⁵ of them would be 6 GB): ``full_passports`` → ``query_s`` against the small
  passports' (``query_over_small``), what storing the passport whole costs a query that reads
  the attempt rows.

``--quick`` uses 10⁴ units. ``run(quick)`` returns the figures as a dict: ``ingest_per_s`` and
``spc_s`` (SQLite), the same and more per backend under ``backends``.
"""

from __future__ import annotations

import argparse
import contextlib
import glob
import json
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

if __package__ in (None, ""):  # run as a script: make the repository importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks.bench_spc import simulated_records
from harness.station.results.db import default_url, init_db, make_engine
from harness.station.results.ingest import insert_record
from harness.station.results.query import count_attempts, query_attempts
from harness.station.spc import spc_from_records

#: The issue's target for ``harness spc`` over 10⁵ units, seconds.
TARGET_S = 10.0
N_UNITS = 100_000
N_UNITS_QUICK = 10_000
#: attempts ingested one transaction each (as a station uploads), before the batched rest
SINGLE = 2_000
#: attempts per transaction for the rest
BATCH = 1_000
#: bytes of a simulated station's sealed passport (two runs per unit; four give more), what
#: the database stores whole beside the numbers
PASSPORT_BYTES = 60_000


def unit_records(n_units: int, seed: int = 1) -> list[dict[str, Any]]:
    """Generated attempt records of exactly ``n_units`` units (retests included: about 3 %
    more attempts than units), in start order."""
    records = simulated_records(int(n_units * 1.04) + 10, seed=seed)
    units: set[str] = set()
    out: list[dict[str, Any]] = []
    for r in records:
        if r["unit"] not in units:
            if len(units) == n_units:
                break
            units.add(r["unit"])
        out.append(r)
    if len(units) < n_units:  # 4 % margin over a 3 % retest rate: never short in practice
        raise RuntimeError(f"generated {len(units)} units, expected {n_units}")
    return out


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@contextlib.contextmanager
def postgresql_server() -> Iterator[tuple[str | None, str]]:
    """(URL of a PostgreSQL server in a temporary data directory, "") for the block, or (None,
    why not) when the binaries are missing or the server does not start."""
    found = sorted(glob.glob("/usr/lib/postgresql/*/bin/initdb"))
    initdb = found[-1] if found else shutil.which("initdb")
    if initdb is None:
        yield None, "PostgreSQL binaries (initdb, pg_ctl) not found"
        return
    bindir = Path(initdb).resolve().parent
    # initdb refuses to run as root: the server then runs as the postgres system user
    as_user = ["runuser", "-u", "postgres", "--"] if os.geteuid() == 0 else []
    base = Path(tempfile.mkdtemp(prefix="bench-results-pg-"))
    data = base / "data"
    started = False
    try:
        if as_user:
            shutil.chown(base, "postgres")
        port = _free_port()
        subprocess.run([*as_user, str(bindir / "initdb"), "-D", str(data), "-U", "postgres",
                        "--auth=trust", "-E", "UTF8"], check=True, capture_output=True)
        subprocess.run([*as_user, str(bindir / "pg_ctl"), "-D", str(data), "-l",
                        str(base / "log"), "-w", "-o",
                        f"-p {port} -k {base} -c listen_addresses=127.0.0.1", "start"],
                       check=True, capture_output=True)
        started = True
    except (OSError, subprocess.CalledProcessError, LookupError) as exc:
        shutil.rmtree(base, ignore_errors=True)
        yield None, f"PostgreSQL did not start ({exc.__class__.__name__}: {exc})"
        return
    try:
        yield f"postgresql+psycopg://postgres@127.0.0.1:{port}/postgres", ""
    finally:
        if started:
            subprocess.run([*as_user, str(bindir / "pg_ctl"), "-D", str(data), "-m", "fast",
                            "stop"], capture_output=True, check=False)
        shutil.rmtree(base, ignore_errors=True)


def measure(url: str, records: list[dict[str, Any]], single: int,
            passport_bytes: int = 0) -> dict[str, Any]:
    """Ingest ``records`` into the (empty) database at ``url``, then time query + spc. Each
    stored passport text is the record's JSON, padded with JSON white space to
    ``passport_bytes`` when that is longer."""
    engine = make_engine(url)
    try:
        init_db(engine)
        texts = [json.dumps(r, sort_keys=True) for r in records]
        texts = [t + " " * (passport_bytes - len(t)) for t in texts]
        t0 = time.perf_counter()
        for r, text in zip(records[:single], texts[:single], strict=True):
            with engine.begin() as conn:
                insert_record(conn, r, text)
        single_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        for i in range(single, len(records), BATCH):
            with engine.begin() as conn:
                for r, text in zip(records[i:i + BATCH], texts[i:i + BATCH], strict=True):
                    insert_record(conn, r, text)
        batched_s = time.perf_counter() - t0
        n_rows = count_attempts(engine)
        t0 = time.perf_counter()
        back = query_attempts(engine)
        query_s = time.perf_counter() - t0
    finally:
        engine.dispose()
    if n_rows != len(records) or len(back) != len(records):
        raise RuntimeError(f"{url}: {n_rows} rows, {len(back)} queried back, "
                           f"{len(records)} ingested")
    t0 = time.perf_counter()
    report = spc_from_records(back)
    spc_only_s = time.perf_counter() - t0
    n_batched = len(records) - single
    return {"n_attempts": len(records), "n_units": report.n_units,
            "groups": len(report.parameters),
            "ingest_single_s": single_s, "ingest_per_s_single": single / single_s,
            "ingest_batched_s": batched_s,
            "ingest_per_s": n_batched / batched_s if batched_s > 0 else float("inf"),
            "query_s": query_s, "spc_only_s": spc_only_s, "spc_s": query_s + spc_only_s,
            "ok": query_s + spc_only_s <= TARGET_S}


def run(quick: bool = False) -> dict[str, Any]:
    """Ingest :data:`N_UNITS` units' attempts (:data:`N_UNITS_QUICK` with ``quick``) into
    SQLite and, when it can be started, PostgreSQL; time query + spc on each."""
    n_units = N_UNITS_QUICK if quick else N_UNITS
    single = SINGLE // 10 if quick else SINGLE
    records = unit_records(n_units)
    backends: dict[str, Any] = {}
    with tempfile.TemporaryDirectory(prefix="bench-results-") as tmp:
        backends["sqlite"] = measure(default_url(Path(tmp)), records, single)
    with postgresql_server() as (url, why):
        backends["postgresql"] = (measure(url, records, single) if url is not None
                                  else {"skipped": True, "reason": why})
    # The same on SQLite with passports of a real one's size, on N_UNITS_QUICK units only
    # (10⁵ of them would be 6 GB): what storing the passport whole costs the query.
    probe = unit_records(N_UNITS_QUICK)
    with tempfile.TemporaryDirectory(prefix="bench-results-full-") as tmp:
        full = measure(default_url(Path(tmp)), probe, min(single, len(probe)),
                       passport_bytes=PASSPORT_BYTES)
    lite = backends["sqlite"]
    small = lite if quick else measure_small(records, single)
    measured = [b for b in backends.values() if not b.get("skipped")]
    return {"n_units": n_units, "n_attempts": len(records), "single": single, "batch": BATCH,
            "ingest_per_s": lite["ingest_per_s"],
            "ingest_per_s_single": lite["ingest_per_s_single"], "spc_s": lite["spc_s"],
            "target_s": TARGET_S, "ok": all(b["ok"] for b in measured), "backends": backends,
            "full_passports": {
                "n_units": N_UNITS_QUICK, "passport_bytes": PASSPORT_BYTES,
                "ingest_per_s": full["ingest_per_s"], "query_s": full["query_s"],
                "query_s_small_passports": small["query_s"],
                "query_over_small": full["query_s"] / small["query_s"]}}


def measure_small(records: list[dict[str, Any]], single: int) -> dict[str, Any]:
    """:func:`measure` on SQLite of the first :data:`N_UNITS_QUICK` units of ``records`` with
    small passports: the probe's baseline."""
    units: set[str] = set()
    head = []
    for r in records:
        units.add(r["unit"])
        if len(units) > N_UNITS_QUICK:
            break
        head.append(r)
    with tempfile.TemporaryDirectory(prefix="bench-results-small-") as tmp:
        return measure(default_url(Path(tmp)), head, min(single, len(head)))


def markdown(r: dict[str, Any]) -> str:
    """The figures as a Markdown table (one row per backend)."""
    rows = [f"{r['n_units']:,} units, {r['n_attempts']:,} attempts (generated records, not "
            f"signed passports); the first {r['single']:,} one transaction each, the rest "
            f"{r['batch']:,} per transaction", "",
            "| backend | attempts/s (1 per txn) | attempts/s (batched) | query s | spc s | "
            "query + spc s |", "|---|---:|---:|---:|---:|---:|"]
    for name, b in r["backends"].items():
        if b.get("skipped"):
            rows.append(f"| {name} | skipped: {b['reason']} | | | | |")
            continue
        rows.append(f"| {name} | {b['ingest_per_s_single']:,.0f} | {b['ingest_per_s']:,.0f} | "
                    f"{b['query_s']:.2f} | {b['spc_only_s']:.2f} | {b['spc_s']:.2f} |")
    f = r["full_passports"]
    rows += ["", f"- target: query + spc ≤ {r['target_s']:g} s: "
                 f"{'met' if r['ok'] else 'NOT met'}",
             f"- passports of a real one's size ({f['passport_bytes'] / 1e3:.0f} kB, "
             f"{f['n_units']:,} units, SQLite): query {f['query_s']:.2f} s, "
             f"{f['query_over_small']:.1f}× the small passports' "
             f"{f['query_s_small_passports']:.2f} s; "
             f"ingest {f['ingest_per_s']:,.0f} attempts/s"]
    return "\n".join(rows)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0] if __doc__ else None)
    parser.add_argument("--quick", action="store_true", help=f"{N_UNITS_QUICK:,} units")
    parser.add_argument("--json", action="store_true", help="print the figures as JSON")
    parser.add_argument("--check", action="store_true",
                        help="exit 1 when query + spc exceeds the target on any backend")
    args = parser.parse_args(argv)
    result = run(args.quick)
    print(json.dumps(result, indent=2) if args.json else markdown(result))
    return 0 if result["ok"] or not args.check else 1


if __name__ == "__main__":
    sys.exit(main())
