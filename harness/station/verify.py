"""What a verifier can establish about passports, journals and lot folders with public keys only.

A passport is ok when every one of these holds, and each failure is named:

- *form*: canonical JSON byte for byte, its digest holds, the shipped schema validates it;
- *signature*: valid under a key of the trust store (never a key the file carries), the key's
  station is the passport's station, the signing time lies within the key's validity, and a
  simulated station's key vouches for simulated passports only;
- *names*: unit, attempt and lot match the file name and the folder;
- *verdict*: the verdict is what the passport's own checks allow (:func:`verdict_from_checks`);
- *spec*: the SHA-256 of the embedded product spec text is the spec hash it claims, and the
  limits it shows are that text's.

A journal is ok when its chain, schema and means hold, every record is covered by a signature
of its station's trusted key, the spec text matches its hash, and its names match. A lot
folder is ok when its manifest's chain and signatures hold, every attempt it lists has its
files (a passport with the digest recorded), no passport or journal is missing from it, and
every file verifies.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from harness.core.errors import HarnessError
from harness.station.attempts import file_name, parse_file_name
from harness.station.canonical import file_sha256, sha256_hex
from harness.station.journal import Journal, JournalError, parse_journal, read_journal
from harness.station.keys import PublicKey, TrustStore, sim_trust
from harness.station.manifest import MANIFEST_NAME, ManifestError, read_manifest, signed_bytes
from harness.station.seal import SealState, read_passport_file, signed_message

OK, FAILED, UNREADABLE = 0, 1, 2


@dataclass
class Finding:
    """One file's verification: ``code`` 0 ok, 1 a check failed, 2 unreadable."""

    path: Path
    code: int = OK
    problems: list[str] = field(default_factory=list)
    #: what holds, for the ok line ("signed by ed25519:… (station ST-1)")
    summary: str = ""
    simulated: bool = False

    def fail(self, what: str, code: int = FAILED) -> None:
        self.problems.append(what)
        self.code = max(self.code, code)

    def line(self) -> str:
        if self.code == OK:
            return f"{self.path}: ok: {self.summary}"
        label = "UNREADABLE" if self.code == UNREADABLE else "FAILED"
        return f"{self.path}: {label}: {'; '.join(self.problems)}"


def _obj(doc: Any, name: str) -> dict[str, Any]:
    value = doc.get(name) if isinstance(doc, dict) else None
    return value if isinstance(value, dict) else {}


def _trust_for(path: Path, trust: TrustStore) -> TrustStore:
    return trust.merged(sim_trust(path))


def _key_problem(key: PublicKey | None, key_id: Any, station_id: Any, simulated: bool,
                 t_ms: int) -> str | None:
    if key is None:
        return f"signature: untrusted key id {str(key_id)[:40]} (not in the trust store)"
    if key.station_id != station_id:
        return (f"signature: key {key.key_id} belongs to station {key.station_id}, the file "
                f"says {str(station_id)[:40]}")
    if key.simulated != simulated:
        return (f"signature: key {key.key_id} is the simulated station's, the file is not "
                "simulated" if key.simulated else
                f"signature: key {key.key_id} is a real station's, the file says simulated")
    valid = key.valid_at(t_ms)
    return None if valid is None else f"signature: {valid}"


def _names(found: Finding, path: Path, unit: Any, lot: Any, attempt: Any, kind: str,
           resumed: Any = 0) -> None:
    parsed = parse_file_name(path.name)
    if parsed is None or parsed.kind != kind:
        found.fail(f"names: file name {path.name!r} is not a <unit>[.attempt-N] {kind} name")
    elif parsed.unit != unit or parsed.attempt != attempt or parsed.resumed != resumed:
        expected = file_name(str(unit), attempt if type(attempt) is int else 1, kind,
                             resumed if type(resumed) is int else 0)
        found.fail(f"names: the file says unit {str(unit)[:40]} attempt {attempt}"
                   + (f" resumed {resumed}" if resumed else "")
                   + f", its name is {path.name} (expected {expected})")
    folder = path.resolve().parent.name
    if folder != lot:
        found.fail(f"names: lot {str(lot)[:40]}, but the file is in folder {folder}")


