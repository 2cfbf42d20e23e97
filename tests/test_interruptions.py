"""Interrupted acceptances, in real subprocesses with the simulated clock paced against real time
(``--sim-time-scale``): SIGKILL mid-run leaves journals that verify up to their last line and
``--resume`` finishes them from their last signature with the numbers of an uninterrupted run;
a kill once the journals have ended leaves them complete and unsealed, and ``--resume`` seals
them; SIGINT and SIGTERM stop the stage, end every journal "aborted", and leave signed INCOMPLETE
passports, exit code 2."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path
from typing import Any

import pytest

from harness.station.journal import parse_journal, read_journal
from harness.station.keys import TrustStore
from harness.station.schema import validate_passport
from harness.station.verify import OK, verify_journal, verify_lot, verify_passport

UNITS = ("SIM-0001", "SIM-0002")
POSITIONS = 91  # the simulated plan: 0…90° in 1° steps
#: Station seconds per wall second: a run (~320 station s, 91 positions) lasts ≥ 0.64 s of wall
#: time, so a poll of the journal every 10 ms lands the signal well inside the run it waits for
#: (the whole 4-run acceptance is ~1275 station s, ~2.6 s of wall time).
TIME_SCALE = "500"


def _cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "harness.cli", "accept", "--sim", *args]


_OUTPUTS: dict[int, tuple[Path, Path]] = {}


def _start(argv: list[str], cwd: Path, name: str) -> tuple[subprocess.Popen[bytes], Path, Path]:
    out, err = cwd / f"{name}.out", cwd / f"{name}.err"
    with out.open("wb") as fo, err.open("wb") as fe:  # files, not pipes: nothing can block
        proc = subprocess.Popen(argv, cwd=cwd, stdout=fo, stderr=fe)
    _OUTPUTS[proc.pid] = (out, err)
    return proc, out, err


def _outputs(proc: subprocess.Popen[bytes]) -> tuple[Path, Path]:
    return _OUTPUTS[proc.pid]


def _records(path: Path) -> list[dict[str, Any]]:
    """The complete lines of a journal being written (a torn last line is skipped)."""
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        return []
    return [json.loads(line) for line in data.split(b"\n")[:-1]]


def _positions_in_run(records: list[dict[str, Any]], run: int) -> int:
    return sum(1 for r in records if r["type"] == "position" and r["run"] == run)


def _wait_until_inside_run(proc: subprocess.Popen[bytes], journals: list[Path], run: int,
                           positions: int, timeout_s: float = 60.0) -> dict[Path, int]:
    """Poll the journals until every one has ``positions`` positions of ``run`` (0-based);
    returns the positions of that run seen in each."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise AssertionError(f"the acceptance ended ({proc.returncode}) before the signal: "
                                 + "".join(p.read_text()[-2000:] for p in _outputs(proc)))
        seen = {j: _positions_in_run(_records(j), run) for j in journals}
        if all(n >= positions for n in seen.values()):
            return seen
        time.sleep(0.01)
    raise AssertionError(f"no {positions} positions of run {run + 1} within {timeout_s} s")


def _children(pid: int) -> list[int]:
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except (OSError, IndexError):
            continue
        if int(fields[1]) == pid:
            out.append(int(stat.parent.name))
    return out


def _no_temp_files(folder: Path) -> None:
    assert [p.name for p in folder.iterdir() if p.name.endswith(".tmp")] == []


#: No key but the simulated station's own, which a simulated reports root trusts by itself.
NO_KEYS = TrustStore()


def _verifies(path: Path) -> None:
    """The passport or journal verifies under the simulated station's key of its reports root."""
    found = (verify_journal if path.name.endswith(".journal.jsonl") else verify_passport)(
        path, NO_KEYS)
    assert found.code == OK, found.line()


def _lot_verifies(folder: Path) -> None:
    findings = verify_lot(folder, NO_KEYS)
    assert findings and all(f.code == OK for f in findings), [f.line() for f in findings]


