"""The per-unit acquisition journal: JSONL, one record per line, hash-chained, signed, fsynced.

Every line is canonical JSON carrying ``seq`` (0, 1, 2, …) and ``prev`` (SHA-256 of the
previous line's bytes; 64 zeros on the first line), so a truncated, reordered or edited
journal is detected at the first line where the chain or the schema breaks. The first record
is ``start`` (station, unit, attempt, software, config hashes, the product spec's text, the
signing key's id); the last of a finished run is ``end``. A journal without an ``end`` record is
an interrupted run (killed); one whose last ``end`` says "aborted" or "error" may be continued:
a ``resume`` event follows it, then the missing runs.

Before every fsync the writer appends a ``sig`` record: the station's Ed25519 signature of the
chain head (the hash of the line before it), which covers every record so far. At each position
of a plate one signature covers the chain heads of all its journals (:func:`sync_plate`); each
``sig`` record carries the signed ``heads`` (its own among them), so it verifies on its own. A
record is durable only after its fsync, so none is ever durable unsigned; the records after the last
``sig`` of a killed run are dropped by ``--resume``. Which key signed and whether the reader
trusts it is :mod:`harness.station.verify`'s; here each ``sig`` record's form is checked.

A position's channel records keep the raw ADC codes; their ``mean`` and ``std`` must be the
ones :func:`channel_stats` computes from the codes, or the journal does not verify.

A journal is written by one process at a time: the writer holds an exclusive ``flock`` on the
file itself, whatever the station lock says.
"""

from __future__ import annotations

import fcntl
import json
import math
import os
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

from harness.core.errors import HarnessError
from harness.station.canonical import canonical_bytes, sha256_hex
from harness.station.keys import Signer

GENESIS = "0" * 64

#: Record types and the fields each must carry (beyond ``type``, ``seq``, ``prev``).
RECORD_FIELDS: dict[str, frozenset[str]] = {
    "start": frozenset({"unit", "lot", "attempt", "station", "software", "hashes", "plan",
                        "axes", "spec", "signing", "utc_ms"}),
    "run_start": frozenset({"run", "mounting", "t_s"}),
    "position": frozenset({"run", "index", "commanded_deg", "readback_deg", "t_s",
                           "channels"}),
    "event": frozenset({"kind", "device", "message", "t_s"}),
    "run_end": frozenset({"run", "t_s"}),
    "end": frozenset({"status", "t_s", "utc_ms"}),
    "sig": frozenset({"key_id", "signature", "heads"}),
}
JOURNAL_DOMAIN = b"accel-passport/journal/1\n"


def head_message(heads: Sequence[str]) -> bytes:
    """What a ``sig`` record signs: chain heads (each the SHA-256 hex of the line before a
    ``sig`` record), its own among them. One signature serves every journal of a plate at a
    position: the heads of all of them, in plate order."""
    if isinstance(heads, str):  # a str is a sequence too: its characters are not heads
        raise TypeError("head_message takes a sequence of chain heads, not one string")
    return JOURNAL_DOMAIN + "\n".join(heads).encode("ascii")


def channel_stats(codes: Sequence[int]) -> tuple[float, float]:
    """Mean and sample standard deviation of one position's codes, as the journal records
    them (the same arithmetic, so a recomputation is bit-identical)."""
    n = len(codes)
    mean = sum(codes) / n
    var = sum((c - mean) ** 2 for c in codes) / (n - 1) if n > 1 else 0.0
    return mean, math.sqrt(var)
END_STATUSES = frozenset({"complete", "aborted", "error"})


class JournalError(HarnessError):
    """A journal that does not verify; ``line`` is the first bad line (1-based)."""

    def __init__(self, path: str, line: int, what: str) -> None:
        super().__init__(f"{path}: line {line}: {what}")
        self.line = line


@dataclass(frozen=True)
class Signature:
    """One ``sig`` record: the chain head it signs (among the plate's ``heads``), how many
    records it covers and where its line ends (bytes from the journal's start)."""

    line: int
    head: str
    key_id: str
    signature: str
    covers: int
    heads: tuple[str, ...] = ()
    end: int = 0

    @property
    def message(self) -> bytes:
        return head_message(self.heads)


