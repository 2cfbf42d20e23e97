"""Sealed passports: every single-byte change detected, HMAC with a station key, key loading and
secrecy, atomic writes that leave nothing behind when they fail, and the passport schema (on a
real passport from one simulated acceptance)."""

from __future__ import annotations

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
from hypothesis import given
from hypothesis import strategies as st

from harness.core.errors import HarnessError, InputError
from harness.station.accept import passport_for_journal
from harness.station.canonical import canonical_bytes, sha256_hex
from harness.station.schema import validate_passport
from harness.station.seal import (
    KEY_ENV,
    SealState,
    StorageError,
    check_file,
    check_seal,
    load_key,
    seal,
    write_atomic,
    write_passport,
)

KEY = b"line3-station-key-0f9e8d7c6b5a"
OTHER_KEY = b"another-station-key-1234567890"


@pytest.fixture(scope="module")
def accepted(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """One simulated acceptance (a few seconds): its sealed passport and journal."""
    from harness.cli import main

    reports = tmp_path_factory.mktemp("reports")
    with pytest.MonkeyPatch.context() as mp:
        mp.delenv(KEY_ENV, raising=False)
        code = main(["accept", "--sim", "--sim-units", "1", "--reports-dir", str(reports),
                     "--lot", "T1"])
    assert code == 0
    folder = reports / "T1"
    path = folder / "SIM-0001.passport.json"
    return {"path": path, "journal": folder / "SIM-0001.journal.jsonl",
            "bytes": path.read_bytes(), "doc": json.loads(path.read_bytes())}


def unsealed(accepted: dict[str, Any]) -> dict[str, Any]:
    doc: dict[str, Any] = copy.deepcopy(accepted["doc"])
    del doc["seal"]
    return doc


SMALL: dict[str, Any] = {
    "schema_version": "1.0", "unit": "SN0001", "verdict": "PASS",
    "axes": {"X": {"bias_mps2": -1.25e-05, "scale_error_ppm": 312.5, "n": 91, "ok": True,
                   "runs": [0.5, -0.0, 100], "note": None}},
    "station": {"id": "line3", "operator": "Ирина Š.", "g_source": "55.75° N"},
}


def sealed_small(key: bytes | None = None) -> bytes:
    return canonical_bytes(seal(SMALL, key)) + b"\n"


@pytest.fixture
def tmp_file() -> Iterator[Path]:
    with tempfile.TemporaryDirectory() as d:
        yield Path(d) / "p.passport.json"


def messages(*checks: Any) -> str:
    return " ".join(c.message for c in checks)


# ---------------------------------------------------------------------------------------------
# Sealing and checking


def test_the_accepted_passport_verifies_and_validates(accepted: dict[str, Any]) -> None:
    doc = accepted["doc"]
    assert check_file(accepted["path"]).state is SealState.OK
    assert doc["seal"] == {"algorithm": "sha256",
                           "sha256": sha256_hex(canonical_bytes(unsealed(accepted)))}
    assert accepted["bytes"] == canonical_bytes(doc) + b"\n"
    assert validate_passport(doc) is None
    assert doc["verdict"] == "PASS"
    # with a station key, a passport sealed without one is not accepted
    check = check_file(accepted["path"], KEY)
    assert check.state is SealState.ALTERED and "HMAC" in check.message


def test_the_passport_is_recomputed_from_its_journal_alone(accepted: dict[str, Any]) -> None:
    assert seal(passport_for_journal(accepted["journal"])) == accepted["doc"]


def test_seal_is_a_copy_and_idempotent() -> None:
    doc = copy.deepcopy(SMALL)
    s1 = seal(doc)
    assert doc == SMALL and "seal" not in doc
    assert seal(s1) == s1  # the old seal is not part of what is sealed
    assert set(s1["seal"]) == {"algorithm", "sha256"}
    assert check_seal(s1).state is SealState.OK
    s2 = seal(doc, KEY)
    assert set(s2["seal"]) == {"algorithm", "sha256", "hmac_sha256"}
    assert s2["seal"]["sha256"] == s1["seal"]["sha256"]


def test_content_changes_are_altered() -> None:
    s = seal(SMALL)
    changes: list[Callable[[dict[str, Any]], object]] = [
        lambda d: d.update(verdict="FAIL"),
        lambda d: d["axes"]["X"].update(bias_mps2=-1.26e-05),
        lambda d: d["axes"]["X"]["runs"].append(1),
        lambda d: d.pop("station"),
        lambda d: d.update(extra=1),
        lambda d: d["axes"]["X"].update(n=91.0),  # 91 and 91.0 are other bytes
    ]
    for change in changes:
        d = copy.deepcopy(s)
        change(d)
        check = check_seal(d)
        assert check.state is SealState.ALTERED, check


@pytest.mark.parametrize(("doc", "state"), [
    ({"a": 1}, SealState.UNREADABLE), ([], SealState.UNREADABLE), (None, SealState.UNREADABLE),
    ({"a": 1, "seal": "x"}, SealState.UNREADABLE),
    ({"a": 1, "seal": {}}, SealState.ALTERED),
    ({"a": 1, "seal": {"algorithm": "md5", "sha256": "0" * 64}}, SealState.ALTERED),
    ({"a": 1, "seal": {"algorithm": "sha256", "sha256": 5}}, SealState.ALTERED),
    ({"a": 1, "seal": {"algorithm": "sha256", "sha256": "é" * 64}}, SealState.ALTERED),
    ({"a": float("nan"), "seal": {"algorithm": "sha256", "sha256": "0" * 64}},
     SealState.ALTERED),
    ({"a": {1, 2}, "seal": {"algorithm": "sha256", "sha256": "0" * 64}}, SealState.ALTERED),
])
def test_check_seal_on_odd_documents(doc: Any, state: SealState) -> None:
    # never an exception: compare_digest used to raise TypeError on a non-ASCII sha256
    assert check_seal(doc).state is state
    assert check_seal(doc, KEY).state is state


# ---------------------------------------------------------------------------------------------
# Any single-byte change of a sealed file is detected


def edited(data: bytes, pos: int, new: int) -> bytes:
    return data[:pos] + bytes([new]) + data[pos + 1:]


@pytest.mark.parametrize("key", [None, KEY], ids=["sha256", "hmac"])
def test_every_byte_of_a_small_sealed_file(tmp_file: Path, key: bytes | None) -> None:
    data = sealed_small(key)
    tmp_file.write_bytes(data)
    assert check_file(tmp_file, key).state is SealState.OK
    for pos, old in enumerate(data):
        # flips that keep JSON valid surprisingly often: case (e/E in exponents, hex digits),
        # neighbouring digits, quotes, backslashes, spaces, a lone UTF-8 continuation byte
        for new in {old ^ 0x01, old ^ 0x20, ord("E"), ord(" "), ord("0"), ord("\\"), ord('"'),
                    ord("\n"), 0x80} - {old}:
            tmp_file.write_bytes(edited(data, pos, new))
            check = check_file(tmp_file, key)
            assert check.state is not SealState.OK, (pos, bytes([old]), bytes([new]))


@given(st.data())
def test_any_single_byte_change_of_the_passport_is_detected(accepted: dict[str, Any],
                                                            data: st.DataObject) -> None:
    raw: bytes = accepted["bytes"]
    pos = data.draw(st.integers(0, len(raw) - 1), label="pos")
    new = data.draw(st.integers(0, 255).filter(lambda b: b != raw[pos]), label="byte")
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "p.json"
        path.write_bytes(edited(raw, pos, new))
        check = check_file(path)
        assert check.state in (SealState.ALTERED, SealState.UNREADABLE), (pos, new)


@given(st.integers(0, 10**6), st.integers(0, 255))
def test_any_single_byte_change_of_a_keyed_file(pos: int, new: int) -> None:
    data = sealed_small(KEY)
    pos %= len(data)
    if data[pos] == new:
        return
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "p.json"
        path.write_bytes(edited(data, pos, new))
        assert check_file(path, KEY).state in (SealState.ALTERED, SealState.UNREADABLE)


def test_check_file_states(tmp_file: Path) -> None:
    assert check_file(tmp_file).state is SealState.UNREADABLE  # missing
    tmp_file.write_bytes(b"{not json")
    assert check_file(tmp_file).state is SealState.UNREADABLE
    tmp_file.write_bytes(b"\xff\xfe{}")
    assert check_file(tmp_file).state is SealState.UNREADABLE
    tmp_file.write_bytes(b'{"a":1' + b"0" * 5000 + b"}")  # beyond int's digit limit
    assert check_file(tmp_file).state is SealState.UNREADABLE
    tmp_file.write_bytes(b"[" * 100000)  # deeper than the recursion limit
    assert check_file(tmp_file).state is SealState.UNREADABLE
    tmp_file.write_bytes(b'{"a":1}\n')
    assert check_file(tmp_file).state is SealState.UNREADABLE  # no seal
    sealed = seal(SMALL)
    # the same content pretty-printed, or without the final newline: not the sealed bytes
    tmp_file.write_text(json.dumps(sealed, indent=1, sort_keys=True, ensure_ascii=False))
    check = check_file(tmp_file)
    assert check.state is SealState.ALTERED and "canonical" in check.message
    tmp_file.write_bytes(canonical_bytes(sealed))
    assert check_file(tmp_file).state is SealState.ALTERED
    tmp_file.write_bytes(canonical_bytes(sealed) + b"\n\n")
    assert check_file(tmp_file).state is not SealState.OK
    # NaN smuggled into the seal itself (it is not sealed): used to raise ValueError
    text = canonical_bytes(sealed).replace(b'"algorithm"', b'"x":NaN,"algorithm"') + b"\n"
    tmp_file.write_bytes(text)
    assert check_file(tmp_file).state is SealState.ALTERED
    # a duplicated key parses to the same document but is not the canonical file
    tmp_file.write_bytes(canonical_bytes(sealed)[:-1] + b',"unit":"SN0001"}\n')
    assert check_file(tmp_file).state is SealState.ALTERED


# ---------------------------------------------------------------------------------------------
# HMAC


def test_hmac_verifies_with_its_key() -> None:
    s = seal(SMALL, KEY)
    check = check_seal(s, KEY)
    assert check.state is SealState.OK and "HMAC" in check.message
    assert check_seal(s).state is SealState.OK  # without a key: the sha256 alone


def test_resealed_without_the_key_is_rejected_when_a_key_is_given() -> None:
    tampered = copy.deepcopy(SMALL)
    tampered["verdict"] = "PASS"
    tampered["axes"]["X"]["bias_mps2"] = 0.0
    forged = seal(tampered)  # a plain sha256 seal anyone can compute
    assert check_seal(forged).state is SealState.OK
    check = check_seal(forged, KEY)
    assert check.state is SealState.ALTERED and "no HMAC" in check.message
    # keeping the old HMAC does not help either
    forged["seal"]["hmac_sha256"] = seal(SMALL, KEY)["seal"]["hmac_sha256"]
    check = check_seal(forged, KEY)
    assert check.state is SealState.ALTERED and "HMAC does not match" in check.message


def test_wrong_key_is_rejected() -> None:
    s = seal(SMALL, KEY)
    assert check_seal(s, OTHER_KEY).state is SealState.ALTERED
    assert check_seal(seal(SMALL, OTHER_KEY), KEY).state is SealState.ALTERED
    assert check_seal(s, KEY[:-1]).state is SealState.ALTERED


@pytest.mark.parametrize("mac", [5, None, "", "é" * 64, "0" * 64, "F" * 64])
def test_bad_hmac_fields(mac: Any) -> None:
    s = seal(SMALL, KEY)
    s["seal"]["hmac_sha256"] = mac
    assert check_seal(s, KEY).state is SealState.ALTERED


def test_uppercase_hex_is_not_the_seal() -> None:
    s = seal(SMALL, KEY)
    s["seal"]["hmac_sha256"] = s["seal"]["hmac_sha256"].upper()
    assert check_seal(s, KEY).state is SealState.ALTERED
    s = seal(SMALL)
    s["seal"]["sha256"] = s["seal"]["sha256"].upper()
    assert check_seal(s).state is SealState.ALTERED


def test_the_key_never_appears_in_the_document_or_messages(tmp_path: Path) -> None:
    forms = [KEY, KEY.hex().encode(), KEY.decode().encode("utf-16-le")]
    path = tmp_path / "p.json"
    sealed = write_passport(path, dict(SMALL), KEY)
    raw = path.read_bytes()
    for form in forms:
        assert form not in raw and form not in canonical_bytes(sealed)
    forged = seal({**SMALL, "verdict": "FAIL"})
    checks = [check_seal(sealed, KEY), check_seal(sealed, OTHER_KEY), check_seal(forged, KEY),
              check_seal({"seal": {}}, KEY), check_file(path, KEY),
              check_file(tmp_path / "none", KEY)]
    text = messages(*checks)
    assert KEY.decode() not in text and KEY.hex() not in text


# ---------------------------------------------------------------------------------------------
# The station key


def key_file(tmp_path: Path, mode: int, content: bytes = KEY + b"\n") -> Path:
    path = tmp_path / "station.key"
    path.write_bytes(content)
    path.chmod(mode)
    return path


@pytest.mark.parametrize("mode", [0o600, 0o400, 0o700])
def test_load_key_accepts_an_owner_only_file(tmp_path: Path, mode: int) -> None:
    assert load_key(key_file(tmp_path, mode), env={}) == KEY  # newline stripped


@pytest.mark.parametrize("mode", [0o644, 0o640, 0o604, 0o660, 0o620, 0o602, 0o610, 0o601,
                                  0o666, 0o777])
def test_load_key_refuses_a_file_others_can_reach(tmp_path: Path, mode: int) -> None:
    path = key_file(tmp_path, mode)
    with pytest.raises(InputError) as info:
        load_key(path, env={})
    msg = str(info.value)
    assert len(msg.splitlines()) == 1
    assert str(path) in msg and f"{mode:03o}" in msg and "chmod 600" in msg
    assert KEY.decode() not in msg and KEY.hex() not in msg


def test_load_key_file_errors_do_not_show_the_key(tmp_path: Path) -> None:
    short = b"short-key"
    with pytest.raises(InputError) as info:
        load_key(key_file(tmp_path, 0o600, short), env={})
    assert "shorter than 16" in str(info.value) and short.decode() not in str(info.value)
    with pytest.raises(InputError, match="cannot read"):
        load_key(tmp_path / "missing.key", env={})
    folder = tmp_path / "keydir"
    folder.mkdir(mode=0o700)
    folder.chmod(0o700)
    with pytest.raises(InputError, match="cannot read"):  # used to leak IsADirectoryError
        load_key(folder, env={})


def test_load_key_from_the_environment(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    assert load_key(None, env={KEY_ENV: KEY.decode()}) == KEY
    assert load_key(None, env={}) is None
    assert load_key(None, env={KEY_ENV: ""}) is None
    secret = "tiny-secret"
    with pytest.raises(InputError) as info:
        load_key(None, env={KEY_ENV: secret})
    assert secret not in str(info.value) and KEY_ENV in str(info.value)
    monkeypatch.setenv(KEY_ENV, OTHER_KEY.decode())
    assert load_key() == OTHER_KEY  # os.environ by default
    # a key file wins over the environment
    assert load_key(key_file(tmp_path, 0o600)) == KEY
    monkeypatch.delenv(KEY_ENV)
    assert load_key() is None


def test_a_keyed_passport_validates_and_verifies(accepted: dict[str, Any], tmp_path: Path
                                                 ) -> None:
    path = tmp_path / "p.json"
    sealed = write_passport(path, unsealed(accepted), KEY)
    assert validate_passport(sealed) is None
    assert check_file(path, KEY).state is SealState.OK
    assert check_file(path, OTHER_KEY).state is SealState.ALTERED


# ---------------------------------------------------------------------------------------------
# Atomic writes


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
    assert leftovers(tmp_path, {path.name}) == []


def test_write_passport_writes_the_canonical_sealed_file(tmp_path: Path) -> None:
    path = tmp_path / "p.json"
    sealed = write_passport(path, dict(SMALL))
    assert path.read_bytes() == canonical_bytes(sealed) + b"\n"
    assert sealed == seal(SMALL)
    assert check_file(path).state is SealState.OK
    with pytest.raises(ValueError):
        write_passport(tmp_path / "nan.json", {"a": float("nan")})  # never written
    assert leftovers(tmp_path, {path.name}) == []


def enospc(*_: Any, **__: Any) -> None:
    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))