def test_sigkill_mid_run_then_resume_repeats_nothing_and_matches_an_uninterrupted_run(
        tmp_path: Path) -> None:
    lot, seed = "K", "7"
    common = ["--sim-units", "2", "--sim-seed", seed]
    # the uninterrupted reference runs meanwhile, on a reports folder (a station lock) of its own
    ref_dir = tmp_path / "ref"
    ref_dir.mkdir()
    straight, straight_out, straight_err = _start(
        _cmd(*common, "--reports-dir", str(ref_dir), "--lot", lot), tmp_path, "straight")
    try:
        _kill_resume_and_compare(tmp_path, ref_dir, lot, common, straight, straight_out,
                                 straight_err)
    finally:
        if straight.poll() is None:
            straight.kill()


def _kill_resume_and_compare(tmp_path: Path, ref_dir: Path, lot: str, common: list[str],
                             straight: subprocess.Popen[bytes], straight_out: Path,
                             straight_err: Path) -> None:
    folder = tmp_path / lot
    journals = [folder / f"{u}.journal.jsonl" for u in UNITS]
    common = [*common, "--reports-dir", str(tmp_path)]
    proc, _, _ = _start(_cmd(*common, "--lot", lot, "--sim-time-scale", TIME_SCALE), tmp_path,
                        "killed")
    try:
        seen = _wait_until_inside_run(proc, journals, run=1, positions=10)
        proc.send_signal(signal.SIGKILL)
        assert proc.wait(timeout=10) == -signal.SIGKILL
    finally:
        if proc.poll() is None:
            proc.kill()
    # every journal verifies up to its last complete line (a torn last line is allowed), and
    # its signed part — what --resume keeps — holds every position that was on disk when the
    # poll decided to kill (each position is signed before its fsync)
    kept: dict[str, int] = {}
    at_kill: dict[Path, bytes] = {}
    for j, unit in zip(journals, UNITS, strict=True):
        data = j.read_bytes()
        journal = read_journal(j, allow_torn_tail=True)
        assert journal.end is None  # killed: no end record
        at_kill[j] = data[:journal.signed_bytes]
        signed = parse_journal(str(j), at_kill[j])
        assert signed.records == journal.records[:len(signed.records)]
        runs_done = signed.completed_runs()
        assert runs_done in ([0], [0, 1])  # the kill landed in run 2 (or, at worst, 3)
        positions = [r for r in signed.records if r["type"] == "position"]
        kept[unit] = len(positions)
        assert len(positions) >= POSITIONS + seen[j]
        in_kill_run = [p["index"] for p in positions if p["run"] == len(runs_done)]
        assert in_kill_run == list(range(len(in_kill_run)))  # no gap: nothing lost
        assert len(in_kill_run) < POSITIONS
    # a temp file that a kill during sealing would leave beside a passport goes on resume
    stale = folder / ".SIM-0001.passport.json.x1y2z3.tmp"
    stale.write_bytes(b"{")
    resumed = subprocess.run(_cmd(*common, "--lot", lot, "--resume"), cwd=tmp_path,
                             capture_output=True, text=True, check=False, timeout=120)
    assert resumed.returncode == 0, resumed.stdout + resumed.stderr
    assert straight.wait(timeout=120) == 0, straight_out.read_text() + straight_err.read_text()
    assert not stale.exists()
    _no_temp_files(folder)
    _lot_verifies(folder)  # journals, passports and the manifest: all signed, all there
    for j, unit in zip(journals, UNITS, strict=True):
        journal = read_journal(j)  # now complete, and it verifies strictly
        assert journal.end is not None and journal.end["status"] == "complete"
        # continued from the kill's last signature: every signed byte kept as it was
        assert j.read_bytes().startswith(at_kill[j])
        starts = Counter(r["run"] for r in journal.of_type("run_start"))
        ends = Counter(r["run"] for r in journal.of_type("run_end"))
        killed_run = next(r for r, n in starts.items() if n == 2)
        # the runs completed before the kill were measured once; only the killed run twice
        assert starts == {**{r: 1 for r in range(4)}, killed_run: 2}
        assert ends == {r: 1 for r in range(4)}
        for run in range(killed_run):
            assert _positions_in_run(list(journal.records), run) == POSITIONS
        # killed before any passport: the resumed journal's passport is its first, named by
        # the one resume event
        assert not (folder / f"{unit}.passport.json").exists()
        doc = json.loads((folder / f"{unit}.resumed-1.passport.json").read_text())
        ref = json.loads((ref_dir / lot / f"{unit}.passport.json").read_text())
        assert doc["verdict"] == ref["verdict"] == "PASS"
        for axis in ("X", "Y"):
            assert doc["axes"][axis]["pooled"] == ref["axes"][axis]["pooled"]
            assert doc["axes"][axis]["runs"] == ref["axes"][axis]["runs"]
        assert doc["axes"] == ref["axes"]
        print(f"{unit}: {kept[unit]} positions kept at the kill "
              f"({POSITIONS} of run 1 + {kept[unit] - POSITIONS} of run {killed_run + 1}; "
              f"{seen[j]} seen by the poll)")


