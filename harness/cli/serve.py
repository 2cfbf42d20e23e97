"""``harness serve``: the operator station in a browser, on the same plate run as ``harness
accept`` (:mod:`harness.web`)."""

from __future__ import annotations

import argparse
import ipaddress
import secrets
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from harness.cli.accept import add_sim_station_options
from harness.core.errors import InputError

#: ``harness accept`` options ``harness serve`` passes on to every lot (sim options and runs).
_PASSED = (("--runs", "runs"), ("--sim-seed", "sim_seed"), ("--sim-stage", "sim_stage"),
           ("--sim-time-scale", "sim_time_scale"), ("--sim-plan", "sim_plan"),
           ("--sim-assembly", "sim_assembly"), ("--db", "db"))


def register(sub: Any) -> None:
    p = sub.add_parser(
        "serve", help="the operator station in a browser",
        description="A local web application for line operators: sign in, scan the plate's "
                    "serials, run the lot with its prompts as dialogs, watch the progress and "
                    "the verdicts, abort and resume. Every lot is harness accept in a process "
                    "of its own (the same journals, checks, passports and exit code); closing "
                    "the browser or stopping this server never stops a run. Bound to loopback "
                    "by default; on any other address every request needs the station token "
                    "it prints.")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--sim", action="store_true", help="the built-in simulated station")
    src.add_argument("--station", metavar="FILE", help="station configuration (TOML)")
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=8080, help="port (default 8080; 0: any free)")
    p.add_argument("--token-file", type=Path, metavar="FILE",
                   help="the station token (one line) instead of a new random one; needed "
                        "only off loopback")
    p.add_argument("--reports-dir", metavar="DIR", help="output root (as harness accept)")
    p.add_argument("--runs", type=int, help="runs per unit (as harness accept)")
    p.add_argument("--db", metavar="URL", help="results database (as harness accept)")
    p.add_argument("--sim-units", type=int, metavar="N",
                   help="the simulated plate's slots (default 2)")
    p.add_argument("--sim-faulty-unit", action="append", default=[], metavar="SERIAL",
                   help="a unit of that serial, whenever it is on the plate, gets errors "
                        "outside the limits")
    p.add_argument("--sim-fault", action="append", default=[], metavar="NAME[@RUN:POSITION]",
                   help="inject that simulator fault into every lot at that run and position")
    add_sim_station_options(p)
    p.set_defaults(func=run_serve)


def _loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def _token(args: argparse.Namespace) -> str:
    if args.token_file is None:
        return secrets.token_urlsafe(24)
    try:
        token = str(args.token_file.read_text(encoding="utf-8")).strip()
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"--token-file {args.token_file}: cannot read "
                         f"({getattr(exc, 'strerror', None) or exc})") from None
    if len(token) < 16 or not token.isprintable() or " " in token:
        raise InputError(f"--token-file {args.token_file}: expected one line of at least 16 "
                         "printable characters without blanks")
    return token


def setup_from_args(args: argparse.Namespace) -> Any:
    """The :class:`~harness.web.runner.StationSetup` of the options, checked the way
    ``harness accept`` checks them (with placeholder serials), before anything listens."""
    from harness.station.preflight import AcceptRequest, check_acceptance
    from harness.web.runner import StationSetup

    common: list[str] = ["--sim"] if args.sim else ["--station", args.station]
    for flag, name in _PASSED:
        value = getattr(args, name)
        if value is not None:
            common += [flag, str(value)]
    for fault in args.sim_fault:
        common += ["--sim-fault", fault]
    if args.sim_units is not None and not args.sim:
        raise InputError("--sim-units: only with --sim (a station file has its slots)")
    from harness.cli import build_parser

    probe = ["accept", *common]
    if args.sim:
        probe += ["--sim-units", str(args.sim_units or 2)]
    else:  # the slots' serials are scanned per lot: stand-ins for the check
        from harness.station.config import load_station

        station_cfg = load_station(Path(args.station))
        if not any(slot.unit for slot in station_cfg.slots):
            for slot in station_cfg.slots:
                probe += ["--unit", f"SLOT-{slot.index}"]
    if args.reports_dir is not None:
        probe += ["--reports-dir", args.reports_dir]
    ns = build_parser().parse_args(probe)
    checked = check_acceptance(AcceptRequest.read(lambda name: getattr(ns, name)))
    reports = checked.reports_dir.resolve()
    if args.sim:
        reports.mkdir(exist_ok=True)
    slots = len(checked.units)
    station = checked.station
    info = {"mode": "sim" if args.sim else "station",
            "id": "simulated station" if station is None else station.station_id,
            "stage": checked.sim_stage if station is None else str(station.stage.get("driver", "")),
            "product": checked.spec.product, "spec_sha256": checked.spec.sha256,
            "runs": checked.runs}
    def check_argv(argv: Sequence[str]) -> None:
        lot = build_parser().parse_args(list(argv))
        check_acceptance(AcceptRequest.read(lambda name: getattr(lot, name)))

    from harness.station.results.db import resolve_url

    results_url = resolve_url(args.db, reports,
                              None if station is None else station.extra.get("results_url"))
    return StationSetup(tuple(common), reports, slots, bool(args.sim),
                        tuple(args.sim_faulty_unit), info, check_argv,
                        "sim" if station is None else station.station_id, results_url)


def run_serve(args: argparse.Namespace) -> int:
    """Serve until Ctrl-C; exit 0, or 2 on a usage error (one line, nothing listening)."""
    if not 0 <= args.port <= 65535:
        raise InputError(f"--port {args.port}: expected 0..65535")
    setup = setup_from_args(args)
    token = None if _loopback(args.host) else _token(args)
    import uvicorn

    from harness.web.app import create_app
    from harness.web.runner import LotRunner

    runner = LotRunner(setup)
    app = create_app(runner, token=token)
    where = f"http://{args.host if ':' not in args.host else f'[{args.host}]'}:{args.port}/"
    print(f"harness serve: operator station at {where}"
          + (f"?token={token}" if token else ""), file=sys.stderr, flush=True)
    config = uvicorn.Config(app, host=args.host, port=args.port, log_level="warning",
                            access_log=False)
    uvicorn.Server(config).run()
    return 0
