"""``harness export``: the compensation coefficients a firmware needs, from a 3-D assembly
passport, as JSON or as a C99 header (the texts are :mod:`harness.station.export`'s)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from harness.cli.compensate import allow_failed_option, load_compensation, write_text

FORMATS: tuple[str, ...] = ("json", "c-header")


def register(sub: Any) -> None:
    p: argparse.ArgumentParser = sub.add_parser(
        "export", help="firmware coefficients of a 3-D passport (JSON or C header)",
        description="Write the compensation a firmware applies, a = matrix·N + offset (m/s², "
                    "cube frame, N the raw codes in axes order), from a 3-D assembly passport: "
                    "as JSON, or as a C99 header with float arrays and passport_compensate(). "
                    "The passport's digest must hold (its signature is harness verify's job) "
                    "and its verdict be PASS. Exit 0 done, 1 the seal does not hold or the "
                    "verdict is not PASS, 2 bad input.")
    p.add_argument("passport", type=Path, metavar="PASSPORT",
                   help="a passport with an assembly block")
    p.add_argument("--format", required=True, choices=FORMATS,
                   help="json: the coefficients as a JSON document; c-header: a C99 header")
    p.add_argument("-o", "--output", type=Path, metavar="FILE",
                   help="write here instead of standard output")
    allow_failed_option(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from harness.station.export import c_header, compensation_json

    pc = load_compensation(args.passport, allow_failed=args.allow_failed)
    write_text(compensation_json(pc) if args.format == "json" else c_header(pc), args.output)
    return 0
