"""``harness compensate``: acceleration vectors (m/s²) with their standard uncertainties from
raw codes, compensated with a 3-D assembly passport's coefficients (the codes CSV's format and
the computation are :mod:`harness.station.export`'s; here the files are read and written).

Also the passport loading that ``harness export`` shares: the digest must hold (the signature
is ``harness verify``'s job, not checked here), the passport must have an ``assembly`` block,
and its verdict must be PASS unless the caller allows a failed one.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from harness.core.errors import InputError
from harness.station.export import (
    CodesTable,
    PassportCompensation,
    PassportRefused,
    compensate_table,
    parse_codes,
    read_compensation,
    render_csv,
    render_json,
)


def register(sub: Any) -> None:
    p: argparse.ArgumentParser = sub.add_parser(
        "compensate", help="acceleration vectors from raw codes with a 3-D passport",
        description="Compensate raw ADC codes with the coefficients of a 3-D assembly "
                    "passport: f = matrix·N + offset (m/s², cube frame) per row, with each "
                    "reading's standard uncertainty (one reading's noise plus the passport's "
                    "own parameter errors). The passport's digest must hold (its signature is "
                    "harness verify's job) and its verdict be PASS. Exit 0 done, 1 the seal "
                    "does not hold or the verdict is not PASS, 2 bad input.")
    p.add_argument("passport", type=Path, metavar="PASSPORT",
                   help="a passport with an assembly block")
    p.add_argument("codes", type=Path, metavar="CODES.csv",
                   help="CSV with a header and one integer code column per axis (named by "
                        "axis); other columns are carried through")
    p.add_argument("--json", action="store_true", help="a JSON list of objects instead of CSV")
    p.add_argument("-o", "--output", type=Path, metavar="FILE",
                   help="write here instead of standard output")
    allow_failed_option(p)
    p.set_defaults(func=run)


def allow_failed_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--allow-failed", action="store_true",
                        help="use the passport although its verdict is not PASS")


# ---------------------------------------------------------------------------------------------
# The passport


def load_compensation(path: Path, *, allow_failed: bool) -> PassportCompensation:
    """The compensation of the passport file ``path``: PassportRefused (exit 1) when its digest
    does not hold or, without ``allow_failed``, its verdict is not PASS; InputError (exit 2)
    when it is unreadable or has no usable assembly block."""
    from harness.station.seal import SealState, read_passport_file

    check, doc = read_passport_file(path)
    if check.state is SealState.UNREADABLE:
        raise InputError(f"{path}: not a readable passport ({check.message})")
    if check.state is not SealState.OK:
        raise PassportRefused(f"{path}: the seal does not hold ({check.message}); its "
                              "coefficients are not used")
    pc = read_compensation(doc, str(path))
    if pc.verdict != "PASS" and not allow_failed:
        reason = doc.get("verdict_reason")
        # the reason is the passport's free text: one line, and short, in a one-line message
        short = " ".join(reason.split())[:120] if isinstance(reason, str) else ""
        why = f" ({short})" if short else ""
        raise PassportRefused(f"{path}: verdict {pc.verdict}{why}: the coefficients of a unit "
                              "that did not pass are not used (--allow-failed uses them anyway)")
    return pc


def write_text(text: str, output: Path | None) -> None:
    """``text`` to ``output`` (written atomically) or to standard output."""
    if output is None:
        sys.stdout.write(text)
        return
    from harness.station.seal import write_atomic

    write_atomic(output, text.encode("utf-8"))


def read_codes(path: Path, axes: Sequence[str]) -> CodesTable:
    """:func:`parse_codes` of the UTF-8 file ``path`` (optional BOM)."""
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise InputError(f"{path}: no such file") from None
    except OSError as exc:
        raise InputError(f"{path}: cannot read ({exc.strerror})") from None
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise InputError(f"{path}: not UTF-8 text (byte {exc.start})") from None
    if "\x00" in text:
        raise InputError(f"{path}: contains a NUL byte, expected CSV text")
    return parse_codes(text, axes, str(path))


def run(args: argparse.Namespace) -> int:
    pc = load_compensation(args.passport, allow_failed=args.allow_failed)
    table = read_codes(args.codes, pc.axes_order)
    f, u = compensate_table(pc, table)
    write_text(render_json(table, f, u) if args.json else render_csv(table, f, u), args.output)
    return 0
