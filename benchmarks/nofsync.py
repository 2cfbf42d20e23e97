"""Skipping the journals' fsync where durability is not what is measured (benchmarks, tests of
statistics or timing): the journals are still written and read back, only the wait for the
disk is skipped. Never used by the harness itself."""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator


def _skip(fd: object) -> None:
    del fd


@contextlib.contextmanager
def no_fsync() -> Iterator[None]:
    """Skip os.fsync/os.fdatasync inside the block (restored afterwards)."""
    saved = os.fsync, os.fdatasync
    os.fsync = _skip
    os.fdatasync = _skip
    try:
        yield
    finally:
        os.fsync, os.fdatasync = saved
