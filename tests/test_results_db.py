"""The results database on SQLite: attempts of two lots and a retest queried back with the
passports' verdicts, refusal of a tampered passport, the queue beside a lot when the database
is away, idempotent ingest (also from concurrent writers), models equal to the migrations."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import threading
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from harness.cli import main
from harness.core.errors import InputError
from harness.station.config import parse_station
from harness.station.keys import trust_from
from harness.station.results import queue
from harness.station.results.db import default_url, init_db, make_engine, resolve_url
from harness.station.results.ingest import ingest_passport, passport_paths
from harness.station.results.models import Base
from harness.station.results.query import count_attempts, parse_date_ms
from harness.station.results.record import attempt_record

ROOT = Path(__file__).resolve().parent.parent


def _accept(reports: Path, *extra: str) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    env.pop("HARNESS_DB", None)
    return subprocess.run([sys.executable, "-m", "harness.cli", "accept", "--sim", "--no-html",
                           "--runs", "2",
                           "--reports-dir", str(reports), *extra],
                          capture_output=True, text=True, env=env, timeout=120, check=False)


@pytest.fixture(scope="module")
def reports(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two lots into one reports folder (L2's SIM-0002 fails), then a retest of L2 while the
    database is away (its passports wait in L2's queue)."""
    root = tmp_path_factory.mktemp("results")
    r1 = _accept(root, "--lot", "L1")
    assert r1.returncode == 0, r1.stderr
    r2 = _accept(root, "--lot", "L2", "--sim-faulty-unit", "SIM-0002")
    assert r2.returncode == 1, r2.stderr
    r3 = _accept(root, "--lot", "L2", "--db", f"sqlite:///{root}/missing-folder/x.sqlite")
    assert r3.returncode == 0, r3.stderr  # the database away never fails the acceptance
    (root / "r3.stderr").write_text(r3.stderr)
    return root


def _query(capsys: pytest.CaptureFixture[str], *args: str) -> list[dict[str, Any]]:
    capsys.readouterr()
    assert main(["db", "query", "--json", *args]) == 0
    out: list[dict[str, Any]] = json.loads(capsys.readouterr().out)
    return out


def test_away_database_is_one_warning_and_the_passports_wait(reports: Path) -> None:
    warnings = [line for line in (reports / "r3.stderr").read_text().splitlines()
                if "results database" in line]
    assert len(warnings) == 1 and "warning" in warnings[0] and "harness db sync" in warnings[0]
    pending, done = queue.read_queue(reports / "L2")
    assert sorted(p.passport for p in pending) == ["SIM-0001.attempt-2.passport.json",
                                                   "SIM-0002.attempt-2.passport.json"]
    assert done == 2  # L2's first passports reached the database when sealed


def test_sync_uploads_what_waits_then_query_lists_every_attempt(
        reports: Path, capsys: pytest.CaptureFixture[str]) -> None:
    db = ["--reports-dir", str(reports)]
    before = _query(capsys, *db)
    assert len(before) == 4  # the retest waits
    assert main(["db", "sync", *db]) == 0
    assert "2 uploaded, 0 in the database already, 0 refused, 0 waiting" in \
        capsys.readouterr().out
    assert queue.read_queue(reports / "L2")[0] == []
    assert main(["db", "sync", *db]) == 0  # nothing waits: nothing done twice
    assert "0 uploaded" in capsys.readouterr().out
    records = _query(capsys, *db)
    files = sorted(reports.glob("L*/*.passport.json"))
    assert len(records) == len(files) == 6
    by_path = {r["passport_path"]: r for r in records}
    for path in files:
        doc = json.loads(path.read_text())
        rec = by_path[str(path.resolve())]
        assert rec["verdict"] == doc["verdict"]
        assert rec["passport_sha256"] == doc["seal"]["sha256"]
        # the database gives back exactly the record computed from the passport
        assert rec == attempt_record(doc, str(path.resolve()), rec["station_time_s"])
        assert isinstance(rec["station_time_s"], float) and rec["station_time_s"] > 100.0
        assert set(rec["axes"]) == {"X", "Y"} and rec["limits"]["bias_mps2"] == 0.6
        assert rec["axes"]["X"]["bias_mps2"] == doc["axes"]["X"]["pooled"]["bias_mps2"]
        assert len(rec["checks"]) == sum(len(a["checks"]) for a in doc["axes"].values())


