"""Sealed passports: an Ed25519 signature over every byte of the body and of the seal's own
metadata, unsigned seals that never verify, wrong, other, truncated and malformed signatures
refused, the canonical form byte for byte, the station's private key file and its secrecy,
writes that never replace a passport and leave nothing behind when they
fail, and the passport schema (on a real passport from one simulated acceptance).

The signature is checked here with an oracle of the test's own (the message written out from
the format: a domain line, then the canonical document whose seal lacks ``signature``), not
with the module's ``signed_message``."""

from __future__ import annotations

import base64
import copy
import errno
import json
import os
import stat
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives import serialization
from cryptography.hazmat.primitives.asymmetric.ed25519 import (
    Ed25519PrivateKey,
    Ed25519PublicKey,
)
from hypothesis import given
from hypothesis import strategies as st

from harness.core.errors import HarnessError, InputError
from harness.station.accept import passport_for_journal
from harness.station.canonical import canonical_bytes, sha256_hex
from harness.station.keys import PublicKey, Signer, key_id_of, load_signer, load_trust_store
from harness.station.schema import validate_passport
from harness.station.seal import (
    ExistsError,
    SealState,
    StorageError,
    check_digest,
    read_passport_file,
    seal,
    signed_message,
    write_atomic,
    write_passport,
)
from harness.station.verify import FAILED, OK, UNREADABLE, verify_passport

DOMAIN = b"accel-passport/passport/1\n"
SIGNER = Signer(Ed25519PrivateKey.generate())
OTHER = Signer(Ed25519PrivateKey.generate())
T_MS = 1_797_000_000_000


def raw_public(signer: Signer) -> bytes:
    return signer.private.public_key().public_bytes(serialization.Encoding.Raw,
                                                    serialization.PublicFormat.Raw)


def raw_private(signer: Signer) -> bytes:
    return signer.private.private_bytes(serialization.Encoding.Raw,
                                        serialization.PrivateFormat.Raw,
                                        serialization.NoEncryption())


def signature_holds(doc: Any, public: bytes) -> bool:
    """The test's oracle: the seal's signature verifies under ``public`` over the domain line
    and the canonical document with the seal minus its signature."""
    try:
        s = doc["seal"]
        message = DOMAIN + canonical_bytes(
            {**{k: v for k, v in doc.items() if k != "seal"},
             "seal": {k: v for k, v in s.items() if k != "signature"}})
        signature = base64.b64decode(s["signature"], validate=True)
        if base64.b64encode(signature).decode() != s["signature"]:  # one spelling only
            return False
        Ed25519PublicKey.from_public_bytes(public).verify(signature, message)
    except (InvalidSignature, KeyError, TypeError, ValueError, AttributeError):
        return False
    return True


def holds(path: Path, public: bytes) -> bool:
    """The file reads as a canonical sealed passport and its signature verifies (the module's
    check and the oracle agree)."""
    check, doc = read_passport_file(path)
    if check.state is not SealState.OK:
        return False
    key = PublicKey(key_id=key_id_of(public), station_id="line3", simulated=False, raw=public,
                    source="test")
    module = key.verifies(doc["seal"]["signature"], signed_message(doc))
    assert module == signature_holds(doc, public), doc["seal"]
    return module