def verify_passport(path: Path, trust: TrustStore) -> Finding:
    from harness.station.config import spec_from_text
    from harness.station.passport import verdict_from_checks
    from harness.station.schema import validate_passport

    found = Finding(path)
    check, doc = read_passport_file(path)
    if check.state is SealState.UNREADABLE:
        found.fail(check.message, UNREADABLE)
        return found
    if check.state is SealState.ALTERED:
        found.fail(f"form: {check.message}")
        if not isinstance(doc, dict) or not isinstance(doc.get("seal"), dict):
            return found
    else:
        problem = validate_passport(doc)
        if problem is not None:
            found.fail(f"not a valid passport: {problem}", UNREADABLE)
            return found
    seal = doc["seal"]
    station = _obj(doc, "station")
    simulated = bool(station.get("simulated", False))
    found.simulated = simulated
    key = _trust_for(path, trust).get(seal.get("key_id"))
    signed_ms = seal.get("signed_utc_ms")
    problem = _key_problem(key, seal.get("key_id"), station.get("id"), simulated,
                           signed_ms if type(signed_ms) is int else 0)
    if problem is None and key is not None and not key.verifies(seal.get("signature"),
                                                                signed_message(doc)):
        problem = f"signature: does not verify under key {key.key_id} (altered after signing)"
    if problem is not None:
        found.fail(problem)
    _names(found, path, doc.get("unit"), doc.get("lot"), doc.get("attempt"), "passport",
           doc.get("resumed"))
    wrong = verdict_from_checks(doc)
    if wrong is not None:
        found.fail(f"verdict: {wrong}")
    spec = _obj(doc, "spec")
    trace = _obj(doc, "traceability")
    try:
        parsed = spec_from_text(str(spec.get("text")), "the passport's product spec")
    except HarnessError:
        found.fail("spec: the embedded product spec text does not parse")
    else:
        if not (parsed.sha256 == spec.get("sha256") == trace.get("product_spec_sha256")):
            found.fail("spec: the SHA-256 of the embedded spec text is not the spec hash the "
                       "passport claims")
        elif {**parsed.to_dict(), "text": parsed.text} != spec:
            found.fail("spec: the limits shown are not those of the embedded spec text")
    if found.code == OK and key is not None:
        what = "simulated station" if simulated else "station"
        found.summary = (f"{doc['verdict']}, signed by {key.key_id} ({what} {key.station_id}); "
                         "unit, lot, verdict and spec hash hold")
    return found


def check_journal_signatures(journal: Journal, trust: TrustStore) -> list[str]:
    """Problems with a journal's signatures (none: every record is signed by its station's
    trusted key)."""
    start = journal.start
    signing = _obj(start, "signing")
    key_id = signing.get("key_id")
    station = _obj(start, "station")
    simulated = bool(station.get("simulated", False))
    key = trust.get(key_id)
    utc = start.get("utc_ms")
    problem = _key_problem(key, key_id, station.get("id"), simulated,
                           utc if type(utc) is int else 0)
    if problem is not None:
        return [problem]
    assert key is not None
    for sig in journal.signatures:
        if sig.key_id != key_id:
            return [f"signature: line {sig.line} signed by key {sig.key_id[:40]}, the journal "
                    f"by {key_id}"]
        if sig.head not in sig.heads or not key.verifies(sig.signature, sig.message):
            return [f"signature: line {sig.line} does not verify under key {key.key_id} "
                    "(records before it altered)"]
    if not journal.signatures:
        return ["signature: the journal has no signature"]
    if journal.unsigned:
        return [f"signature: the last {journal.unsigned} records are not signed (written by a "
                "run killed before its sync; --resume drops them)"]
    return []


def verify_journal(path: Path, trust: TrustStore) -> Finding:
    from harness.station.passport import spec_from_journal

    found = Finding(path)
    try:
        journal = read_journal(path)
    except JournalError as exc:
        what = str(exc).removeprefix(f"{path}: ")
        if exc.line == 0:  # the file could not be read at all
            found.fail(what.removeprefix("line 0: "), UNREADABLE)
        else:
            found.fail(what)
        return found
    start = journal.start
    for problem in check_journal_signatures(journal, _trust_for(path, trust)):
        found.fail(problem)
    _names(found, path, start.get("unit"), start.get("lot"), start.get("attempt"), "journal")
    try:
        spec_from_journal(journal)
    except JournalError as exc:
        found.fail(f"spec: {str(exc).split(': line 1: ', 1)[-1]}")
    station = _obj(start, "station")
    found.simulated = bool(station.get("simulated", False))
    if found.code == OK:
        end = journal.end
        state = "interrupted" if end is None else f"ended {end['status']}"
        what = "simulated station" if found.simulated else "station"
        found.summary = (f"journal {state}, {len(journal.records)} records, every one signed "
                         f"by {start['signing']['key_id']} ({what} {station.get('id')}); "
                         "chain, means and spec hash hold")
    return found


