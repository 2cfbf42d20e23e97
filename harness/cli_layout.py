"""``harness layout``: placing sensitivity axes (filled in by the layout work)."""

from __future__ import annotations

import argparse
from typing import Any


def register(sub: Any) -> None:
    p: argparse.ArgumentParser = sub.add_parser("layout", help="place sensitivity axes")
    p.set_defaults(func=lambda args: p.error("choose evaluate or optimize"))
