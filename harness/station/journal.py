"""The per-unit acquisition journal: JSONL, one record per line, hash-chained, fsynced.

Every line is canonical JSON carrying ``seq`` (0, 1, 2, …) and ``prev`` (SHA-256 of the
previous line's bytes; 64 zeros on the first line), so a truncated, reordered or edited
journal is detected at the first line where the chain or the schema breaks. The first record
is ``start`` (station, unit, software, config hashes); the last of a finished run is ``end``.
A journal without an ``end`` record is an interrupted run (killed); one whose last ``end`` says
"aborted" or "error" may be continued: a ``resume`` event follows it, then the missing runs.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

from harness.core.errors import HarnessError
from harness.station.canonical import canonical_bytes, sha256_hex

GENESIS = "0" * 64

#: Record types and the fields each must carry (beyond ``type``, ``seq``, ``prev``).
RECORD_FIELDS: dict[str, frozenset[str]] = {
    "start": frozenset({"unit", "lot", "station", "software", "hashes", "plan", "axes",
                        "utc_ms"}),
    "run_start": frozenset({"run", "mounting", "t_s"}),
    "position": frozenset({"run", "index", "commanded_deg", "readback_deg", "t_s",
                           "channels"}),
    "event": frozenset({"kind", "device", "message", "t_s"}),
    "run_end": frozenset({"run", "t_s"}),
    "end": frozenset({"status", "t_s", "utc_ms"}),
}
END_STATUSES = frozenset({"complete", "aborted", "error"})


class JournalError(HarnessError):
    """A journal that does not verify; ``line`` is the first bad line (1-based)."""

    def __init__(self, path: str, line: int, what: str) -> None:
        super().__init__(f"{path}: line {line}: {what}")
        self.line = line


@dataclass(frozen=True)
class Journal:
    """A verified journal's records (each a dict without ``seq``/``prev``) and its state."""

    path: str
    records: tuple[dict[str, Any], ...]
    last_hash: str

    @property
    def start(self) -> dict[str, Any]:
        return self.records[0]

    @property
    def end(self) -> dict[str, Any] | None:
        last = self.records[-1]
        return last if last["type"] == "end" else None

    def of_type(self, kind: str) -> Iterator[dict[str, Any]]:
        return (r for r in self.records if r["type"] == kind)

    def completed_runs(self) -> list[int]:
        return [int(r["run"]) for r in self.of_type("run_end")]


def _check_record(path: str, line: int, rec: Any, seq: int, prev: str) -> None:
    if not isinstance(rec, dict):
        raise JournalError(path, line, "expected a JSON object")
    kind = rec.get("type")
    if kind not in RECORD_FIELDS:
        raise JournalError(path, line, f"unknown record type {kind!r}")
    if type(rec.get("seq")) is not int or rec["seq"] != seq:  # True == 1 in Python
        raise JournalError(path, line, f"seq {rec.get('seq')!r}, expected {seq} "
                           "(lines missing or reordered)")
    if rec.get("prev") != prev:
        raise JournalError(path, line, "hash chain broken (prev does not match the line before)")
    missing = RECORD_FIELDS[kind] - rec.keys()
    if missing:
        raise JournalError(path, line, f"{kind} record lacks {', '.join(sorted(missing))}")
    if seq == 0 and kind != "start":
        raise JournalError(path, line, "first record must be 'start'")
    if seq > 0 and kind == "start":
        raise JournalError(path, line, "a second 'start' record")
    if kind == "end" and (not isinstance(rec["status"], str) or rec["status"] not in END_STATUSES):
        raise JournalError(path, line, f"end status {rec['status']!r}")


