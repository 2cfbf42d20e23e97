"""The results database on a real PostgreSQL, started from Debian's ``postgresql`` binaries in
a temporary data directory (``initdb``/``pg_ctl``): migrations, verified ingest, idempotency
and queries as on SQLite; four ``harness accept --sim`` processes sealing into one server at
once (every attempt once, migrations raced under the advisory lock); the server stopped in
the middle of a lot (the lot still seals, its passports queue, ``harness db sync`` uploads
them after the restart, a second sync nothing); the scale benchmark's measurement on both
backends. Skipped, with the reason, when the binaries are missing (failed when ``CI=true``:
CI installs them)."""

from __future__ import annotations

import glob
import json
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from sqlalchemy import text

from harness.cli import main
from harness.station.keys import trust_from
from harness.station.results import queue
from harness.station.results.db import current_revision, default_url, init_db, make_engine
from harness.station.results.ingest import ingest_passport, passport_paths
from harness.station.results.query import Filters, count_attempts, query_attempts

ROOT = Path(__file__).resolve().parent.parent


def _pg_bin() -> Path | None:
    found = sorted(glob.glob("/usr/lib/postgresql/*/bin/initdb"))
    if found:
        return Path(found[-1]).parent
    initdb = shutil.which("initdb")
    return None if initdb is None else Path(initdb).resolve().parent


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass(frozen=True)
class PgServer:
    """A PostgreSQL server in a temporary data directory: its URL (the ``postgres``
    database) and what stops and restarts it on the same port."""

    url: str
    pg_ctl: tuple[str, ...]
    data: Path
    log: Path
    options: str

    def stop(self) -> None:
        """``pg_ctl stop -m fast``: sessions are cut, the server is down when it returns."""
        subprocess.run([*self.pg_ctl, "-D", str(self.data), "-m", "fast", "-w", "stop"],
                       check=True, capture_output=True)

    def start(self) -> None:
        subprocess.run([*self.pg_ctl, "-D", str(self.data), "-l", str(self.log), "-w", "-o",
                        self.options, "start"], check=True, capture_output=True)

    def database(self, name: str) -> str:
        """A new, empty database on this server (its URL): a test's own attempts only."""
        from sqlalchemy import create_engine, text

        engine = create_engine(self.url, isolation_level="AUTOCOMMIT")
        try:
            with engine.connect() as conn:
                conn.execute(text(f'DROP DATABASE IF EXISTS "{name}"'))
                conn.execute(text(f'CREATE DATABASE "{name}"'))
        finally:
            engine.dispose()
        return self.url.rsplit("/", 1)[0] + "/" + name


@pytest.fixture(scope="module")
def pg_server() -> Iterator[PgServer]:
    bindir = _pg_bin()
    if bindir is None:
        why = "PostgreSQL binaries (initdb, pg_ctl) not found: apt-get install -y postgresql"
        if os.environ.get("CI") == "true":
            pytest.fail(why)
        pytest.skip(why)
    # initdb refuses to run as root: the server then runs as the postgres system user
    as_user = ["runuser", "-u", "postgres", "--"] if os.geteuid() == 0 else []
    base = Path(tempfile.mkdtemp(prefix="harness-pg-"))
    data = base / "data"
    if as_user:
        shutil.chown(base, "postgres")
    port = _free_port()
    subprocess.run([*as_user, str(bindir / "initdb"), "-D", str(data), "-U", "postgres",
                    "--auth=trust", "-E", "UTF8"], check=True, capture_output=True)
    server = PgServer(
        url=f"postgresql+psycopg://postgres@127.0.0.1:{port}/postgres",
        pg_ctl=(*as_user, str(bindir / "pg_ctl")), data=data, log=base / "log",
        options=f"-p {port} -k {base} -c listen_addresses=127.0.0.1 -c fsync=off")
    server.start()
    try:
        yield server
    finally:
        subprocess.run([*server.pg_ctl, "-D", str(data), "-m", "fast", "stop"],
                       capture_output=True, check=False)
        shutil.rmtree(base, ignore_errors=True)


@pytest.fixture(scope="module")
def pg_url(pg_server: PgServer) -> str:
    return pg_server.url


