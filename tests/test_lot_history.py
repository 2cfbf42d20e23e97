"""A lot's history end to end: an interrupted attempt, its resumption as a passport of its own,
a retest as the next attempt, the signed manifest that lists them all, the lot page that shows
which is current, and verify of the reports root. No passport is ever replaced."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from harness.cli import main
from harness.station.manifest import read_manifest
from harness.station.report import lot_page

UNIT = "SIM-0001"


def _accept(root: Path, *extra: str) -> int:
    return main(["accept", "--sim", "--sim-units", "1", "--runs", "2", "--reports-dir",
                 str(root), "--lot", "H", "--no-html", *extra])


@pytest.fixture(scope="module")
def history(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    root = tmp_path_factory.mktemp("history")
    codes = [_accept(root, "--sim-fault", "interrupt@2:10")]
    folder = root / "H"
    digests = {p.name: p.read_bytes() for p in folder.glob("*.passport.json")}
    codes.append(_accept(root, "--resume"))
    codes.append(_accept(root))  # a retest
    return {"root": root, "folder": folder, "codes": codes, "first": digests}


def test_each_step_is_a_file_of_its_own_and_none_is_replaced(history: dict[str, Any]) -> None:
    folder: Path = history["folder"]
    assert history["codes"] == [2, 0, 0]
    names = sorted(p.name for p in folder.glob("*.passport.json"))
    assert names == [f"{UNIT}.attempt-2.passport.json", f"{UNIT}.passport.json",
                     f"{UNIT}.resumed-1.passport.json"]
    for name, data in history["first"].items():  # the INCOMPLETE passport is untouched
        assert (folder / name).read_bytes() == data
    docs = {n: json.loads((folder / n).read_text()) for n in names}
    assert [(d["attempt"], d["resumed"], d["verdict"]) for d in docs.values()] == [
        (2, 0, "PASS"), (1, 0, "INCOMPLETE"), (1, 1, "PASS")]
    events = [(e["event"], e["attempt"], e.get("verdict")) for e in read_manifest(folder).lines]
    assert events == [("started", 1, None), ("sealed", 1, "INCOMPLETE"), ("sealed", 1, "PASS"),
                      ("started", 2, None), ("sealed", 2, "PASS")]
    assert read_manifest(folder).current() == {UNIT: 2}


def test_verify_of_the_reports_root_checks_every_lot(history: dict[str, Any],
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["verify", str(history["root"])]) == 0
    out = capsys.readouterr().out.splitlines()
    assert len(out) == 6 and all(": ok: " in line for line in out)
    assert out[-1].endswith("every file present and listed, every line signed")


def test_a_resumed_passport_renamed_as_the_first_fails_its_names(
        history: dict[str, Any], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import shutil

    lot = tmp_path / "H"
    shutil.copytree(history["folder"], lot)
    (lot / f"{UNIT}.passport.json").unlink()
    (lot / f"{UNIT}.resumed-1.passport.json").rename(lot / f"{UNIT}.passport.json")
    assert main(["verify", "--trusted-keys",
                 str(history["root"] / ".sim-station-key" / "sim.pub.json"), str(lot)]) == 1
    out = capsys.readouterr().out
    assert f"resumed 1, its name is {UNIT}.passport.json (expected " \
        f"{UNIT}.resumed-1.passport.json)" in out
    assert f"replaced: passport {UNIT}.passport.json" in out
    assert f"missing: passport {UNIT}.resumed-1.passport.json" in out


def test_the_lot_page_lists_every_passport_and_marks_the_current_one(
        history: dict[str, Any]) -> None:
    folder: Path = history["folder"]
    docs = [json.loads(p.read_text()) for p in sorted(folder.glob("*.passport.json"))]
    page = lot_page(docs, "Lot H")
    assert "PASS</span> 1 of 1 units (3 passports)" in page
    assert "1 (retested: attempt 2)" in page
    assert "1, resumed 1 (retested: attempt 2)" in page
    assert "2 <b>(current)</b>" in page
    assert f"href='{UNIT}.resumed-1.html'" in page and f"href='{UNIT}.attempt-2.html'" in page


def test_resume_after_the_retest_has_nothing_to_do(history: dict[str, Any],
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    assert _accept(history["root"], "--resume") == 2
    err = capsys.readouterr().err
    assert f"attempt 2 of {UNIT} in lot H is sealed PASS" in err and "nothing to resume" in err


def test_a_simulated_passport_says_so_on_its_page(history: dict[str, Any]) -> None:
    from harness.station.report import unit_page

    doc = json.loads((history["folder"] / f"{UNIT}.attempt-2.passport.json").read_text())
    assert doc["station"]["simulated"] is True
    assert "sim (simulated station)" in unit_page(doc)
    assert "(simulated station)" not in unit_page({**doc, "station": {**doc["station"],
                                                                       "simulated": False}})
