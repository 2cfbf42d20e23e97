"""Counter-based random streams: the noise of a simulated sample is a function of its key
(seed, unit, axis, run, position, ...) alone, never of how many draws came before elsewhere, so
any run replays bit-identically — after an interruption and resume, or in any read order."""

from __future__ import annotations

import hashlib

import numpy as np


def key_ints(*parts: int | str) -> list[int]:
    """Map a key of ints and strings to non-negative ints for a SeedSequence (strings hashed
    stably, not with Python's salted ``hash``)."""
    out: list[int] = []
    for p in parts:
        if isinstance(p, str):
            out.append(int.from_bytes(hashlib.sha256(p.encode()).digest()[:8], "little"))
        else:
            if p < 0:
                raise ValueError(f"noise key part {p!r}: expected a non-negative int")
            out.append(int(p))
    return out


def stream(seed: int, *key: int | str) -> np.random.Generator:
    """A generator determined by (seed, *key) only (Philox, a counter-based bit generator)."""
    return np.random.Generator(np.random.Philox(np.random.SeedSequence(key_ints(seed, *key))))
