"""``harness scan --bus N``: a clean one-line failure where the bus does not exist (this machine
has no /dev/i2c-*), and the listing from a simulated bus patched in for ``drivers.i2c.open_bus``."""

from __future__ import annotations

import argparse
import json
import os

import pytest

from drivers import i2c
from drivers.base import VirtualClock
from drivers.sim.ads1100_chip import Ads1100Chip
from drivers.sim.i2c_bus import SimI2cBus
from harness import cli
from harness.cli import scan as cli_scan


def _main(monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str],
          *argv: str) -> tuple[int, str, str]:
    """Run ``harness.cli.main`` with ``scan`` registered (whether or not harness.cli wires it
    yet)."""
    original = cli.build_parser

    def build() -> argparse.ArgumentParser:
        parser = original()
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction) and "scan" not in action.choices:
                cli_scan.register(action)
        return parser

    monkeypatch.setattr(cli, "build_parser", build)
    code = cli.main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def _sim_bus(*addresses: int) -> SimI2cBus:
    clock = VirtualClock()
    bus = SimI2cBus(5)
    for a in addresses:
        bus.attach(a, Ads1100Chip(clock, lambda: 0.0))
    return bus


def test_missing_bus_fails_with_exit_2_and_one_line_naming_it(
        monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    if os.path.exists("/dev/i2c-97"):
        pytest.skip("this machine has /dev/i2c-97")
    code, out, err = _main(monkeypatch, capsys, "scan", "--bus", "97")
    assert code == 2 and out == ""
    assert err.count("\n") == 1
    assert err.startswith("harness scan: i2c-97: cannot open /dev/i2c-97: [Errno 2]")


def test_lists_the_answering_addresses(monkeypatch: pytest.MonkeyPatch,
                                       capsys: pytest.CaptureFixture[str]) -> None:
    bus = _sim_bus(0x48, 0x49, 0x4D)
    opened: list[int] = []

    def fake_open(n: int) -> SimI2cBus:
        opened.append(n)
        return bus

    monkeypatch.setattr(i2c, "open_bus", fake_open)
    code, out, err = _main(monkeypatch, capsys, "scan", "--bus", "5")
    assert (code, err, opened) == (0, "", [5])
    lines = out.splitlines()
    assert lines[0] == "i2c-5: 3 of 8 ADS1100 addresses answer"
    assert lines[1:] == [f"  0x{a:02x}  {'answers' if a in (0x48, 0x49, 0x4D) else '--'}"
                         for a in range(0x48, 0x50)]
    # reads only: a configured converter keeps its configuration
    chip = bus.device(0x48)
    assert isinstance(chip, Ads1100Chip) and chip.config_register == 0x8C

    code, out, _ = _main(monkeypatch, capsys, "scan", "--bus", "5", "--json")
    assert code == 0
    assert json.loads(out)["answering"] == ["0x48", "0x49", "0x4d"]


def test_expect_fails_naming_the_missing_addresses(monkeypatch: pytest.MonkeyPatch,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setattr(i2c, "open_bus", lambda n: _sim_bus(0x48, 0x4A))
    code, out, err = _main(monkeypatch, capsys, "scan", "--bus", "5", "--expect",
                           "0x48,0x49,0x4a,0x4b")
    assert code == 2 and out == ""
    assert err == ("harness scan: i2c-5: no answer at 0x49, 0x4b "
                   "(expected 0x48, 0x49, 0x4a, 0x4b)\n")
    code, out, _ = _main(monkeypatch, capsys, "scan", "--bus", "5", "--expect", "0x48,0x4a")
    assert code == 0 and "2 of 8" in out


def test_a_transient_nack_does_not_fail_an_expectation(monkeypatch: pytest.MonkeyPatch,
                                                       capsys: pytest.CaptureFixture[str]) -> None:
    bus = _sim_bus(0x48, 0x49)
    bus.inject_nack(0x49, 2)  # two glitches: the scan's 2 probes miss it, the re-check finds it
    monkeypatch.setattr(i2c, "open_bus", lambda n: bus)
    code, out, _ = _main(monkeypatch, capsys, "scan", "--bus", "5", "--expect", "0x48,0x49")
    assert code == 0 and out.startswith("i2c-5: 2 of 8")


@pytest.mark.parametrize("argv", [["scan"], ["scan", "--bus", "x"], ["scan", "--bus", "-1"],
                                  ["scan", "--bus", "1", "--expect", "0x20"]])
def test_usage_errors_exit_2(monkeypatch: pytest.MonkeyPatch,
                             capsys: pytest.CaptureFixture[str], argv: list[str]) -> None:
    with pytest.raises(SystemExit) as info:
        _main(monkeypatch, capsys, *argv)
    assert info.value.code == 2
