"""Sealing passports: SHA-256 of the canonical JSON, plus an HMAC when the station has a key;
atomic writes (temp file in the same folder, fsync, rename, fsync of the folder).

The station key comes from a file that no one but the owner may read, or from the environment
variable ``HARNESS_STATION_KEY``; it never appears in a passport, journal, log or message.
"""

from __future__ import annotations

import contextlib
import hashlib
import hmac
import json
import os
import stat
import tempfile
from dataclasses import dataclass
from enum import Enum
from pathlib import Path
from typing import Any

from harness.core.errors import HarnessError, InputError
from harness.station.canonical import canonical_bytes, sha256_hex

KEY_ENV = "HARNESS_STATION_KEY"


class StorageError(HarnessError):
    """Reports could not be written (folder missing, read-only, disk full)."""


def load_key(path: Path | None = None, *, env: dict[str, str] | None = None,
             label: str | None = None) -> bytes | None:
    """The station HMAC key: from ``path`` (a regular file not readable by group or others),
    else from the environment variable, else None. ``label`` names the key in messages (a
    station file's ``key_file``; default "station key file PATH"). Messages never contain the
    key."""
    environ = os.environ if env is None else env
    if path is not None:
        what = label or f"station key file {path}"
        try:
            st = path.stat()
        except OSError as exc:
            raise InputError(f"{what}: cannot read ({exc.strerror})") from None
        if not stat.S_ISREG(st.st_mode):
            raise InputError(f"{what}: cannot read (not a regular file)")
        if st.st_mode & (stat.S_IRWXG | stat.S_IRWXO):
            raise InputError(f"{what}: readable by others "
                             f"(mode {stat.S_IMODE(st.st_mode):03o}); chmod 600 it")
        try:
            key = path.read_bytes().strip()
        except OSError as exc:
            raise InputError(f"{what}: cannot read ({exc.strerror})") from None
        if len(key) < 16:
            raise InputError(f"{what}: key shorter than 16 bytes")
        return key
    value = environ.get(KEY_ENV)
    if value:
        if len(value) < 16:
            raise InputError(f"{KEY_ENV}: key shorter than 16 bytes")
        return value.encode()
    return None


def seal(document: dict[str, Any], key: bytes | None = None) -> dict[str, Any]:
    """A copy of ``document`` with its ``seal``: SHA-256 (and HMAC-SHA-256 with ``key``) of the
    canonical JSON of everything but the seal."""
    body = {k: v for k, v in document.items() if k != "seal"}
    raw = canonical_bytes(body)
    s: dict[str, Any] = {"algorithm": "sha256", "sha256": sha256_hex(raw)}
    if key is not None:
        s["hmac_sha256"] = hmac.new(key, raw, hashlib.sha256).hexdigest()
    return {**body, "seal": s}


class SealState(Enum):
    OK = "ok"
    ALTERED = "altered"
    UNREADABLE = "unreadable"


@dataclass(frozen=True)
class SealCheck:
    state: SealState
    message: str


def check_seal(document: Any, key: bytes | None = None) -> SealCheck:
    """Verify a parsed passport's seal; with ``key``, the HMAC must be present and match."""
    if not isinstance(document, dict) or not isinstance(document.get("seal"), dict):
        return SealCheck(SealState.UNREADABLE, "no seal")
    s = document["seal"]
    body = {k: v for k, v in document.items() if k != "seal"}
    try:
        raw = canonical_bytes(body)
    except (ValueError, TypeError, RecursionError):
        return SealCheck(SealState.ALTERED, "content is not canonical JSON")
    if s.get("algorithm") != "sha256" or not isinstance(s.get("sha256"), str):
        return SealCheck(SealState.ALTERED, "seal has no sha256")
    # compare bytes: compare_digest raises TypeError on str with non-ASCII characters
    if not hmac.compare_digest(s["sha256"].encode(), sha256_hex(raw).encode()):
        return SealCheck(SealState.ALTERED, "sha256 does not match the content")
    if key is not None:
        mac = s.get("hmac_sha256")
        if not isinstance(mac, str):
            return SealCheck(SealState.ALTERED, "no HMAC, but the station has a key")
        if not hmac.compare_digest(mac.encode(),
                                   hmac.new(key, raw, hashlib.sha256).hexdigest().encode()):
            return SealCheck(SealState.ALTERED, "HMAC does not match (resealed without the key?)")
        return SealCheck(SealState.OK, "sha256 and HMAC hold")
    if "hmac_sha256" in s:  # the sha256 alone anyone can recompute after an edit
        return SealCheck(SealState.OK, f"sha256 holds; HMAC NOT checked (no key given: "
                                       f"--key-file or {KEY_ENV})")
    return SealCheck(SealState.OK, "sha256 holds")


def check_file(path: Path, key: bytes | None = None) -> SealCheck:
    """Read and verify a passport file. The file must be exactly the canonical form that
    :func:`write_atomic` writes, so any byte changed anywhere is detected."""
    try:
        data = path.read_bytes()
    except OSError as exc:
        return SealCheck(SealState.UNREADABLE, f"cannot read ({exc.strerror})")
    try:
        doc = json.loads(data.decode("utf-8"))
    except (ValueError, RecursionError):  # bad UTF-8/JSON, over-long integers, deep nesting
        if _is_journal(data):
            return SealCheck(SealState.UNREADABLE, JOURNAL_NOT_PASSPORT)
        return SealCheck(SealState.UNREADABLE, "not JSON")
    if _is_journal(data):  # a journal of one record is one JSON object
        return SealCheck(SealState.UNREADABLE, JOURNAL_NOT_PASSPORT)
    result = check_seal(doc, key)
    if result.state is SealState.OK:
        try:
            canonical = canonical_bytes(doc)
        except ValueError:  # NaN/Infinity inside the seal itself
            return SealCheck(SealState.ALTERED, "seal is not canonical JSON")
        if data != canonical + b"\n":
            return SealCheck(SealState.ALTERED, "file differs from its canonical form")
    return result


JOURNAL_NOT_PASSPORT = ("a journal, not a passport: `harness replay JOURNAL` recomputes its "
                        "passport")


def _is_journal(data: bytes) -> bool:
    """Whether ``data`` starts like a journal: a first line that is a JSON object with the
    journal's ``seq`` and ``prev`` chain fields."""
    try:
        first = json.loads(data.split(b"\n", 1)[0].decode("utf-8"))
    except (ValueError, RecursionError):
        return False
    return isinstance(first, dict) and "seq" in first and "prev" in first and "type" in first


def write_atomic(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` so that a crash leaves either the old file or the new one:
    temp file in the same folder, fsync, rename, fsync of the folder."""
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
        os.replace(tmp, path)
        dfd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)
    except OSError as exc:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise StorageError(f"{path}: cannot write ({exc.strerror})") from None


def write_passport(path: Path, document: dict[str, Any], key: bytes | None = None
                   ) -> dict[str, Any]:
    """Seal and write a passport atomically; returns the sealed document."""
    sealed = seal(document, key)
    write_atomic(path, canonical_bytes(sealed) + b"\n")
    return sealed
