"""Attacks on signed passports, journals and lot manifests by someone who can write the reports
folder but holds no station private key. Every forgery goes through the command line (or, in
the Hypothesis properties, through :mod:`harness.station.verify` directly) and must not verify:

1. A FAIL passport edited to PASS (a bias set to 0, its failed check passed), ``seal.sha256``
   recomputed: the signature fails.
2. The seal itself: signature removed, ``algorithm`` "sha256", a zero signature, the old
   signature kept, no signature at all (``algorithm`` "none"): never ok.
3. A failing unit's journal given a passing unit's position records, the chain recomputed
   (seq, prev, and the ``sig`` records' prev): verify and replay refuse, replay writes nothing;
   ``mean`` fields edited alone: refused; ``replay -o`` onto an existing passport: refused, the
   file unchanged.
4. A limit loosened in the journal's spec text (chain recomputed), in a passport's spec text or
   limits (digest recomputed): refused.
5. A PASS verdict that a failed check contradicts: refused, and named "verdict" even when
   validly signed; a passport under another unit's name or in another lot's folder: "names".
6. (Recovery after a kill is no forgery: tests/test_interruptions.py covers it.)
7. Two writers of one journal: the second is refused (``JournalBusy``); two ``--resume`` runs of
   an aborted lot with different lock folders: one proceeds, the journals verify.
8. Files deleted (a journal, a passport, the manifest) or a passport replaced by the same unit's
   from another lot: the lot folder does not verify ("missing", "replaced", "names"); a rerun
   never rewrites attempt 1.
9. A journal replayed, a passport re-signed, with an attacker's own key: refused, naming the
   attacker's key id (also for a real, non-simulated station's key pair).
10. Verifying needs no secret: a lot copied with only the public key file verifies.

Two of the forgeries verified when this file was written; their tests state what must hold:

- a real station's lot whose manifest is rewritten (a unit's files deleted) and signed with a
  key the attacker plants as the reports root's simulated key must not verify (the manifest's
  lines were taken when signed by *any* trusted key, whatever its station or kind);
- a lot whose failing unit's journal is cut after one of its ``sig`` records must not verify
  (the cut journal verified as "interrupted", the lot as a whole, although the sealed
  passport's ``journal_sha256`` is no longer its journal's).

The Hypothesis properties change one thing at a drawn position: a byte of a passport file, a
leaf of a passport (digest recomputed), a leaf of a journal record (chain recomputed), a line
of a manifest (dropped, duplicated or edited, with or without the chain recomputed).
"""

from __future__ import annotations

import base64
import copy
import json
import os
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from harness.cli import main
from harness.station.attempts import file_name
from harness.station.canonical import canonical_bytes, file_sha256, sha256_hex
from harness.station.config import spec_from_text
from harness.station.journal import (
    GENESIS,
    JournalBusy,
    JournalWriter,
    head_message,
    read_journal,
)
from harness.station.keys import (
    SIM_KEY_DIR,
    TRUST_ENV,
    Signer,
    TrustStore,
    init_keys,
    load_signer,
    load_trust_store,
    sim_key_dir,
)
from harness.station.manifest import MANIFEST_NAME, ManifestWriter, read_manifest
from harness.station.seal import SealState, body_of, check_digest, seal
from harness.station.verify import OK, verify_journal, verify_lot, verify_passport

ROOT = Path(__file__).resolve().parent.parent
STATION = "line3"
FAIL_UNIT, PASS_UNIT = "SIM-0002", "SIM-0001"
PROPERTY = settings(max_examples=25, deadline=None)
LeafPath = tuple[Any, ...]


# --- helpers --------------------------------------------------------------------------------------


def read_doc(path: Path) -> dict[str, Any]:
    doc: dict[str, Any] = json.loads(path.read_bytes())
    return doc


def write_doc(path: Path, doc: dict[str, Any]) -> None:
    path.write_bytes(canonical_bytes(doc) + b"\n")


def rehash(doc: dict[str, Any]) -> dict[str, Any]:
    """The forger's best: the digest recomputed over the edited content."""
    doc["seal"]["sha256"] = sha256_hex(canonical_bytes(body_of(doc)))
    return doc


def records(path: Path) -> list[dict[str, Any]]:
    return [json.loads(line) for line in path.read_bytes().splitlines()]


def rechain(recs: list[dict[str, Any]], signer: Signer | None = None) -> bytes:
    """Journal bytes with seq and prev recomputed; ``sig`` records keep their key id and
    signature (an attacker cannot sign), or are signed anew by ``signer``."""
    out, prev = [], GENESIS
    for seq, rec in enumerate(recs):
        line = {**rec, "seq": seq, "prev": prev}
        if line["type"] == "sig" and signer is not None:
            line["key_id"], line["signature"] = signer.key_id, signer.sign(head_message([prev]))
            line["heads"] = [prev]
        raw = canonical_bytes(line)
        out.append(raw + b"\n")
        prev = sha256_hex(raw)
    return b"".join(out)