@pytest.mark.parametrize("target", ["replace", "fsync", "fchmod"])
def test_a_failed_write_leaves_no_temp_file_and_the_old_file(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, target: str) -> None:
    path = tmp_path / "SN1.passport.json"
    path.write_bytes(b"old\n")
    monkeypatch.setattr(os, target, enospc)
    with pytest.raises(StorageError) as info:
        write_atomic(path, b"new\n")
    monkeypatch.undo()
    msg = str(info.value)
    assert isinstance(info.value, HarnessError) and len(msg.splitlines()) == 1
    assert str(path) in msg and os.strerror(errno.ENOSPC) in msg
    assert path.read_bytes() == b"old\n"
    assert leftovers(tmp_path, {path.name}) == []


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


def test_a_failed_write_of_a_new_file_leaves_nothing(tmp_path: Path,
                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "SN1.passport.json"
    monkeypatch.setattr(os, "replace", enospc)
    with pytest.raises(StorageError):
        write_passport(path, dict(SMALL), KEY)
    monkeypatch.undo()
    assert os.listdir(tmp_path) == []


def test_write_atomic_into_a_missing_folder(tmp_path: Path) -> None:
    for path in (tmp_path / "no" / "such" / "p.json", tmp_path / "file" / "p.json"):
        (tmp_path / "file").write_bytes(b"")
        with pytest.raises(StorageError) as info:
            write_atomic(path, b"x")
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
    for key in ("verdict", "unit", "seal", "axes", "traceability", "schema_version"):
        msg = broken(accepted, lambda d, k=key: d.pop(k))
        assert msg == f"top level: '{key}' is a required property", msg
    msg = broken(accepted, lambda d: d["seal"].pop("sha256"))
    assert msg.startswith("seal: ") and "'sha256' is a required property" in msg


def test_schema_verdict_enum(accepted: dict[str, Any]) -> None:
    for bad in ("MAYBE", "pass", "", None, 1):
        msg = broken(accepted, lambda d, b=bad: d.update(verdict=b))
        assert msg.startswith("verdict: ") and "is not one of" in msg, msg
    msg = broken(accepted, lambda d: d["axes"]["X"]["checks"][0].update(verdict="PASS"))
    assert msg.startswith("axes/X/checks/0/verdict: ")


@pytest.mark.parametrize("bad", ["", "0" * 63, "0" * 65, "A" * 64, "g" * 64, 64])
@pytest.mark.parametrize("where", [("seal", "sha256"), ("traceability", "journal_sha256"),
                                   ("traceability", "product_spec_sha256"),
                                   ("seal", "hmac_sha256")])
def test_schema_sha256_patterns(accepted: dict[str, Any], where: tuple[str, str],
                                bad: Any) -> None:
    msg = broken(accepted, lambda d: d[where[0]].update({where[1]: bad}))
    assert msg.startswith(f"{where[0]}/{where[1]}: "), msg


def test_schema_other_breakage(accepted: dict[str, Any]) -> None:
    assert broken(accepted, lambda d: d.update(unit="../etc")).startswith("unit: ")
    assert broken(accepted, lambda d: d.update(lot="Lot\u0410")).startswith("lot: ")
    assert "extra" in broken(accepted, lambda d: d.update(extra=1))
    assert broken(accepted, lambda d: d.update(axes={})).startswith("axes: ")
    # a key with a newline stays on one line of the message
    msg = broken(accepted, lambda d: d["axes"].update({"a\nb": 5}))
    assert msg.startswith("axes/'a\\nb': ")
    assert validate_passport([]) is not None and validate_passport(None) is not None
