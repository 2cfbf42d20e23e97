"""Storage faults during ``harness accept``: a reports folder that is missing, read-only or full,
and a disk that fails while a journal or a passport is written.

What must hold (the contract of :mod:`harness.station.accept`): exit code 2 with one line on
stderr that names the folder or file and the errno's meaning, never a traceback; the affected
units ERROR; every journal keeps the samples written before the fault and verifies up to its
last complete line; no temp file, and no passport file unless it is a sealed one — a passport
that cannot be written leaves no file at all.

Root ignores permissions, so a read-only or full folder is a real tmpfs mount (skipped, with
the reason, where mounting is not allowed), and a failing disk is simulated by making
``os.fdatasync`` (journal) or ``os.fsync`` (passport) fail on the N-th call for that file.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import subprocess
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from drivers.zaber import ZaberAsciiStage
from harness.cli import main
from harness.station.journal import read_journal
from harness.station.keys import TrustStore
from harness.station.verify import verify_passport

UNITS = ("SIM-0001", "SIM-0002")


def accept(capsys: pytest.CaptureFixture[str], reports: Path, lot: str, *extra: str
           ) -> tuple[int, str, str]:
    code = main(["accept", "--sim", "--sim-units", "2", "--reports-dir", str(reports), "--lot",
                 lot, *extra])
    out, err = capsys.readouterr()
    return code, out, err


def one_error_line(err: str) -> str:
    lines = [line for line in err.splitlines() if line.startswith("harness accept:")]
    assert len(lines) == 1, err
    return lines[0]


@contextlib.contextmanager
def tmpfs(where: Path, options: str) -> Iterator[Path]:
    where.mkdir()
    proc = subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(where)],
                          capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here ({proc.stderr.strip() or proc.returncode}); "
                    "the failing-writer tests cover the same paths")
    try:
        yield where
    finally:
        subprocess.run(["umount", "-l", str(where)], check=False)


def assert_no_unsealed_files(folder: Path) -> dict[str, dict[str, object]]:
    """No temp file; every passport that exists is sealed. Returns the passports by unit."""
    if not folder.exists():
        return {}
    assert [p.name for p in folder.iterdir() if p.name.endswith(".tmp")] == []
    docs = {}
    for p in folder.glob("*.passport.json"):
        assert verify_passport(p, TrustStore()).code == 0, p
        docs[p.name.split(".")[0]] = json.loads(p.read_text())
    return docs


def fd_path(fd: int) -> str:
    try:
        return os.readlink(f"/proc/self/fd/{fd}")
    except OSError:
        return ""


def failing(real: Callable[[int], None], matches: Callable[[str], bool], nth: int, code: int,
            calls: list[str]) -> Callable[[int], None]:
    """``real`` (os.fsync/os.fdatasync) that raises OSError(code) on its ``nth`` call for a file
    whose path ``matches``."""
    def fake(fd: int) -> None:
        path = fd_path(fd)
        if matches(path):
            calls.append(path)
            if len(calls) == nth:
                raise OSError(code, os.strerror(code))
        real(fd)
    return fake


@pytest.fixture
def stage_calls(monkeypatch: pytest.MonkeyPatch) -> list[str]:
    """The simulated Zaber stage's move_to/stop calls, in order."""
    calls: list[str] = []
    for name in ("move_to", "stop"):
        orig = getattr(ZaberAsciiStage, name)

        def spy(self: ZaberAsciiStage, *a: object, _orig: object = orig, _name: str = name,
                **k: object) -> object:
            out = _orig(self, *a, **k)  # type: ignore[operator]
            calls.append(_name)
            return out
        monkeypatch.setattr(ZaberAsciiStage, name, spy)
    return calls


# --- the reports folder ----------------------------------------------------------------------


