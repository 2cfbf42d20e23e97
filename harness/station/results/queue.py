"""The results queue beside a lot: ``<lot>/results.queue.jsonl``.

Every sealed passport is recorded here first, then uploaded; an upload that succeeds (or finds
the passport in the database already) appends its ``done`` line. One JSON line per event,
appended under an exclusive ``flock`` (stations writing one lot interleave whole lines),
flushed and fsynced before the call returns:

- ``{"op": "queued", "passport": NAME, "sha256": DIGEST, "utc_ms": …}``
- ``{"op": "done", "sha256": DIGEST, "utc_ms": …}``

A line torn by a crash (no newline) is ignored when read and closed by the next append, so the
file only ever grows; what waits is every queued digest without a done line. Nothing is lost
(a passport is queued before any upload is tried) and nothing is duplicated (the database's
digest is UNIQUE, and done lines are only ever added).
"""

from __future__ import annotations

import fcntl
import json
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

QUEUE_NAME = "results.queue.jsonl"


@dataclass(frozen=True)
class Pending:
    """One passport that waits for the database."""

    lot_folder: Path
    passport: str
    sha256: str

    @property
    def path(self) -> Path:
        return self.lot_folder / self.passport


def _append(folder: Path, lines: list[dict[str, Any]]) -> None:
    path = folder / QUEUE_NAME
    data = b"".join(json.dumps(line, sort_keys=True, separators=(",", ":")).encode() + b"\n"
                    for line in lines)
    fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        size = os.fstat(fd).st_size
        if size:  # a line torn by a crash is closed, never continued
            with open(path, "rb") as fh:
                fh.seek(size - 1)
                if fh.read(1) != b"\n":
                    data = b"\n" + data
        os.write(fd, data)
        os.fsync(fd)
    finally:
        os.close(fd)
    dir_fd = os.open(folder, os.O_RDONLY)
    try:  # the queue file's own entry in the folder survives a power cut too
        os.fsync(dir_fd)
    finally:
        os.close(dir_fd)


def enqueue(folder: Path, passports: list[tuple[str, str]]) -> None:
    """Record (file name, seal sha256) of sealed passports of the lot ``folder``."""
    if passports:
        now = int(time.time() * 1000)
        _append(folder, [{"op": "queued", "passport": name, "sha256": digest, "utc_ms": now}
                         for name, digest in passports])


def mark_done(folder: Path, digests: list[str]) -> None:
    if digests:
        now = int(time.time() * 1000)
        _append(folder, [{"op": "done", "sha256": d, "utc_ms": now} for d in digests])


def read_queue(folder: Path) -> tuple[list[Pending], int]:
    """(what waits, in queue order; how many entries are done) of a lot folder's queue."""
    try:
        data = (folder / QUEUE_NAME).read_bytes()
    except FileNotFoundError:
        return [], 0
    queued: dict[str, Pending] = {}
    done: set[str] = set()
    for raw in data.split(b"\n"):
        try:
            line = json.loads(raw)
        except ValueError:  # empty, or torn by a crash
            continue
        if not isinstance(line, dict) or not isinstance(line.get("sha256"), str):
            continue
        if line.get("op") == "queued" and isinstance(line.get("passport"), str):
            queued.setdefault(line["sha256"], Pending(folder, line["passport"], line["sha256"]))
        elif line.get("op") == "done":
            done.add(line["sha256"])
    return [p for d, p in queued.items() if d not in done], len(done & set(queued))


def queue_folders(reports_dir: Path) -> list[Path]:
    """The lot folders of a reports root that have a queue."""
    try:
        return sorted(d for d in reports_dir.iterdir() if (d / QUEUE_NAME).is_file())
    except OSError:
        return []


@dataclass(frozen=True)
class SyncResult:
    """One upload of a reports root's queues: how many were ingested now, found present
    already, refused (``lines`` names each refusal), and still wait."""

    ingested: int
    present: int
    refused: int
    waiting: int
    lines: tuple[str, ...]


def sync(reports_dir: Path, upload: Callable[[Path], tuple[str, str]],
         folders: list[Path] | None = None) -> SyncResult:
    """Upload what waits in the queues of ``folders`` (default: every lot of
    ``reports_dir``). ``upload(path)`` gives (status, line): ingested and present are
    marked done; a refused passport stays queued (never dropped) and is named. An exception
    from ``upload`` (the database away) stops the sync: what was done is marked, the rest
    waits, and the exception propagates."""
    ingested = present = refused = 0
    lines: list[str] = []
    for folder in (queue_folders(reports_dir) if folders is None else folders):
        pending, _ = read_queue(folder)
        done: list[str] = []
        try:
            for p in pending:
                status, line = upload(p.path)
                if status == "refused":
                    refused += 1
                    lines.append(line)
                    continue
                ingested += status == "ingested"
                present += status == "present"
                done.append(p.sha256)
        finally:
            mark_done(folder, done)
    waiting = sum(len(read_queue(f)[0]) for f in (
        queue_folders(reports_dir) if folders is None else folders))
    return SyncResult(ingested, present, refused, waiting, tuple(lines))
