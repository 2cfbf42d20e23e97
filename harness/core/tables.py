"""Strict TOML tables: typed reads that remember which keys were read, so that a key left over is
an error, and every problem is one line ``source: table.key: what was expected``. The station
files, product specs, plan files and assembly descriptions are all read through it."""

from __future__ import annotations

import math
from typing import Any

from harness.core.errors import InputError


def finite(v: Any) -> float | None:
    """``v`` as a finite float, or None (bools, non-numbers, NaN/inf, ints beyond float)."""
    if isinstance(v, bool) or not isinstance(v, int | float):
        return None
    try:
        f = float(v)
    except OverflowError:  # a TOML integer literal with hundreds of digits
        return None
    return f if math.isfinite(f) else None


class Table:
    """Typed access to one TOML table that remembers which keys were read."""

    def __init__(self, source: str, where: str, data: Any) -> None:
        if not isinstance(data, dict):
            raise InputError(f"{source}: {where or 'top level'}: expected a table")
        self.source = source
        self.where = where
        self.data: dict[str, Any] = data
        self.used: set[str] = set()

    def _name(self, key: str) -> str:
        shown = key if key and key.isprintable() else repr(key)  # unknown keys: "", "a\nb"
        return f"{self.where}.{shown}" if self.where else shown

    def fail(self, key: str, what: str) -> InputError:
        return InputError(f"{self.source}: {self._name(key)}: {what}")

    def has(self, key: str) -> bool:
        return key in self.data

    def raw(self, key: str, default: Any = ...) -> Any:
        self.used.add(key)
        if key not in self.data:
            if default is ...:
                raise self.fail(key, "missing")
            return default
        return self.data[key]

    def string(self, key: str, default: Any = ...) -> str:
        v = self.raw(key, default)
        if not isinstance(v, str) or not v:
            raise self.fail(key, f"expected a non-empty string, got {v!r}")
        return v

    def number(self, key: str, default: Any = ..., *, lo: float | None = None,
               hi: float | None = None, positive: bool = False) -> float:
        v = self.raw(key, default)
        f = finite(v)
        if f is None:
            raise self.fail(key, f"expected a finite number, got {v!r}")
        if positive and not f > 0:
            raise self.fail(key, f"expected a positive number, got {v!r}")
        if (lo is not None and f < lo) or (hi is not None and f > hi):
            raise self.fail(key, f"expected a number in [{lo}, {hi}], got {v!r}")
        return f

    def integer(self, key: str, default: Any = ..., *, lo: int | None = None,
                hi: int | None = None) -> int:
        v = self.raw(key, default)
        if isinstance(v, bool) or not isinstance(v, int):
            raise self.fail(key, f"expected an integer, got {v!r}")
        if (lo is not None and v < lo) or (hi is not None and v > hi):
            raise self.fail(key, f"expected an integer in [{lo}, {hi}], got {v!r}")
        return v

    def boolean(self, key: str, default: Any = ...) -> bool:
        v = self.raw(key, default)
        if not isinstance(v, bool):
            raise self.fail(key, f"expected true or false, got {v!r}")
        return v

    def table(self, key: str, default: Any = ...) -> Table:
        v = self.raw(key, default)
        return Table(self.source, self._name(key), v)

    def tables(self, key: str) -> list[Table]:
        v = self.raw(key)
        if not isinstance(v, list) or not v:
            raise self.fail(key, "expected one or more tables ([[...]])")
        return [Table(self.source, f"{self._name(key)}[{i}]", t) for i, t in enumerate(v)]

    def done(self) -> None:
        unknown = sorted(set(self.data) - self.used)
        if unknown:
            raise self.fail(unknown[0], "unknown key")
