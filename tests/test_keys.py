"""Station keys and the verifier's trust store: ``harness keys init``, key files, validity and
revocation, ``--trusted-keys`` and ``HARNESS_TRUSTED_KEYS``, the simulated station's own pair."""

from __future__ import annotations

import json
import stat
from pathlib import Path
from typing import Any

import pytest

from harness.cli import main
from harness.core.errors import InputError
from harness.station.canonical import canonical_bytes
from harness.station.keys import (
    TRUST_ENV,
    Signer,
    init_keys,
    load_signer,
    load_trust_store,
    read_public_key,
    sim_signer,
    sim_trust,
    trust_from,
)
from harness.station.seal import seal
from harness.station.verify import verify_passport


def test_keys_init_writes_a_private_key_only_its_owner_reads_and_never_replaces_it(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    folder = tmp_path / "keys"
    assert main(["keys", "init", str(folder), "--station-id", "line7"]) == 0
    out = capsys.readouterr().out
    private, public = folder / "line7.key", folder / "line7.pub.json"
    assert stat.S_IMODE(private.stat().st_mode) == 0o600
    assert stat.S_IMODE(public.stat().st_mode) == 0o644
    key = read_public_key(public)
    assert key.station_id == "line7" and not key.simulated and not key.revoked
    assert key.key_id in out and str(private) in out
    assert "PRIVATE" not in out and private.read_text() not in out
    assert load_signer(private).key_id == key.key_id
    before = private.read_bytes(), public.read_bytes()
    assert main(["keys", "init", str(folder), "--station-id", "line7"]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and "exists already" in err[0] and "never replaced" in err[0]
    assert (private.read_bytes(), public.read_bytes()) == before
    assert sorted(p.name for p in folder.iterdir()) == ["line7.key", "line7.pub.json"]


@pytest.mark.parametrize(("station_id", "why"), [
    ("sim", "reserved for the simulated station"), ("a/b", "station id"), ("", "station id")])
def test_keys_init_refuses_a_bad_station_id(station_id: str, why: str, tmp_path: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["keys", "init", str(tmp_path / "k"), "--station-id", station_id]) == 2
    err = capsys.readouterr().err
    assert err.startswith("harness keys: --station-id") and why in err
    assert not (tmp_path / "k").exists()


def _pub(path: Path) -> dict[str, Any]:
    doc: dict[str, Any] = json.loads(path.read_text())
    return doc


@pytest.mark.parametrize(("change", "why"), [
    (lambda d: d.update(format="x"), "format"),
    (lambda d: d.update(algorithm="rsa"), "algorithm"),
    (lambda d: d.update(public_key="AAAA"), "public_key"),
    (lambda d: d.update(public_key=d["public_key"][:-2] + "=="), "public_key"),
    (lambda d: d.update(key_id="ed25519:0000000000000000"), "key_id"),
    (lambda d: d.update(station_id=5), "station_id"),
    (lambda d: d.update(revoked="yes"), "revoked"),
    (lambda d: d.update(not_after_utc="tomorrow"), "not_after_utc"),
])
def test_a_bad_public_key_file_is_one_line_naming_the_field(change: Any, why: str,
                                                            tmp_path: Path) -> None:
    _, public, _ = init_keys(tmp_path, "st1")
    doc = _pub(public)
    change(doc)
    public.write_bytes(canonical_bytes(doc))
    with pytest.raises(InputError) as info:
        load_trust_store([public])
    assert str(info.value).startswith(f"trusted key {public}: ") and why in str(info.value)


def test_a_trust_store_folder_needs_key_files(tmp_path: Path) -> None:
    with pytest.raises(InputError, match=r"no \*\.pub\.json file"):
        load_trust_store([tmp_path])
    with pytest.raises(InputError, match="no such file"):
        load_trust_store([tmp_path / "missing"])


@pytest.fixture(scope="module")
def accepted(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    root = tmp_path_factory.mktemp("accepted")
    assert main(["accept", "--sim", "--sim-units", "1", "--runs", "2", "--reports-dir",
                 str(root), "--lot", "L", "--no-html"]) == 0
    doc: dict[str, Any] = json.loads((root / "L" / "SIM-0001.passport.json").read_text())
    return doc


def _write(path: Path, signer: Signer, station: str, at_ms: int,
           doc: dict[str, Any] | None = None) -> Path:
    assert doc is not None
    body = {k: v for k, v in doc.items() if k != "seal"}
    body["station"] = {**body["station"], "id": station, "simulated": False}
    path.write_bytes(canonical_bytes(seal(body, signer, signed_utc_ms=at_ms)) + b"\n")
    return path


def test_validity_dates_and_revocation_decide_what_verifies(
        accepted: dict[str, Any], tmp_path: Path) -> None:
    private, public, key_id = init_keys(tmp_path / "keys", "st1")
    signer = load_signer(private)
    lot = tmp_path / "L"
    lot.mkdir()
    passport = _write(lot / "SIM-0001.passport.json", signer, "st1", 1_800_000_000_000,
                      accepted)
    doc = _pub(public)

    def verdict_with(**fields: Any) -> str:
        public.write_bytes(canonical_bytes({**doc, **fields}))
        found = verify_passport(passport, load_trust_store([public]))
        return "ok" if found.code == 0 else "; ".join(found.problems)

    assert verdict_with(not_before_utc="2020-01-01T00:00:00Z") == "ok"
    assert "not valid before 2030-01-01" in verdict_with(not_before_utc="2030-01-01")
    assert f"key {key_id} expired 2026-01-01" in verdict_with(
        not_before_utc="2020-01-01", not_after_utc="2026-01-01T00:00:00Z")
    assert verdict_with(not_before_utc="2020-01-01", not_after_utc="2030-01-01") == "ok"
    assert f"key {key_id} is revoked" in verdict_with(not_before_utc="2020-01-01", revoked=True)
    # the key of another station does not vouch for this one's passport
    assert "belongs to station st2" in verdict_with(not_before_utc="2020-01-01",
                                                    station_id="st2")


def test_trusted_keys_from_the_option_or_the_environment(
        accepted: dict[str, Any], tmp_path: Path, capsys: pytest.CaptureFixture[str],
        monkeypatch: pytest.MonkeyPatch) -> None:
    private, public, key_id = init_keys(tmp_path / "keys", "st1")
    lot = tmp_path / "L"
    lot.mkdir()
    passport = _write(lot / "SIM-0001.passport.json", load_signer(private), "st1",
                      1_900_000_000_000, accepted)
    monkeypatch.delenv(TRUST_ENV, raising=False)
    assert main(["verify", str(passport)]) == 1
    assert f"untrusted key id {key_id}" in capsys.readouterr().out
    assert main(["verify", "--trusted-keys", str(public), str(passport)]) == 0
    assert f": ok: PASS, signed by {key_id} (station st1)" in capsys.readouterr().out
    monkeypatch.setenv(TRUST_ENV, str(tmp_path / "keys"))
    assert main(["verify", str(passport)]) == 0
    assert trust_from(None).get(key_id) is not None
    monkeypatch.setenv(TRUST_ENV, str(tmp_path / "nowhere"))
    assert main(["verify", str(passport)]) == 2
    assert "trusted keys" in capsys.readouterr().err


def test_the_simulated_pair_is_made_once_and_trusted_for_simulated_files_only(
        tmp_path: Path) -> None:
    first = sim_signer(tmp_path)
    assert sim_signer(tmp_path).key_id == first.key_id  # made once, then loaded
    private = tmp_path / ".sim-station-key" / "sim.key"
    assert stat.S_IMODE(private.stat().st_mode) == 0o600
    trust = sim_trust(tmp_path / "LOT" / "U.passport.json")
    key = trust.get(first.key_id)
    assert key is not None and key.simulated and key.station_id == "sim"
    assert not sim_trust(tmp_path.parent / "elsewhere" / "x.json")
    # a real station's key planted as the simulated one is not taken for it
    _, public, _ = init_keys(tmp_path / "real", "st1")
    planted = tmp_path / "other-root"
    (planted / ".sim-station-key").mkdir(parents=True)
    (planted / ".sim-station-key" / "sim.pub.json").write_bytes(public.read_bytes())
    assert not sim_trust(planted / "LOT" / "U.passport.json")