def read_journal(path: Path, *, allow_torn_tail: bool = False) -> Journal:
    """Read and verify a journal. ``allow_torn_tail`` accepts a last line cut short by a crash
    (no newline, not JSON) and drops it — the state ``--resume`` starts from; anything else
    that fails verification raises JournalError naming the first bad line."""
    name = str(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise JournalError(name, 0, "no such file") from None
    except OSError as exc:
        raise JournalError(name, 0, f"cannot read ({exc.strerror})") from None
    lines = data.split(b"\n")
    torn = lines[-1] != b""  # checked after the whole lines: the first bad line is named
    body = lines[:-1]
    records: list[dict[str, Any]] = []
    prev = GENESIS
    ended: str | None = None
    for i, raw in enumerate(body, start=1):
        if ended == "complete":
            raise JournalError(name, i, "records after the 'end' record of a complete run")
        try:
            rec = json.loads(raw.decode("utf-8"))
        except (ValueError, RecursionError) as exc:  # also over-long integers, deep nesting
            raise JournalError(name, i, f"not JSON ({exc.__class__.__name__})") from None
        _check_record(name, i, rec, len(records), prev)
        try:
            canonical = canonical_bytes(rec)
        except ValueError:  # NaN or Infinity: json.loads takes them, JSON has none
            canonical = b""
        if canonical != raw:
            raise JournalError(name, i, "not in canonical form (edited?)")
        if ended and not (rec["type"] == "event" and rec.get("kind") == "resume"):
            raise JournalError(name, i, "after an aborted run only a 'resume' event may follow")
        prev = sha256_hex(raw)
        ended = rec["status"] if rec["type"] == "end" else None
        records.append({k: v for k, v in rec.items() if k not in ("seq", "prev")})
    if torn and not allow_torn_tail:
        raise JournalError(name, len(lines), "last line is incomplete (no newline)")
    if not records:
        raise JournalError(name, 1, "empty journal")
    if torn and ended == "complete":
        raise JournalError(name, len(lines), "bytes after the 'end' record of a complete run")
    return Journal(name, tuple(records), prev)


class JournalWriter:
    """Appends hash-chained records; :meth:`sync` flushes and fsyncs (called per position)."""

    def __init__(self, path: Path, fh: IO[bytes], seq: int, prev: str) -> None:
        self.path = path
        self._fh = fh
        self._seq = seq
        self._prev = prev

    @classmethod
    def create(cls, path: Path, start: Mapping[str, Any]) -> JournalWriter:
        """A new journal (refuses to overwrite an existing one) beginning with ``start``."""
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_APPEND, 0o644)
        writer = cls(path, os.fdopen(fd, "ab"), 0, GENESIS)
        writer.append("start", **start)
        writer.sync()
        _fsync_dir(path.parent)
        return writer

    @classmethod
    def resume(cls, path: Path) -> tuple[JournalWriter, Journal]:
        """Reopen an interrupted journal for appending, cutting a torn last line."""
        journal = read_journal(path, allow_torn_tail=True)
        if journal.end is not None and journal.end["status"] == "complete":
            raise JournalError(str(path), len(journal.records),
                               "the run is complete; nothing to resume")
        data = path.read_bytes()
        keep = data.rfind(b"\n") + 1
        if keep != len(data):
            with open(path, "r+b") as fh:
                fh.truncate(keep)
                fh.flush()
                os.fsync(fh.fileno())
        fh2 = open(path, "ab")  # noqa: SIM115 - owned by the writer until close()
        return cls(path, fh2, len(journal.records), journal.last_hash), journal

    def append(self, record_type: str, /, **fields: Any) -> None:
        rec = {"type": record_type, "seq": self._seq, "prev": self._prev, **fields}
        raw = canonical_bytes(rec)
        self._fh.write(raw + b"\n")
        self._seq += 1
        self._prev = sha256_hex(raw)

    def sync(self) -> None:
        # fdatasync also writes the size of the grown file, all a reader needs; it skips the
        # time stamps that fsync would flush too
        self._fh.flush()
        os.fdatasync(self._fh.fileno())

    def close(self) -> None:
        if not self._fh.closed:
            self.sync()
            self._fh.close()


def _fsync_dir(folder: Path) -> None:
    fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
