"""Sealing passports: a SHA-256 of the canonical JSON and an Ed25519 signature by the station
that measured the unit; atomic writes (temp file in the same folder, fsync, rename, fsync of the
folder).

The seal is ``{"algorithm": "ed25519", "sha256", "key_id", "signed_utc_ms", "signature"}``:
``sha256`` is the digest of everything but the seal (the passport's digest), and the signature
covers the whole document with the seal minus its ``signature`` field, so the key id and the
signing time are signed too. What a seal proves is decided by :mod:`harness.station.verify`
against a trust store; here the seal is only made and its form checked.
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
import time
from dataclasses import dataclass
from enum import Enum
from pathlib import Path
from typing import Any

from harness.core.errors import HarnessError
from harness.station.canonical import canonical_bytes, sha256_hex
from harness.station.keys import ALGORITHM, Signer

PASSPORT_DOMAIN = b"accel-passport/passport/1\n"


class StorageError(HarnessError):
    """Reports could not be written (folder missing, read-only, disk full)."""


def body_of(document: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in document.items() if k != "seal"}


def signed_message(document: dict[str, Any]) -> bytes:
    """The bytes a passport's signature covers: the document whose seal lacks ``signature``."""
    seal_fields = {k: v for k, v in document["seal"].items() if k != "signature"}
    return PASSPORT_DOMAIN + canonical_bytes({**body_of(document), "seal": seal_fields})


def seal(document: dict[str, Any], signer: Signer | None, *,
         signed_utc_ms: int | None = None) -> dict[str, Any]:
    """A copy of ``document`` with its seal. Without a signer the seal has the digest only and
    ``algorithm`` "none": a passport to read, never one that verifies."""
    body = body_of(document)
    digest = sha256_hex(canonical_bytes(body))
    if signer is None:
        return {**body, "seal": {"algorithm": "none", "sha256": digest}}
    fields = {"algorithm": ALGORITHM, "sha256": digest, "key_id": signer.key_id,
              "signed_utc_ms": signed_utc_ms if signed_utc_ms is not None
              else int(time.time() * 1000)}
    doc = {**body, "seal": fields}
    return {**body, "seal": {**fields, "signature": signer.sign(signed_message(doc))}}


class SealState(Enum):
    OK = "ok"
    ALTERED = "altered"
    UNREADABLE = "unreadable"


@dataclass(frozen=True)
class SealCheck:
    state: SealState
    message: str


def check_digest(document: Any) -> SealCheck:
    """Whether a parsed passport's seal has the form of a signed seal and its digest holds
    (the signature itself is :mod:`harness.station.verify`'s)."""
    if not isinstance(document, dict) or not isinstance(document.get("seal"), dict):
        return SealCheck(SealState.UNREADABLE, "no seal")
    s = document["seal"]
    try:
        raw = canonical_bytes(body_of(document))
    except (ValueError, TypeError, RecursionError):
        return SealCheck(SealState.ALTERED, "content is not canonical JSON")
    if not isinstance(s.get("sha256"), str):
        return SealCheck(SealState.ALTERED, "seal has no sha256")
    if s["sha256"] != sha256_hex(raw):
        return SealCheck(SealState.ALTERED, "sha256 does not match the content")
    if s.get("algorithm") != ALGORITHM:
        return SealCheck(SealState.ALTERED, "not signed (seal algorithm "
                                            f"{str(s.get('algorithm'))[:20]!r})")
    if not isinstance(s.get("key_id"), str) or not isinstance(s.get("signature"), str) or \
            type(s.get("signed_utc_ms")) is not int:
        return SealCheck(SealState.ALTERED, "seal lacks key_id, signed_utc_ms or signature")
    return SealCheck(SealState.OK, "sha256 holds")


def read_passport_file(path: Path) -> tuple[SealCheck, Any]:
    """Read a passport file and check its form: canonical JSON byte for byte (so any byte
    changed anywhere is detected), a seal whose digest holds. Returns the check and the parsed
    document (None when unreadable)."""
    try:
        data = path.read_bytes()
    except OSError as exc:
        return SealCheck(SealState.UNREADABLE, f"cannot read ({exc.strerror})"), None
    if _is_journal(data):  # a journal of one record is one JSON object
        return SealCheck(SealState.UNREADABLE, JOURNAL_NOT_PASSPORT), None
    try:
        doc = json.loads(data.decode("utf-8"))
    except (ValueError, RecursionError):  # bad UTF-8/JSON, over-long integers, deep nesting
        return SealCheck(SealState.UNREADABLE, "not JSON"), None
    result = check_digest(doc)
    if result.state is SealState.UNREADABLE:
        return result, None
    try:
        canonical = canonical_bytes(doc)
    except ValueError:  # NaN/Infinity inside the seal itself
        return SealCheck(SealState.ALTERED, "seal is not canonical JSON"), doc
    if result.state is SealState.OK and data != canonical + b"\n":
        return SealCheck(SealState.ALTERED, "file differs from its canonical form"), doc
    return result, doc


JOURNAL_NOT_PASSPORT = ("a journal, not a passport: `harness verify` checks it, `harness replay "
                        "JOURNAL` recomputes its passport")


def _is_journal(data: bytes) -> bool:
    """Whether ``data`` starts like a journal: a first line that is a JSON object with the
    journal's ``seq`` and ``prev`` chain fields."""
    try:
        first = json.loads(data.split(b"\n", 1)[0].decode("utf-8"))
    except (ValueError, RecursionError):
        return False
    return isinstance(first, dict) and "seq" in first and "prev" in first and "type" in first


class ExistsError(StorageError):
    """The file to write exists already and is never replaced."""


def write_atomic(path: Path, data: bytes, *, replace: bool = True) -> None:
    """Write ``data`` to ``path`` so that a crash leaves either the old file or the new one:
    temp file in the same folder, fsync, rename (``replace=False``: a hard link, which refuses
    an existing file: :class:`ExistsError`), fsync of the folder."""
    folder = path.parent
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=folder)
    except OSError as exc:
        raise StorageError(f"{folder}: cannot write ({exc.strerror})") from None
    try:
        with os.fdopen(fd, "wb") as fh:  # owns fd from here: closed even if fchmod fails
            os.fchmod(fh.fileno(), 0o644)  # a quality record is read by others; mkstemp: 0600
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        if replace:
            os.replace(tmp, path)
        else:
            try:
                os.link(tmp, path)
            except FileExistsError:
                raise ExistsError(f"{path}: exists already; a sealed passport is never "
                                  "replaced") from None
            finally:
                with contextlib.suppress(FileNotFoundError):
                    os.unlink(tmp)
        dfd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)
    except OSError as exc:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise StorageError(f"{path}: cannot write ({exc.strerror})") from None


def write_passport(path: Path, document: dict[str, Any], signer: Signer) -> dict[str, Any]:
    """Sign and write a passport atomically; never replaces a file (a sealed passport is never
    replaced: :class:`ExistsError`). Returns the sealed document."""
    sealed = seal(document, signer)
    write_atomic(path, canonical_bytes(sealed) + b"\n", replace=False)
    return sealed