def test_a_retest_is_attempt_2_not_a_replacement(
        reports: Path, capsys: pytest.CaptureFixture[str]) -> None:
    main(["db", "sync", "--reports-dir", str(reports)])
    rows = _query(capsys, "--reports-dir", str(reports), "--lot", "L2", "--unit", "SIM-0002")
    assert [(r["attempt"], r["verdict"]) for r in rows] == [(1, "FAIL"), (2, "PASS")]
    failed = [c for c in rows[0]["checks"] if c["verdict"] != "pass"]  # type: ignore[union-attr]
    assert failed and failed[0]["name"] == "scale_error_ppm"
    assert _query(capsys, "--reports-dir", str(reports), "--verdict", "FAIL") == rows[:1]
    assert _query(capsys, "--reports-dir", str(reports), "--since", "2000-01-01",
                  "--until", "2000-12-31") == []
    capsys.readouterr()
    assert main(["db", "query", "--reports-dir", str(reports), "--csv", "--lot", "L1"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith("unit,attempt,resumed,lot,") and len(lines) == 1 + 2 * 2


def test_export_writes_the_mes_file(reports: Path, tmp_path: Path,
                                    capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "mes.json"
    assert main(["db", "export", "--reports-dir", str(reports), "--format", "json",
                 "-o", str(out), "--lot", "L1"]) == 0
    assert [r["unit"] for r in json.loads(out.read_text())] == ["SIM-0001", "SIM-0002"]


def test_tampered_passport_is_refused(reports: Path, tmp_path: Path,
                                      capsys: pytest.CaptureFixture[str]) -> None:
    copy = tmp_path / "reports"
    shutil.copytree(reports, copy, ignore=shutil.ignore_patterns("*.sqlite*"))
    path = copy / "L1" / "SIM-0001.passport.json"
    doc = json.loads(path.read_text())
    doc["axes"]["X"]["pooled"]["bias_mps2"] = 0.0
    path.write_text(json.dumps(doc))
    capsys.readouterr()
    assert main(["db", "ingest", "--reports-dir", str(copy), str(copy / "L1")]) == 1
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith(f"{path}: refused: ") and len(out) == 2
    assert out[1] == f"{copy / 'L1' / 'SIM-0002.passport.json'}: ingested"
    engine = make_engine(default_url(copy))
    assert count_attempts(engine) == 1


def test_ingest_is_idempotent_also_with_concurrent_writers(reports: Path,
                                                           tmp_path: Path) -> None:
    engine = make_engine(f"sqlite:///{tmp_path / 'r.sqlite'}")
    init_db(engine)
    init_db(engine)  # at head already: nothing to do
    trust = trust_from(None)
    paths = passport_paths([reports])
    statuses: list[str] = []

    def ingest_all() -> None:
        for p in paths:
            statuses.append(ingest_passport(engine, p, trust).status)

    threads = [threading.Thread(target=ingest_all) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert statuses.count("ingested") == len(paths) == count_attempts(engine)
    assert statuses.count("present") == 3 * len(paths)


def test_models_and_migrated_schema_agree(tmp_path: Path) -> None:
    from alembic.autogenerate import compare_metadata
    from alembic.runtime.migration import MigrationContext

    engine = make_engine(f"sqlite:///{tmp_path / 'm.sqlite'}")
    init_db(engine)
    with engine.connect() as conn:
        diffs = compare_metadata(MigrationContext.configure(conn), Base.metadata)
    assert diffs == []
    with engine.connect() as conn:  # and the comparison sees a difference when there is one
        from sqlalchemy import Column, Integer, MetaData, Table

        other = MetaData()
        for t in Base.metadata.tables.values():
            t.to_metadata(other)
        Table("attempt", other, Column("extra_column", Integer), extend_existing=True)
        assert compare_metadata(MigrationContext.configure(conn), other) != []


def test_queue_is_append_only_and_survives_a_torn_line(tmp_path: Path) -> None:
    queue.enqueue(tmp_path, [("A.passport.json", "a" * 64)])
    with open(tmp_path / queue.QUEUE_NAME, "ab") as fh:  # a crash in the middle of a line
        fh.write(b'{"op":"queued","pass')
    queue.enqueue(tmp_path, [("B.passport.json", "b" * 64)])
    assert [p.passport for p in queue.read_queue(tmp_path)[0]] == ["A.passport.json",
                                                                  "B.passport.json"]
    queue.mark_done(tmp_path, ["a" * 64])
    assert [p.sha256 for p in queue.read_queue(tmp_path)[0]] == ["b" * 64]
    lines = (tmp_path / queue.QUEUE_NAME).read_bytes().split(b"\n")
    assert len(lines) == 5 and lines[-1] == b""


def test_url_precedence_and_checks(tmp_path: Path) -> None:
    env = {"HARNESS_DB": "sqlite:///env.sqlite"}
    assert resolve_url("sqlite:///opt.sqlite", tmp_path, "sqlite:///st.sqlite", env) == \
        "sqlite:///opt.sqlite"
    assert resolve_url(None, tmp_path, "sqlite:///st.sqlite", env) == "sqlite:///env.sqlite"
    assert resolve_url(None, tmp_path, "sqlite:///st.sqlite", {}) == "sqlite:///st.sqlite"
    assert resolve_url(None, tmp_path, None, {}) == default_url(tmp_path)
    with pytest.raises(InputError, match="postgresql\\+psycopg"):
        resolve_url("postgresql://u@h/db", tmp_path, None, {})
    with pytest.raises(InputError, match="--db 'mysql://h/db'"):
        resolve_url("mysql://h/db", tmp_path, None, {})
    with pytest.raises(InputError, match="--since"):
        parse_date_ms("yesterday", "--since")
    assert parse_date_ms("1970-01-02", "--until", end=True) == 2 * 86_400_000 - 1


def test_station_file_results_url_is_strict(tmp_path: Path) -> None:
    base = {"station_id": "ST-1", "stage": {"driver": "zaber-ascii", "port": "/dev/null"},
            "product_spec": "spec.toml",
            "slot": [{"axis": [{"name": "X", "address": 0x48}]}]}
    cfg = parse_station({**base, "results": {"url": "postgresql+psycopg://u@db/line"}},
                        "st.toml", "0" * 64, tmp_path)
    assert cfg.extra == {"results_url": "postgresql+psycopg://u@db/line"}
    with pytest.raises(InputError, match=r"results\.url"):
        parse_station({**base, "results": {"url": "mysql://x"}}, "st.toml", "0" * 64, tmp_path)
    with pytest.raises(InputError, match="results"):
        parse_station({**base, "results": {"url": "sqlite:///x", "uri": 1}}, "st.toml",
                      "0" * 64, tmp_path)


def test_db_usage_errors_are_one_line(tmp_path: Path,
                                      capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["db", "query", "--db", "mysql://x/y"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("harness db: --db 'mysql://x/y'")
    assert main(["db", "init", "--db", f"sqlite:///{tmp_path}/no/such/x.sqlite"]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_spc_reads_the_database_and_its_cpk_is_the_query_outputs(
        reports: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """harness spc over the database equals harness spc over `db query --json`'s records, and
    each Cpk is an independent computation from those records."""
    assert main(["db", "sync", "--reports-dir", str(reports)]) in (0, 1)
    capsys.readouterr()
    records = _query(capsys, "--reports-dir", str(reports))
    assert main(["spc", "--reports-dir", str(reports), "--json"]) in (0, 1)
    from_db = json.loads(capsys.readouterr().out)
    path = tmp_path / "records.json"
    path.write_text(json.dumps(records), encoding="utf-8")
    assert main(["spc", "--records", str(path), "--json"]) in (0, 1)
    assert json.loads(capsys.readouterr().out) == from_db
    # each unit's current attempt is its latest; the chart's order is the attempts' start
    latest: dict[str, Any] = {}
    for r in sorted(records, key=lambda r: (r["started_utc_ms"], r["attempt"], r["resumed"])):
        latest[str(r["unit"])] = r
    current = sorted(latest.values(), key=lambda r: (r["started_utc_ms"], r["attempt"]))
    for p in from_db["parameters"]:
        values = [float(r["axes"][p["axis"]][p["parameter"]]) for r in current
                  if r["axes"][p["axis"]][p["parameter"]] is not None]
        limit = float(current[-1]["limits"][p["parameter"]])
        x = np.array(values)
        sigma_within = np.mean(np.abs(np.diff(x))) / (2 / np.sqrt(np.pi))  # MR̄ / d2 (n = 2)
        want = min(limit - x.mean(), x.mean() + limit) / (3 * sigma_within)
        assert p["n"] == len(values)
        assert abs(p["cpk"] - want) <= 1e-9 * max(1.0, abs(want)), (p["axis"], p["parameter"])


# -- the station file as harness db and harness spc read it ---------------------------------------

def _station_file(folder: Path, *, reports: str = "reports", results: str = "",
                  name: str = "station.toml") -> Path:
    """A station file (a Zaber stage on a port that is never opened) beside its spec."""
    (folder / "spec.toml").write_bytes((ROOT / "tests" / "data" /
                                        "product_example.toml").read_bytes())
    path = folder / name
    path.write_text(
        'station_id = "line3-table1"\nproduct_spec = "spec.toml"\n'
        f"reports_dir = {json.dumps(reports)}\n"
        '[stage]\ndriver = "zaber-ascii"\nurl = "/dev/null"\ndevice = 1\naxis = 1\n'
        'deg_per_step = 0.000234375\n'
        '[[slot]]\nbus = 1\n[[slot.axis]]\nname = "X"\naddress = 0x48\n'
        + (f"[results]\nurl = {json.dumps(results)}\n" if results else ""),
        encoding="utf-8")
    return path


def test_station_file_supplies_the_reports_folder_and_the_database(
        reports: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str],
        monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("HARNESS_DB", raising=False)
    main(["db", "sync", "--reports-dir", str(reports)])
    want = _query(capsys, "--reports-dir", str(reports))
    assert len(want) == 6
    station = _station_file(tmp_path, reports=str(reports))
    assert _query(capsys, "--station-file", str(station)) == want  # its reports_dir's database
    # --reports-dir wins over the station's folder
    (tmp_path / "empty").mkdir()
    assert _query(capsys, "--station-file", str(station),
                  "--reports-dir", str(tmp_path / "empty")) == []
    # the station's [results] url wins over its folder's file; --db and HARNESS_DB over both
    elsewhere = tmp_path / "line.sqlite"
    lined = _station_file(tmp_path, reports=str(reports), results=f"sqlite:///{elsewhere}",
                          name="lined.toml")
    assert main(["db", "init", "--station", str(lined)]) == 0
    assert capsys.readouterr().out.startswith(f"sqlite:///{elsewhere}: at revision ")
    assert _query(capsys, "--station-file", str(lined)) == []
    assert _query(capsys, "--station-file", str(lined),
                  "--db", default_url(reports)) == want
    monkeypatch.setenv("HARNESS_DB", default_url(reports))
    assert _query(capsys, "--station-file", str(lined)) == want
    monkeypatch.delenv("HARNESS_DB")
    # the station-id filter keeps its name on query: the two options work together
    assert _query(capsys, "--station-file", str(station), "--station", "elsewhere") == []
    # and harness spc reads the same database through the station file
    assert main(["spc", "--station-file", str(station), "--json"]) in (0, 1)
    via_station = json.loads(capsys.readouterr().out)
    assert main(["spc", "--reports-dir", str(reports), "--json"]) in (0, 1)
    assert json.loads(capsys.readouterr().out) == via_station
    assert via_station["n_records"] == 6
    assert main(["spc", "--station-file", str(lined), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["n_records"] == 0


def test_station_file_ingest_and_sync_use_its_folder(tmp_path: Path,
                                                     capsys: pytest.CaptureFixture[str],
                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("HARNESS_DB", raising=False)
    station = _station_file(tmp_path, reports="rep")
    assert main(["db", "sync", "--station", str(station)]) == 2
    assert capsys.readouterr().err.strip() == \
        f"harness db: {station}: reports_dir {tmp_path / 'rep'}: not a folder"
    (tmp_path / "rep").mkdir()
    assert main(["db", "sync", "--station", str(station)]) == 0
    assert "0 uploaded" in capsys.readouterr().out
    assert (tmp_path / "rep" / "results.sqlite").is_file()
    assert main(["db", "ingest", "--station", str(station), str(tmp_path / "rep")]) == 2
    assert "no passport there" in capsys.readouterr().err


@pytest.mark.parametrize("problem", ["missing", "not toml", "bad results url", "no station_id"])
def test_a_bad_station_file_is_the_line_harness_accept_gives(
        problem: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    station = _station_file(tmp_path, results="mysql://db/line"
                            if problem == "bad results url" else "")
    if problem == "missing":
        station = tmp_path / "none.toml"
    elif problem == "not toml":
        station.write_text("station_id = \n")
    elif problem == "no station_id":
        station.write_text(station.read_text().replace('station_id = "line3-table1"\n', ""))
    capsys.readouterr()
    assert main(["accept", "--station", str(station), "--unit", "A1",
                 "--reports-dir", str(tmp_path)]) == 2
    (accept_line,) = capsys.readouterr().err.strip().splitlines()
    reason = accept_line.removeprefix("harness accept: ")
    assert reason != accept_line and str(station) in reason
    for argv in (["db", "init", "--station", str(station)],
                 ["db", "sync", "--station-file", str(station)],
                 ["db", "query", "--station-file", str(station)],
                 ["db", "export", "--station-file", str(station)],
                 ["db", "ingest", "--station", str(station), str(tmp_path)],
                 ["spc", "--station-file", str(station)]):
        assert main(argv) == 2, argv
        (line,) = capsys.readouterr().err.strip().splitlines()
        assert line == f"harness {argv[0]}: {reason}", argv
    assert not (tmp_path / "results.sqlite").exists()


def test_spc_station_file_is_not_for_records(tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    records = tmp_path / "r.json"
    records.write_text("[]")
    assert main(["spc", "--records", str(records), "--station-file",
                 str(_station_file(tmp_path))]) == 2
    assert "--station-file" in capsys.readouterr().err