def rechain_manifest(lines: list[dict[str, Any]]) -> bytes:
    out, prev = [], GENESIS
    for seq, line in enumerate(lines):
        raw = canonical_bytes({**line, "seq": seq, "prev": prev})
        out.append(raw + b"\n")
        prev = sha256_hex(raw)
    return b"".join(out)


def run(capsys: pytest.CaptureFixture[str], *argv: Any) -> tuple[int, str]:
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out + err


def verify(capsys: pytest.CaptureFixture[str], *paths: Path, keys: Path | None = None
           ) -> tuple[int, str]:
    extra = [] if keys is None else ["--trusted-keys", keys]
    return run(capsys, "verify", *paths, *extra)


def line_of(out: str, path: Path) -> str:
    lines = [line for line in out.splitlines() if line.startswith(f"{path}: ")]
    assert len(lines) == 1, out
    return lines[0]


def assert_refused(code: int, out: str, path: Path, *reasons: str) -> str:
    """``harness verify`` did not pass ``path``, and its line names every reason."""
    line = line_of(out, path)
    assert code in (1, 2), out
    assert ": ok:" not in line
    for reason in reasons:
        assert reason in line, line
    return line


def leaves(obj: Any, at: LeafPath = ()) -> list[LeafPath]:
    if isinstance(obj, dict):
        return [p for k, v in obj.items() for p in leaves(v, (*at, k))]
    if isinstance(obj, list):
        return [p for i, v in enumerate(obj) for p in leaves(v, (*at, i))]
    return [at]


def changed(value: Any) -> Any:
    """Another value of the same kind."""
    if isinstance(value, bool):
        return not value
    if isinstance(value, int):
        return value + 1
    if isinstance(value, float):
        return value + 1.0 if value + 1.0 != value else -value
    if isinstance(value, str):
        return value + "x"
    return 0


def change_leaf(obj: Any, at: LeafPath) -> None:
    for key in at[:-1]:
        obj = obj[key]
    obj[at[-1]] = changed(obj[at[-1]])


def get(obj: Any, at: LeafPath) -> Any:
    for key in at:
        obj = obj[key]
    return obj


@dataclass(frozen=True)
class Keys:
    private: Path
    public: Path
    key_id: str


def make_keys(capsys: pytest.CaptureFixture[str] | None, folder: Path, station: str) -> Keys:
    """``harness keys init`` (its output read back when a capsys is at hand)."""
    assert main(["keys", "init", str(folder), "--station-id", station]) == 0
    if capsys is not None:
        capsys.readouterr()
    public = folder / f"{station}.pub.json"
    return Keys(folder / f"{station}.key", public, read_doc(public)["key_id"])


def to_real_lot(src: Path, dest: Path, signer: Signer) -> None:
    """The lot of ``src`` as the real station ``STATION`` would have written it: journals,
    passports and manifest signed with its key (what a station running the same units does)."""
    dest.mkdir(parents=True)
    writer = ManifestWriter(dest, signer)
    now = int(time.time() * 1000)
    for line in read_manifest(src).lines:
        unit, attempt = line["unit"], line["attempt"]
        if line["event"] == "started":
            recs = records(src / line["journal"])
            start = recs[0]
            start["station"] = {**start["station"], "id": STATION, "simulated": False}
            start["signing"] = {"key_id": signer.key_id, "simulated": False}
            start["utc_ms"] = now
            (dest / line["journal"]).write_bytes(rechain(recs, signer))
            writer.append("started", unit=unit, attempt=attempt, journal=line["journal"])
            continue
        doc = read_doc(src / line["passport"])
        doc["station"] = {**doc["station"], "id": STATION, "simulated": False}
        journal = dest / file_name(unit, attempt, "journal")
        doc["traceability"].update(journal_sha256=file_sha256(journal), started_utc_ms=now)
        path = dest / line["passport"]
        write_doc(path, seal(doc, signer))
        writer.append("sealed", unit=unit, attempt=attempt, passport=path.name,
                      passport_sha256=file_sha256(path), verdict=doc["verdict"])


# --- the lots attacked ----------------------------------------------------------------------------


@pytest.fixture(autouse=True)
def _no_trust_from_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(TRUST_ENV, raising=False)


@pytest.fixture(scope="module")
def sim_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One simulated reports root: lot A (SIM-0001 PASS, SIM-0002 FAIL, 4 runs) and lot B (both
    PASS, 2 runs), signed by the root's simulated station key."""
    root = tmp_path_factory.mktemp("reports")
    common = ["accept", "--sim", "--sim-units", "2", "--reports-dir", str(root), "--no-html"]
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("HARNESS_LOCK_DIR", str(tmp_path_factory.mktemp("locks")))
        mp.delenv(TRUST_ENV, raising=False)
        codes = (main([*common, "--lot", "A", "--sim-faulty-unit", FAIL_UNIT]),
                 main([*common, "--lot", "B", "--runs", "2"]))
    assert codes == (1, 0)
    assert read_doc(root / "A" / f"{FAIL_UNIT}.passport.json")["verdict"] == "FAIL"
    return root