def test_a_missing_reports_folder_fails_at_once_and_is_not_created(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    missing = tmp_path / "no" / "such"
    code, out, err = accept(capsys, missing, "L")
    assert code == 2
    assert one_error_line(err) == (f"harness accept: reports folder {missing}: does not exist "
                                   "(create it, or pass an existing --reports-dir)")
    assert out == ""  # refused before pytest started: no station built, nothing acquired
    assert not (tmp_path / "no").exists()


def test_a_reports_path_that_is_a_file_is_refused(tmp_path: Path,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    file = tmp_path / "reports"
    file.write_text("")
    code, _, err = accept(capsys, file, "L")
    assert code == 2
    assert one_error_line(err) == f"harness accept: reports folder {file}: is not a folder"


def test_a_read_only_reports_folder_fails_at_once(tmp_path: Path,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    with tmpfs(tmp_path / "ro", "ro,size=1m") as ro:
        code, out, err = accept(capsys, ro, "L")
        assert code == 2
        assert one_error_line(err) == (f"harness accept: reports folder {ro}: not writable "
                                       "(Read-only file system)")
        assert out == ""
        assert list(ro.iterdir()) == []


def test_a_full_disk_mid_run_stops_cleanly_and_keeps_the_journals(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], stage_calls: list[str]) -> None:
    # 64 KiB: the two journals (2.2 kB start + ~640 B per position each) fill it in run 1
    with tmpfs(tmp_path / "full", "size=64k") as full:
        code, out, err = accept(capsys, full, "F")
        assert code == 2
        line = one_error_line(err)
        assert line.startswith(f"harness accept: {full / 'F'}/SIM-000")
        assert line.endswith(".journal.jsonl: journal write failed (No space left on device)")
        assert "Traceback" not in out + err
        kept = {}
        for unit in UNITS:
            journal = read_journal(full / "F" / f"{unit}.journal.jsonl", allow_torn_tail=True)
            positions = [r for r in journal.records if r["type"] == "position"]
            assert [p["index"] for p in positions] == list(range(len(positions)))
            assert 0 < len(positions) < 91  # the disk filled up during run 1
            kept[unit] = len(positions)
        docs = assert_no_unsealed_files(full / "F")
        assert all(d["verdict"] == "ERROR" for d in docs.values())
        assert "SIM-0001  ERROR" in out and "SIM-0002  ERROR" in out
        assert stage_calls[-1] == "stop"  # the stage was stopped after its last move
        print(f"positions kept on the full disk: {kept}; passports written: {sorted(docs)}")


# --- a disk that fails while a journal is written --------------------------------------------


@pytest.mark.parametrize("code", [errno.EROFS, errno.ENOSPC])
def test_a_journal_write_fault_mid_run_is_error_and_ends_the_other_journals(
        code: int, tmp_path: Path, capsys: pytest.CaptureFixture[str],
        monkeypatch: pytest.MonkeyPatch, stage_calls: list[str]) -> None:
    calls: list[str] = []
    # the 100th journal sync: start (2) + run_start (2) + 48 positions of run 1 for two units
    monkeypatch.setattr(os, "fdatasync", failing(
        os.fdatasync, lambda p: p.endswith(".journal.jsonl"), 100, code, calls))
    exit_code, out, err = accept(capsys, tmp_path, "J")
    monkeypatch.undo()
    failed = Path(calls[99])
    assert exit_code == 2
    meaning = os.strerror(code)
    assert one_error_line(err) == f"harness accept: {failed}: journal write failed ({meaning})"
    assert "Traceback" not in out + err
    assert stage_calls[-1] == "stop" and stage_calls.count("stop") == 1
    folder = tmp_path / "J"
    docs = assert_no_unsealed_files(folder)
    for unit in UNITS:
        path = folder / f"{unit}.journal.jsonl"
        journal = read_journal(path, allow_torn_tail=True)
        positions = [r for r in journal.records if r["type"] == "position"]
        assert [p["index"] for p in positions] == list(range(len(positions)))
        if path == failed:  # its lines up to the fault are there; no end could be written
            assert journal.end is None
        else:  # the other unit's journal says why it stopped, and ends "error"
            assert journal.end is not None and journal.end["status"] == "error"
            assert journal.records[-2]["kind"] == "fault"
            assert str(failed) in journal.records[-2]["message"]
        # the disk is otherwise fine here: each unit has a sealed ERROR passport
        assert docs[unit]["verdict"] == "ERROR"
        assert str(failed) in str(docs[unit]["verdict_reason"])
    faulted = docs[failed.name.split(".")[0]]
    assert any(e["device"] == "storage" for e in faulted["events"])  # type: ignore[attr-defined]


def test_a_journal_that_cannot_even_start_is_removed(
        tmp_path: Path, capsys: pytest.CaptureFixture[str],
        monkeypatch: pytest.MonkeyPatch) -> None:
    calls: list[str] = []
    monkeypatch.setattr(os, "fdatasync", failing(
        os.fdatasync, lambda p: p.endswith("SIM-0002.journal.jsonl"), 1, errno.ENOSPC, calls))
    code, out, err = accept(capsys, tmp_path, "S")
    monkeypatch.undo()
    assert code == 2
    journal = tmp_path / "S" / "SIM-0002.journal.jsonl"
    assert one_error_line(err) == (f"harness accept: {journal}: journal write failed "
                                   "(No space left on device)")
    assert "Traceback" not in out + err
    # no journal with a torn start (a rerun after the disk is fixed starts afresh); the other
    # unit's journal, opened first, holds its start record and nothing was measured
    assert not journal.exists()
    assert read_journal(tmp_path / "S" / "SIM-0001.journal.jsonl").records[0]["type"] == "start"
    assert assert_no_unsealed_files(tmp_path / "S") == {}


# --- a disk that fails while a passport is sealed --------------------------------------------


@pytest.mark.parametrize("code", [errno.ENOSPC, errno.EROFS])
def test_a_passport_that_cannot_be_written_leaves_no_file(
        code: int, tmp_path: Path, capsys: pytest.CaptureFixture[str],
        monkeypatch: pytest.MonkeyPatch) -> None:
    calls: list[str] = []
    monkeypatch.setattr(os, "fsync", failing(
        os.fsync, lambda p: ".SIM-0002.passport.json." in p and p.endswith(".tmp"), 1, code,
        calls))
    exit_code, out, err = accept(capsys, tmp_path, "P", "--runs", "2")
    monkeypatch.undo()
    assert calls  # the fault did hit the passport's temp file
    folder = tmp_path / "P"
    passport = folder / "SIM-0002.passport.json"
    assert exit_code == 2
    assert one_error_line(err) == (f"harness accept: {passport}: cannot write "
                                   f"({os.strerror(code)}); its journal is kept: `harness accept "
                                   "... --lot P --resume` seals it once the disk is fixed")
    assert "Traceback" not in out + err
    assert not passport.exists()
    docs = assert_no_unsealed_files(folder)
    assert list(docs) == ["SIM-0001"] and docs["SIM-0001"]["verdict"] == "PASS"
    assert "SIM-0002  ERROR" in out
    # the journal is intact: the passport is sealed from it once the disk is fixed
    assert read_journal(folder / "SIM-0002.journal.jsonl").end["status"] == "complete"  # type: ignore[index]
    # SIM-0001 is sealed: the plate to resume is the unit left without its passport
    exit_code = main(["accept", "--sim", "--unit", "SIM-0002", "--runs", "2", "--reports-dir",
                      str(tmp_path), "--lot", "P", "--resume"])
    assert exit_code == 0, capsys.readouterr()
    assert verify_passport(passport, TrustStore()).code == 0
    assert main(["verify", str(folder)]) == 0, capsys.readouterr().out