@pytest.fixture(scope="module")
def accepted(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """One simulated acceptance (a few seconds): its signed passport, journal and the
    simulated station's public key."""
    from harness.cli import main

    reports = tmp_path_factory.mktemp("reports")
    code = main(["accept", "--sim", "--sim-units", "1", "--reports-dir", str(reports),
                 "--lot", "T1"])
    assert code == 0
    folder = reports / "T1"
    path = folder / "SIM-0001.passport.json"
    pub = reports / ".sim-station-key" / "sim.pub.json"
    return {"path": path, "journal": folder / "SIM-0001.journal.jsonl", "pub": pub,
            "public": base64.b64decode(json.loads(pub.read_bytes())["public_key"]),
            "trust": load_trust_store([pub]),
            "bytes": path.read_bytes(), "doc": json.loads(path.read_bytes())}


def unsealed(accepted: dict[str, Any]) -> dict[str, Any]:
    doc: dict[str, Any] = copy.deepcopy(accepted["doc"])
    del doc["seal"]
    return doc


def verify_copy(accepted: dict[str, Any], doc: Any, folder: Path, *,
                raw: bytes | None = None) -> Any:
    """verify_passport of ``doc`` (or ``raw`` bytes) under the passport's own name and lot
    folder, trusting the simulated key only."""
    path = folder / "T1" / "SIM-0001.passport.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(raw if raw is not None else canonical_bytes(doc) + b"\n")
    return verify_passport(path, accepted["trust"])


SMALL: dict[str, Any] = {
    "schema_version": "2.0", "unit": "SN0001", "verdict": "PASS",
    "axes": {"X": {"bias_mps2": -1.25e-05, "scale_error_ppm": 312.5, "n": 91, "ok": True,
                   "runs": [0.5, -0.0, 100], "note": None}},
    "station": {"id": "line3", "operator": "Ирина Š.", "g_source": "55.75° N"},
}


def sealed_small(signer: Signer | None = SIGNER) -> bytes:
    return canonical_bytes(seal(SMALL, signer, signed_utc_ms=T_MS)) + b"\n"


@pytest.fixture
def tmp_file() -> Iterator[Path]:
    with tempfile.TemporaryDirectory() as d:
        yield Path(d) / "p.passport.json"


# ---------------------------------------------------------------------------------------------
# Sealing and checking


def test_the_accepted_passport_is_signed_canonical_and_valid(accepted: dict[str, Any]) -> None:
    doc = accepted["doc"]
    check, parsed = read_passport_file(accepted["path"])
    assert check.state is SealState.OK and parsed == doc
    s = doc["seal"]
    assert set(s) == {"algorithm", "sha256", "key_id", "signed_utc_ms", "signature"}
    assert s["algorithm"] == "ed25519"
    assert s["sha256"] == sha256_hex(canonical_bytes(unsealed(accepted)))
    assert s["key_id"] == "ed25519:" + sha256_hex(accepted["public"])[:16]
    assert signature_holds(doc, accepted["public"])
    assert not signature_holds(doc, raw_public(OTHER))
    assert accepted["bytes"] == canonical_bytes(doc) + b"\n"
    assert validate_passport(doc) is None
    assert doc["verdict"] == "PASS" and doc["attempt"] == 1 and doc["station"]["simulated"]
    found = verify_passport(accepted["path"], load_trust_store([]))  # the root's own sim key
    assert found.code == OK, found.problems
    assert s["key_id"] in found.line() and ": ok: PASS, signed by " in found.line()


def test_the_passport_is_recomputed_from_its_journal_alone(accepted: dict[str, Any]) -> None:
    replayed = seal(passport_for_journal(accepted["journal"]), None)
    assert {k: v for k, v in replayed.items() if k != "seal"} == unsealed(accepted)
    assert replayed["seal"] == {"algorithm": "none", "sha256": accepted["doc"]["seal"]["sha256"]}


def test_seal_is_a_copy_deterministic_and_idempotent() -> None:
    doc = copy.deepcopy(SMALL)
    s1 = seal(doc, SIGNER, signed_utc_ms=T_MS)
    assert doc == SMALL and "seal" not in doc
    assert seal(s1, SIGNER, signed_utc_ms=T_MS) == s1  # the old seal is not what is signed
    assert s1["seal"]["key_id"] == SIGNER.key_id and s1["seal"]["signed_utc_ms"] == T_MS
    assert signature_holds(s1, raw_public(SIGNER))
    later = seal(doc, SIGNER, signed_utc_ms=T_MS + 1)
    assert later["seal"]["signature"] != s1["seal"]["signature"]  # the time is signed
    unsigned = seal(doc, None)
    assert unsigned["seal"] == {"algorithm": "none", "sha256": s1["seal"]["sha256"]}
    assert check_digest(s1).state is SealState.OK


def test_seal_stamps_the_signing_time() -> None:
    import time

    before = int(time.time() * 1000)
    s = seal(SMALL, SIGNER)
    assert before <= s["seal"]["signed_utc_ms"] <= int(time.time() * 1000)


CHANGES: list[Callable[[dict[str, Any]], object]] = [
    lambda d: d.update(verdict="FAIL"),
    lambda d: d["axes"]["X"].update(bias_mps2=-1.26e-05),
    lambda d: d["axes"]["X"]["runs"].append(1),
    lambda d: d.pop("station"),
    lambda d: d.update(extra=1),
    lambda d: d["axes"]["X"].update(n=91.0),  # 91 and 91.0 are other bytes
    lambda d: d["station"].update(operator="Ирина S."),
]
SEAL_CHANGES: list[Callable[[dict[str, Any]], object]] = [
    lambda s: s.update(key_id=OTHER.key_id),
    lambda s: s.update(signed_utc_ms=T_MS + 1),
    lambda s: s.update(signed_utc_ms=T_MS - 86_400_000),
    lambda s: s.update(sha256="0" * 64),
    lambda s: s.update(extra="x"),
    lambda s: s.pop("signed_utc_ms"),
]


@pytest.mark.parametrize("change", CHANGES)
def test_a_body_change_breaks_digest_and_signature(change: Callable[[dict[str, Any]], object]
                                                   ) -> None:
    d = seal(SMALL, SIGNER, signed_utc_ms=T_MS)
    change(d)
    assert check_digest(d).state is SealState.ALTERED
    assert not signature_holds(d, raw_public(SIGNER))
    # recomputing the digest (anyone can) does not make the signature hold
    d["seal"]["sha256"] = sha256_hex(canonical_bytes({k: v for k, v in d.items()
                                                      if k != "seal"}))
    assert check_digest(d).state is SealState.OK
    assert not signature_holds(d, raw_public(SIGNER))


@pytest.mark.parametrize("change", SEAL_CHANGES)
def test_the_seal_metadata_is_signed(change: Callable[[dict[str, Any]], object]) -> None:
    d = seal(SMALL, SIGNER, signed_utc_ms=T_MS)
    change(d["seal"])
    assert not signature_holds(d, raw_public(SIGNER))


@pytest.mark.parametrize(("doc", "state"), [
    ({"a": 1}, SealState.UNREADABLE), ([], SealState.UNREADABLE), (None, SealState.UNREADABLE),
    ({"a": 1, "seal": "x"}, SealState.UNREADABLE),
    ({"a": 1, "seal": {}}, SealState.ALTERED),
    ({"a": 1, "seal": {"algorithm": "ed25519", "sha256": 5}}, SealState.ALTERED),
    ({"a": 1, "seal": {"algorithm": "ed25519", "sha256": "é" * 64}}, SealState.ALTERED),
    ({"a": float("nan"), "seal": {"algorithm": "ed25519", "sha256": "0" * 64}},
     SealState.ALTERED),
    ({"a": {1, 2}, "seal": {"algorithm": "ed25519", "sha256": "0" * 64}}, SealState.ALTERED),
    ({"a": 10**5000, "seal": {"algorithm": "ed25519", "sha256": "0" * 64}}, SealState.ALTERED),
])
def test_check_digest_on_odd_documents(doc: Any, state: SealState) -> None:
    assert check_digest(doc).state is state  # never an exception


# ---------------------------------------------------------------------------------------------
# Unsigned seals and bad signatures


def test_an_unsigned_seal_never_verifies(accepted: dict[str, Any], tmp_path: Path) -> None:
    unsigned = seal(unsealed(accepted), None)
    check = check_digest(unsigned)
    assert check.state is SealState.ALTERED and "not signed" in check.message
    found = verify_copy(accepted, unsigned, tmp_path)
    assert found.code != OK and "not signed" in "; ".join(found.problems)
    # claiming ed25519 without the signature fields, or with another passport's signature
    s = copy.deepcopy(unsigned)
    s["seal"]["algorithm"] = "ed25519"
    assert check_digest(s).state is SealState.ALTERED
    assert verify_copy(accepted, s, tmp_path).code != OK
    other = seal({**unsealed(accepted), "verdict_reason": "x"}, None)
    borrowed = copy.deepcopy(accepted["doc"])
    borrowed["verdict_reason"] = "x"
    borrowed["seal"]["sha256"] = other["seal"]["sha256"]
    assert check_digest(borrowed).state is SealState.OK
    found = verify_copy(accepted, borrowed, tmp_path)
    assert found.code == FAILED and "does not verify" in "; ".join(found.problems)


def test_the_right_signature_verifies_where_the_passport_belongs(accepted: dict[str, Any],
                                                                 tmp_path: Path) -> None:
    """The control for the refusals below: the copy itself verifies."""
    assert verify_copy(accepted, accepted["doc"], tmp_path).code == OK


def test_a_signature_by_another_key_is_refused(accepted: dict[str, Any], tmp_path: Path) -> None:
    # signed by a key the verifier does not trust: untrusted, whatever it claims
    by_other = seal(unsealed(accepted), OTHER)
    assert signature_holds(by_other, raw_public(OTHER))
    found = verify_copy(accepted, by_other, tmp_path)
    assert found.code == FAILED and "untrusted key id" in "; ".join(found.problems)
    # another key's signature under the trusted key's id
    claimed = copy.deepcopy(by_other)
    claimed["seal"]["key_id"] = accepted["doc"]["seal"]["key_id"]
    claimed["seal"]["signature"] = seal(claimed, OTHER)["seal"]["signature"]
    assert claimed["seal"]["key_id"] == accepted["doc"]["seal"]["key_id"]
    found = verify_copy(accepted, claimed, tmp_path)
    assert found.code == FAILED and "does not verify under key" in "; ".join(found.problems)
    assert not signature_holds(claimed, accepted["public"])


def test_a_signature_of_the_trusted_key_on_other_content_is_refused(
        accepted: dict[str, Any], tmp_path: Path) -> None:
    mine = seal(SMALL, SIGNER, signed_utc_ms=T_MS)
    moved = copy.deepcopy(accepted["doc"])
    moved["seal"]["signature"] = mine["seal"]["signature"]
    assert not signature_holds(moved, accepted["public"])
    assert verify_copy(accepted, moved, tmp_path).code == FAILED


def _flip_last_char(sig: str) -> str:
    i = len(sig) - 3  # the last character before the padding
    return sig[:i] + ("A" if sig[i] != "A" else "B") + sig[i + 1:]


BAD_SIGNATURES: list[Callable[[str], Any]] = [
    lambda s: s[:-4] + "====",            # truncated
    lambda s: s[:-4],                     # truncated, no padding
    lambda s: base64.b64encode(base64.b64decode(s)[:63]).decode(),  # 63 bytes
    lambda s: base64.b64encode(base64.b64decode(s) + b"\0").decode(),  # 65 bytes
    lambda s: s[:-2],                     # padding missing
    lambda s: s + "=",                    # padding extra
    lambda s: s.replace("+", "-").replace("/", "_") if ("+" in s or "/" in s) else s[:-2] + "!",
    lambda s: " " + s,                    # whitespace
    lambda s: s[:40] + "\n" + s[40:],
    lambda s: "é" + s[1:],                # non-ASCII
    lambda s: "!" * len(s),               # not base64 at all
    lambda s: base64.b64encode(bytes(64)).decode(),  # 64 zero bytes
    lambda s: _flip_last_char(s),         # one bit of the signature
    lambda s: "",
    lambda s: 5,
    lambda s: None,
    lambda s: [s],
]


@pytest.mark.parametrize("bad", BAD_SIGNATURES)
def test_malformed_signatures_fail(accepted: dict[str, Any], tmp_path: Path,
                                   bad: Callable[[str], Any]) -> None:
    doc = copy.deepcopy(accepted["doc"])
    doc["seal"]["signature"] = bad(doc["seal"]["signature"])
    assert doc["seal"]["signature"] != accepted["doc"]["seal"]["signature"]
    found = verify_copy(accepted, doc, tmp_path)
    assert found.code in (FAILED, UNREADABLE), found.line()
    assert len(found.line().splitlines()) == 1 and found.line().isprintable()


# ---------------------------------------------------------------------------------------------
# Any single-byte change of a signed file is detected


def edited(data: bytes, pos: int, new: int) -> bytes:
    return data[:pos] + bytes([new]) + data[pos + 1:]


def test_every_byte_of_a_small_signed_file(tmp_file: Path) -> None:
    data = sealed_small()
    public = raw_public(SIGNER)
    tmp_file.write_bytes(data)
    assert holds(tmp_file, public)
    for pos, old in enumerate(data):
        # flips that keep JSON valid surprisingly often: case (e/E in exponents, base64
        # letters), neighbouring digits, quotes, backslashes, spaces, a lone continuation byte
        for new in {old ^ 0x01, old ^ 0x20, ord("E"), ord(" "), ord("0"), ord("\\"), ord('"'),
                    ord("\n"), ord("+"), ord("="), 0x80} - {old}:
            tmp_file.write_bytes(edited(data, pos, new))
            assert not holds(tmp_file, public), (pos, bytes([old]), bytes([new]))


@given(st.data())
def test_any_single_byte_change_of_the_passport_is_refused(accepted: dict[str, Any],
                                                           data: st.DataObject) -> None:
    raw: bytes = accepted["bytes"]
    pos = data.draw(st.integers(0, len(raw) - 1), label="pos")
    new = data.draw(st.integers(0, 255).filter(lambda b: b != raw[pos]), label="byte")
    with tempfile.TemporaryDirectory() as d:
        found = verify_copy(accepted, None, Path(d), raw=edited(raw, pos, new))
        assert found.code in (FAILED, UNREADABLE), (pos, new)


def test_read_passport_file_states(tmp_file: Path) -> None:
    def state() -> SealState:
        return read_passport_file(tmp_file)[0].state

    assert state() is SealState.UNREADABLE  # missing
    for junk in (b"{not json", b"\xff\xfe{}", b'{"a":1' + b"0" * 5000 + b"}",  # int digit limit
                 b"[" * 100000, b'{"a":1}\n', b"", b"null\n"):
        tmp_file.write_bytes(junk)
        assert state() is SealState.UNREADABLE, junk[:20]
    sealed = seal(SMALL, SIGNER, signed_utc_ms=T_MS)
    tmp_file.write_bytes(canonical_bytes(sealed) + b"\n")
    assert state() is SealState.OK
    # the same content pretty-printed, or without the final newline: not the signed bytes
    tmp_file.write_text(json.dumps(sealed, indent=1, sort_keys=True, ensure_ascii=False))
    check = read_passport_file(tmp_file)[0]
    assert check.state is SealState.ALTERED and "canonical" in check.message
    tmp_file.write_bytes(canonical_bytes(sealed))
    assert state() is SealState.ALTERED
    tmp_file.write_bytes(canonical_bytes(sealed) + b"\n\n")
    assert state() is not SealState.OK
    tmp_file.write_bytes(b"\xef\xbb\xbf" + canonical_bytes(sealed) + b"\n")  # a BOM
    assert state() is not SealState.OK
    # NaN smuggled into the seal itself: used to raise ValueError
    text = canonical_bytes(sealed).replace(b'"algorithm"', b'"x":NaN,"algorithm"') + b"\n"
    tmp_file.write_bytes(text)
    assert state() is SealState.ALTERED
    # a duplicated key parses to the same document but is not the canonical file
    tmp_file.write_bytes(canonical_bytes(sealed)[:-1] + b',"unit":"SN0001"}\n')
    assert state() is SealState.ALTERED
    # an unsigned seal reads (its digest holds) but is not OK
    tmp_file.write_bytes(sealed_small(None))
    check = read_passport_file(tmp_file)[0]
    assert check.state is SealState.ALTERED and "not signed" in check.message


# ---------------------------------------------------------------------------------------------
# The station's private key


def test_a_signer_never_shows_its_key(tmp_path: Path) -> None:
    secret = raw_private(SIGNER)
    forms = [secret, secret.hex().encode(), base64.b64encode(secret)]
    path = tmp_path / "p.json"
    sealed = write_passport(path, dict(SMALL), SIGNER)
    for blob in (path.read_bytes(), canonical_bytes(sealed), repr(SIGNER).encode()):
        for form in forms:
            assert form not in blob
    assert SIGNER.key_id in repr(SIGNER) or "Signer(" in repr(SIGNER)


def key_file(tmp_path: Path, mode: int, signer: Signer = SIGNER) -> Path:
    path = tmp_path / "station.key"
    path.write_bytes(signer.private.private_bytes(
        serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
        serialization.NoEncryption()))
    path.chmod(mode)
    return path


@pytest.mark.parametrize("mode", [0o600, 0o400, 0o700])
def test_load_signer_accepts_an_owner_only_file(tmp_path: Path, mode: int) -> None:
    assert load_signer(key_file(tmp_path, mode)).key_id == SIGNER.key_id


@pytest.mark.parametrize("mode", [0o644, 0o640, 0o604, 0o660, 0o620, 0o602, 0o610, 0o601,
                                  0o666, 0o777])
def test_load_signer_refuses_a_file_others_can_reach(tmp_path: Path, mode: int) -> None:
    path = key_file(tmp_path, mode)
    with pytest.raises(InputError) as info:
        load_signer(path)
    msg = str(info.value)
    assert len(msg.splitlines()) == 1
    assert str(path) in msg and f"{mode:03o}" in msg and "chmod 600" in msg
    assert b"PRIVATE KEY" not in msg.encode()


def test_load_signer_errors_do_not_show_the_key(tmp_path: Path) -> None:
    path = tmp_path / "station.key"
    pem = key_file(tmp_path, 0o600).read_bytes()
    path.write_bytes(pem[:60])  # a truncated PEM
    with pytest.raises(InputError) as info:
        load_signer(path)
    assert "not an Ed25519 private key" in str(info.value)
    assert pem[30:50].decode() not in str(info.value)
    with pytest.raises(InputError, match="cannot read"):
        load_signer(tmp_path / "missing.key")
    folder = tmp_path / "keydir"
    folder.mkdir(mode=0o700)
    with pytest.raises(InputError, match="cannot read"):
        load_signer(folder)


# ---------------------------------------------------------------------------------------------
# Writes: never over a passport, atomic


def leftovers(folder: Path, keep: set[str]) -> list[str]:
    return sorted(set(os.listdir(folder)) - keep)


def test_write_atomic_writes_mode_0644(tmp_path: Path) -> None:
    path = tmp_path / "SN1.passport.json"
    old = os.umask(0o077)
    try:
        write_atomic(path, b"one\n")
    finally:
        os.umask(old)
    assert path.read_bytes() == b"one\n"
    assert stat.S_IMODE(path.stat().st_mode) == 0o644
    write_atomic(path, b"two\n")  # replaces
    assert path.read_bytes() == b"two\n"
    assert stat.S_IMODE(path.stat().st_mode) == 0o644
    with pytest.raises(ExistsError):
        write_atomic(path, b"three\n", replace=False)
    assert path.read_bytes() == b"two\n"
    assert leftovers(tmp_path, {path.name}) == []


def test_write_passport_writes_the_canonical_signed_file(tmp_path: Path) -> None:
    path = tmp_path / "p.json"
    sealed = write_passport(path, dict(SMALL), SIGNER)
    assert path.read_bytes() == canonical_bytes(sealed) + b"\n"
    assert {k: v for k, v in sealed.items() if k != "seal"} == SMALL
    assert holds(path, raw_public(SIGNER))
    with pytest.raises(ValueError):
        write_passport(tmp_path / "nan.json", {"a": float("nan")}, SIGNER)  # never written
    assert leftovers(tmp_path, {path.name}) == []


def test_write_passport_never_replaces_a_passport(tmp_path: Path) -> None:
    path = tmp_path / "SN1.passport.json"
    first = write_passport(path, {**SMALL, "verdict": "INCOMPLETE"}, SIGNER)
    before = path.read_bytes()
    with pytest.raises(ExistsError) as info:
        write_passport(path, dict(SMALL), SIGNER)
    assert isinstance(info.value, StorageError) and isinstance(info.value, HarnessError)
    assert str(path) in str(info.value) and len(str(info.value).splitlines()) == 1
    assert path.read_bytes() == before and json.loads(before) == first
    assert leftovers(tmp_path, {path.name}) == []
    assert holds(path, raw_public(SIGNER))  # an INCOMPLETE passport is not replaced either


def enospc(*_: Any, **__: Any) -> None:
    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))