@dataclass(frozen=True)
class Journal:
    """A journal's records (each a dict without ``seq``/``prev``, ``sig`` records apart) and its
    state. Its chain, schema and means hold; its signatures are checked by
    :func:`harness.station.verify.verify_journal`."""

    path: str
    records: tuple[dict[str, Any], ...]
    last_hash: str
    signatures: tuple[Signature, ...] = ()

    @property
    def signed_bytes(self) -> int:
        """Byte length of the journal up to its last ``sig`` line (what ``--resume`` keeps)."""
        return self.signatures[-1].end if self.signatures else 0

    @property
    def unsigned(self) -> int:
        """Records after the last signature (none in a journal that was synced last)."""
        return len(self.records) - (self.signatures[-1].covers if self.signatures else 0)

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

    def run_positions(self) -> dict[int, tuple[str, list[dict[str, Any]]]]:
        """Every completed run (by run index, in order): its mounting and the position records
        of its last attempt (a resumed run starts again at its ``run_start``)."""
        attempts: dict[int, tuple[str, list[dict[str, Any]]]] = {}
        current: int | None = None
        completed: set[int] = set()
        for rec in self.records:
            if rec["type"] == "run_start":
                current = int(rec["run"])
                attempts[current] = (str(rec["mounting"]), [])
                completed.discard(current)
            elif rec["type"] == "position" and current is not None and rec["run"] == current:
                attempts[current][1].append(rec)
            elif rec["type"] == "run_end":
                completed.add(int(rec["run"]))
        return {run: attempts.get(run, ("A", [])) for run in sorted(completed)}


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
    if kind == "position":
        _check_means(path, line, rec["channels"])


def _check_means(path: str, line: int, channels: Any) -> None:
    if not isinstance(channels, dict):
        raise JournalError(path, line, "channels: expected an object")
    for name, ch in channels.items():
        codes = ch.get("codes") if isinstance(ch, dict) else None
        # ADC codes are integers (an ADS1100's are 16-bit): anything else was not measured
        if not isinstance(codes, list) or not codes or not all(
                type(c) is int and abs(c) < 1 << 31 for c in codes):
            raise JournalError(path, line, f"channel {name}: codes: expected a list of ADC "
                               "codes (integers)")
        if ch.get("n") != len(codes) or type(ch.get("n")) is not int:
            raise JournalError(path, line, f"channel {name}: n does not match its codes")
        mean, std = channel_stats(codes)
        if ch.get("mean") != mean or ch.get("std") != std:
            raise JournalError(path, line, f"channel {name}: mean or std does not match its "
                               "codes (edited?)")


