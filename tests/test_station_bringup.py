"""Bringing up a station, end to end through the command line: for every stage, ``harness
station init`` writes the file, it is pointed at ``harness simulate stage`` running as another
process on a pty (the CiA 402 drive behind a simulated slcan adapter) with simulated ADCs, and
``harness check`` reads every device ok; with a wrong port it names the port and exits 2."""

from __future__ import annotations

import os
import select
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from harness.cli import main as harness_main

ROOT = Path(__file__).resolve().parent.parent
#: generous: the machine may be loaded, and slcan's open waits 2 s by itself
START_TIMEOUT_S = 60.0
#: what each stage's check line must report beyond "ok"
IDENTITY = {"zaber-ascii": "device id", "smc100": "VE SMC_CC", "cia402": "statusword",
            "manual": "operator"}


@pytest.fixture
def simulator(request: pytest.FixtureRequest) -> Iterator[str]:
    """``harness simulate stage --protocol P`` in its own process; yields its pty path."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "harness.cli", "simulate", "stage", "--protocol",
         request.param], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        env={**os.environ, "PYTHONUNBUFFERED": "1"})
    try:
        assert proc.stdout is not None
        ready, _, _ = select.select([proc.stdout], [], [], START_TIMEOUT_S)
        assert ready, f"simulator {request.param} printed no port in {START_TIMEOUT_S} s"
        port = proc.stdout.readline().decode().strip()
        assert port.startswith("/dev/"), port
        yield port
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=20)


def _init(tmp_path: Path, stage: str) -> Path:
    path = tmp_path / f"{stage}.toml"
    assert harness_main(["station", "init", "--stage", stage, "-o", str(path)]) == 0
    return path


def _point_at(path: Path, stage: str, port: str) -> None:
    """Edit the init output as a person would: the port, and simulated ADCs."""
    text = path.read_text("utf-8")
    if stage == "cia402":
        text = text.replace('interface = "socketcan"', 'interface = "slcan"')
        text = text.replace('channel = "can0"', f'channel = "{port}"')
    elif stage != "manual":
        text = text.replace('url = "/dev/ttyUSB0"', f'url = "{port}"')
    text = text.replace("simulated = false", "simulated = true")
    assert text.count("simulated = true") == 1
    path.write_text(text, encoding="utf-8")


def _check(path: Path, capsys: pytest.CaptureFixture[str]) -> tuple[int, list[str]]:
    capsys.readouterr()
    code = harness_main(["check", "--station", str(path)])
    return code, capsys.readouterr().out.strip().splitlines()


@pytest.mark.parametrize(("simulator", "stage"),
                         [(s, s) for s in ("zaber-ascii", "smc100", "cia402")],
                         indirect=["simulator"])
def test_check_reads_every_device_of_a_station_on_a_simulator(
        simulator: str, stage: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = _init(tmp_path, stage)
    _point_at(path, stage, simulator)
    code, lines = _check(path, capsys)
    assert code == 0, lines
    stage_line, *adc_lines, summary = lines
    assert stage_line.startswith(f"stage {stage} ") and simulator in stage_line
    assert IDENTITY[stage] in stage_line and stage_line.endswith(": ok")
    assert [line.split()[2] for line in adc_lines] == ["i2c-1:0x48", "i2c-1:0x49"]
    assert all("config 0x8C (continuous, 8 SPS, PGA 1)" in line and line.endswith(": ok")
               for line in adc_lines)
    assert summary == "3 of 3 devices ok"

    wrong = str(tmp_path / "no-such-port")
    path.write_text(path.read_text("utf-8").replace(simulator, wrong), encoding="utf-8")
    code, lines = _check(path, capsys)
    assert code == 2
    assert "ERROR" in lines[0] and wrong in lines[0] and lines[-1] == "2 of 3 devices ok"


def test_the_manual_stage_has_no_device_and_the_plate_still_counts(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = _init(tmp_path, "manual")
    _point_at(path, "manual", "")
    code, lines = _check(path, capsys)
    assert code == 0 and "no device" in lines[0] and IDENTITY["manual"] in lines[0]
    # the same file on real I2C: this machine has no /dev/i2c-1, and each axis says so
    path.write_text(path.read_text("utf-8").replace("simulated = true", "simulated = false"),
                    encoding="utf-8")
    code, lines = _check(path, capsys)
    if Path("/dev/i2c-1").exists():
        pytest.skip("this machine has an i2c-1; the missing-bus case needs one without")
    assert code == 2 and all("/dev/i2c-1" in line for line in lines[1:3])


@pytest.mark.parametrize("stage", ["zaber-ascii", "smc100", "cia402", "manual"])
def test_plan_accepts_the_init_output(stage: str, tmp_path: Path,
                                      capsys: pytest.CaptureFixture[str]) -> None:
    path = _init(tmp_path, stage)
    assert harness_main(["plan", "--station", str(path), "--no-simulate"]) == 0
    assert "[plan] for the station file:" in capsys.readouterr().out
