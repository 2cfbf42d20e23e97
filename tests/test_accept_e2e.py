"""``harness accept --sim`` end to end: every simulated stage, verdicts and exit codes, sealed
passports that verify and validate, replay, and reports."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from harness.cli import main
from harness.station.keys import TrustStore
from harness.station.schema import validate_passport
from harness.station.verify import verify_passport


def accept(capsys: pytest.CaptureFixture[str], reports: Path, lot: str, *extra: str
           ) -> tuple[int, str]:
    code = main(["accept", "--sim", "--reports-dir", str(reports), "--lot", lot, *extra])
    out, err = capsys.readouterr()
    return code, out + err


def passports(reports: Path, lot: str) -> dict[str, dict[str, object]]:
    return {p.name.split(".")[0]: json.loads(p.read_text())
            for p in sorted((reports / lot).glob("*.passport.json"))}


@pytest.mark.parametrize("stage", ["zaber-ascii", "smc100", "cia402", "manual"])
def test_every_simulated_stage_passes(stage: str, tmp_path: Path,
                                      capsys: pytest.CaptureFixture[str]) -> None:
    code, out = accept(capsys, tmp_path, "L1", "--sim-units", "1", "--sim-stage", stage)
    assert code == 0, out
    docs = passports(tmp_path, "L1")
    assert list(docs) == ["SIM-0001"]
    doc = docs["SIM-0001"]
    assert doc["verdict"] == "PASS"
    assert validate_passport(doc) is None
    kinds = [i["kind"] for i in doc["station"]["instruments"]]  # type: ignore[index]
    assert kinds[0] == stage
    assert kinds[1:] == ["ADS1100", "ADS1100"]


def test_manual_stage_answered_by_a_scripted_operator(tmp_path: Path,
                                                      capsys: pytest.CaptureFixture[str]) -> None:
    # the person reads the inclinometer: the script answers each set_angle with the angle
    answers = {"home": "0.000"}
    answers.update({f"set_angle deg={float(a)}": f"{a:.3f}" for a in range(91)})
    script = tmp_path / "operator.json"
    script.write_text(json.dumps({"answers": answers}))
    code, out = accept(capsys, tmp_path, "L2", "--sim-units", "1", "--sim-stage", "manual",
                       "--operator-script", str(script))
    assert code == 0, out
    assert passports(tmp_path, "L2")["SIM-0001"]["verdict"] == "PASS"


def test_an_unscripted_prompt_is_an_error_not_a_default(tmp_path: Path,
                                                        capsys: pytest.CaptureFixture[str]
                                                        ) -> None:
    script = tmp_path / "operator.json"
    script.write_text(json.dumps({"answers": {"home": "0.0"}}))
    code, out = accept(capsys, tmp_path, "L3", "--sim-units", "1", "--sim-stage", "manual",
                       "--operator-script", str(script))
    assert code == 2
    assert "set_angle deg=0.0" in out
    assert all(d["verdict"] != "PASS" for d in passports(tmp_path, "L3").values())


def test_three_units_pass_verify_validate_and_replay(tmp_path: Path,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    code, out = accept(capsys, tmp_path, "L4", "--sim-units", "3", "--sim-seed", "5")
    assert code == 0, out
    folder = tmp_path / "L4"
    docs = passports(tmp_path, "L4")
    assert sorted(docs) == ["SIM-0001", "SIM-0002", "SIM-0003"]
    for unit, doc in docs.items():
        assert doc["verdict"] == "PASS"
        assert validate_passport(doc) is None
        assert verify_passport(folder / f"{unit}.passport.json", TrustStore()).code == 0
        assert (folder / f"{unit}.html").read_text().startswith("<!doctype html>")
    assert (folder / "index.html").exists()
    paths = [str(p) for p in sorted(folder.glob("*.passport.json"))]
    assert main(["verify", *paths, str(folder)]) == 0
    out = capsys.readouterr().out
    assert out.count(": ok: PASS, signed by ed25519:") == 6  # named, and again in the lot
    assert "(simulated station sim)" in out and out.count(": ok: journal ended complete") == 3
    # replay recomputes the same numbers from the journal alone
    assert main(["replay", str(folder / "SIM-0002.journal.jsonl")]) == 0
    replayed = json.loads(capsys.readouterr().out)
    assert replayed["axes"] == docs["SIM-0002"]["axes"]
    assert replayed["verdict"] == "PASS"


def test_faulty_unit_fails_with_the_check_named(tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    code, out = accept(capsys, tmp_path, "L5", "--sim-units", "2",
                       "--sim-faulty-unit", "SIM-0002")
    assert code == 1, out
    docs = passports(tmp_path, "L5")
    assert docs["SIM-0001"]["verdict"] == "PASS"
    bad = docs["SIM-0002"]
    assert bad["verdict"] == "FAIL"
    failed = [c["name"] for a in bad["axes"].values() for c in a["checks"]  # type: ignore[attr-defined]
              if c["verdict"] == "fail"]
    assert set(failed) & {"bias_mps2", "scale_error_ppm", "misalignment_deg"}
    assert any(name in str(bad["verdict_reason"]) for name in failed)


@pytest.mark.parametrize(("fault", "verdict"), [
    ("flag,flag=FQ@2:10", "ERROR"),          # stage encoder fault during run 2
    ("stall@1:3", "ERROR"),                   # the table stalls
    ("adc-nack-persistent@3:50", "ERROR"),    # an ADC stops answering
    ("interrupt@4:90", "INCOMPLETE"),         # Ctrl-C in the last run
])
def test_hardware_fault_is_error_and_abort_incomplete(fault: str, verdict: str, tmp_path: Path,
                                                      capsys: pytest.CaptureFixture[str]) -> None:
    code, out = accept(capsys, tmp_path, "L6", "--sim-units", "2", "--sim-fault", fault)
    assert code == 2, out
    docs = passports(tmp_path, "L6")
    assert {d["verdict"] for d in docs.values()} == {verdict}
    for unit in docs:
        journal = (tmp_path / "L6" / f"{unit}.journal.jsonl").read_text().splitlines()
        end, sig = json.loads(journal[-2]), json.loads(journal[-1])
        assert end["type"] == "end" and end["status"] in ("error", "aborted")
        assert sig["type"] == "sig"  # the end record is signed before its fsync


def test_transient_adc_nack_is_recovered_and_journaled(tmp_path: Path,
                                                       capsys: pytest.CaptureFixture[str]
                                                       ) -> None:
    code, out = accept(capsys, tmp_path, "L7", "--sim-units", "1", "--sim-fault", "adc-nack@1:5")
    assert code == 0, out
    doc = passports(tmp_path, "L7")["SIM-0001"]
    assert doc["verdict"] == "PASS"
    assert [e["kind"] for e in doc["events"]] == ["retry"]  # type: ignore[index]


def test_bad_serials_and_lots_are_refused_before_touching_disk(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    for lot in ("../escape", "a/b", "ok\x00no", "Ло т", "x" * 40):
        code, out = accept(capsys, tmp_path, lot, "--sim-units", "1")
        assert code == 2, lot
        assert "lot" in out
    assert list(tmp_path.iterdir()) == []


def test_accept_works_from_any_directory(tmp_path: Path) -> None:
    proc = subprocess.run([sys.executable, "-m", "harness.cli", "accept", "--sim",
                           "--sim-units", "1", "--lot", "CWD"], cwd=tmp_path,
                          capture_output=True, text=True, check=False, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert (tmp_path / "reports" / "CWD" / "SIM-0001.passport.json").exists()


def test_resume_finishes_an_aborted_unit_with_the_uninterrupted_numbers(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code, out = accept(capsys, tmp_path, "R1", "--sim-units", "1", "--sim-seed", "3",
                       "--sim-fault", "interrupt@3:40")
    assert code == 2, out
    assert passports(tmp_path, "R1")["SIM-0001"]["verdict"] == "INCOMPLETE"
    code, out = accept(capsys, tmp_path, "R1", "--sim-units", "1", "--sim-seed", "3", "--resume")
    assert code == 0, out
    resumed = json.loads((tmp_path / "R1" / "SIM-0001.resumed-1.passport.json").read_text())
    # the INCOMPLETE passport stands beside it: a sealed passport is never replaced
    first = json.loads((tmp_path / "R1" / "SIM-0001.passport.json").read_text())
    assert first["verdict"] == "INCOMPLETE" and (first["resumed"], resumed["resumed"]) == (0, 1)
    code, out = accept(capsys, tmp_path, "R2", "--sim-units", "1", "--sim-seed", "3")
    assert code == 0, out
    straight = passports(tmp_path, "R2")["SIM-0001"]
    assert resumed["verdict"] == "PASS"
    for axis in ("X", "Y"):
        assert resumed["axes"][axis]["pooled"] == straight["axes"][axis]["pooled"]  # type: ignore[index]
    journal = (tmp_path / "R1" / "SIM-0001.journal.jsonl").read_text().splitlines()
    kinds = [json.loads(line)["type"] for line in journal]
    # runs 1 and 2 were measured once: the resume repeated only the interrupted run 3
    assert kinds.count("run_end") == 4
    assert kinds.count("run_start") == 5
    code, out = accept(capsys, tmp_path, "R1", "--sim-units", "1", "--sim-seed", "3", "--resume")
    assert code == 2 and "sealed PASS" in out and "nothing to resume" in out
    # both passports verify, and the manifest lists both seals
    assert main(["verify", str(tmp_path / "R1")]) == 0
    lines = [json.loads(x) for x in (tmp_path / "R1" / "lot.manifest.jsonl").read_text()
             .splitlines()]
    assert [(x["event"], x.get("verdict")) for x in lines] == [
        ("started", None), ("sealed", "INCOMPLETE"), ("sealed", "PASS")]


def test_pytest_suites_records_unit_verdict_and_passport_in_junit(tmp_path: Path) -> None:
    suites = Path(__file__).resolve().parent.parent / "suites"
    xml = tmp_path / "junit.xml"
    proc = subprocess.run([sys.executable, "-m", "pytest", str(suites), "--sim", "--sim-units",
                           "1", "--reports-dir", str(tmp_path), "--lot", "J1", "-p",
                           "no:cacheprovider", f"--junitxml={xml}", "-q"],
                          capture_output=True, text=True, check=False, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "SIM-0001  PASS" in proc.stdout
    text = xml.read_text()
    assert '<property name="unit" value="SIM-0001"' in text
    assert '<property name="verdict SIM-0001" value="PASS"' in text
    assert 'name="passport SIM-0001"' in text and "SIM-0001.passport.json" in text