def verify_lot(folder: Path, trust: TrustStore) -> list[Finding]:
    """Every passport and journal of a lot folder, and the manifest that lists them."""
    trust = _trust_for(folder, trust)
    mpath = folder / MANIFEST_NAME
    found = Finding(mpath)
    files = sorted(p for p in folder.iterdir()
                   if (f := parse_file_name(p.name)) is not None and f.kind != "html")
    findings = [verify_passport(p, trust) if p.name.endswith(".passport.json")
                else verify_journal(p, trust) for p in files]
    try:
        manifest = read_manifest(folder)
    except ManifestError as exc:
        found.fail(str(exc).removeprefix(f"{mpath}: "))
        return [*findings, found]
    if not manifest.lines:
        found.fail("missing: the lot has no manifest of its attempts" if files
                   else "missing: no manifest, no passport, no journal")
        return [*findings, found]
    for i, line in enumerate(manifest.lines, start=1):
        key = trust.get(line["key_id"])
        if key is None:
            found.fail(f"line {i}: untrusted key id {str(line['key_id'])[:40]}")
            break
        if not key.verifies(line.get("signature"), signed_bytes(line)):
            found.fail(f"line {i}: signature does not verify under key {key.key_id}")
            break
        utc = line.get("utc_ms")
        valid = key.valid_at(utc if type(utc) is int else 0)
        if valid is not None:
            found.fail(f"line {i}: {valid}")
            break
        # a line counts only under the key that signed the attempt's own file: another
        # trusted key (a planted simulated one, another station's) cannot rewrite the list
        name = str(line["journal"] if line["event"] == "started" else line["passport"])
        owner = _signing_key_of(folder / name)
        if owner is not None and owner != key.key_id:
            found.fail(f"line {i}: signed by key {key.key_id}, but {name} by {owner}")
            break
    listed: set[str] = set()
    for (unit, attempt), line in manifest.started().items():
        listed.add(str(line["journal"]))
        if not (folder / str(line["journal"])).exists():
            found.fail(f"missing: journal {line['journal']} of {unit} attempt {attempt}")
    for name, line in manifest.sealed().items():
        unit, attempt = line["unit"], line["attempt"]
        listed.add(name)
        path = folder / name
        if not path.exists():
            found.fail(f"missing: passport {name} of {unit} attempt {attempt} "
                       f"({line['verdict']})")
        elif file_sha256(path) != line["passport_sha256"]:
            found.fail(f"replaced: passport {name} is not the one sealed for {unit} attempt "
                       f"{attempt}")
        else:
            journal = folder / file_name(unit, attempt, "journal")
            claimed = _obj(_read_json(path), "traceability")
            if journal.exists() and not _computed_from(journal, claimed):
                why = (f"changed: journal {journal.name} is not the one passport {name} was "
                       "computed from (cut or edited after sealing)")
                found.fail(why)
                for other in findings:
                    if other.path == journal:
                        other.fail(why)
    for p in files:
        if p.name not in listed:
            found.fail(f"unlisted: {p.name} is not in the lot's manifest")
    if found.code == OK:
        current = manifest.current()
        n_attempts = len({(e["unit"], e["attempt"]) for e in manifest.lines})
        found.summary = (f"{n_attempts} attempts of {len(current)} sealed units, every file "
                         "present and listed, every line signed")
    return [*findings, found]


def _computed_from(journal: Path, trace: dict[str, Any]) -> bool:
    """Whether ``journal`` begins with the journal a passport was computed from: the bytes up to
    the signature that covers its ``journal_records`` records hash to its ``journal_sha256``
    (a resumed journal grows on after its earlier passports)."""
    records, claimed = trace.get("journal_records"), trace.get("journal_sha256")
    if type(records) is not int or not isinstance(claimed, str):
        return False
    try:
        data = journal.read_bytes()
        parsed = parse_journal(str(journal), data, allow_torn_tail=True)
    except (OSError, JournalError):
        return False
    return any(sha256_hex(data[:sig.end]) == claimed
               for sig in parsed.signatures if sig.covers == records)


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_bytes())
    except (OSError, ValueError, RecursionError):
        return None


def _signing_key_of(path: Path) -> str | None:
    """The key id a journal's start record or a passport's seal names (None: unreadable)."""
    try:
        with open(path, "rb") as fh:
            first = fh.readline() if path.name.endswith(".jsonl") else fh.read()
        doc = json.loads(first)
    except (OSError, ValueError, RecursionError):
        return None
    key = _obj(doc, "signing" if path.name.endswith(".jsonl") else "seal").get("key_id")
    return key if isinstance(key, str) else None


def verify_paths(paths: list[Path], trust: TrustStore) -> list[Finding]:
    """Files by kind (passport, journal), folders as lot folders; a reports root (a folder of
    lot folders, no manifest of its own) as each of its lots."""
    out: list[Finding] = []
    for p in paths:
        lots = sorted(d for d in p.iterdir() if (d / MANIFEST_NAME).is_file()) \
            if p.is_dir() and not (p / MANIFEST_NAME).exists() else []
        if lots and not any(parse_file_name(f.name) for f in p.iterdir()):
            for lot in lots:
                out += verify_lot(lot, trust)
        elif p.is_dir():
            out += verify_lot(p, trust)
        elif _looks_like_journal(p):
            out.append(verify_journal(p, trust))
        else:
            out.append(verify_passport(p, trust))
    return out


def _looks_like_journal(path: Path) -> bool:
    if path.name.endswith(".jsonl"):
        return True
    try:
        with open(path, "rb") as fh:
            first = fh.readline(1 << 20)
        rec = json.loads(first.decode("utf-8"))
    except (OSError, ValueError, RecursionError):
        return False
    return isinstance(rec, dict) and "seq" in rec and "prev" in rec and "type" in rec
