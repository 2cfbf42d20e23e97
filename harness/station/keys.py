"""Station signing keys (Ed25519) and the verifier's trust store.

A station holds a private key (PEM, PKCS #8, a file only its owner may read) and publishes the
public half as a small JSON file, ``<station>.pub.json``: algorithm, key id, station id, whether
the key belongs to the simulated station, and the validity the trust store gives it. The key id
is ``ed25519:`` and the first 16 hex digits of the SHA-256 of the raw 32-byte public key, so it
names the key itself, not a file.

Verifying needs only public key files: a passport or journal is trusted when its signature is
valid under a key of the trust store (never under a key the file itself carries), the key's
station is the file's, and the signing time lies within the key's validity (``not_before_utc``,
``not_after_utc``; a key marked ``revoked`` is trusted for nothing).

The simulated station signs with its own pair, created on first use in
``<reports>/.sim-station-key/``; a reports root trusts that key for simulated passports only
(:func:`sim_trust`).
"""

from __future__ import annotations

import base64
import binascii
import contextlib
import datetime as dt
import json
import os
import stat
import tempfile
import time
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives import serialization
from cryptography.hazmat.primitives.asymmetric.ed25519 import (
    Ed25519PrivateKey,
    Ed25519PublicKey,
)

from harness.core.errors import InputError
from harness.station.canonical import canonical_bytes, sha256_hex

PUBLIC_FORMAT = "accel-passport-public-key/1"
ALGORITHM = "ed25519"
#: Where a reports root keeps the simulated station's pair.
SIM_KEY_DIR = ".sim-station-key"
SIM_STATION_ID = "sim"
TRUST_ENV = "HARNESS_TRUSTED_KEYS"


def key_id_of(raw_public: bytes) -> str:
    return f"{ALGORITHM}:{sha256_hex(raw_public)[:16]}"


def b64(data: bytes) -> str:
    return base64.b64encode(data).decode("ascii")


def unb64(text: Any) -> bytes | None:
    """Strict standard base64 (None for anything else)."""
    if not isinstance(text, str):
        return None
    try:
        data = base64.b64decode(text.encode("ascii"), validate=True)
    except (binascii.Error, UnicodeEncodeError, ValueError):
        return None
    return data if b64(data) == text else None


def _utc(ms: int) -> str:
    return dt.datetime.fromtimestamp(ms / 1000, dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ")


def _parse_utc(value: Any, where: str) -> int | None:
    """Milliseconds since the epoch of an ISO 8601 UTC time (a date alone: its midnight)."""
    if value is None:
        return None
    if not isinstance(value, str):
        raise InputError(f"{where}: expected an ISO 8601 UTC time or null")
    try:
        t = dt.datetime.fromisoformat(value.replace("Z", "+00:00"))
    except ValueError:
        raise InputError(f"{where}: {value!r} is not an ISO 8601 time") from None
    if t.tzinfo is None:
        t = t.replace(tzinfo=dt.UTC)
    return int(t.timestamp() * 1000)


@dataclass
class Signer:
    """Signs with a station's private key. Counts its signatures and the time they took (the
    signing benchmark reads them); the key itself is never shown (``repr`` hides it)."""

    private: Ed25519PrivateKey = field(repr=False)
    simulated: bool = False
    count: int = 0
    elapsed_s: float = 0.0
    #: the raw public key and its id, derived once (the id is asked at every journal sync)
    public_raw: bytes = field(init=False, repr=False)
    key_id: str = field(init=False)

    def __post_init__(self) -> None:
        self.public_raw = self.private.public_key().public_bytes(
            serialization.Encoding.Raw, serialization.PublicFormat.Raw)
        self.key_id = key_id_of(self.public_raw)

    def verifies(self, signature_b64: Any, message: bytes) -> bool:
        """Whether this key made ``signature_b64`` over ``message``."""
        return PublicKey(self.key_id, "", self.simulated, self.public_raw, "").verifies(
            signature_b64, message)

    def sign(self, message: bytes) -> str:
        t0 = time.perf_counter()
        signature = self.private.sign(message)
        self.elapsed_s += time.perf_counter() - t0
        self.count += 1
        return b64(signature)


@dataclass(frozen=True)
class PublicKey:
    """One trusted key: whose it is and when its signatures count."""

    key_id: str
    station_id: str
    simulated: bool
    raw: bytes = field(repr=False)
    source: str
    not_before_ms: int | None = None
    not_after_ms: int | None = None
    revoked: bool = False

    def valid_at(self, t_ms: int) -> str | None:
        """None when a signature made at ``t_ms`` counts, else why not."""
        if self.revoked:
            return f"key {self.key_id} is revoked ({self.source})"
        if self.not_before_ms is not None and t_ms < self.not_before_ms:
            return f"key {self.key_id} not valid before {_utc(self.not_before_ms)}"
        if self.not_after_ms is not None and t_ms > self.not_after_ms:
            return f"key {self.key_id} expired {_utc(self.not_after_ms)}"
        return None

    def verifies(self, signature_b64: Any, message: bytes) -> bool:
        signature = unb64(signature_b64)
        if signature is None or len(signature) != 64:
            return False
        try:
            Ed25519PublicKey.from_public_bytes(self.raw).verify(signature, message)
        except InvalidSignature:
            return False
        return True


@dataclass(frozen=True)
class TrustStore:
    """Public keys by key id."""

    keys: Mapping[str, PublicKey] = field(default_factory=dict)

    def get(self, key_id: Any) -> PublicKey | None:
        return self.keys.get(key_id) if isinstance(key_id, str) else None

    def merged(self, other: TrustStore) -> TrustStore:
        return TrustStore({**other.keys, **self.keys})

    def __bool__(self) -> bool:
        return bool(self.keys)


# --- key files -------------------------------------------------------------------------------


def public_document(private: Ed25519PrivateKey, station_id: str, *, simulated: bool,
                    created_ms: int | None = None) -> dict[str, Any]:
    raw = private.public_key().public_bytes(serialization.Encoding.Raw,
                                            serialization.PublicFormat.Raw)
    created = created_ms if created_ms is not None else int(time.time() * 1000)
    return {"format": PUBLIC_FORMAT, "algorithm": ALGORITHM, "key_id": key_id_of(raw),
            "station_id": station_id, "simulated": simulated, "public_key": b64(raw),
            "created_utc": _utc(created), "not_before_utc": _utc(created),
            "not_after_utc": None, "revoked": False}


def _private_pem(private: Ed25519PrivateKey) -> bytes:
    return private.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                 serialization.NoEncryption())


