"""The operator station without a browser: the link protocol, the state the page is built on,
the safety rules of the API, and whole lots through ``harness serve`` — passports equal to
``harness accept``'s, a server killed mid-lot leaving journals that ``--resume`` completes."""

from __future__ import annotations

import itertools
import json
import os
import signal
import threading
import time
import warnings
from pathlib import Path
from typing import Any

import httpx
import pytest

with warnings.catch_warnings():  # starlette's TestClient would rather have httpx's successor
    warnings.simplefilter("ignore")
    from starlette.testclient import TestClient

from drivers.base import Prompt
from drivers.errors import OperatorAbort
from harness.cli import main as harness_main
from harness.core.errors import InputError
from harness.station.live import Link, compact_record, parse_link_fds
from harness.web.app import TOKEN_COOKIE, create_app
from harness.web.runner import LotRunner, StationSetup
from harness.web.state import StationView
from tests import webstation as ws

# whole lots in processes of their own: one worker keeps them off each other's cores
pytestmark = pytest.mark.xdist_group("web-station")


# --- the link -------------------------------------------------------------------------------


def _link_pair() -> tuple[Link, Any, Any]:
    to_child_r, to_child_w = os.pipe()
    from_child_r, from_child_w = os.pipe()
    link = Link(to_child_r, from_child_w)
    return link, os.fdopen(to_child_w, "w", buffering=1), os.fdopen(from_child_r, "r")


def test_a_prompt_is_answered_over_the_link_by_its_number_only() -> None:
    link, answers, stream = _link_pair()
    got: list[str] = []
    t = threading.Thread(target=lambda: got.append(link.ask(
        Prompt("set_angle", "set 45", {"deg": 45.0}, expect="float"))))
    t.start()
    msg = json.loads(stream.readline())
    assert msg == {"type": "ask", "n": 1, "prompt": {"id": "set_angle", "text": "set 45",
                                                     "params": {"deg": 45.0},
                                                     "expect": "float"}}
    answers.write(json.dumps({"type": "answer", "n": 7, "answer": "1.0"}) + "\n")  # not asked
    answers.write("not json\n")
    answers.write(json.dumps({"type": "answer", "n": 1, "answer": "45.01"}) + "\n")
    t.join(5)
    assert got == ["45.01"]
    answers.close()
    stream.close()
    link.close()


def test_a_closed_link_is_an_operator_abort_and_a_send_never_fails() -> None:
    link, answers, stream = _link_pair()
    answers.close()  # the station went away
    with pytest.raises(OperatorAbort, match="closed the link"):
        link.ask(Prompt("home", "level"))
    stream.close()  # nobody reads any more
    for _ in range(3):
        link.send("progress", run=1)  # dropped, not raised
    link.close()


def test_link_fds_are_checked_in_one_line() -> None:
    with pytest.raises(InputError, match="expected two file descriptors"):
        parse_link_fds("3")
    with pytest.raises(InputError, match="is not open"):
        parse_link_fds("900,901")


def test_a_streamed_position_carries_each_channels_statistics_not_its_codes() -> None:
    rec = compact_record("position", {"run": 0, "index": 3, "commanded_deg": 9.0,
                                      "channels": {"X": {"codes": [1, 2, 3], "mean": 2.0,
                                                         "std": 1.0, "n": 3,
                                                         "saturated": False}}})
    assert rec["channels"] == {"X": {"mean": 2.0, "std": 1.0, "n": 3, "saturated": False}}
    assert rec["commanded_deg"] == 9.0


# --- the state ------------------------------------------------------------------------------


