"""One station, one acceptance: the station lock (harness/station/lock.py), the serial port's own
exclusive lock, and two ``harness accept --sim`` on one reports folder in real processes."""

from __future__ import annotations

import json
import os
import pty
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

from drivers.errors import DeviceNotAnswering
from drivers.transport import open_serial
from harness.station.lock import (
    LOCK_DIR_ENV,
    StationBusy,
    acquire,
    lock_dir,
    sim_station_lock,
    station_lock,
    station_lock_path,
)

HOLD = """
import sys, time
from pathlib import Path
from harness.station.lock import acquire
lock = acquire(Path(sys.argv[1]), "station line3", command="harness accept --station line3.toml")
print("locked", flush=True)
time.sleep(60)
"""


@pytest.fixture
def locks(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    folder = tmp_path / "locks"
    folder.mkdir()
    monkeypatch.setenv(LOCK_DIR_ENV, str(folder))
    return folder


def _holder(path: Path) -> subprocess.Popen[str]:
    proc = subprocess.Popen([sys.executable, "-c", HOLD, str(path)], stdout=subprocess.PIPE,
                            text=True)
    assert proc.stdout is not None and proc.stdout.readline() == "locked\n"
    return proc


def test_lock_paths_key_a_real_station_by_id_and_the_simulation_by_reports_folder(
        locks: Path, tmp_path: Path) -> None:
    assert lock_dir() == locks
    assert station_lock_path("line3") == locks / "accel-passport.station-line3.lock"
    a = station_lock_path("sim", sim=True, reports_dir=tmp_path / "a")
    b = station_lock_path("sim", sim=True, reports_dir=tmp_path / "b")
    assert a != b and a.parent == b.parent == locks
    assert station_lock_path("sim", sim=True, reports_dir=tmp_path / "a" / ".." / "a") == a
    assert lock_dir({}) in (Path("/run/lock"), Path(tempfile.gettempdir()))


def test_a_second_holder_is_refused_at_once_with_the_holders_name(locks: Path) -> None:
    path = station_lock_path("line3")
    proc = _holder(path)
    try:
        t0 = time.monotonic()
        with pytest.raises(StationBusy) as err:
            station_lock("line3")
        took = time.monotonic() - t0
        message = str(err.value)
        assert "\n" not in message
        assert message.startswith(f"station line3 is in use by pid {proc.pid} on "
                                  f"{os.uname().nodename} since 20")
        assert "(harness accept --station line3.toml)" in message
        assert message.endswith(f"; lock file {path}")
        assert took < 10.0  # refused, not waited for: the holder holds it until killed
        holder = json.loads(path.read_text())
        assert holder["pid"] == proc.pid and holder["since_utc"].endswith("Z")
        # another station is not affected
        with station_lock("line4") as other:
            assert other.held
    finally:
        proc.kill()
        proc.wait()


def test_the_lock_dies_with_a_killed_holder_and_is_taken_over(locks: Path) -> None:
    path = station_lock_path("line3")
    proc = _holder(path)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert path.exists()  # a stale file, but no lock on it any more
    lock = station_lock("line3")
    try:
        assert json.loads(path.read_text())["pid"] == os.getpid()
    finally:
        lock.release()
    assert not path.exists()  # released: the holder removes its file


def test_a_stale_or_garbled_lock_file_does_not_block(locks: Path) -> None:
    path = station_lock_path("line3")
    path.write_bytes(b"\x00garbage")
    with station_lock("line3") as lock:
        assert lock.held and json.loads(path.read_text())["pid"] == os.getpid()


def test_the_same_process_nests_instead_of_refusing_itself(locks: Path, tmp_path: Path
                                                           ) -> None:
    outer = sim_station_lock(tmp_path)
    inner = sim_station_lock(tmp_path / ".")
    assert inner is outer
    inner.release()
    assert outer.held and outer.path.exists()
    proc = subprocess.run([sys.executable, "-c", "import sys; from pathlib import Path; "
                           "from harness.station.lock import acquire; "
                           "acquire(Path(sys.argv[1]), 'x')",
                           str(outer.path)], capture_output=True, text=True, check=False)
    assert "StationBusy" in proc.stderr  # still held for other processes
    outer.release()
    assert not outer.held and not outer.path.exists()
    acquire(outer.path, "x").release()


def test_a_second_exclusive_open_of_a_serial_port_fails_at_once_naming_it() -> None:
    master, slave = pty.openpty()
    port = os.ttyname(slave)
    try:
        first = open_serial(port, baudrate=115200, timeout_s=0.5, device="zaber-ascii")
        try:
            t0 = time.monotonic()
            with pytest.raises(DeviceNotAnswering) as err:
                open_serial(port, baudrate=115200, timeout_s=0.5, device="zaber-ascii")
            assert time.monotonic() - t0 < 10.0  # refused, not waited for
            assert str(err.value).startswith(f"zaber-ascii {port}: cannot open: ")
            assert "lock" in str(err.value)
        finally:
            first.close()
        open_serial(port, baudrate=115200, timeout_s=0.5).close()  # free again once closed
    finally:
        os.close(master)
        os.close(slave)


def _journal_lines(path: Path) -> int:
    try:
        return path.read_bytes().count(b"\n")
    except FileNotFoundError:
        return 0


def test_a_second_accept_on_the_same_station_refuses_at_once_and_the_first_passes(
        tmp_path: Path) -> None:
    def accept(lot: str, *extra: str) -> list[str]:
        return [sys.executable, "-m", "harness.cli", "accept", "--sim", "--sim-units", "1",
                "--reports-dir", str(tmp_path), "--lot", lot, *extra]

    out = (tmp_path / "first.out").open("wb")
    # paced so that it is still acquiring (then computing and sealing) while the second starts
    first = subprocess.Popen(accept("A", "--runs", "2", "--sim-time-scale", "500"), stdout=out,
                             stderr=subprocess.STDOUT, cwd=tmp_path)
    try:
        journal = tmp_path / "A" / "SIM-0001.journal.jsonl"
        deadline = time.monotonic() + 60
        while _journal_lines(journal) < 10:  # the first is acquiring: it holds the station
            assert first.poll() is None and time.monotonic() < deadline
            time.sleep(0.02)
        t0 = time.monotonic()
        second = subprocess.run(accept("B"), capture_output=True, text=True, check=False,
                                timeout=60, cwd=tmp_path)
        took = time.monotonic() - t0
        assert first.poll() is None  # still running: the refusal came while it was held
        assert second.returncode == 2
        assert second.stdout == ""  # refused before pytest: no station built, no port opened
        assert second.stderr.startswith(f"harness accept: station sim (reports folder "
                                        f"{tmp_path}) is in use by pid {first.pid} on ")
        assert second.stderr.count("\n") == 1
        assert not (tmp_path / "B").exists()
        assert took < 10, f"refusal took {took:.2f} s"
        print(f"second run refused in {took:.2f} s (process start included)")
        assert first.wait(timeout=120) == 0, (tmp_path / "first.out").read_text()
    finally:
        if first.poll() is None:
            first.kill()
        out.close()
    doc = json.loads((tmp_path / "A" / "SIM-0001.passport.json").read_text())
    assert doc["verdict"] == "PASS"
