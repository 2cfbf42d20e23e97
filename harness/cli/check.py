"""``harness check --station FILE``: every device of a station, opened and read, nothing moved.

One line per device (the stage, then each ADS1100 of the plate): its kind, port or bus and
address, what it reports (Zaber device id and firmware, SMC100 ``VE`` and state, CiA 402
identity 0x1018 and statusword state, ADS1100 configuration register), and ``ok`` or the error.
Exit 0 when every device is ok, 2 otherwise (or for a station file that does not load).
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from harness.station.config import load_station


def register(sub: Any) -> None:
    """Add ``check`` to ``sub`` (an argparse sub-parsers action)."""
    p: argparse.ArgumentParser = sub.add_parser(
        "check", help="open every device of a station and read it, without moving anything",
        description=__doc__.split("\n\n")[0] if __doc__ else None)
    p.add_argument("--station", metavar="FILE", required=True, help="station file (TOML)")
    p.set_defaults(func=run_check)


def run_check(args: argparse.Namespace) -> int:
    from drivers.check import check_station

    cfg = load_station(Path(args.station))
    reports = check_station(cfg)
    for report in reports:
        print(report.line(), flush=True)
    bad = sum(not r.ok for r in reports)
    print(f"{len(reports) - bad} of {len(reports)} devices ok", flush=True)
    return 0 if bad == 0 else 2