def test_the_state_follows_the_stream_from_start_to_verdicts() -> None:
    view = StationView(station={"slots": 2})
    view.start_lot("L1", ["A1", "A2"], resume=False, now=0.0)
    assert [u.state for u in view.units] == ["waiting", "waiting"]
    view.apply({"type": "lot", "lot": "L1", "units": ["A1", "A2"], "g_mps2": 9.81,
                "axes": {"A1": {"X": {"k0_mps2_per_code": 1e-3, "phase_deg": {"A": 0.0}}}}},
               1.0)
    assert [u.state for u in view.units] == ["running", "running"]
    assert view.lot is not None and view.lot["state"] == "running"
    view.apply({"type": "progress", "run": 2, "runs": 4, "position": 10, "positions": 20,
                "angle_deg": 45.0, "mounting": "A", "remaining_s": 100.0}, 2.0)
    assert view.progress is not None and view.progress["fraction"] == pytest.approx(1.5 / 4)
    view.apply({"type": "ask", "n": 3, "prompt": {"id": "home", "text": "t", "params": {},
                                                  "expect": "confirm"}}, 3.0)
    assert view.prompt is not None and view.prompt["n"] == 3
    view.answered(2)
    assert view.prompt is not None  # another number: still asked
    view.answered(3)
    assert view.prompt is None
    for unit in ("A1", "A2"):  # the plate's fault reaches every journal: listed once
        view.apply({"type": "journal", "unit": unit, "record": "event", "kind": "retry",
                    "message": "2 bounded retries recovered"}, 4.0)
    assert [(e["kind"], e["text"]) for e in view.events] == [
        ("retry", "2 bounded retries recovered")]
    view.apply({"type": "sealed", "units": [
        {"unit": "A1", "verdict": "PASS", "reason": "every check passed",
         "passport": "A1.passport.json"},
        {"unit": "A2", "verdict": "FAIL", "reason": "failed checks: X:bias_mps2",
         "passport": "A2.passport.json"}]}, 5.0)
    view.finish(1, None)
    d = view.to_dict()
    assert [(u["serial"], u["state"]) for u in d["units"]] == [("A1", "PASS"), ("A2", "FAIL")]
    assert d["units"][0]["page"] == "/reports/L1/A1.html"
    assert d["lot"]["state"] == "done" and d["lot"]["exit_code"] == 1


def test_a_process_that_dies_before_its_verdicts_leaves_no_unit_running() -> None:
    view = StationView(station={"slots": 1})
    view.start_lot("L2", ["A1"], resume=False, now=0.0)
    view.apply({"type": "lot", "lot": "L2", "units": ["A1"]}, 1.0)
    view.finish(-9, None)  # killed
    assert view.units[0].state == "ERROR"
    assert view.units[0].reason


# --- the API's safety -----------------------------------------------------------------------


def _runner(tmp_path: Path) -> LotRunner:
    return LotRunner(StationSetup(("--sim",), tmp_path, 2, True, (), {"mode": "sim"}))


def test_posts_must_be_json_from_the_page_itself(tmp_path: Path) -> None:
    client = TestClient(create_app(_runner(tmp_path)))
    ok = client.post("/api/sign-in", json={"operator": "A. Ivanova"})
    assert ok.status_code == 200 and ok.json()["operator"] == "A. Ivanova"
    form = client.post("/api/sign-in", data={"operator": "x"})  # a cross-site form's body
    assert form.status_code == 403
    evil = client.post("/api/sign-out", json={},
                       headers={"Origin": "http://evil.example", "Sec-Fetch-Site": "cross-site"})
    assert evil.status_code == 403
    other = client.post("/api/sign-out", json={}, headers={"Origin": "http://evil.example"})
    assert other.status_code == 403 and "another site" in other.json()["error"]
    assert client.get("/api/state").json()["operator"] == "A. Ivanova"  # nothing changed
    bad = client.post("/api/sign-in", json={"operator": "   "})
    assert bad.status_code == 400 and "operator" in bad.json()["error"]


