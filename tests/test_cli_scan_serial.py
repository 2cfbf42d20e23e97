"""``harness scan --serial`` lists pyserial's ports of this machine, one line each."""

from __future__ import annotations

import json

import pytest
from serial.tools import list_ports

from harness.cli import main as harness_main


def test_every_port_is_listed_with_its_description_and_hardware_id(
        capsys: pytest.CaptureFixture[str]) -> None:
    ports = sorted(list_ports.comports(), key=lambda p: p.device)
    assert harness_main(["scan", "--serial"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[:-1] == [f"{p.device}  {p.description}  {p.hwid}" for p in ports]
    assert lines[-1].startswith(f"{len(ports)} serial port")
    assert harness_main(["scan", "--serial", "--json"]) == 0
    listed = json.loads(capsys.readouterr().out)["serial_ports"]
    assert [p["device"] for p in listed] == [p.device for p in ports]


def test_scan_needs_a_bus_or_serial(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        harness_main(["scan"])
    assert exc.value.code == 2 and "--bus" in capsys.readouterr().err