@pytest.fixture(scope="module")
def reports(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("pg-results")
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    env.pop("HARNESS_DB", None)
    for lot, extra in (("P1", []), ("P2", ["--sim-faulty-unit", "SIM-0001"])):
        subprocess.run([sys.executable, "-m", "harness.cli", "accept", "--sim", "--no-html",
                        "--runs", "2", "--reports-dir", str(root), "--lot", lot, *extra],
                       capture_output=True, env=env, timeout=120, check=False)
    assert len(list(root.glob("P*/*.passport.json"))) == 4
    return root


def test_ingest_and_query_on_postgresql(pg_url: str, reports: Path,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    engine = make_engine(pg_url)
    init_db(engine)
    init_db(engine)
    trust = trust_from(None)
    paths = passport_paths([reports])
    assert [ingest_passport(engine, p, trust).status for p in paths] == ["ingested"] * 4
    assert [ingest_passport(engine, p, trust).status for p in paths] == ["present"] * 4
    assert count_attempts(engine) == 4
    failed = query_attempts(engine, Filters(verdict="FAIL"))
    assert [(r["lot"], r["unit"]) for r in failed] == [("P2", "SIM-0001")]
    capsys.readouterr()
    assert main(["db", "query", "--json", "--db", pg_url, "--lot", "P1"]) == 0
    rows = json.loads(capsys.readouterr().out)
    by_path = {r["passport_path"]: r for r in rows}
    for p in sorted(reports.glob("P1/*.passport.json")):
        doc = json.loads(p.read_text())
        assert by_path[str(p.resolve())]["verdict"] == doc["verdict"]
        assert by_path[str(p.resolve())]["axes"]["Y"]["scale_error_ppm"] == \
            doc["axes"]["Y"]["pooled"]["scale_error_ppm"]


def test_an_unreachable_server_is_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    url = f"postgresql+psycopg://postgres@127.0.0.1:{_free_port()}/none"
    assert main(["db", "query", "--db", url]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not reached" in err[0]


def _env() -> dict[str, str]:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    env.pop("HARNESS_DB", None)
    return env


def _accept(root: Path, lot: str, url: str, *extra: str) -> list[str]:
    """The command line of one simulated station sealing a plate of two units into ``url``."""
    return [sys.executable, "-m", "harness.cli", "accept", "--sim", "--no-html", "--runs", "2",
            "--reports-dir", str(root), "--lot", lot, "--db", url, *extra]


def _warnings(stderr: str) -> list[str]:
    return [line for line in stderr.splitlines() if line.startswith("harness: warning:")]


def _query(url: str, capsys: pytest.CaptureFixture[str]) -> list[dict[str, Any]]:
    capsys.readouterr()
    assert main(["db", "query", "--json", "--db", url]) == 0
    rows: list[dict[str, Any]] = json.loads(capsys.readouterr().out)
    return rows


def _matches_disk(rows: list[dict[str, Any]], passports: list[Path]) -> None:
    """Every passport on disk is exactly one row, with its seal's digest and its verdict."""
    assert len(rows) == len(passports)
    assert len({r["passport_sha256"] for r in rows}) == len(rows)
    by_path = {r["passport_path"]: r for r in rows}
    assert sorted(by_path) == sorted(str(p.resolve()) for p in passports)
    for p in passports:
        doc = json.loads(p.read_text())
        row = by_path[str(p.resolve())]
        assert (row["passport_sha256"], row["verdict"], row["lot"]) == \
            (doc["seal"]["sha256"], doc["verdict"], p.parent.name)


def _sync_summary(url: str, root: Path, capsys: pytest.CaptureFixture[str]) -> str:
    capsys.readouterr()
    assert main(["db", "sync", "--db", url, "--reports-dir", str(root)]) == 0
    return capsys.readouterr().out.strip().splitlines()[-1]


def test_four_stations_at_once_into_one_server(pg_server: PgServer, tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    # Four stations, each its own reports root and lot, seal into one fresh database; four
    # bare migrations of another empty database start with them, so that the advisory lock is
    # raced for certain (the stations reach theirs after their plates, perhaps one by one).
    url, raced = pg_server.database("four_stations"), pg_server.database("migrations_raced")
    roots = [tmp_path / f"station{i}" for i in range(1, 5)]
    for root in roots:
        root.mkdir()
    inits = [subprocess.Popen([sys.executable, "-m", "harness.cli", "db", "init", "--db", raced],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                              env=_env()) for _ in range(4)]
    stations = [subprocess.Popen(_accept(root, f"S{i}", url, "--sim-seed", str(i)),
                                 stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                 env=_env()) for i, root in enumerate(roots, 1)]
    done = [(p.wait(timeout=120), *p.communicate()) for p in inits + stations]
    for rc, out, err in done:
        assert rc == 0, (out + err)[-2000:]
    assert [err for _, _, err in done[:4]] == [""] * 4
    assert [_warnings(err) for _, _, err in done[4:]] == [[]] * 4
    assert len({out.split()[-1] for _, out, _ in done[:4]}) == 1  # one revision reported
    for db in (raced, url):  # one schema at one revision, however the migrations met
        engine = make_engine(db)
        try:
            with engine.connect() as conn:
                versions = conn.execute(text("SELECT version_num FROM alembic_version")).all()
            assert [v[0] for v in versions] == [current_revision(engine)] != [None]
        finally:
            engine.dispose()
    passports = sorted(f for root in roots for f in root.glob("S*/*.passport.json"))
    assert len(passports) == 8
    _matches_disk(_query(url, capsys), passports)
    for root in roots:  # every queue drained: nothing waits, nothing is uploaded twice
        assert queue.read_queue(next(root.glob("S*")))[0] == []
        assert _sync_summary(url, root, capsys) == \
            "0 uploaded, 0 in the database already, 0 refused, 0 waiting"
    assert len(_query(url, capsys)) == 8


def test_a_server_stopped_mid_lot(pg_server: PgServer, tmp_path: Path,
                                  capsys: pytest.CaptureFixture[str]) -> None:
    url = pg_server.database("stopped_mid_lot")
    root = tmp_path / "line"
    root.mkdir()
    first = subprocess.run(_accept(root, "M1", url), capture_output=True, text=True,
                           env=_env(), timeout=120, check=False)
    assert first.returncode == 0 and _warnings(first.stderr) == [], first.stderr[-2000:]
    engine = make_engine(url)
    try:
        assert count_attempts(engine) == 2
    finally:
        engine.dispose()

    # the second lot runs at 1000 station seconds per wall second: a few seconds of wall time
    second = subprocess.Popen(_accept(root, "M2", url, "--sim-time-scale", "1000"),
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                              env=_env())
    stopped = False
    try:
        deadline = time.monotonic() + 60
        while not list((root / "M2").glob("*.journal.jsonl")):
            assert second.poll() is None and time.monotonic() < deadline, \
                "the second lot ended before its first journal appeared"
            time.sleep(0.05)
        pg_server.stop()
        stopped = True
        assert second.poll() is None, "the lot was over before the server stopped"
        out, err = second.communicate(timeout=120)
    finally:
        if second.poll() is None:
            second.kill()
            second.communicate()
        if stopped:
            pg_server.start()
    assert second.returncode == 0, (out + err)[-2000:]
    warnings = _warnings(err)
    assert len(warnings) == 1, err[-2000:]
    assert "not reached" in warnings[0] and "2 passports wait" in warnings[0]
    assert "harness db sync" in warnings[0]
    lot2 = sorted((root / "M2").glob("*.passport.json"))
    assert len(lot2) == 2
    assert main(["verify", str(root / "M2")]) == 0  # sealed, as if the database were there
    assert [p.path for p in queue.read_queue(root / "M2")[0]] == lot2

    assert _sync_summary(url, root, capsys) == \
        "2 uploaded, 0 in the database already, 0 refused, 0 waiting"
    passports = sorted(root.glob("M*/*.passport.json"))
    _matches_disk(_query(url, capsys), passports)
    assert _sync_summary(url, root, capsys) == \
        "0 uploaded, 0 in the database already, 0 refused, 0 waiting"
    assert len(_query(url, capsys)) == len(passports) == 4


@pytest.mark.parametrize("backend", ["sqlite", "postgresql"])
def test_the_scale_benchmark_reads_back_what_it_ingested(backend: str, tmp_path: Path,
                                                         request: pytest.FixtureRequest) -> None:
    from benchmarks.bench_results import measure, unit_records

    records = unit_records(120)
    assert len({r["unit"] for r in records}) == 120 < len(records)
    url = (default_url(tmp_path) if backend == "sqlite" else
           request.getfixturevalue("pg_server").database("bench_results"))
    got = measure(url, records, single=20)
    assert (got["n_attempts"], got["n_units"]) == (len(records), 120)
    assert got["ingest_per_s"] > 0 and got["ingest_per_s_single"] > 0
    assert got["spc_s"] == pytest.approx(got["query_s"] + got["spc_only_s"])
    # a re-ingest writes nothing (every digest is present): the rows no longer match the
    # records given, and measure says so rather than time the wrong set
    with pytest.raises(RuntimeError, match="queried back"):
        measure(url, records[:10], single=5)