def test_off_loopback_every_request_needs_the_station_token(tmp_path: Path) -> None:
    token = "s3cret-token-0123456789"
    client = TestClient(create_app(_runner(tmp_path), token=token), follow_redirects=False)
    assert client.get("/api/state").status_code == 401
    assert client.post("/api/sign-in", json={"operator": "x"}).status_code == 401
    assert client.get("/?token=wrong-token-0123456789").status_code == 401
    r = client.get(f"/?token={token}")
    assert r.status_code == 303 and TOKEN_COOKIE in r.cookies
    assert client.get("/api/state").status_code == 200  # the cookie now
    assert client.post("/api/sign-in", json={"operator": "x"}).status_code == 200
    fresh = TestClient(create_app(_runner(tmp_path), token=token))
    assert fresh.post("/api/sign-in", json={"operator": "x"},
                      headers={"X-Station-Token": token}).status_code == 200


def test_harness_serve_off_loopback_refuses_a_post_without_its_token(tmp_path: Path) -> None:
    token = "line3-station-token-2f9a"
    token_file = tmp_path / "token.txt"
    token_file.write_text(token + "\n", encoding="utf-8")
    plan = ws.write_plan(tmp_path)
    with ws.serving(tmp_path, plan, "--token-file", str(token_file), host="0.0.0.0") as srv, \
            srv.client() as c:
        assert c.post("/api/sign-in", json={"operator": "x"}).status_code == 401
        assert c.get("/api/state").status_code == 401
        ok = c.post("/api/sign-in", json={"operator": "x"}, headers={"X-Station-Token": token})
        assert ok.status_code == 200
        cross = c.post("/api/sign-out", json={}, headers={
            "X-Station-Token": token, "Origin": "http://evil.example",
            "Sec-Fetch-Site": "cross-site"})
        assert cross.status_code == 403
    assert f"?token={token}" in (tmp_path / "serve.out").read_text(encoding="utf-8")


def test_the_reports_route_serves_pages_and_passports_never_journals_or_keys(
        tmp_path: Path) -> None:
    lot = tmp_path / "LOT1"
    lot.mkdir()
    for name in ("A1.passport.json", "A1.html", "A1.journal.jsonl", "index.html"):
        (lot / name).write_text("{}", encoding="utf-8")
    (tmp_path / "station.key").write_text("secret", encoding="utf-8")
    client = TestClient(create_app(_runner(tmp_path)))
    assert client.get("/reports/LOT1/A1.passport.json").status_code == 200
    assert client.get("/reports/LOT1/index.html").status_code == 200
    assert client.get("/reports/LOT1/A1.journal.jsonl").status_code == 404
    assert client.get("/reports/LOT1/..%2Fstation.key").status_code == 404
    assert client.get("/reports/../station.key").status_code == 404


def test_serials_are_checked_per_slot_before_anything_starts(tmp_path: Path) -> None:
    client = TestClient(create_app(_runner(tmp_path)))
    assert client.post("/api/start", json={"serials": ["A1", "A2"]}).json()["error"] == \
        "operator: sign in first"
    client.post("/api/sign-in", json={"operator": "op"})
    for serials, error in ((["A1", ""], "slot 2: no unit serial"),
                           (["A1", "A 2"], "slot 2: unit serial 'A 2'"),
                           (["A1", "A1"], "slot 2: A1 is in slot 1 already"),
                           (["A1"], "serials: expected 2")):
        r = client.post("/api/start", json={"serials": serials})
        assert r.status_code == 400 and r.json()["error"].startswith(error), r.text
    assert client.get("/api/state").json()["lot"] is None
    assert not list(tmp_path.glob("*/lot.manifest.jsonl"))


# --- whole lots -----------------------------------------------------------------------------


def _accept(tmp_path: Path, plan: Path, lot: str, *extra: str) -> int:
    return harness_main(["accept", "--sim", "--sim-stage", "manual", "--sim-plan", str(plan),
                         "--runs", str(ws.RUNS), "--sim-seed", "7", "--unit", "U1", "--unit",
                         "U2", "--sim-faulty-unit", "U2", "--operator", "A. Ivanova",
                         "--operator-script", str(ws.write_script(tmp_path)), "--lot", lot,
                         "--no-html", *extra])