def _write_new(path: Path, data: bytes, mode: int) -> None:
    """Write a file that must not exist yet, whole or not at all (temp file, fsync, link)."""
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            os.fchmod(fh.fileno(), mode)
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.link(tmp, path)  # refuses an existing file, unlike a rename
    finally:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)


def init_keys(folder: Path, station_id: str, *, simulated: bool = False
              ) -> tuple[Path, Path, str]:
    """A new pair in ``folder``: ``<station_id>.key`` (mode 0600) and ``<station_id>.pub.json``.
    Refuses to replace either file. Returns both paths and the key id."""
    private_path = folder / f"{station_id}.key"
    public_path = folder / f"{station_id}.pub.json"
    for p in (private_path, public_path):
        if p.exists():
            raise InputError(f"{p}: exists already; a key is never replaced (choose another "
                             "folder, or --station-id)")
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"{folder}: cannot create the key folder ({exc.strerror})") from None
    private = Ed25519PrivateKey.generate()
    doc = public_document(private, station_id, simulated=simulated)
    try:
        _write_new(private_path, _private_pem(private), 0o600)
        _write_new(public_path, canonical_bytes(doc) + b"\n", 0o644)
    except FileExistsError:
        raise InputError(f"{folder}: a key of station {station_id} appeared meanwhile; "
                         "a key is never replaced") from None
    except OSError as exc:
        raise InputError(f"{folder}: cannot write the key ({exc.strerror})") from None
    return private_path, public_path, str(doc["key_id"])


def load_signer(path: Path, *, label: str | None = None, simulated: bool = False) -> Signer:
    """The private key of ``path``: a regular file not readable by group or others, PEM
    Ed25519. Messages name the file (``label``) and never show the key."""
    what = label or f"station key file {path}"
    try:
        st = path.stat()
    except OSError as exc:
        raise InputError(f"{what}: cannot read ({exc.strerror})") from None
    if not stat.S_ISREG(st.st_mode):
        raise InputError(f"{what}: cannot read (not a regular file)")
    if st.st_mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise InputError(f"{what}: readable by others (mode {stat.S_IMODE(st.st_mode):03o}); "
                         "chmod 600 it")
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise InputError(f"{what}: cannot read ({exc.strerror})") from None
    try:
        private = serialization.load_pem_private_key(data, password=None)
    except (ValueError, TypeError):
        raise InputError(f"{what}: not an Ed25519 private key in PEM (harness keys init "
                         "makes one)") from None
    if not isinstance(private, Ed25519PrivateKey):
        raise InputError(f"{what}: not an Ed25519 private key (harness keys init makes one)")
    return Signer(private, simulated=simulated)