@pytest.mark.parametrize(("target", "replace"), [
    ("replace", True), ("fsync", True), ("fchmod", True),
    ("link", False), ("fsync", False), ("fchmod", False)])
def test_a_failed_write_leaves_no_temp_file_and_the_old_file(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, target: str, replace: bool) -> None:
    path = tmp_path / "SN1.passport.json"
    if replace:
        path.write_bytes(b"old\n")
    monkeypatch.setattr(os, target, enospc)
    with pytest.raises(StorageError) as info:
        write_atomic(path, b"new\n", replace=replace)
    monkeypatch.undo()
    msg = str(info.value)
    assert isinstance(info.value, HarnessError) and len(msg.splitlines()) == 1
    assert str(path) in msg and os.strerror(errno.ENOSPC) in msg
    if replace:
        assert path.read_bytes() == b"old\n"
        assert leftovers(tmp_path, {path.name}) == []
    else:
        assert os.listdir(tmp_path) == []


def test_a_failed_folder_fsync_after_the_rename(tmp_path: Path,
                                                monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "SN1.passport.json"
    real = os.fsync
    calls: list[int] = []

    def second_fails(fd: int) -> None:
        calls.append(fd)
        if len(calls) == 2:
            enospc()
        real(fd)

    monkeypatch.setattr(os, "fsync", second_fails)
    with pytest.raises(StorageError):
        write_atomic(path, b"new\n")
    monkeypatch.undo()
    assert len(calls) == 2
    assert leftovers(tmp_path, {path.name}) == []
    assert path.read_bytes() == b"new\n"  # renamed, but not known to be durable: reported


def test_a_failed_write_of_a_new_passport_leaves_nothing(tmp_path: Path,
                                                         monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "SN1.passport.json"
    monkeypatch.setattr(os, "link", enospc)  # a new passport is linked into place
    with pytest.raises(StorageError):
        write_passport(path, dict(SMALL), SIGNER)
    monkeypatch.undo()
    assert os.listdir(tmp_path) == []


def test_write_atomic_into_a_missing_folder(tmp_path: Path) -> None:
    for path in (tmp_path / "no" / "such" / "p.json", tmp_path / "file" / "p.json"):
        (tmp_path / "file").write_bytes(b"")
        for replace in (True, False):
            with pytest.raises(StorageError) as info:
                write_atomic(path, b"x", replace=replace)
            assert len(str(info.value).splitlines()) == 1
        assert not path.parent.exists() or path.parent.is_file()
    assert sorted(os.listdir(tmp_path)) == ["file"]


# ---------------------------------------------------------------------------------------------
# The passport schema


def broken(accepted: dict[str, Any], change: Any) -> str:
    doc = copy.deepcopy(accepted["doc"])
    change(doc)
    msg = validate_passport(doc)
    assert msg is not None, "a broken passport validated"
    assert len(msg.splitlines()) == 1 and len(msg) < 300, msg
    return msg


def test_schema_missing_keys(accepted: dict[str, Any]) -> None:
    for key in ("verdict", "unit", "seal", "axes", "traceability", "schema_version", "attempt"):
        msg = broken(accepted, lambda d, k=key: d.pop(k))
        assert msg == f"top level: '{key}' is a required property", msg
    for key in ("sha256", "key_id", "signed_utc_ms", "signature", "algorithm"):
        msg = broken(accepted, lambda d, k=key: d["seal"].pop(k))
        assert msg.startswith("seal: ") and f"'{key}' is a required property" in msg, msg


def test_schema_refuses_an_unsigned_or_other_seal(accepted: dict[str, Any]) -> None:
    assert broken(accepted, lambda d: d.update(seal=seal(d, None)["seal"])).startswith("seal")
    for algorithm in ("none", "sha256", "hmac-sha256", "ED25519"):
        msg = broken(accepted, lambda d, a=algorithm: d["seal"].update(algorithm=a))
        assert msg.startswith("seal/algorithm: "), msg
    assert "hmac_sha256" in broken(accepted, lambda d: d["seal"].update(hmac_sha256="0" * 64))


def test_schema_verdict_enum(accepted: dict[str, Any]) -> None:
    for bad in ("MAYBE", "pass", "", None, 1):
        msg = broken(accepted, lambda d, b=bad: d.update(verdict=b))
        assert msg.startswith("verdict: ") and "is not one of" in msg, msg
    msg = broken(accepted, lambda d: d["axes"]["X"]["checks"][0].update(verdict="PASS"))
    assert msg.startswith("axes/X/checks/0/verdict: ")


@pytest.mark.parametrize("bad", ["", "0" * 63, "0" * 65, "A" * 64, "g" * 64, 64])
@pytest.mark.parametrize("where", [("seal", "sha256"), ("traceability", "journal_sha256"),
                                   ("traceability", "product_spec_sha256")])
def test_schema_sha256_patterns(accepted: dict[str, Any], where: tuple[str, str],
                                bad: Any) -> None:
    msg = broken(accepted, lambda d: d[where[0]].update({where[1]: bad}))
    assert msg.startswith(f"{where[0]}/{where[1]}: "), msg


@pytest.mark.parametrize(("field", "bad"), [
    ("key_id", "ed25519:" + "0" * 15), ("key_id", "ed25519:" + "A" * 16), ("key_id", "x"),
    ("key_id", 5), ("signed_utc_ms", 1.5), ("signed_utc_ms", "1"), ("signed_utc_ms", True),
    ("signature", "A" * 86 + "="), ("signature", "A" * 88), ("signature", "-" * 86 + "=="),
    ("signature", 5)])
def test_schema_seal_field_forms(accepted: dict[str, Any], field: str, bad: Any) -> None:
    msg = broken(accepted, lambda d: d["seal"].update({field: bad}))
    assert msg.startswith(f"seal/{field}: "), msg


def test_schema_other_breakage(accepted: dict[str, Any]) -> None:
    assert broken(accepted, lambda d: d.update(unit="../etc")).startswith("unit: ")
    assert broken(accepted, lambda d: d.update(lot="Lot\u0410")).startswith("lot: ")
    assert broken(accepted, lambda d: d.update(attempt=0)).startswith("attempt: ")
    assert broken(accepted, lambda d: d.update(schema_version="1.0")).startswith(
        "schema_version: ")
    assert "extra" in broken(accepted, lambda d: d.update(extra=1))
    assert broken(accepted, lambda d: d.update(axes={})).startswith("axes: ")
    # a key with a newline stays on one line of the message
    msg = broken(accepted, lambda d: d["axes"].update({"a\nb": 5}))
    assert msg.startswith("axes/'a\\nb': ")
    assert validate_passport([]) is not None and validate_passport(None) is not None