@pytest.fixture(scope="module")
def station(tmp_path_factory: pytest.TempPathFactory) -> Keys:
    """A real (non-simulated) station's pair, made by ``harness keys init``."""
    return make_keys(None, tmp_path_factory.mktemp("station") / "keys", STATION)


@pytest.fixture(scope="module")
def real_root(sim_root: Path, station: Keys, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A reports root holding lot B as the real station ``STATION`` signed it."""
    root = tmp_path_factory.mktemp("real-reports")
    to_real_lot(sim_root / "B", root / "B", load_signer(station.private))
    return root


@pytest.fixture
def reports(sim_root: Path, tmp_path: Path) -> Path:
    """This test's own copy of the simulated reports root (its key folder included)."""
    dest = tmp_path / "reports"
    shutil.copytree(sim_root, dest)
    return dest


@pytest.fixture
def real(real_root: Path, tmp_path: Path) -> Path:
    """This test's own copy of the real station's reports root."""
    dest = tmp_path / "real"
    shutil.copytree(real_root, dest)
    return dest


def sim_pub(root: Path) -> Path:
    return root / SIM_KEY_DIR / "sim.pub.json"


def test_the_untouched_lots_verify(reports: Path, real: Path, station: Keys,
                                   capsys: pytest.CaptureFixture[str]) -> None:
    code, out = verify(capsys, reports / "A", reports / "B")
    assert code == 0, out
    assert out.count(": ok:") == 10  # 4 files and a manifest in each lot
    code, out = verify(capsys, real / "B", keys=station.public)
    assert code == 0, out
    assert out.count(f"(station {STATION})") == 4
    # without the station's public key nothing of the real lot is trusted
    code, out = verify(capsys, real / "B")
    assert code == 1 and ": ok:" not in out, out


# --- 1, 2: passports edited, seals tampered with --------------------------------------------------


def fail_to_pass(doc: dict[str, Any]) -> dict[str, Any]:
    """SIM-0002's FAIL made a PASS that its own checks agree with, one bias zeroed."""
    doc["verdict"], doc["verdict_reason"] = "PASS", "every check passed"
    for check in doc["axes"]["Y"]["checks"]:
        check["verdict"] = "pass"
    doc["axes"]["Y"]["compensation"]["bias_mps2"] = 0.0
    return doc


def test_fail_made_pass_with_the_digest_recomputed_fails_its_signature(
        reports: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = reports / "A" / f"{FAIL_UNIT}.passport.json"
    forged = rehash(fail_to_pass(read_doc(path)))
    write_doc(path, forged)
    assert check_digest(forged).state is SealState.OK  # the digest and the form hold
    code, out = verify(capsys, path)
    line = assert_refused(code, out, path, "signature", "altered after signing")
    assert code == 1
    assert "form:" not in line and "verdict:" not in line  # only the signature gives it away


def _remove_signature(s: dict[str, Any]) -> None:
    del s["signature"]


def _sha256_algorithm(s: dict[str, Any]) -> None:
    s["algorithm"] = "sha256"


def _zero_signature(s: dict[str, Any]) -> None:
    s["signature"] = base64.b64encode(bytes(64)).decode("ascii")


def _keep_old_signature(s: dict[str, Any]) -> None:
    pass


def _unsigned(s: dict[str, Any]) -> None:
    for name in ("key_id", "signed_utc_ms", "signature"):
        del s[name]
    s["algorithm"] = "none"


@pytest.mark.parametrize("tamper", [_remove_signature, _sha256_algorithm, _zero_signature,
                                    _keep_old_signature, _unsigned],
                         ids=lambda f: f.__name__.strip("_"))
def test_a_tampered_seal_never_verifies(tamper: Any, reports: Path,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    path = reports / "A" / f"{FAIL_UNIT}.passport.json"
    doc = fail_to_pass(read_doc(path))
    tamper(doc["seal"])
    write_doc(path, rehash(doc))
    code, out = verify(capsys, path)
    line = assert_refused(code, out, path, "signature")
    assert code == 1, line


def test_an_unsigned_passport_is_never_ok(reports: Path, capsys: pytest.CaptureFixture[str]
                                          ) -> None:
    # what `harness replay` prints without a key: the honest content, but no signature
    path = reports / "A" / f"{PASS_UNIT}.passport.json"
    write_doc(path, seal(read_doc(path), None))
    code, out = verify(capsys, path)
    assert_refused(code, out, path, "signature")


# --- 3: journals forged, replay -------------------------------------------------------------------


def test_a_passing_unit_s_positions_in_a_failing_journal_are_refused_by_verify_and_replay(
        reports: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from harness.station.accept import passport_for_journal

    folder = reports / "A"
    journal = folder / f"{FAIL_UNIT}.journal.jsonl"
    good = records(folder / f"{PASS_UNIT}.journal.jsonl")
    # the failing unit's start record, everything else (positions, sig records) the passing one's
    journal.write_bytes(rechain([records(journal)[0], *good[1:]]))
    assert passport_for_journal(journal)["verdict"] == "PASS"  # what the forger is after
    code, out = verify(capsys, journal)
    assert_refused(code, out, journal, "signature", "does not verify")
    new = folder / "forged.passport.json"
    code, out = run(capsys, "replay", journal, "-o", new)
    assert code == 1, out
    assert "journal does not verify" in out
    assert not new.exists()


def test_means_edited_without_their_codes_are_refused_by_verify_and_replay(
        reports: Path, capsys: pytest.CaptureFixture[str]) -> None:
    folder = reports / "A"
    journal = folder / f"{FAIL_UNIT}.journal.jsonl"
    recs = records(journal)
    for rec in recs:
        if rec["type"] == "position":
            for ch in rec["channels"].values():
                ch["mean"] += 1.0
    journal.write_bytes(rechain(recs))
    code, out = verify(capsys, journal)
    assert_refused(code, out, journal, "mean or std does not match its codes")
    new = folder / "forged.passport.json"
    code, out = run(capsys, "replay", journal, "-o", new)
    assert code == 1, out
    assert "mean or std does not match" in out
    assert not new.exists()


def test_replay_never_writes_over_an_existing_passport(reports: Path,
                                                       capsys: pytest.CaptureFixture[str]
                                                       ) -> None:
    folder = reports / "A"
    passport = folder / f"{FAIL_UNIT}.passport.json"
    before = passport.read_bytes()
    code, out = run(capsys, "replay", folder / f"{FAIL_UNIT}.journal.jsonl", "-o", passport)
    assert code == 2, out
    assert "exists already" in out
    assert passport.read_bytes() == before


# --- 4: limits loosened ---------------------------------------------------------------------------


def loosen(text: str) -> str:
    assert "scale_error_ppm = 15000.0" in text
    return text.replace("scale_error_ppm = 15000.0", "scale_error_ppm = 40000.0", 1)


@pytest.mark.parametrize("rehash_spec", [False, True], ids=["text-only", "hashes-too"])
def test_a_limit_loosened_in_the_journal_s_spec_is_refused(
        rehash_spec: bool, reports: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from harness.station.accept import passport_for_journal

    folder = reports / "A"
    journal = folder / f"{FAIL_UNIT}.journal.jsonl"
    recs = records(journal)
    start = recs[0]
    start["spec"]["text"] = loosen(start["spec"]["text"])
    if rehash_spec:  # the text's hash recomputed wherever the start record names it
        digest = spec_from_text(start["spec"]["text"], "forged").sha256
        start["spec"]["sha256"] = start["hashes"]["product_spec"] = digest
    journal.write_bytes(rechain(recs))
    if rehash_spec:
        assert passport_for_journal(journal)["verdict"] == "PASS"  # the loosened limit holds
    code, out = verify(capsys, journal)
    assert_refused(code, out, journal, "signature", *([] if rehash_spec else ["spec"]))
    new = folder / "loosened.passport.json"
    code, out = run(capsys, "replay", journal, "-o", new)
    assert code == 1, out
    assert not new.exists()


def _loosen_limits(doc: dict[str, Any]) -> None:
    doc["spec"]["limits"]["scale_error_ppm"]["limit"] = 40000.0


def _loosen_text(doc: dict[str, Any]) -> None:
    doc["spec"]["text"] = loosen(doc["spec"]["text"])


def _loosen_consistently(doc: dict[str, Any]) -> None:
    parsed = spec_from_text(loosen(doc["spec"]["text"]), "forged")
    doc["spec"] = {**parsed.to_dict(), "text": parsed.text}
    doc["traceability"]["product_spec_sha256"] = parsed.sha256


@pytest.mark.parametrize(("edit", "reasons"), [
    (_loosen_limits, ("signature", "spec: the limits shown are not those")),
    (_loosen_text, ("signature", "spec: the SHA-256 of the embedded spec text")),
    (_loosen_consistently, ("signature",)),
], ids=["limits", "text", "text-limits-and-hashes"])
def test_a_limit_loosened_in_a_passport_s_spec_is_refused(
        edit: Any, reasons: tuple[str, ...], reports: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    path = reports / "A" / f"{FAIL_UNIT}.passport.json"
    doc = read_doc(path)
    edit(doc)
    write_doc(path, rehash(doc))
    code, out = verify(capsys, path)
    line = assert_refused(code, out, path, *reasons)
    if edit is _loosen_consistently:
        assert "spec:" not in line  # self-consistent: only the signature gives it away


# --- 5: verdicts and names ------------------------------------------------------------------------


def test_a_pass_that_a_failed_check_contradicts_is_refused(reports: Path,
                                                           capsys: pytest.CaptureFixture[str]
                                                           ) -> None:
    path = reports / "A" / f"{FAIL_UNIT}.passport.json"
    doc = read_doc(path)
    doc["verdict"] = "PASS"
    write_doc(path, rehash(doc))
    code, out = verify(capsys, path)
    assert_refused(code, out, path, "signature",
                   "verdict: verdict PASS contradicts failed check Y:scale_error_ppm")


def test_a_validly_signed_pass_that_a_failed_check_contradicts_names_the_verdict(
        sim_root: Path, tmp_path: Path) -> None:
    # the signature holds (a test station's own key): the verdict check alone must catch it
    priv, pub, _ = init_keys(tmp_path / "keys", STATION)
    doc = read_doc(sim_root / "A" / f"{FAIL_UNIT}.passport.json")
    doc["verdict"], doc["verdict_reason"] = "PASS", "every check passed"
    doc["station"] = {**doc["station"], "id": STATION, "simulated": False}
    path = tmp_path / "A" / f"{FAIL_UNIT}.passport.json"
    path.parent.mkdir()
    write_doc(path, seal(doc, load_signer(priv)))
    found = verify_passport(path, load_trust_store([pub]))
    assert found.code == 1
    assert found.problems == ["verdict: verdict PASS contradicts failed check "
                              "Y:scale_error_ppm"]
    # the control: the same document with its true verdict verifies
    doc["verdict"] = "FAIL"
    write_doc(path, seal(doc, load_signer(priv)))
    assert verify_passport(path, load_trust_store([pub])).code == OK


def test_a_passport_under_another_unit_s_name_or_in_another_lot_is_refused(
        reports: Path, capsys: pytest.CaptureFixture[str]) -> None:
    good = reports / "A" / f"{PASS_UNIT}.passport.json"
    as_other_unit = reports / "A" / f"{FAIL_UNIT}.passport.json"
    in_other_lot = reports / "B" / f"{PASS_UNIT}.passport.json"
    for target in (as_other_unit, in_other_lot):
        shutil.copyfile(good, target)
    code, out = verify(capsys, as_other_unit, in_other_lot)
    assert code == 1
    assert_refused(code, out, as_other_unit, "names: the file says unit SIM-0001")
    assert_refused(code, out, in_other_lot, "names: lot A, but the file is in folder B")
    assert "signature" not in out  # the signature is the station's: the names give it away


# --- 7: two writers of one journal ----------------------------------------------------------------


def test_a_second_writer_of_a_journal_is_refused(tmp_path: Path) -> None:
    priv, _, _ = init_keys(tmp_path / "keys", STATION)
    signer = load_signer(priv)
    start = {"unit": "U1", "lot": "L", "attempt": 1, "station": {}, "software": {},
             "hashes": {}, "plan": {}, "axes": {}, "spec": {}, "utc_ms": 0,
             "signing": {"key_id": signer.key_id, "simulated": False}}
    path = tmp_path / "U1.journal.jsonl"
    first = JournalWriter.create(path, start, signer)
    try:
        with pytest.raises(JournalBusy, match="being written by another process"):
            JournalWriter.resume(path, signer)
        first.append("event", kind="note", device="t", message="first writer", t_s=1.0)
    finally:
        first.close()
    second, _ = JournalWriter.resume(path, signer)  # free again once the first closed
    second.append("event", kind="note", device="t", message="second writer", t_s=2.0)
    second.close()
    assert [r["message"] for r in read_journal(path).of_type("event")] == \
        ["first writer", "second writer"]


def test_two_resumes_of_an_aborted_lot_under_different_lock_folders(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # the station lock is keyed by the lock folder: only the journal's own lock keeps them apart
    args = ["accept", "--sim", "--sim-units", "1", "--runs", "2", "--reports-dir",
            str(tmp_path), "--lot", "L", "--no-html"]
    code, out = run(capsys, *args, "--sim-fault", "interrupt@2:1")
    assert code == 2, out
    journal = tmp_path / "L" / f"{PASS_UNIT}.journal.jsonl"
    end = read_journal(journal).end
    assert end is not None and end["status"] == "aborted"
    env = {**os.environ,
           "PYTHONPATH": os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH"))
                                         if p)}
    procs = []
    for i in range(2):
        locks = tmp_path / f"locks-{i}"
        locks.mkdir()
        procs.append(subprocess.Popen(
            [sys.executable, "-m", "harness.cli", *args, "--resume", "--sim-time-scale", "200"],
            cwd=tmp_path, env={**env, "HARNESS_LOCK_DIR": str(locks)},
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True))
    outputs = [p.communicate(timeout=120)[0] for p in procs]
    codes = sorted(p.returncode for p in procs)
    assert codes == [0, 2], outputs
    refused = outputs[[p.returncode for p in procs].index(2)]
    assert "being written by another process" in refused or "nothing to resume" in refused, \
        refused
    resumes = [r for r in read_journal(journal).of_type("event") if r["kind"] == "resume"]
    assert len(resumes) == 1  # one run continued the journal
    code, out = verify(capsys, tmp_path / "L")
    assert code == 0, out
    assert read_doc(tmp_path / "L" / f"{PASS_UNIT}.resumed-1.passport.json")["verdict"] == "PASS"


# --- 8: files deleted or replaced -----------------------------------------------------------------


def test_a_deleted_journal_and_passport_are_missing_and_a_rerun_is_the_next_attempt(
        reports: Path, capsys: pytest.CaptureFixture[str]) -> None:
    folder = reports / "B"
    for kind in ("journal", "passport"):
        (folder / file_name(PASS_UNIT, 1, kind)).unlink()
    code, out = verify(capsys, folder)
    line = assert_refused(code, out, folder / MANIFEST_NAME,
                          f"missing: journal {PASS_UNIT}.journal.jsonl",
                          f"missing: passport {PASS_UNIT}.passport.json")
    assert code == 1, line
    code, out = run(capsys, "accept", "--sim", "--unit", PASS_UNIT, "--runs", "2",
                    "--reports-dir", reports, "--lot", "B", "--no-html", "--resume")
    assert code == 2, out
    assert "deleted?" in out and f"harness verify {folder}" in out
    # a retest is attempt 2 (the manifest remembers attempt 1), and the gap stays visible
    code, out = run(capsys, "accept", "--sim", "--unit", PASS_UNIT, "--runs", "2",
                    "--reports-dir", reports, "--lot", "B", "--no-html")
    assert code == 0, out
    assert not (folder / file_name(PASS_UNIT, 1, "passport")).exists()
    assert read_doc(folder / file_name(PASS_UNIT, 2, "passport"))["attempt"] == 2
    code, out = verify(capsys, folder)
    assert_refused(code, out, folder / MANIFEST_NAME,
                   f"missing: passport {PASS_UNIT}.passport.json")


def test_a_rerun_after_a_deleted_journal_is_attempt_2_and_attempt_1_stays(
        reports: Path, capsys: pytest.CaptureFixture[str]) -> None:
    folder = reports / "B"
    passport = folder / f"{PASS_UNIT}.passport.json"
    before = passport.read_bytes()
    (folder / f"{PASS_UNIT}.journal.jsonl").unlink()
    code, out = run(capsys, "accept", "--sim", "--unit", PASS_UNIT, "--runs", "2",
                    "--reports-dir", reports, "--lot", "B", "--no-html")
    assert code == 0, out
    assert passport.read_bytes() == before
    second = folder / f"{PASS_UNIT}.attempt-2.passport.json"
    assert read_doc(second)["attempt"] == 2
    code, out = verify(capsys, folder)
    assert code == 1
    assert_refused(code, out, folder / MANIFEST_NAME,
                   f"missing: journal {PASS_UNIT}.journal.jsonl of {PASS_UNIT} attempt 1")
    assert ": ok:" in line_of(out, second)
    assert ": ok:" in line_of(out, folder / f"{PASS_UNIT}.attempt-2.journal.jsonl")


def test_a_deleted_manifest_fails_the_lot(reports: Path, capsys: pytest.CaptureFixture[str]
                                          ) -> None:
    folder = reports / "A"
    (folder / MANIFEST_NAME).unlink()
    code, out = verify(capsys, folder)
    assert code == 1
    assert_refused(code, out, folder / MANIFEST_NAME, "missing: the lot has no manifest")


def test_a_passport_replaced_by_the_same_unit_s_from_another_lot(
        reports: Path, capsys: pytest.CaptureFixture[str]) -> None:
    target = reports / "A" / f"{PASS_UNIT}.passport.json"
    shutil.copyfile(reports / "B" / f"{PASS_UNIT}.passport.json", target)
    code, out = verify(capsys, reports / "A")
    assert code == 1
    assert_refused(code, out, target, "names: lot B, but the file is in folder A")
    assert_refused(code, out, reports / "A" / MANIFEST_NAME,
                   f"replaced: passport {PASS_UNIT}.passport.json")


# --- 9: another key -------------------------------------------------------------------------------


def test_replay_with_an_attacker_s_key_is_refused(reports: Path, tmp_path: Path,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    attacker = make_keys(capsys, tmp_path / "attacker", "mallory")
    journal = reports / "A" / f"{FAIL_UNIT}.journal.jsonl"
    new = tmp_path / "A" / f"{FAIL_UNIT}.passport.json"
    new.parent.mkdir()
    code, out = run(capsys, "replay", journal, "-o", new, "--key-file", attacker.private)
    assert code == 2, out
    assert f"--key-file: key {attacker.key_id}, but the journal was signed by" in out
    assert not new.exists()


def test_a_passport_re_signed_with_an_attacker_s_key_names_that_key(
        reports: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    attacker = make_keys(capsys, tmp_path / "attacker", "mallory")
    path = reports / "A" / f"{FAIL_UNIT}.passport.json"
    write_doc(path, seal(fail_to_pass(read_doc(path)), load_signer(attacker.private)))
    code, out = verify(capsys, path, keys=sim_pub(reports))
    assert code == 1
    assert_refused(code, out, path, f"signature: untrusted key id {attacker.key_id}")


def test_a_real_station_s_passport_re_signed_by_an_attacker_is_refused(
        real: Path, station: Keys, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = real / "B" / f"{PASS_UNIT}.passport.json"
    code, out = verify(capsys, path, keys=station.public)
    assert code == 0, out
    assert f"signed by {station.key_id} (station {STATION})" in line_of(out, path)
    attacker = make_keys(capsys, tmp_path / "attacker", "mallory")
    doc = read_doc(path)
    doc["axes"]["X"]["compensation"]["bias_mps2"] = 0.0
    write_doc(path, seal(doc, load_signer(attacker.private)))
    code, out = verify(capsys, path, keys=station.public)
    assert code == 1
    assert_refused(code, out, path, f"signature: untrusted key id {attacker.key_id}")


def test_a_planted_simulated_key_does_not_vouch_for_a_real_station_s_passport(
        real: Path, station: Keys, capsys: pytest.CaptureFixture[str]) -> None:
    # the reports root trusts its own simulated key: one the attacker puts there is trusted,
    # but only for simulated passports, and a real station's passport is not one
    priv, _, planted = init_keys(sim_key_dir(real), "sim", simulated=True)
    path = real / "B" / f"{PASS_UNIT}.passport.json"
    doc = read_doc(path)
    doc["station"]["id"] = "sim"  # the planted key's station, the passport still not simulated
    write_doc(path, seal(doc, load_signer(priv, simulated=True)))
    code, out = verify(capsys, path, keys=station.public)
    assert code == 1
    assert_refused(code, out, path, f"signature: key {planted} is the simulated station's, "
                   "the file is not simulated")


# --- 10: no secret needed -------------------------------------------------------------------------


def _copy_lot_and_public_key(lot: Path, public: Path, dest: Path) -> tuple[Path, Path]:
    shutil.copytree(lot, dest / lot.name)
    (dest / "keys").mkdir()
    shutil.copyfile(public, dest / "keys" / public.name)
    assert not [p for p in dest.rglob("*") if p.suffix == ".key"]
    return dest / lot.name, dest / "keys" / public.name


def test_a_simulated_lot_verifies_with_its_public_key_alone(
        sim_root: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    lot, pub = _copy_lot_and_public_key(sim_root / "A", sim_pub(sim_root), tmp_path)
    code, out = verify(capsys, lot, keys=pub)
    assert code == 0, out
    assert out.count(": ok:") == 5
    code, out = verify(capsys, lot)  # no key, nothing beside the lot: nothing is trusted
    assert code == 1 and ": ok:" not in out, out


def test_a_real_station_s_lot_verifies_with_its_public_key_alone(
        real: Path, station: Keys, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    lot, pub = _copy_lot_and_public_key(real / "B", station.public, tmp_path / "fresh")
    code, out = verify(capsys, lot, keys=pub)
    assert code == 0, out
    assert out.count(f"{station.key_id} (station {STATION})") == 4


# --- forgeries that verified when these tests were written ----------------------------------------


def test_a_real_lot_s_manifest_rewritten_with_a_planted_simulated_key_is_refused(
        real: Path, station: Keys, capsys: pytest.CaptureFixture[str]) -> None:
    folder = real / "B"
    # the attacker hides a unit: its files deleted, the manifest written anew, signed with a
    # key they put where the reports root keeps its simulated station's key
    for kind in ("journal", "passport"):
        (folder / file_name(FAIL_UNIT, 1, kind)).unlink()
    (folder / MANIFEST_NAME).unlink()
    priv, _, planted = init_keys(sim_key_dir(real), "sim", simulated=True)
    writer = ManifestWriter(folder, load_signer(priv, simulated=True))
    passport = folder / f"{PASS_UNIT}.passport.json"
    writer.append("started", unit=PASS_UNIT, attempt=1, journal=f"{PASS_UNIT}.journal.jsonl")
    writer.append("sealed", unit=PASS_UNIT, attempt=1, passport=passport.name,
                  passport_sha256=file_sha256(passport), verdict="PASS")
    assert {line["key_id"] for line in read_manifest(folder).lines} == {planted}
    code, out = verify(capsys, folder, keys=station.public)
    assert_refused(code, out, folder / MANIFEST_NAME)


def test_a_failing_unit_s_journal_cut_after_a_signature_fails_its_lot(
        reports: Path, capsys: pytest.CaptureFixture[str]) -> None:
    folder = reports / "A"
    journal = folder / f"{FAIL_UNIT}.journal.jsonl"
    lines = journal.read_bytes().splitlines(keepends=True)
    sigs = [i for i, line in enumerate(lines) if json.loads(line)["type"] == "sig"]
    journal.write_bytes(b"".join(lines[:sigs[len(sigs) // 2] + 1]))  # half the evidence gone
    passport = read_doc(folder / f"{FAIL_UNIT}.passport.json")
    assert passport["traceability"]["journal_sha256"] != file_sha256(journal)
    code, out = verify(capsys, folder)
    assert code == 1, out
    assert ": ok:" not in line_of(out, journal) + line_of(out, folder / MANIFEST_NAME)


# --- properties over the position of the change ---------------------------------------------------


@dataclass(frozen=True)
class Scratch:
    """Lot B copied three times (passport, journal and manifest properties), the trust store,
    and the originals the properties edit."""

    trust: TrustStore
    passport: Path
    passport_bytes: bytes
    passport_doc: dict[str, Any]
    passport_leaves: list[LeafPath]
    journal: Path
    journal_records: list[dict[str, Any]]
    journal_leaves: list[list[LeafPath]]
    lot: Path
    manifest_lines: list[dict[str, Any]]


@pytest.fixture(scope="module")
def scratch(sim_root: Path, tmp_path_factory: pytest.TempPathFactory) -> Scratch:
    base = tmp_path_factory.mktemp("scratch")
    for name in ("p", "j", "m"):
        shutil.copytree(sim_root / "B", base / name / "B")
    trust = load_trust_store([sim_pub(sim_root)])
    passport = base / "p" / "B" / f"{PASS_UNIT}.passport.json"
    journal = base / "j" / "B" / f"{PASS_UNIT}.journal.jsonl"
    doc = read_doc(passport)
    recs = records(journal)
    assert verify_passport(passport, trust).code == OK
    assert verify_journal(journal, trust).code == OK
    assert all(f.code == OK for f in verify_lot(base / "m" / "B", trust))
    return Scratch(
        trust=trust, passport=passport, passport_bytes=passport.read_bytes(), passport_doc=doc,
        passport_leaves=[p for p in leaves(doc) if p != ("seal", "sha256")],
        journal=journal, journal_records=recs,
        journal_leaves=[[p for p in leaves(r) if p[0] not in ("seq", "prev")] for r in recs],
        lot=base / "m" / "B", manifest_lines=list(read_manifest(base / "m" / "B").lines))


@PROPERTY
@given(data=st.data())
def test_any_byte_changed_in_a_passport_fails_verify(scratch: Scratch, data: st.DataObject
                                                     ) -> None:
    raw = bytearray(scratch.passport_bytes)
    pos = data.draw(st.integers(0, len(raw) - 1), label="position")
    raw[pos] = (raw[pos] + data.draw(st.integers(1, 255), label="delta")) % 256
    scratch.passport.write_bytes(bytes(raw))
    found = verify_passport(scratch.passport, scratch.trust)
    assert found.code != OK and ": ok:" not in found.line()


@PROPERTY
@given(data=st.data())
def test_any_leaf_changed_in_a_passport_with_its_digest_recomputed_fails_verify(
        scratch: Scratch, data: st.DataObject) -> None:
    at = data.draw(st.sampled_from(scratch.passport_leaves), label="leaf")
    doc = copy.deepcopy(scratch.passport_doc)
    change_leaf(doc, at)
    write_doc(scratch.passport, rehash(doc))
    found = verify_passport(scratch.passport, scratch.trust)
    assert found.code != OK, (at, get(scratch.passport_doc, at))


@PROPERTY
@given(data=st.data())
def test_any_leaf_changed_in_a_journal_with_its_chain_recomputed_fails_verify(
        scratch: Scratch, data: st.DataObject) -> None:
    i = data.draw(st.integers(0, len(scratch.journal_records) - 1), label="record")
    at = data.draw(st.sampled_from(scratch.journal_leaves[i]), label="leaf")
    recs = list(scratch.journal_records)
    recs[i] = copy.deepcopy(recs[i])
    change_leaf(recs[i], at)
    scratch.journal.write_bytes(rechain(recs))
    found = verify_journal(scratch.journal, scratch.trust)
    assert found.code != OK, (i, at)


def _manifest_edits(lines: list[dict[str, Any]], op: str, i: int, at: LeafPath | None
                    ) -> list[dict[str, Any]]:
    out = copy.deepcopy(lines)
    if op == "drop":
        del out[i]
    elif op == "duplicate":
        out.insert(i + 1, copy.deepcopy(out[i]))
    else:
        assert at is not None
        change_leaf(out[i], at)
    return out


@PROPERTY
@given(data=st.data(), op=st.sampled_from(["drop", "duplicate", "edit"]), chain=st.booleans())
def test_any_manifest_line_dropped_duplicated_or_edited_fails_the_lot(
        scratch: Scratch, data: st.DataObject, op: str, chain: bool) -> None:
    lines = scratch.manifest_lines
    i = data.draw(st.integers(0, len(lines) - 1), label="line")
    at = None
    if op == "edit":
        keep = ("seq", "prev") if chain else ()
        at = data.draw(st.sampled_from([p for p in leaves(lines[i]) if p[0] not in keep]),
                       label="leaf")
    edited = _manifest_edits(lines, op, i, at)
    data_bytes = rechain_manifest(edited) if chain else \
        b"".join(canonical_bytes(line) + b"\n" for line in edited)
    (scratch.lot / MANIFEST_NAME).write_bytes(data_bytes)
    manifest = verify_lot(scratch.lot, scratch.trust)[-1]
    assert manifest.path.name == MANIFEST_NAME
    assert manifest.code != OK, (op, i, at, chain)


def test_the_scratch_lot_s_own_manifest_still_verifies(scratch: Scratch) -> None:
    # the control for the manifest property: its lines written back unchanged are ok
    (scratch.lot / MANIFEST_NAME).write_bytes(rechain_manifest(scratch.manifest_lines))
    assert all(f.code == OK for f in verify_lot(scratch.lot, scratch.trust))
