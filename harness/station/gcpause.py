"""The cyclic garbage collector held off while a large set of records is built."""

from __future__ import annotations

import contextlib
import gc
from collections.abc import Iterator


@contextlib.contextmanager
def collector_paused() -> Iterator[None]:
    """The cyclic garbage collector held off for the block, then restored as it was. Building
    10⁵ records makes some 3·10⁵ long-lived containers, and on the way the collector would
    make a dozen full passes, each over every object of the process — a second or more of
    the build (``benchmarks/bench_results.py``); the records hold no reference cycles, so those
    passes find nothing (reference counting frees all the rest as usual, and a cycle made
    meanwhile waits for the next pass)."""
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was_enabled:
            gc.enable()
