"""Usage errors of ``harness accept`` (and of ``pytest suites``, the same plugin): one line on
stderr naming the option or key, exit code 2, within seconds, and nothing written or moved —
no lot folder, journal or passport in the reports folder, no port opened. A station that cannot
be built is one line too, reported by one test, not by every test of every unit."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from harness.cli import main
from harness.core.errors import InputError
from harness.station.config import load_product_spec
from harness.station.preflight import SIM_SPEC, AcceptRequest, check_acceptance, runs_needed

REPO = Path(__file__).resolve().parent.parent
SUITES = REPO / "suites"
SPEC = REPO / "tests" / "data" / "product_example.toml"
POSITIONS = 91  # the simulated plan: 0…90° in 1° steps
LIMIT_S = 10.0


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() if p.is_file() else b"<dir>"
            for p in sorted(folder.rglob("*"))}


def _refused(capsys: pytest.CaptureFixture[str], reports: Path, *args: str) -> str:
    """Run ``harness accept`` in process; assert the usage error and return its line."""
    before = _snapshot(reports)
    t0 = time.monotonic()
    code = main(["accept", *args, "--reports-dir", str(reports)])
    elapsed = time.monotonic() - t0
    out, err = capsys.readouterr()
    lines = err.splitlines()
    assert code == 2, out + err
    assert len(lines) == 1, err
    assert lines[0].startswith("harness accept: ")
    assert elapsed < LIMIT_S
    assert out == ""  # pytest never started
    assert _snapshot(reports) == before  # nothing written
    return lines[0]


@pytest.mark.parametrize(("args", "names"), [
    (["--runs", "1"], ["--runs 1", "at least 2 runs", "repeatability", "compensation"]),
    (["--runs", "0"], ["--runs 0"]),
    (["--runs", "-3"], ["--runs -3"]),
    (["--sim-units", "0"], ["--sim-units 0", "1..32"]),
    (["--sim-units", "-1"], ["--sim-units -1"]),
    (["--sim-units", "33"], ["--sim-units 33"]),
    (["--sim-stage", "foo"], ["--sim-stage 'foo'", "zaber-ascii, smc100, cia402, manual"]),
    (["--sim-fault", "nosuchfault"], ["--sim-fault", "'nosuchfault'", "drop", "adc-nack"]),
    (["--sim-stage", "manual", "--sim-fault", "stall"],
     ["--sim-fault", "'stall'", "only the station faults", "interrupt"]),
    (["--sim-fault", "drop@5:1"], ["--sim-fault drop@5:1", "run 5", "4 runs"]),
    (["--sim-fault", "drop@1:92"], ["--sim-fault drop@1:92", "position 92", "91 positions"]),
    (["--runs", "2", "--sim-fault", "stall@3:1"], ["--sim-fault stall@3:1", "2 runs"]),
    (["--sim-fault", "drop@x:1"], ["--sim-fault", "NAME@RUN:POSITION"]),
    (["--unit", "A1", "--sim-units", "2"], ["--sim-units 2", "1 --unit"]),
    (["--unit", "A1", "--unit", "A1"], ["--unit A1", "twice"]),
    (["--sim-faulty-unit", "SIM-0003"], ["--sim-faulty-unit SIM-0003", "SIM-0001, SIM-0002"]),
    (["--unit", "A1", "--unit", "A2", "--sim-faulty-unit", "SIM-0001"],
     ["--sim-faulty-unit SIM-0001", "A1, A2"]),
    (["--sim-time-scale", "0"], ["--sim-time-scale"]),
    (["--sim-time-scale", "nan"], ["--sim-time-scale"]),
    (["--resume"], ["--resume", "--lot"]),
    (["--resume", "--lot", "NOPE"], ["--resume", "lot NOPE", "does not exist"]),
    (["--sim-plan", "no-such-plan.toml"], ["--sim-plan", "no-such-plan.toml"]),
    (["--operator-script", "no-such-script.json"], ["--operator-script",
                                                    "no-such-script.json"]),
])
def test_a_bad_option_is_one_line_naming_it_and_nothing_is_written(
        args: list[str], names: list[str], tmp_path: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    line = _refused(capsys, tmp_path, "--sim", *args)
    for name in names:
        assert name in line
    assert list(tmp_path.iterdir()) == []


def test_a_fault_beyond_a_sim_plan_is_refused_with_the_plan_named(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    plan = tmp_path / "plan.toml"
    plan.write_text("data_rate_sps = 8\n\n[plan]\nkind = \"list\"\n"
                    "angles_deg = [0.0, 45.0, 90.0]\nsamples = 4\n")
    reports = tmp_path / "reports"
    reports.mkdir()
    line = _refused(capsys, reports, "--sim", "--sim-plan", str(plan), "--sim-fault",
                    "drop@1:4")
    assert "--sim-fault drop@1:4" in line and "3 positions" in line and str(plan) in line
    assert list(reports.iterdir()) == []


def test_a_lot_with_these_units_needs_resume_and_another_plate_may_join_it(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    lot = tmp_path / "L1"
    lot.mkdir()
    (lot / "SIM-0002.journal.jsonl").write_text("{}\n")
    line = _refused(capsys, tmp_path, "--sim", "--lot", "L1")
    assert "--lot L1" in line and "SIM-0002" in line and "does not verify" in line
    assert "another --lot" in line
    # --resume on a lot that holds none of these units' journals
    line = _refused(capsys, tmp_path, "--sim", "--unit", "B1", "--lot", "L1", "--resume")
    assert "--resume" in line and "lot L1" in line and "B1" in line


def test_the_default_reports_folder_is_not_created_for_a_usage_error(tmp_path: Path) -> None:
    proc = subprocess.run([sys.executable, "-m", "harness.cli", "accept", "--sim", "--runs",
                           "1"], cwd=tmp_path, capture_output=True, text=True, check=False,
                          timeout=60)
    assert proc.returncode == 2
    assert len(proc.stderr.splitlines()) == 1 and "--runs 1" in proc.stderr
    assert list(tmp_path.iterdir()) == []


def test_plain_pytest_refuses_alike(tmp_path: Path) -> None:
    proc = subprocess.run([sys.executable, "-m", "pytest", str(SUITES), "-p", "no:cacheprovider",
                           "-q", "--sim", "--sim-fault", "drop@1:92", "--reports-dir",
                           str(tmp_path)], cwd=tmp_path, capture_output=True, text=True,
                          check=False, timeout=60)
    assert proc.returncode == int(pytest.ExitCode.USAGE_ERROR)
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert lines == ["ERROR: --sim-fault drop@1:92: position 92 is never reached (the "
                     f"simulated plan has {POSITIONS} positions per run)"]
    assert list(tmp_path.iterdir()) == []


# --- real stations: key, runs and devices ----------------------------------------------------


def _station(tmp_path: Path, *, stage: str = "manual", extra: str = "", bus: int = 1,
             key: str | None = "k.key", runs: int = 4, mountings: str = '["A"]') -> Path:
    (tmp_path / "reports").mkdir(exist_ok=True)
    (tmp_path / "spec.toml").write_bytes(SPEC.read_bytes())
    stages = {
        "manual": '[stage]\ndriver = "manual"\nmode = "read-back"\ntolerance_deg = 0.2\n'
                  'model = "fixture"\n',
        "zaber": '[stage]\ndriver = "zaber-ascii"\nurl = "/dev/ttyUSB0"\ndevice = 1\n'
                 'axis = 1\ndeg_per_step = 0.000234375\n',
    }
    slots = "".join(f"[[slot]]\nbus = {bus}\n"
                    f'[[slot.axis]]\nname = "X"\naddress = {x}\n'
                    f'[[slot.axis]]\nname = "Y"\naddress = {y}\n'
                    for x, y in (("0x48", "0x49"), ("0x4A", "0x4B")))
    text = (f'station_id = "t1"\nruns = {runs}\nmountings = {mountings}\n'
            'product_spec = "spec.toml"\nreports_dir = "reports"\n'
            + (f'key_file = "{key}"\n' if key else "") + extra + stages[stage]
            + slots)
    path = tmp_path / "station.toml"
    path.write_text(text)
    return path


def _key(tmp_path: Path, content: bytes | None = None, mode: int = 0o600,
         station_id: str = "t1") -> Path:
    """The station's key as ``k.key`` (a real pair, or ``content``) beside its ``k.pub.json``."""
    from harness.station.keys import init_keys

    private, public, _ = init_keys(tmp_path / "made", station_id)
    key = tmp_path / "k.key"
    key.write_bytes(private.read_bytes() if content is None else content)
    key.chmod(mode)
    (tmp_path / "k.pub.json").write_bytes(public.read_bytes())
    return key