def read_public_key(path: Path) -> PublicKey:
    """One ``*.pub.json`` file; InputError naming the file and field."""
    try:
        doc = json.loads(path.read_bytes().decode("utf-8"))
    except OSError as exc:
        raise InputError(f"trusted key {path}: cannot read ({exc.strerror})") from None
    except (ValueError, RecursionError):
        raise InputError(f"trusted key {path}: not JSON") from None
    if not isinstance(doc, dict) or doc.get("format") != PUBLIC_FORMAT:
        raise InputError(f"trusted key {path}: format: expected {PUBLIC_FORMAT!r}")
    if doc.get("algorithm") != ALGORITHM:
        raise InputError(f"trusted key {path}: algorithm: expected {ALGORITHM!r}")
    raw = unb64(doc.get("public_key"))
    if raw is None or len(raw) != 32:
        raise InputError(f"trusted key {path}: public_key: expected 32 bytes in base64")
    if doc.get("key_id") != key_id_of(raw):
        raise InputError(f"trusted key {path}: key_id: does not match the public key")
    station = doc.get("station_id")
    if not isinstance(station, str) or not station:
        raise InputError(f"trusted key {path}: station_id: expected a string")
    for name in ("simulated", "revoked"):
        if not isinstance(doc.get(name, False), bool):
            raise InputError(f"trusted key {path}: {name}: expected true or false")
    return PublicKey(
        key_id=doc["key_id"], station_id=station, simulated=bool(doc.get("simulated", False)),
        raw=raw, source=str(path),
        not_before_ms=_parse_utc(doc.get("not_before_utc"), f"trusted key {path}: not_before_utc"),
        not_after_ms=_parse_utc(doc.get("not_after_utc"), f"trusted key {path}: not_after_utc"),
        revoked=bool(doc.get("revoked", False)))


def load_trust_store(paths: Iterable[Path]) -> TrustStore:
    """Public key files, or folders of ``*.pub.json`` files."""
    keys: dict[str, PublicKey] = {}
    for p in paths:
        if p.is_dir():
            files = sorted(p.glob("*.pub.json"))
            if not files:
                raise InputError(f"trusted keys {p}: no *.pub.json file in the folder")
        elif p.exists():
            files = [p]
        else:
            raise InputError(f"trusted keys {p}: no such file or folder")
        for f in files:
            key = read_public_key(f)
            keys[key.key_id] = key
    return TrustStore(keys)


def trust_from(option: Path | None, env: Mapping[str, str] | None = None) -> TrustStore:
    """``--trusted-keys`` if given, else ``HARNESS_TRUSTED_KEYS`` (paths separated by
    ``os.pathsep``), else an empty store."""
    environ = os.environ if env is None else env
    if option is not None:
        return load_trust_store([option])
    value = environ.get(TRUST_ENV, "")
    return load_trust_store(Path(p) for p in value.split(os.pathsep) if p)


# --- the simulated station's pair ------------------------------------------------------------


def sim_key_dir(reports_root: Path) -> Path:
    return reports_root / SIM_KEY_DIR


def sim_signer(reports_root: Path) -> Signer:
    """The simulated station's key of this reports root, created on first use."""
    folder = sim_key_dir(reports_root)
    private_path = folder / f"{SIM_STATION_ID}.key"
    if not private_path.exists():
        # a parallel first use made it: load theirs (a key file is linked in only once whole)
        with contextlib.suppress(InputError):
            init_keys(folder, SIM_STATION_ID, simulated=True)
    return load_signer(private_path, label=f"simulated station key {private_path}",
                       simulated=True)


def sim_trust(path: Path) -> TrustStore:
    """The simulated key of the reports root that holds ``path`` (a passport or journal in
    ``<root>/<lot>/``, a lot folder, or the root itself); empty when there is none. Only keys
    marked simulated are taken: they vouch for simulated passports and nothing else."""
    here = path.resolve()
    candidates = [here] if here.is_dir() else []
    candidates += list(here.parents)[:2]
    for folder in candidates:
        pub = sim_key_dir(folder) / f"{SIM_STATION_ID}.pub.json"
        if pub.is_file():
            with contextlib.suppress(InputError):
                key = read_public_key(pub)
                if key.simulated:
                    return TrustStore({key.key_id: key})
            return TrustStore()
    return TrustStore()
