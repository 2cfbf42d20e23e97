"""The lot's manifest: a signed, append-only list of every attempt (``lot.manifest.jsonl``).

One canonical JSON line per event, hash-chained like a journal (``seq``, ``prev``), each line
signed by the station (``key_id``, ``signature`` over the line without its signature):

- ``started``: an attempt's journal was created (unit, attempt, journal file name);
- ``sealed``: a passport of it was written (verdict, passport file name and SHA-256): one per
  state of its journal, the first and each after a ``--resume``.

So a journal or passport deleted, replaced or added behind the harness's back is found by
``harness verify`` of the lot folder; the attempt a unit stands on is its highest sealed one.
Appends take an exclusive ``flock`` of the manifest, so stations writing one lot interleave
whole lines.
"""

from __future__ import annotations

import fcntl
import json
import os
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from harness.core.errors import HarnessError
from harness.station.canonical import canonical_bytes, sha256_hex
from harness.station.journal import GENESIS
from harness.station.keys import Signer

MANIFEST_NAME = "lot.manifest.jsonl"
MANIFEST_DOMAIN = b"accel-passport/manifest/1\n"
EVENTS = {"started": frozenset({"unit", "attempt", "journal"}),
          "sealed": frozenset({"unit", "attempt", "passport", "passport_sha256", "verdict"})}


class ManifestError(HarnessError):
    """A manifest that does not read as a chain of well-formed lines."""


def signed_bytes(line: dict[str, Any]) -> bytes:
    return MANIFEST_DOMAIN + canonical_bytes({k: v for k, v in line.items() if k != "signature"})


@dataclass(frozen=True)
class Manifest:
    path: Path
    lines: tuple[dict[str, Any], ...] = ()
    last_hash: str = GENESIS

    def of_unit(self, unit: str) -> Iterator[dict[str, Any]]:
        return (e for e in self.lines if e["unit"] == unit)

    def latest(self, unit: str) -> int:
        return max((int(e["attempt"]) for e in self.of_unit(unit)), default=0)

    def sealed(self) -> dict[str, dict[str, Any]]:
        """The ``sealed`` lines by passport file name."""
        return {str(e["passport"]): e for e in self.lines if e["event"] == "sealed"}

    def started(self) -> dict[tuple[str, int], dict[str, Any]]:
        return {(e["unit"], int(e["attempt"])): e for e in self.lines if e["event"] == "started"}

    def current(self) -> dict[str, int]:
        """Per unit, the attempt it stands on: its highest sealed one."""
        out: dict[str, int] = {}
        for e in self.sealed().values():
            out[e["unit"]] = max(out.get(e["unit"], 0), int(e["attempt"]))
        return out


def parse_manifest(path: Path, data: bytes) -> Manifest:
    """The chain and form of a manifest's bytes (signatures are the verifier's)."""
    lines: list[dict[str, Any]] = []
    prev = GENESIS
    chunks = data.split(b"\n")
    if chunks[-1] != b"":
        raise ManifestError(f"{path}: line {len(chunks)}: incomplete (no newline)")
    for i, raw in enumerate(chunks[:-1], start=1):
        try:
            rec = json.loads(raw.decode("utf-8"))
        except (ValueError, RecursionError):
            raise ManifestError(f"{path}: line {i}: not JSON") from None
        if not isinstance(rec, dict):
            raise ManifestError(f"{path}: line {i}: expected a JSON object")
        try:
            canonical = canonical_bytes(rec)
        except ValueError:
            canonical = b""
        if canonical != raw:
            raise ManifestError(f"{path}: line {i}: not in canonical form (edited?)")
        if type(rec.get("seq")) is not int or rec["seq"] != i - 1:
            raise ManifestError(f"{path}: line {i}: seq {rec.get('seq')!r}, expected {i - 1} "
                                "(lines missing or reordered)")
        if rec.get("prev") != prev:
            raise ManifestError(f"{path}: line {i}: hash chain broken")
        need = EVENTS.get(rec.get("event"))  # type: ignore[arg-type]
        if need is None:
            raise ManifestError(f"{path}: line {i}: unknown event {rec.get('event')!r}")
        missing = (need | {"key_id", "signature", "utc_ms"}) - rec.keys()
        if missing:
            raise ManifestError(f"{path}: line {i}: lacks {', '.join(sorted(missing))}")
        if not isinstance(rec["unit"], str) or type(rec["attempt"]) is not int or \
                rec["attempt"] < 1:
            raise ManifestError(f"{path}: line {i}: bad unit or attempt")
        prev = sha256_hex(raw)
        lines.append(rec)
    return Manifest(path, tuple(lines), prev)


def read_manifest(folder: Path) -> Manifest:
    """The manifest of a lot folder; an empty one when the file does not exist."""
    path = folder / MANIFEST_NAME
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        return Manifest(path)
    except OSError as exc:
        raise ManifestError(f"{path}: cannot read ({exc.strerror})") from None
    return parse_manifest(path, data)


@dataclass
class ManifestWriter:
    """Appends signed lines to a lot's manifest, each under an exclusive lock of the file."""

    folder: Path
    signer: Signer = field(repr=False)

    def append(self, event: str, **fields: Any) -> dict[str, Any]:
        path = self.folder / MANIFEST_NAME
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_APPEND, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX)  # brief: held for one line
            with os.fdopen(os.dup(fd), "rb") as fh:
                current = parse_manifest(path, fh.read())
            line: dict[str, Any] = {"event": event, **fields, "seq": len(current.lines),
                                    "prev": current.last_hash, "key_id": self.signer.key_id,
                                    "utc_ms": int(time.time() * 1000)}
            line["signature"] = self.signer.sign(signed_bytes(line))
            os.write(fd, canonical_bytes(line) + b"\n")
            os.fsync(fd)
        finally:
            os.close(fd)  # and with it the lock
        return line
