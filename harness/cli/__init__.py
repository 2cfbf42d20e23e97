"""The harness command line: one sub-command module per job (``accept`` with ``verify``,
``replay`` and ``report``; ``fit``, ``layout``, ``plan``, ``scan``, ``simulate``, ``check``,
``station``, ``keys``; ``compensate`` and ``export``, the firmware side of a 3-D passport;
``db``, the results database; ``serve``, the operator station in a browser) and
:func:`main` here, errors as one line, exit codes per docs/design.md (0 success/all PASS, 1 a
FAIL or an altered seal, 2 ERROR/INCOMPLETE/usage).

May import anything of ``harness`` and ``drivers``, never ``fixtures`` or ``suites``: ``harness
accept`` runs pytest with the plugin named as ``-p fixtures.plugin`` and finds the suites'
folder without importing either.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from harness import __version__
from harness.core.errors import HarnessError

_DESCRIPTION = ("Passport MEMS accelerometer units on a tilt table. Exit codes: 0 success (all "
                "PASS), 1 a FAIL or a seal that does not hold, 2 ERROR, INCOMPLETE or a usage "
                "error. Start with 'harness accept --sim'; 'harness COMMAND --help' for each "
                "command.")


class _Parser(argparse.ArgumentParser):
    """argparse, with usage errors as one line and exit code 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    from harness.cli import (
        accept,
        check,
        compensate,
        db,
        export,
        fit,
        keys,
        layout,
        plan,
        scan,
        serve,
        simulate,
        spc,
        station,
    )

    parser = _Parser(prog="harness", description=_DESCRIPTION)
    parser.add_argument("--version", action="version", version=f"harness {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for module in (accept, fit, layout, plan, scan, simulate, check, station, keys, compensate,
                   export, db, spc, serve):
        module.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        code: int = args.func(args)
    except HarnessError as exc:
        print(f"harness {args.command}: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print(f"harness {args.command}: interrupted", file=sys.stderr)
        return 2
    except BrokenPipeError:
        return 0
    return code

