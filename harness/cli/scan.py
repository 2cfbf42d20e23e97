"""``harness scan --bus N``: which ADS1100 addresses (0x48–0x4F) answer on a station's I2C bus;
``harness scan --serial``: the serial ports of this machine, for a stage's ``url``.

Each address is probed with a 3-byte read and no write, so configured converters are left as
they are. ``--expect`` turns the listing into a station check: exit 2 naming the missing ones.
Serial ports are listed by pyserial (``serial.tools.list_ports``): device, description, and
hardware id (USB vendor:product and serial number, what a udev rule matches on).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
from typing import Any

from drivers import i2c
from harness.core.errors import InputError


def _address(text: str) -> int:
    try:
        value = int(text, 0)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected an address like 0x48") from None
    if value not in i2c.ADS1100_ADDRESSES:
        raise argparse.ArgumentTypeError(f"{text!r}: ADS1100 addresses are 0x48–0x4f")
    return value


def _address_list(text: str) -> list[int]:
    parts = [p for p in text.replace(" ", ",").split(",") if p]
    if not parts:
        raise argparse.ArgumentTypeError("expected addresses like 0x48,0x49")
    return [_address(p) for p in parts]


def _bus_number(text: str) -> int:
    try:
        value = int(text, 10)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a bus number like 1") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a non-negative bus number")
    return value


def register(sub: Any) -> None:
    p: argparse.ArgumentParser = sub.add_parser(
        "scan", help="list the ADS1100 I2C addresses that answer on a bus, or the serial ports",
        description="Probe 0x48–0x4F on /dev/i2c-N with a 3-byte read (no write, so a "
                    "configured converter is not disturbed) and list the addresses that answer; "
                    "or list the serial ports.")
    what = p.add_mutually_exclusive_group(required=True)
    what.add_argument("--bus", type=_bus_number, help="I2C bus number N (/dev/i2c-N)")
    what.add_argument("--serial", action="store_true",
                      help="list the serial ports: device, description, hardware id")
    p.add_argument("--expect", type=_address_list, default=None,
                   help="addresses that must answer, e.g. 0x48,0x49 (exit 2 if any is missing)")
    p.add_argument("--attempts", type=int, default=2,
                   help="probes per address before it counts as absent (default 2)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


def run_serial(args: argparse.Namespace) -> int:
    from serial.tools import list_ports

    ports = sorted(list_ports.comports(), key=lambda p: p.device)
    if args.json:
        json.dump({"serial_ports": [{"device": p.device, "description": p.description,
                                     "hwid": p.hwid} for p in ports]}, sys.stdout)
        sys.stdout.write("\n")
        return 0
    lines = [f"{p.device}  {p.description}  {p.hwid}" for p in ports]
    lines.append(f"{len(ports)} serial port{'' if len(ports) == 1 else 's'}")
    sys.stdout.write("\n".join(lines) + "\n")
    return 0


def run(args: argparse.Namespace) -> int:
    if args.serial:
        return run_serial(args)
    if args.attempts < 1:
        raise InputError(f"--attempts {args.attempts}: expected at least 1")
    bus = i2c.open_bus(args.bus)
    with contextlib.closing(bus):
        found = i2c.scan(bus, bus_number=args.bus, attempts=args.attempts)
        if args.expect:
            missing = sorted(set(args.expect) - set(found))
            if missing:
                # probe the missing ones again before failing a station check on a glitch
                i2c.require_addresses(bus, args.expect, bus_number=args.bus)
                found = i2c.scan(bus, bus_number=args.bus, attempts=args.attempts)
    name = i2c.bus_name(args.bus)
    if args.json:
        json.dump({"bus": name, "answering": [f"0x{a:02x}" for a in found],
                   "probed": [f"0x{a:02x}" for a in i2c.ADS1100_ADDRESSES]}, sys.stdout)
        sys.stdout.write("\n")
        return 0
    lines = [f"{name}: {len(found)} of {len(i2c.ADS1100_ADDRESSES)} ADS1100 addresses answer"]
    for a in i2c.ADS1100_ADDRESSES:
        lines.append(f"  0x{a:02x}  {'answers' if a in found else '--'}")
    sys.stdout.write("\n".join(lines) + "\n")
    return 0
