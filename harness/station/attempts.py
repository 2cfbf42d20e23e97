"""Every acceptance of a unit is an attempt with files of its own in the lot folder.

The first attempt keeps the plain names (``<unit>.journal.jsonl``, ``<unit>.passport.json``,
``<unit>.html``); a retest's files add its number (``<unit>.attempt-2.passport.json``, …). An
attempt that ``--resume`` continued gets a passport (and page) per continuation beside the
earlier ones: ``<unit>[.attempt-N].resumed-K.passport.json``, K the resume events in its
journal (the passport's ``resumed``). So the harness never replaces or deletes a sealed
passport: a retest is a new attempt, a resume a new passport of the same attempt, and the lot's
manifest (:mod:`harness.station.manifest`) lists them all.
"""

from __future__ import annotations

import json
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from harness.core.errors import InputError
from harness.station.config import NAME_PATTERN
from harness.station.journal import Journal, JournalError, read_journal
from harness.station.keys import Signer
from harness.station.manifest import ManifestError, ManifestWriter, read_manifest

KINDS = {"journal": "journal.jsonl", "passport": "passport.json", "html": "html"}
_NUMBER = "[1-9][0-9]{0,5}"
_FILE = re.compile(rf"(?P<unit>{NAME_PATTERN.pattern})(?:\.attempt-(?P<n>{_NUMBER}))?"
                   rf"(?:\.resumed-(?P<k>{_NUMBER}))?"
                   r"\.(?P<kind>journal\.jsonl|passport\.json|html)")


def file_name(unit: str, attempt: int, kind: str, resumed: int = 0) -> str:
    """``<unit>[.attempt-N][.resumed-K].<kind>``; a journal is one per attempt (no K)."""
    suffix = "" if attempt == 1 else f".attempt-{attempt}"
    if resumed and kind != "journal":
        suffix += f".resumed-{resumed}"
    return f"{unit}{suffix}.{KINDS[kind]}"


@dataclass(frozen=True)
class AttemptFile:
    unit: str
    attempt: int
    kind: str
    resumed: int = 0


def parse_file_name(name: str) -> AttemptFile | None:
    """Unit, attempt, resumption and kind of a lot folder's file name; None for other names
    (and for ``.attempt-1.`` or a journal's ``.resumed-K.``, which the harness never writes)."""
    m = _FILE.fullmatch(name)
    if m is None or m["n"] == "1" or (m["k"] and m["kind"] == "journal.jsonl"):
        return None
    kind = {v: k for k, v in KINDS.items()}[m["kind"]]
    return AttemptFile(m["unit"], int(m["n"] or 1), kind, int(m["k"] or 0))


@dataclass(frozen=True)
class UnitPaths:
    """Where one attempt of a unit goes: ``<reports>/<lot>/<unit>[.attempt-N].journal.jsonl``,
    and the passport and page of its state after ``resumed`` resumptions."""

    folder: Path
    unit: str
    attempt: int = 1
    resumed: int = 0

    @property
    def journal(self) -> Path:
        return self.folder / file_name(self.unit, self.attempt, "journal")

    @property
    def passport(self) -> Path:
        return self.folder / file_name(self.unit, self.attempt, "passport", self.resumed)

    @property
    def html(self) -> Path:
        return self.folder / file_name(self.unit, self.attempt, "html", self.resumed)


def passports_of(folder: Path, unit: str, attempt: int) -> dict[int, Path]:
    """The sealed passports of one attempt by resumption count."""
    out: dict[int, Path] = {}
    for p in folder.glob(f"{unit}.*passport.json"):
        f = parse_file_name(p.name)
        if f is not None and f.unit == unit and f.attempt == attempt and f.kind == "passport":
            out[f.resumed] = p
    return out


def resumptions(journal: Journal) -> int:
    """Resume events among a journal's signed records (what its next passport is named by)."""
    covered = journal.records[:journal.signatures[-1].covers] if journal.signatures else ()
    return sum(1 for r in covered if r["type"] == "event" and r.get("kind") == "resume")


def attempts_on_disk(folder: Path, unit: str) -> dict[int, set[str]]:
    """Attempt number → kinds of file present for ``unit`` in ``folder``."""
    found: dict[int, set[str]] = {}
    if not folder.is_dir():
        return found
    for p in folder.glob(f"{unit}.*"):
        f = parse_file_name(p.name)
        if f is not None and f.unit == unit:
            found.setdefault(f.attempt, set()).add(f.kind)
    return found


def latest_attempt(folder: Path, unit: str, recorded: int = 0) -> int:
    """The highest attempt of ``unit`` on disk or in the manifest (``recorded``); 0: none."""
    return max([recorded, *attempts_on_disk(folder, unit)])


@dataclass(frozen=True)
class UnitStart:
    """Where a unit of the plate begins: its attempt and what is to be done with it."""

    paths: UnitPaths
    #: "new" (a first attempt or a retest), "resume" (continue the journal), "seal" (the
    #: journal ended complete but its passport was never written)
    action: str


