"""``harness simulate stage``: a simulator process on a pty, driven by the real driver."""

from __future__ import annotations

import argparse
import os
import select
import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from drivers.base import ScaledClock
from drivers.errors import DeviceFault
from drivers.sim.zaber_sim import DEFAULT_DEG_PER_STEP
from drivers.zaber import ZaberAsciiStage
from harness.cli import simulate as cli_simulate

ROOT = Path(__file__).resolve().parent.parent
SCALE = 50.0  # station seconds per wall second: a 45° move takes ~40 ms


def _start(*args: str) -> tuple[subprocess.Popen[str], str]:
    proc = subprocess.Popen(
        [sys.executable, "-m", "harness.cli.simulate", "stage", *args],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert proc.stdout is not None
    ready, _, _ = select.select([proc.stdout], [], [], 20.0)
    assert ready, "the simulator printed no device path"
    return proc, proc.stdout.readline().strip()


@pytest.fixture
def served() -> Iterator[tuple[subprocess.Popen[str], str]]:
    proc, port = _start("--protocol", "zaber-ascii", "--time-scale", str(SCALE),
                        "--start-deg", "10", "--fault", "stall,count=1,fraction=0.5")
    try:
        yield proc, port
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)


def test_register_adds_the_simulate_stage_subcommand() -> None:
    parser = argparse.ArgumentParser(prog="harness")
    cli_simulate.register(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["simulate", "stage", "--protocol", "smc100", "--time-scale", "5",
                              "--fault", "drop", "--fault", "slow,delay_s=1"])
    assert (args.target, args.protocol, args.time_scale) == ("stage", "smc100", 5.0)
    assert args.fault == ["drop", "slow,delay_s=1"] and args.func is cli_simulate.run_stage
    assert parser.parse_args(["simulate", "stage"]).time_scale == 1.0
    with pytest.raises(SystemExit):
        parser.parse_args(["simulate", "stage", "--time-scale", "0"])
    with pytest.raises(SystemExit):
        parser.parse_args(["simulate", "stage", "--protocol", "gcode"])


def test_a_bad_fault_spec_is_a_usage_error(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli_simulate.main(["stage", "--fault", "gremlins"]) == 2
    assert "gremlins" in capsys.readouterr().err


def test_zaber_stage_served_on_a_pty_to_the_real_driver(
        served: tuple[subprocess.Popen[str], str]) -> None:
    proc, port = served
    assert port.startswith("/dev/")
    clock = ScaledClock(SCALE)
    stage = ZaberAsciiStage.open(port, 1, 1, deg_per_step=DEFAULT_DEG_PER_STEP, clock=clock,
                                 timeout_s=2.0)
    try:
        assert stage.identity().model == "50081"
        assert not stage.status().homed
        with pytest.raises(DeviceFault, match="FS"):  # the armed stall: homing stops at 5°
            stage.home()
        stage.clear_warnings()
        stage.home()
        t0 = clock.now()
        stage.move_to(45.0)
        took, expected = clock.now() - t0, 45 / 30 + 30 / 120 + 0.05
        assert expected - 0.2 < took < expected + 5.0  # two processes' clocks, wall jitter
        assert stage.position() == pytest.approx(45.0, abs=DEFAULT_DEG_PER_STEP)
    finally:
        stage.close()
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(10) == 0


def test_sigint_also_stops_it_cleanly() -> None:
    proc, port = _start("--time-scale", "10")
    try:
        assert port.startswith("/dev/")
        proc.send_signal(signal.SIGINT)
        assert proc.wait(10) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)


def test_smc100_is_served_when_its_simulator_exists() -> None:
    pytest.importorskip("drivers.sim.smc100_sim")
    proc, port = _start("--protocol", "smc100", "--time-scale", "10", "--fault", "stall,count=1")
    try:
        assert port.startswith("/dev/")
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(10) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)