@pytest.mark.parametrize(("setup", "names"), [
    ("none", ["key_file: none given", "harness keys init", "--station-id t1"]),
    ("missing", ["key_file", "k.key", "cannot read"]),
    ("garbage", ["key_file", "not an Ed25519 private key in PEM", "harness keys init"]),
    ("others", ["key_file", "readable by others", "chmod 600"]),
    ("folder", ["key_file", "not a regular file"]),
    ("other station", ["key_file", "the key of station t2, not of t1"]),
    ("other pair", ["key_file", "does not match its public key k.pub.json"]),
])
def test_a_key_problem_is_found_before_anything_moves(
        setup: str, names: list[str], tmp_path: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    station = _station(tmp_path, key=None if setup == "none" else "k.key")
    if setup == "garbage":
        _key(tmp_path, b"0123456789abcdef0123")
    elif setup == "others":
        _key(tmp_path, mode=0o644)
    elif setup == "folder":
        (tmp_path / "k.key").mkdir(mode=0o700)
    elif setup == "other station":
        _key(tmp_path, station_id="t2")
    elif setup == "other pair":
        _key(tmp_path)
        from harness.station.keys import init_keys

        _, other, _ = init_keys(tmp_path / "other", "t1")
        (tmp_path / "k.pub.json").write_bytes(other.read_bytes())
    line = _refused(capsys, tmp_path / "reports", "--station", str(station), "--unit", "A1")
    assert line.startswith(f"harness accept: {station}: key_file")
    for name in names:
        assert name in line
    assert "PRIVATE KEY" not in line


def test_runs_are_counted_per_mounting_for_the_held_out_compensation(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    _key(tmp_path)
    station = _station(tmp_path, runs=4, mountings='["A", "B", "A", "B"]')
    line = _refused(capsys, tmp_path / "reports", "--station", str(station), "--unit", "A1",
                    "--runs", "3")
    assert "--runs 3" in line and "mounting B" in line and "compensation" in line
    station = _station(tmp_path, runs=4, mountings='["A", "B", "C", "D"]')
    line = _refused(capsys, tmp_path / "reports", "--station", str(station), "--unit", "A1")
    assert f"{station}: runs = 4" in line and "mounting A gets 1" in line


def test_sim_options_need_sim(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    _key(tmp_path)
    station = _station(tmp_path)
    line = _refused(capsys, tmp_path / "reports", "--station", str(station), "--unit", "A1",
                    "--sim-fault", "stall")
    assert line == "harness accept: --sim-fault: only with --sim"


def test_runs_needed_follow_the_spec_s_checks() -> None:
    needs = {n.checks: (n.runs, n.per_mounting) for n in runs_needed(load_product_spec(SIM_SPEC))}
    assert needs == {"repeatability": (2, False), "compensation": (2, True)}


@pytest.mark.parametrize(("stage", "device"), [("zaber", "/dev/ttyUSB0"), ("manual", "/dev/i2c-1")])
def test_a_missing_device_is_one_line_reported_by_one_test(
        stage: str, device: str, tmp_path: Path) -> None:
    if Path(device).exists():
        pytest.skip(f"{device} exists on this machine")
    _key(tmp_path)
    station = _station(tmp_path, stage=stage)
    t0 = time.monotonic()
    proc = subprocess.run([sys.executable, "-m", "harness.cli", "accept", "--station",
                           str(station), "--unit", "A1", "--unit", "A2"], cwd=tmp_path,
                          capture_output=True, text=True, check=False, timeout=60,
                          stdin=subprocess.DEVNULL)
    assert time.monotonic() - t0 < LIMIT_S
    assert proc.returncode == 2
    err = proc.stderr.splitlines()
    assert len(err) == 1 and device in err[0], proc.stderr
    # once in pytest's report, once per unit in the verdict table, which says ERROR
    assert proc.stdout.count("ERROR at setup") == 1, proc.stdout
    assert proc.stdout.splitlines()[-1].startswith("11 skipped, 1 error in ")
    table = proc.stdout.split("passport verdicts")[1].splitlines()
    assert [line.split()[:2] for line in table if line.startswith("A")] == [
        ["A1", "ERROR"], ["A2", "ERROR"]]
    assert sum(device in line for line in table) == 2
    assert list((tmp_path / "reports").iterdir()) == []


# --- the rule itself: a fault the plan never reaches is refused, one it reaches is kept ------


@given(runs=st.integers(2, 6), run=st.integers(1, 40), position=st.integers(1, 400),
       name=st.sampled_from(["drop", "stall", "adc-nack", "interrupt"]))
def test_a_fault_is_refused_exactly_when_the_plan_never_reaches_it(
        runs: int, run: int, position: int, name: str) -> None:
    request = AcceptRequest(
        sim=True, station=None, units=(), runs=runs, reports_dir="/nonexistent-reports",
        lot=None, resume=False, operator_script=None, sim_units=1, sim_seed=None,
        sim_stage=None, sim_faulty_units=(), sim_faults=(f"{name}@{run}:{position}",),
        sim_time_scale=None, sim_plan=None)
    reachable = run <= runs and position <= POSITIONS
    if reachable:
        checked = check_acceptance(request)
        assert (checked.runs, checked.positions) == (runs, POSITIONS)
    else:
        with pytest.raises(InputError, match="never reached") as info:
            check_acceptance(request)
        assert str(info.value).startswith(f"--sim-fault {name}@{run}:{position}: ")
        assert ("run" if run > runs else "position") in str(info.value)


def test_unit_serials_name_the_simulated_units(tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["accept", "--sim", "--unit", "A1", "--unit", "A2", "--runs", "2",
                 "--sim-faulty-unit", "A2", "--reports-dir", str(tmp_path), "--lot", "N"])
    out = capsys.readouterr().out
    assert code == 1, out
    docs = {p.name: json.loads(p.read_text()) for p in (tmp_path / "N").glob("*.passport.json")}
    assert {n: d["verdict"] for n, d in docs.items()} == {"A1.passport.json": "PASS",
                                                          "A2.passport.json": "FAIL"}
    assert docs["A1.passport.json"]["unit"] == "A1"
