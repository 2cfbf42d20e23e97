"""``harness keys init DIR [--station-id ID]``: a station's Ed25519 signing pair.

Writes ``DIR/<ID>.key`` (the private key, PEM, mode 0600: name it as the station file's
``key_file``) and ``DIR/<ID>.pub.json`` (the public key with its key id and station id: give it
to every verifier, who trusts it with ``--trusted-keys`` or ``HARNESS_TRUSTED_KEYS``). Never
replaces a key; prints the two paths and the key id, never the key.
"""

from __future__ import annotations

import argparse
import socket
from pathlib import Path
from typing import Any

from harness.core.errors import InputError
from harness.station.config import check_name


def register(sub: Any) -> None:
    """Add ``keys`` to ``sub`` (an argparse sub-parsers action)."""
    p: argparse.ArgumentParser = sub.add_parser(
        "keys", help="make a station's signing key pair",
        description=__doc__.split("\n\n")[0] if __doc__ else None)
    ksub = p.add_subparsers(dest="keys_command", required=True, parser_class=type(p))
    init = ksub.add_parser("init", help="make a new key pair in a folder",
                           description="Write DIR/<ID>.key (private, mode 0600) and "
                                       "DIR/<ID>.pub.json (public, for verifiers). Exit 0 "
                                       "made, 2 a key of that station exists there already "
                                       "or the folder cannot be written.")
    init.add_argument("dir", type=Path, metavar="DIR", help="folder for the pair (created)")
    init.add_argument("--station-id", metavar="ID",
                      help="the station id of the station file (default: this host's name)")
    init.set_defaults(func=run_init)


def _default_station_id() -> str:
    host = "".join(c if c.isalnum() or c in "-_" else "-" for c in socket.gethostname())
    return (host.strip("-_") or "station")[:32]


def run_init(args: argparse.Namespace) -> int:
    from harness.station.keys import SIM_STATION_ID, init_keys

    station_id = args.station_id if args.station_id is not None else _default_station_id()
    try:
        check_name("station id", station_id)
    except InputError as exc:
        raise InputError(f"--station-id: {exc}") from None
    if station_id == SIM_STATION_ID:
        raise InputError(f"--station-id {SIM_STATION_ID}: reserved for the simulated station")
    private, public, key_id = init_keys(args.dir, station_id)
    print(f"private key {private} (mode 0600: the station file's key_file)")
    print(f"public key  {public} (for verifiers: --trusted-keys)")
    print(f"key id      {key_id}, station {station_id}")
    return 0