def test_a_lot_at_the_station_seals_the_passports_harness_accept_seals(tmp_path: Path) -> None:
    plan = ws.write_plan(tmp_path)
    served_reports = tmp_path / "served"
    served_reports.mkdir()
    with ws.serving(served_reports, plan, "--sim-faulty-unit", "U2") as srv, \
            srv.client() as c:
        assert c.post("/api/sign-in", json={"operator": "A. Ivanova"}).status_code == 200
        r = c.post("/api/start", json={"serials": ["U1", "U2"]})
        assert r.status_code == 202, r.text
        second = c.post("/api/start", json={"serials": ["U3", "U4"]})
        assert second.status_code == 409  # one lot at a time
        state = ws.answer_prompts(c)
        assert state["lot"]["exit_code"] == 1
        assert [(u["serial"], u["state"]) for u in state["units"]] == [("U1", "PASS"),
                                                                       ("U2", "FAIL")]
        live = c.get("/api/unit/U1/live").json()
        assert [r["run"] for r in live["axes"]["X"]["runs"]] == [1, 2]
        page = c.get(state["units"][0]["page"])
        assert page.status_code == 200 and "U1" in page.text
        lot = state["lot"]["name"]
        # the results database has the lot (the acceptance uploaded its passports)
        recent = state["recent_lots"][0]
        assert (recent["lot"], recent["source"], recent["pass"], recent["fail"]) == (
            lot, "database", 1, 1)
    cli_reports = tmp_path / "cli"
    cli_reports.mkdir()
    assert _accept(tmp_path, plan, "CLI", "--reports-dir", str(cli_reports)) == 1
    served = ws.passports(served_reports / lot, ["U1", "U2"])
    cli = ws.passports(cli_reports / "CLI", ["U1", "U2"])
    for unit in ("U1", "U2"):
        assert ws.numbers(served[unit]) == ws.numbers(cli[unit])
        assert served[unit]["station"]["operator"] == "A. Ivanova"


def test_a_server_killed_mid_lot_leaves_journals_that_resume_completes(tmp_path: Path) -> None:
    plan = ws.write_plan(tmp_path)
    reports = tmp_path / "r"
    reports.mkdir()
    with ws.serving(reports, plan, "--sim-faulty-unit", "U2") as srv, srv.client() as c:
        c.post("/api/sign-in", json={"operator": "A. Ivanova"})
        assert c.post("/api/start", json={"serials": ["U1", "U2"]}).status_code == 202
        state = ws.answer_prompts(c, stop_after=12)
        lot = state["lot"]["name"]
        assert state["prompt"] is not None
        os.kill(srv.proc.pid, signal.SIGKILL)
        srv.proc.wait(10)
    folder = reports / lot
    # the acceptance process outlives the server: its next answer never comes, so the
    # journals end "aborted" and the passports say INCOMPLETE
    log = reports / "serve-logs" / f"{lot}.log"
    deadline = time.monotonic() + 60
    # its last line, once the station lock is free: "harness accept: <why it is INCOMPLETE>"
    while "harness accept: " not in log.read_text(encoding="utf-8", errors="replace"):
        assert time.monotonic() < deadline, "the acceptance did not end after the server died"
        time.sleep(0.2)
    for doc in ws.passports(folder, ["U1", "U2"]).values():
        assert doc["verdict"] == "INCOMPLETE"
    assert _accept(tmp_path, plan, lot, "--reports-dir", str(reports), "--resume") == 1
    after = ws.passports(folder, ["U1", "U2"])
    assert (after["U1"]["verdict"], after["U2"]["verdict"]) == ("PASS", "FAIL")