def plan_unit(folder: Path, lot: str, unit: str, resume: bool, recorded: int = 0) -> UnitStart:
    """Which attempt of ``unit`` this acceptance writes, from the lot's files and manifest
    (``recorded``: its highest attempt there). InputError, naming the command that does it,
    when the request cannot be done.

    The latest attempt's journal says where it stands: sealed for good (complete, or a PASS or
    FAIL passport): a rerun is the next attempt, ``--resume`` has nothing to do; sealed
    INCOMPLETE or ERROR at its current state: ``--resume`` continues it (a new passport of the
    same attempt), a rerun starts the next attempt; not sealed at its current state (killed):
    ``--resume`` continues it, or seals a journal that ended complete."""
    latest = latest_attempt(folder, unit, recorded)
    retest = UnitStart(UnitPaths(folder, unit, latest + 1), "new")
    if latest == 0:
        return retest
    journal_path = UnitPaths(folder, unit, latest).journal
    sealed = passports_of(folder, unit, latest)
    if not journal_path.exists():  # listed in the manifest, or its journal gone
        if resume:
            what = "no journal" if sealed else "neither journal nor passport"
            raise InputError(f"--resume: attempt {latest} of {unit} in lot {lot} has {what} "
                             f"(deleted?); nothing to resume; `harness verify {folder}` shows "
                             "what is missing")
        # the retest is the next attempt: the manifest keeps the missing one's number, and
        # harness verify reports its files missing
        return retest
    try:
        journal = read_journal(journal_path, allow_torn_tail=True)
    except JournalError as exc:
        raise InputError(f"--lot {lot}: attempt {latest} of {unit}: {exc}; a journal that does "
                         "not verify is neither continued nor sealed (`harness verify` says "
                         "why); use another --lot") from None
    complete = bool(journal.signatures) and journal.unsigned == 0 and \
        journal.end is not None and journal.end["status"] == "complete"
    k = resumptions(journal)
    if k in sealed:  # this state of the journal has its passport
        verdict = _verdict_of(sealed[k])
        if not resume:
            return retest
        if complete or verdict in ("PASS", "FAIL"):
            raise InputError(f"--resume: attempt {latest} of {unit} in lot {lot} is sealed "
                             f"{verdict} ({sealed[k].name}); nothing to resume (without "
                             f"--resume the unit is retested as attempt {latest + 1})")
        return UnitStart(UnitPaths(folder, unit, latest, k + 1), "resume")
    if not resume:
        what = "is complete but its passport was never sealed" if complete else \
            "was interrupted"
        verb = "seals it" if complete else "continues it"
        raise InputError(f"--lot {lot}: attempt {latest} of {unit} {what} "
                         f"({journal_path.name}); `harness accept ... --lot {lot} --resume` "
                         f"{verb}, or use another --lot")
    if complete:
        return UnitStart(UnitPaths(folder, unit, latest, k), "seal")
    return UnitStart(UnitPaths(folder, unit, latest, k + 1), "resume")


def _verdict_of(passport: Path) -> str:
    try:
        doc = json.loads(passport.read_bytes())
    except (OSError, ValueError, RecursionError):
        doc = None
    verdict = doc.get("verdict") if isinstance(doc, dict) else None
    return verdict if isinstance(verdict, str) else "(unreadable)"


def plan_plate(folder: Path, lot: str, units: Sequence[str], resume: bool
               ) -> dict[str, UnitStart]:
    """Each unit's attempt and action (:func:`plan_unit`) in the lot folder ``folder``, the
    lot's manifest consulted."""
    try:
        manifest = read_manifest(folder)
    except ManifestError as exc:
        raise InputError(f"{exc}; `harness verify {folder}` says what is wrong") from None
    starts = {u: plan_unit(folder, lot, u, resume, manifest.latest(u)) for u in units}
    if resume and all(s.action == "new" for s in starts.values()):
        raise InputError(f"--resume: lot {lot} in {folder.parent} holds no journal of "
                         f"{', '.join(units)}; nothing to continue")
    return starts


def reconcile_manifest(folder: Path, units: Sequence[str], signer: Signer) -> list[str]:
    """Lines a kill left out of the lot's manifest, appended: a journal created or a passport
    written just before the kill, whose ``started`` or ``sealed`` line never followed. Only
    files this station's own key signed are listed (anything else stays unlisted, and
    ``harness verify`` says so). Returns what was added, one phrase each."""
    from harness.station.canonical import file_sha256
    from harness.station.seal import read_passport_file, signed_message

    manifest = read_manifest(folder)
    started, sealed = manifest.started(), manifest.sealed()
    writer = ManifestWriter(folder, signer)
    added: list[str] = []
    for unit in units:
        for attempt in sorted(attempts_on_disk(folder, unit)):
            paths = UnitPaths(folder, unit, attempt)
            if (unit, attempt) not in started and paths.journal.exists():
                try:
                    journal = read_journal(paths.journal, allow_torn_tail=True)
                except JournalError:
                    continue
                if journal.start.get("signing", {}).get("key_id") == signer.key_id and \
                        journal.signatures and signer.verifies(
                            journal.signatures[0].signature,
                            journal.signatures[0].message):
                    writer.append("started", unit=unit, attempt=attempt,
                                  journal=paths.journal.name)
                    added.append(f"{paths.journal.name} started")
            for k, passport in sorted(passports_of(folder, unit, attempt).items()):
                if passport.name in sealed:
                    continue
                check, doc = read_passport_file(passport)
                if doc is None or check.state.value != "ok":
                    continue
                seal = doc["seal"]
                if seal.get("key_id") != signer.key_id or not signer.verifies(
                        seal.get("signature"), signed_message(doc)) or \
                        doc.get("unit") != unit or doc.get("attempt") != attempt or \
                        doc.get("resumed") != k:
                    continue
                writer.append("sealed", unit=unit, attempt=attempt, passport=passport.name,
                              passport_sha256=file_sha256(passport),
                              verdict=doc.get("verdict"))
                added.append(f"{passport.name} sealed")
    return added
