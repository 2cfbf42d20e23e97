"""The results database on a real PostgreSQL, started from Debian's ``postgresql`` binaries in
a temporary data directory (``initdb``/``pg_ctl``): migrations, verified ingest, idempotency
and queries as on SQLite. Skipped, with the reason, when the binaries are missing (failed
when ``CI=true``: CI installs them)."""

from __future__ import annotations

import glob
import json
import os
import shutil
import socket
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path

import pytest

from harness.cli import main
from harness.station.keys import trust_from
from harness.station.results.db import init_db, make_engine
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


@pytest.fixture(scope="module")
def pg_url() -> Iterator[str]:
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
    subprocess.run([*as_user, str(bindir / "pg_ctl"), "-D", str(data), "-l",
                    str(base / "log"), "-w", "-o",
                    f"-p {port} -k {base} -c listen_addresses=127.0.0.1 -c fsync=off",
                    "start"], check=True, capture_output=True)
    try:
        yield f"postgresql+psycopg://postgres@127.0.0.1:{port}/postgres"
    finally:
        subprocess.run([*as_user, str(bindir / "pg_ctl"), "-D", str(data), "-m", "fast",
                        "stop"], capture_output=True, check=False)
        shutil.rmtree(base, ignore_errors=True)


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