def _stream_states(srv: ws.Served, got: list[dict[str, Any]], stop: threading.Event) -> None:
    with httpx.Client(base_url=srv.url, timeout=30.0) as c, \
            c.stream("GET", "/api/events") as r:
        for line in r.iter_lines():
            if line.startswith("data: "):
                got.append(json.loads(line.removeprefix("data: ")))
            if stop.is_set():
                return


def test_a_motorised_lot_streams_its_faults_counts_down_and_aborts_to_a_resume(
        tmp_path: Path) -> None:
    plan = ws.write_plan(tmp_path)
    reports = tmp_path / "r"
    reports.mkdir()
    with ws.serving(reports, plan, "--sim-time-scale", "40", "--sim-fault", "adc-nack@1:3",
                    stage="zaber-ascii") as srv, srv.client() as c:
        streams: list[list[dict[str, Any]]] = [[], []]
        stop = threading.Event()
        readers = [threading.Thread(target=_stream_states, args=(srv, got, stop), daemon=True)
                   for got in streams]
        for t in readers:
            t.start()
        c.post("/api/sign-in", json={"operator": "B. Petrov"})
        assert c.post("/api/start", json={"serials": ["M1", "M2"]}).status_code == 202
        seen: list[float] = []
        state = ws.wait_for(c, lambda s: s["progress"] is not None
                            and s["progress"]["position"] >= 6 and s["progress"]["run"] == 1)
        for _ in range(10):  # the time to go, as the page shows it, never goes up
            state = c.get("/api/state").json()
            if state["progress"]["remaining_s"] is not None:
                seen.append(state["progress"]["remaining_s"])
            time.sleep(0.05)
        assert seen and all(b <= a for a, b in itertools.pairwise(seen))
        assert any(e["kind"] == "retry" for e in state["events"]), state["events"]
        assert c.post("/api/abort", json={}).status_code == 202
        state = ws.wait_for(c, lambda s: s["lot"]["state"] == "done")
        assert state["lot"]["exit_code"] == 2
        assert {u["state"] for u in state["units"]} == {"INCOMPLETE"}
        lot = state["lot"]["name"]
        assert state["resumable"] == [{"lot": lot, "units": ["M1", "M2"]}]
        time.sleep(0.5)
        stop.set()
        # two browsers, one state: both streams saw the same last version
        assert streams[0] and streams[1]
        assert streams[0][-1]["version"] == streams[1][-1]["version"] == \
            c.get("/api/state").json()["version"]
        assert c.post("/api/resume", json={"lot": lot}).status_code == 202
        state = ws.wait_for(c, lambda s: s["lot"]["state"] == "done" and s["lot"]["resume"])
        assert [(u["serial"], u["state"]) for u in state["units"]] == [("M1", "PASS"),
                                                                       ("M2", "PASS")]
        assert state["resumable"] == []
    docs = ws.passports(reports / lot, ["M1", "M2"])
    assert {d["verdict"] for d in docs.values()} == {"PASS"}
    assert {d["station"]["operator"] for d in docs.values()} == {"B. Petrov"}


def test_an_abort_while_a_prompt_waits_answers_it_abort(tmp_path: Path) -> None:
    plan = ws.write_plan(tmp_path)
    with ws.serving(tmp_path, plan) as srv, srv.client() as c:
        c.post("/api/sign-in", json={"operator": "op"})
        assert c.post("/api/start", json={"serials": ["P1", "P2"]}).status_code == 202
        state = ws.answer_prompts(c, stop_after=3)
        stale = state["prompt"]["n"] - 1
        assert c.post("/api/answer", json={"n": stale, "answer": "0"}).status_code == 409
        assert c.post("/api/abort", json={}).status_code == 202
        state = ws.wait_for(c, lambda s: s["lot"]["state"] == "done")
    assert state["lot"]["exit_code"] == 2 and "operator aborted" in state["lot"]["message"]
    assert {u["state"] for u in state["units"]} == {"INCOMPLETE"}
    assert state["resumable"] == [{"lot": state["lot"]["name"], "units": ["P1", "P2"]}]