def test_resume_after_a_kill_between_two_units_run_ends_repeats_no_unit_s_completed_run(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from harness.cli import main

    args = ["accept", "--sim", "--sim-units", "2", "--sim-seed", "7", "--reports-dir",
            str(tmp_path), "--lot", "H"]
    assert main([*args, "--sim-fault", "interrupt@3:1"]) == 2  # runs 1 and 2 complete
    capsys.readouterr()
    # now make it the journals of a kill that came between SIM-0001's and SIM-0002's run_end
    # of run 2: SIM-0002's journal is cut (at a line, so it still verifies) before that line
    second = tmp_path / "H" / "SIM-0002.journal.jsonl"
    lines = second.read_bytes().splitlines(keepends=True)
    cut = next(i for i, line in enumerate(lines)
               if json.loads(line)["type"] == "run_end" and json.loads(line)["run"] == 1)
    second.write_bytes(b"".join(lines[:cut]))
    assert read_journal(second).completed_runs() == [0]
    assert main([*args, "--resume"]) == 0, capsys.readouterr()
    first = read_journal(tmp_path / "H" / "SIM-0001.journal.jsonl")
    again = read_journal(second)
    # the plate swept run 2 again for SIM-0002; SIM-0001 kept its first, complete run 2 (its
    # run 3 was started twice: at the interrupt, and after the resume)
    assert Counter(r["run"] for r in first.of_type("run_start")) == {0: 1, 1: 1, 2: 2, 3: 1}
    assert Counter(r["run"] for r in again.of_type("run_start")) == {0: 1, 1: 2, 2: 1, 3: 1}
    assert _positions_in_run(list(first.records), 1) == POSITIONS
    for journal in (first, again):
        assert Counter(r["run"] for r in journal.of_type("run_end")) == {r: 1 for r in range(4)}


_KILL_WHEN_SEALING = """
import os, signal, sys
import harness.station.seal as seal
def kill(*args, **kwargs):  # the first passport write: every journal has its end record
    os.kill(os.getpid(), signal.SIGKILL)
seal.write_atomic = kill
from harness.cli import main
raise SystemExit(main(sys.argv[1:]))
"""


def _acquire_and_kill_when_sealing(reports: Path, lot: str, *, units: int, seed: int,
                                   runs: int) -> None:
    """``harness accept --sim`` killed with SIGKILL at the moment the journals end: when the
    plugin begins to write the first passport (its acceptance tests have run)."""
    spy = reports / "kill_when_sealing.py"
    spy.write_text(_KILL_WHEN_SEALING)
    proc = subprocess.run([sys.executable, str(spy), "accept", "--sim", "--sim-units",
                           str(units), "--sim-seed", str(seed), "--runs", str(runs),
                           "--reports-dir", str(reports), "--lot", lot, "--no-html"],
                          cwd=reports, capture_output=True, text=True, check=False, timeout=120)
    spy.unlink()
    assert proc.returncode == -signal.SIGKILL, proc.stdout + proc.stderr


def test_resume_after_a_kill_once_the_journals_ended_seals_them_as_an_uninterrupted_run(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from harness.cli import main

    lot, args = "J", ["accept", "--sim", "--sim-units", "1", "--runs", "2", "--sim-seed", "7"]
    killed, ref = tmp_path / "killed", tmp_path / "ref"
    killed.mkdir()
    ref.mkdir()
    _acquire_and_kill_when_sealing(killed, lot, units=1, seed=7, runs=2)
    folder = killed / lot
    journal = folder / "SIM-0001.journal.jsonl"
    data = journal.read_bytes()
    ended = read_journal(journal)
    assert ended.end is not None and ended.end["status"] == "complete" and ended.unsigned == 0
    _verifies(journal)
    assert sorted(p.name for p in folder.iterdir()) == ["SIM-0001.journal.jsonl",
                                                         "lot.manifest.jsonl"]
    # a plain rerun does not retest over the unsealed attempt: it names --resume
    assert main([*args, "--reports-dir", str(killed), "--lot", lot]) == 2
    err = capsys.readouterr().err
    assert "complete but its passport was never sealed" in err and "--resume" in err, err
    assert main([*args, "--reports-dir", str(killed), "--lot", lot, "--resume"]) == 0, \
        capsys.readouterr()
    assert main([*args, "--reports-dir", str(ref), "--lot", lot]) == 0, capsys.readouterr()
    capsys.readouterr()
    # sealed from the journal as it was: nothing measured again, no second attempt
    assert journal.read_bytes() == data
    assert list(folder.glob("*.attempt-*")) == []
    doc = json.loads((folder / "SIM-0001.passport.json").read_text())
    want = json.loads((ref / lot / "SIM-0001.passport.json").read_text())
    assert doc["attempt"] == want["attempt"] == 1
    assert doc["verdict"] == want["verdict"] == "PASS"
    assert doc["axes"] == want["axes"]
    _lot_verifies(folder)  # the passport signed and listed in the manifest as sealed
    _no_temp_files(folder)


_STAGE_SPY = """
import os, sys
from drivers.zaber import ZaberAsciiStage
log = os.open(sys.argv[1], os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
for name in ("move_to", "stop"):
    def spy(self, *a, _orig=getattr(ZaberAsciiStage, name), _name=name, **k):
        out = _orig(self, *a, **k)
        os.write(log, (_name + "\\n").encode())
        return out
    setattr(ZaberAsciiStage, name, spy)
sys.argv = [sys.argv[0], *sys.argv[2:]]
{entry}
"""


@pytest.mark.parametrize(("sig", "entry"), [
    (signal.SIGINT, "harness"),
    (signal.SIGTERM, "harness"),
    (signal.SIGINT, "pytest"),
])
def test_sigint_and_sigterm_mid_run_stop_the_stage_and_leave_incomplete_passports(
        sig: signal.Signals, entry: str, tmp_path: Path) -> None:
    lot = "T"
    folder = tmp_path / lot
    journals = [folder / f"{u}.journal.jsonl" for u in UNITS]
    spy = tmp_path / "spy.py"
    suites = Path(__file__).resolve().parent.parent / "suites"
    if entry == "harness":
        spy.write_text(_STAGE_SPY.format(
            entry="from harness.cli import main\nraise SystemExit(main(sys.argv[1:]))"))
        args = ["accept", "--sim"]
    else:  # the same plugin under plain pytest: pytest must never see the KeyboardInterrupt
        spy.write_text(_STAGE_SPY.format(
            entry="import pytest\nraise SystemExit(pytest.main(sys.argv[1:]))"))
        args = [str(suites), "-p", "no:cacheprovider", "-q", "--sim"]
    stage_log = tmp_path / "stage.log"
    argv = [sys.executable, str(spy), str(stage_log), *args, "--sim-units", "2",
            "--reports-dir", str(tmp_path), "--lot", lot, "--sim-time-scale", TIME_SCALE]
    proc, out, err = _start(argv, tmp_path, "signalled")
    try:
        _wait_until_inside_run(proc, journals, run=1, positions=5)
        # the simulators are threads of this one process: nothing else to clean up after it
        # (unlike `harness simulate stage`, a process of its own that serves a pty)
        assert _children(proc.pid) == []
        moves_before = stage_log.read_text().split().count("move_to")
        proc.send_signal(sig)
        code = proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    stdout, stderr = out.read_text(), err.read_text()
    name = signal.Signals(sig).name
    if entry == "harness":
        assert code == 2, stdout + stderr
        last = [line for line in stderr.splitlines() if line.startswith("harness accept:")]
        assert last == [f"harness accept: interrupted by {name}: stage stopped, journals ended "
                        "'aborted', passports INCOMPLETE; --resume continues them"]
    else:
        assert code == 1, stdout + stderr  # tests failed; 2 would mean pytest was interrupted
        assert "KeyboardInterrupt" not in stdout + stderr
    assert "Traceback" not in stdout + stderr
    # pytest's summary calls the cut-short tests what the verdict table calls the units
    summary = stdout.splitlines()[-1]
    assert summary.startswith("12 incomplete in "), stdout
    assert "failed" not in stdout.split("passport verdicts")[0]
    # the stage: stopped after its last move
    calls = stage_log.read_text().split()
    assert calls[-1] == "stop" and "stop" not in calls[:moves_before]
    for j, unit in zip(journals, UNITS, strict=True):
        journal = read_journal(j)  # ended properly: verifies strictly, no torn line
        end = journal.end
        assert end is not None and end["status"] == "aborted"
        assert end["message"] == f"interrupted by {name}"
        abort = journal.records[-2]
        assert abort["type"] == "event" and abort["kind"] == "abort"
        assert journal.completed_runs() == [0]
        passport = folder / f"{unit}.passport.json"
        _verifies(passport)
        doc = json.loads(passport.read_text())
        assert validate_passport(doc) is None
        assert doc["verdict"] == "INCOMPLETE"
        assert doc["verdict_reason"] == f"interrupted by {name}"
    _no_temp_files(folder)


def test_a_signal_after_the_acquisition_never_cuts_the_passports_short(tmp_path: Path) -> None:
    # unpaced: the signal comes as soon as every journal has its end record, while the
    # passports are being computed, tested or sealed
    lot = "E"
    folder = tmp_path / lot
    journals = [folder / f"{u}.journal.jsonl" for u in UNITS]
    proc, out, err = _start(_cmd("--sim-units", "2", "--runs", "2", "--reports-dir",
                                 str(tmp_path), "--lot", lot), tmp_path, "late")
    try:
        deadline = time.monotonic() + 120
        while not all(any(r["type"] == "end" for r in _records(j)) for j in journals):
            assert proc.poll() is None and time.monotonic() < deadline
            time.sleep(0.005)
        proc.send_signal(signal.SIGINT)
        code = proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    stdout, stderr = out.read_text(), err.read_text()
    assert code == 0, stdout + stderr
    assert "Traceback" not in stdout + stderr
    for j, unit in zip(journals, UNITS, strict=True):
        end = read_journal(j).end
        assert end is not None and end["status"] == "complete"
        passport = folder / f"{unit}.passport.json"
        _verifies(passport)
        assert json.loads(passport.read_text())["verdict"] == "PASS"
    _no_temp_files(folder)


_SIGNAL_IN_SUMMARY = """
import signal, sys
from _pytest.terminal import TerminalReporter
summary = TerminalReporter.summary_stats
def signal_then_summary(self):
    signal.raise_signal(signal.{name})
    summary(self)
TerminalReporter.summary_stats = signal_then_summary
from harness.cli import main
raise SystemExit(main(sys.argv[1:]))
"""


@pytest.mark.parametrize("sig", ["SIGTERM", "SIGINT"])
def test_a_signal_after_the_passports_were_sealed_leaves_the_verdict_s_exit_code(
        sig: str, tmp_path: Path) -> None:
    # the signal comes after the sealing and the verdict table, while pytest prints its last
    # line: a SIGTERM used to end the process there with 143
    spy = tmp_path / "spy.py"
    spy.write_text(_SIGNAL_IN_SUMMARY.format(name=sig))
    proc = subprocess.run([sys.executable, str(spy), "accept", "--sim", "--sim-units", "1",
                           "--runs", "2", "--reports-dir", str(tmp_path), "--lot", "Z"],
                          cwd=tmp_path, capture_output=True, text=True, check=False,
                          timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "Traceback" not in proc.stdout + proc.stderr
    assert "SIM-0001  PASS" in proc.stdout
    assert proc.stdout.splitlines()[-1].startswith("6 passed in ")  # pytest's summary finished
    _verifies(tmp_path / "Z" / "SIM-0001.passport.json")


# --- in process: an interrupt never tears a journal record -----------------------------------


def _sigint_inside_the_next_hash(monkeypatch: pytest.MonkeyPatch) -> None:
    """Deliver SIGINT from inside the next sha256_hex of the journal: after an append wrote its
    line to the buffer, before the writer chained the line's hash."""
    import harness.station.journal as journal_module

    real = journal_module.sha256_hex  # type: ignore[attr-defined]

    def sha_then_signal(data: bytes) -> str:
        monkeypatch.setattr(journal_module, "sha256_hex", real)
        signal.raise_signal(signal.SIGINT)
        return real(data)

    monkeypatch.setattr(journal_module, "sha256_hex", sha_then_signal)


def test_an_interrupt_inside_a_journal_append_waits_for_the_record_to_be_whole(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from harness.station.accept import GuardedWriter, InterruptGuard
    from harness.station.journal import JournalError, JournalWriter
    from harness.station.verify import check_journal_signatures
    from tests.journal_helpers import new_signer, start_fields, trust_of

    signer = new_signer()
    start = start_fields(signer, "U")
    for name, make in (("plain", JournalWriter.create), ("guarded", GuardedWriter.create)):
        writer = make(tmp_path / f"{name}.jsonl", start, signer)
        guard = InterruptGuard().install()
        try:
            assert guard.installed
            if isinstance(writer, GuardedWriter):
                guard.register(writer)
            _sigint_inside_the_next_hash(monkeypatch)
            with pytest.raises(KeyboardInterrupt, match="interrupted by SIGINT"):
                writer.append("event", kind="note", device="t", message="first", t_s=0.0)
            writer.append("event", kind="note", device="t", message="second", t_s=1.0)
            writer.close()
            signal.raise_signal(signal.SIGTERM)  # after the first signal: recorded, not raised
            assert guard.received == ["SIGINT", "SIGTERM"]
        finally:
            guard.restore()
    # the plain writer was interrupted between the line and its hash (line 3, after the start
    # and its signature): the chain breaks at the next line
    with pytest.raises(JournalError, match="line 4: hash chain broken"):
        read_journal(tmp_path / "plain.jsonl")
    # under the guard the interrupt came once the record was whole, and the close signed it
    guarded = read_journal(tmp_path / "guarded.jsonl")
    assert [r["message"] for r in guarded.records[1:]] == ["first", "second"]
    assert guarded.unsigned == 0 and check_journal_signatures(guarded, trust_of(signer)) == []
