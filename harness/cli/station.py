"""``harness station init``: a commented station file to start a real station from.

    harness station init --stage zaber-ascii|smc100|cia402|manual [-o FILE]

The text is assembled from templates shipped in ``harness/data`` (the common tables, and the
``[stage]`` and ``[table]`` of the chosen stage); every key carries a comment with its unit and
where its value comes from. ``product_spec`` points at the example spec installed with the
harness, so the file loads and plans as written. Without ``-o`` it goes to stdout; an existing
FILE is never overwritten (exit 2).
"""

from __future__ import annotations

import argparse
import sys
from importlib import resources
from pathlib import Path
from typing import Any

from harness.core.errors import InputError
from harness.station.config import STAGE_DRIVERS

STAGE_MARKER = "#@stage@\n"
SPEC_LINE = 'product_spec = "product_spec.toml"'


def _toml_string(text: str) -> str:
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"') + '"'


def station_text(stage: str) -> str:
    """The commented station file for ``stage`` (one of :data:`STAGE_DRIVERS`)."""
    if stage not in STAGE_DRIVERS:
        raise InputError(f"--stage {stage!r}: expected one of {', '.join(STAGE_DRIVERS)}")
    data = resources.files("harness").joinpath("data")
    common = data.joinpath("station_common.toml").read_text("utf-8")
    fragment = data.joinpath(f"station_stage_{stage}.toml").read_text("utf-8")
    with resources.as_file(data.joinpath("sim_product_spec.toml")) as spec:
        spec_path = Path(spec).resolve()
    spec_line = (f"# Now the example spec installed with the harness: copy it next to this file, "
                 f"set your product's limits\n# and point here.\n"
                 f"product_spec = {_toml_string(spec_path.as_posix())}")
    return common.replace(STAGE_MARKER, fragment).replace(SPEC_LINE, spec_line)


def register(sub: Any) -> None:
    """Add ``station init`` to ``sub`` (an argparse sub-parsers action)."""
    p: argparse.ArgumentParser = sub.add_parser(
        "station", help="write a commented station file for a real station",
        description="Station files: `station init` writes a commented one to start from.")
    actions = p.add_subparsers(dest="action", required=True, metavar="ACTION")
    init: argparse.ArgumentParser = actions.add_parser(
        "init", help="write a commented station file for a stage",
        description="Write a station file for the stage with every key explained (unit, and "
                    "where to find its value); check it with `harness check --station FILE`.")
    init.add_argument("--stage", choices=STAGE_DRIVERS, required=True,
                      help="the stage driver")
    init.add_argument("-o", "--output", metavar="FILE",
                      help="write to FILE (refused if it exists); default: stdout")
    init.set_defaults(func=run_init)


def run_init(args: argparse.Namespace) -> int:
    text = station_text(args.stage)
    if args.output is None:
        sys.stdout.write(text)
        return 0
    path = Path(args.output)
    try:
        with path.open("x", encoding="utf-8") as out:
            out.write(text)
    except FileExistsError:
        raise InputError(f"-o {path}: exists already; not overwritten") from None
    except OSError as exc:
        raise InputError(f"-o {path}: cannot write ({exc.strerror})") from None
    print(f"wrote {path}: edit the ports, addresses and [table], then "
          f"`harness check --station {path}`", file=sys.stderr)
    return 0