def read_journal(path: Path, *, allow_torn_tail: bool = False) -> Journal:
    """Read and check a journal. ``allow_torn_tail`` accepts a last line cut short by a crash
    (no newline, not JSON) and drops it — the state ``--resume`` starts from; anything else
    that fails raises JournalError naming the first bad line."""
    name = str(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise JournalError(name, 0, "no such file") from None
    except OSError as exc:
        raise JournalError(name, 0, f"cannot read ({exc.strerror})") from None
    return parse_journal(name, data, allow_torn_tail=allow_torn_tail)


def parse_journal(name: str, data: bytes, *, allow_torn_tail: bool = False) -> Journal:
    """:func:`read_journal` of bytes already read (``name`` for messages)."""
    lines = data.split(b"\n")
    torn = lines[-1] != b""  # checked after the whole lines: the first bad line is named
    body = lines[:-1]
    records: list[dict[str, Any]] = []
    signatures: list[Signature] = []
    prev = GENESIS
    ended: str | None = None
    offset = 0
    for i, raw in enumerate(body, start=1):
        offset += len(raw) + 1
        try:
            rec = json.loads(raw.decode("utf-8"))
        except (ValueError, RecursionError) as exc:  # also over-long integers, deep nesting
            raise JournalError(name, i, f"not JSON ({exc.__class__.__name__})") from None
        _check_record(name, i, rec, len(records) + len(signatures), prev)
        try:
            canonical = canonical_bytes(rec)
        except ValueError:  # NaN or Infinity: json.loads takes them, JSON has none
            canonical = b""
        if canonical != raw:
            raise JournalError(name, i, "not in canonical form (edited?)")
        if rec["type"] == "sig":
            heads = rec["heads"]
            if i == 1 or not isinstance(rec["key_id"], str) or \
                    not isinstance(rec["signature"], str) or not isinstance(heads, list) or \
                    not all(isinstance(h, str) and h.isascii() for h in heads):
                raise JournalError(name, i, "malformed 'sig' record")
            signatures.append(Signature(i, prev, rec["key_id"], rec["signature"], len(records),
                                        tuple(heads), offset))
            prev = sha256_hex(raw)
            continue
        if ended and not (rec["type"] == "event" and rec.get("kind") == "resume"):
            if ended == "complete":
                raise JournalError(name, i, "records after the 'end' record of a complete run")
            raise JournalError(name, i, "after an aborted run only a 'resume' event may follow")
        prev = sha256_hex(raw)
        ended = rec["status"] if rec["type"] == "end" else None
        records.append({k: v for k, v in rec.items() if k not in ("seq", "prev")})
    if torn and not allow_torn_tail:
        raise JournalError(name, len(lines), "last line is incomplete (no newline)")
    if not records:
        raise JournalError(name, 1, "empty journal")
    end_signed = bool(signatures) and signatures[-1].covers == len(records)
    if torn and ended == "complete" and end_signed:  # a kill tore the end's own signature
        raise JournalError(name, len(lines), "bytes after the 'end' record of a complete run")
    return Journal(name, tuple(records), prev, tuple(signatures))


@dataclass(frozen=True)
class PlateSignature:
    """One signature over the chain heads of several journals (a plate's, at one position):
    each journal's ``sig`` record carries it with the heads, so each verifies on its own."""

    heads: tuple[str, ...]
    key_id: str
    signature: str

    @classmethod
    def make(cls, signer: Signer, heads: Sequence[str]) -> PlateSignature:
        return cls(tuple(heads), signer.key_id, signer.sign(head_message(heads)))


def sync_plate(writers: Sequence[JournalWriter]) -> None:
    """Sync every journal of a plate with one signature over their pending chain heads: one
    Ed25519 signature per position for the plate instead of one per unit."""
    heads = [h for w in writers if (h := w.pending_head) is not None]
    plate = PlateSignature.make(writers[0].signer, heads) if heads and writers else None
    for w in writers:
        w.sync(plate)


class JournalBusy(HarnessError):
    """Another process holds the journal open for writing."""


def _lock(fd: int, path: Path) -> None:
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        raise JournalBusy(f"{path}: being written by another process (an acceptance or "
                          "--resume of this lot is running); wait for it to end") from None


class JournalWriter:
    """Appends hash-chained records; :meth:`sync` signs the chain head, flushes and fsyncs
    (called per position). Holds an exclusive lock on the file until :meth:`close`."""

    def __init__(self, path: Path, fh: IO[bytes], seq: int, prev: str, signer: Signer) -> None:
        self.path = path
        self._fh = fh
        self._seq = seq
        self._prev = prev
        self._signer = signer
        self._unsigned = False

    @property
    def signer(self) -> Signer:
        return self._signer

    @classmethod
    def create(cls, path: Path, start: Mapping[str, Any], signer: Signer) -> JournalWriter:
        """A new journal (refuses to overwrite an existing one) beginning with ``start``."""
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_APPEND, 0o644)
        _lock(fd, path)
        writer = cls(path, os.fdopen(fd, "ab"), 0, GENESIS, signer)
        writer.append("start", **start)
        writer.sync()
        _fsync_dir(path.parent)
        return writer

    @classmethod
    def resume(cls, path: Path, signer: Signer) -> tuple[JournalWriter, Journal]:
        """Reopen an interrupted journal for appending: what follows its last signature (a torn
        line, records a kill left unsigned) is cut, and only this journal's own key may sign
        its continuation."""
        fd = os.open(path, os.O_RDWR | os.O_APPEND)
        _lock(fd, path)
        fh = os.fdopen(fd, "r+b")
        try:
            data = fh.read()
            journal = parse_journal(str(path), data, allow_torn_tail=True)
            if journal.signed_bytes != len(data):
                journal = parse_journal(str(path), data[:journal.signed_bytes])
            signing = journal.start["signing"]
            key_id = signing.get("key_id") if isinstance(signing, dict) else None
            if key_id != signer.key_id:
                raise JournalError(str(path), 1, f"signed by key {key_id}; this station signs "
                                   f"with {signer.key_id}: only the station that began a "
                                   "journal continues it")
            if journal.end is not None and journal.end["status"] == "complete":
                raise JournalError(str(path), len(journal.records),
                                   "the run is complete; nothing to resume")
            if journal.signed_bytes != len(data):
                fh.truncate(journal.signed_bytes)
                fh.flush()
                os.fsync(fh.fileno())
        except BaseException:
            fh.close()
            raise
        seq = len(journal.records) + len(journal.signatures)
        return cls(path, fh, seq, journal.last_hash, signer), journal

    def append(self, record_type: str, /, **fields: Any) -> None:
        rec = {"type": record_type, "seq": self._seq, "prev": self._prev, **fields}
        raw = canonical_bytes(rec)
        self._fh.write(raw + b"\n")
        self._seq += 1
        self._prev = sha256_hex(raw)
        self._unsigned = True

    @property
    def pending_head(self) -> str | None:
        """The chain head a signature must cover before the next fsync (None: all signed)."""
        return self._prev if self._unsigned else None

    def sync(self, plate: PlateSignature | None = None) -> None:
        """Sign the chain head (with ``plate``'s signature when it covers this journal's head),
        then flush and fdatasync."""
        if self._unsigned:  # signed before the fsync: no record is durable unsigned
            if plate is None or self._prev not in plate.heads:
                plate = PlateSignature.make(self._signer, [self._prev])
            self.append("sig", key_id=plate.key_id, signature=plate.signature,
                        heads=list(plate.heads))
            self._unsigned = False
        # fdatasync also writes the size of the grown file, all a reader needs; it skips the
        # time stamps that fsync would flush too
        self._fh.flush()
        os.fdatasync(self._fh.fileno())

    def close(self) -> None:
        if not self._fh.closed:
            self.sync()
            self._fh.close()  # and with it the lock


def _fsync_dir(folder: Path) -> None:
    fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
