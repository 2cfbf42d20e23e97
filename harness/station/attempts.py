"""Every acceptance of a unit is an attempt with files of its own in the lot folder.

The first attempt keeps the plain names (``<unit>.journal.jsonl``, ``<unit>.passport.json``,
``<unit>.html``); a retest's files add its number (``<unit>.attempt-2.passport.json``, …). The
harness never replaces or deletes a sealed passport: a retest is a new attempt, and the lot's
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
from harness.station.journal import JournalError, head_message, read_journal
from harness.station.keys import Signer
from harness.station.manifest import ManifestError, ManifestWriter, read_manifest

KINDS = {"journal": "journal.jsonl", "passport": "passport.json", "html": "html"}
_FILE = re.compile(rf"(?P<unit>{NAME_PATTERN.pattern})(?:\.attempt-(?P<n>[1-9][0-9]{{0,5}}))?"
                   r"\.(?P<kind>journal\.jsonl|passport\.json|html)")


def file_name(unit: str, attempt: int, kind: str) -> str:
    suffix = "" if attempt == 1 else f".attempt-{attempt}"
    return f"{unit}{suffix}.{KINDS[kind]}"


@dataclass(frozen=True)
class AttemptFile:
    unit: str
    attempt: int
    kind: str


def parse_file_name(name: str) -> AttemptFile | None:
    """Unit, attempt and kind of a lot folder's file name; None for other names (and for
    ``<unit>.attempt-1.…``, which the first attempt never has)."""
    m = _FILE.fullmatch(name)
    if m is None or m["n"] == "1":
        return None
    kind = {v: k for k, v in KINDS.items()}[m["kind"]]
    return AttemptFile(m["unit"], int(m["n"] or 1), kind)


@dataclass(frozen=True)
class UnitPaths:
    """Where one attempt of a unit goes: ``<reports>/<lot>/<unit>[.attempt-N].{journal.jsonl,
    passport.json,html}``."""

    folder: Path
    unit: str
    attempt: int = 1

    @property
    def journal(self) -> Path:
        return self.folder / file_name(self.unit, self.attempt, "journal")

    @property
    def passport(self) -> Path:
        return self.folder / file_name(self.unit, self.attempt, "passport")

    @property
    def html(self) -> Path:
        return self.folder / file_name(self.unit, self.attempt, "html")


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
    #: the attempt's INCOMPLETE or ERROR passport that the resumed attempt's passport replaces
    #: (the manifest keeps its seal; its journal, every record it was computed from)
    supersedes: bool = False


def plan_unit(folder: Path, lot: str, unit: str, resume: bool, recorded: int = 0) -> UnitStart:
    """Which attempt of ``unit`` this acceptance writes, from the lot's files and manifest
    (``recorded``: its highest attempt there). InputError, naming the command that does it,
    when the request cannot be done."""
    latest = latest_attempt(folder, unit, recorded)
    if latest == 0:
        return UnitStart(UnitPaths(folder, unit, 1), "new")
    paths = UnitPaths(folder, unit, latest)
    if paths.passport.exists():
        verdict = _verdict_of(paths.passport)
        if not resume:
            return UnitStart(UnitPaths(folder, unit, latest + 1), "new")
        if verdict in ("PASS", "FAIL") or not paths.journal.exists():
            raise InputError(f"--resume: attempt {latest} of {unit} in lot {lot} is sealed "
                             f"{verdict} ({paths.passport.name}); nothing to resume (without "
                             f"--resume the unit is retested as attempt {latest + 1})")
    if not paths.journal.exists():  # listed in the manifest, its files gone
        if resume:
            raise InputError(f"--resume: attempt {latest} of {unit} in lot {lot} has neither "
                             f"journal nor passport (deleted?); nothing to resume; `harness "
                             f"verify {folder}` shows what is missing")
        # the retest is the next attempt: the manifest keeps the missing one's number, and
        # harness verify reports its files missing
        return UnitStart(UnitPaths(folder, unit, latest + 1), "new")
    try:
        journal = read_journal(paths.journal, allow_torn_tail=True)
    except JournalError as exc:
        raise InputError(f"--lot {lot}: attempt {latest} of {unit}: {exc}; a journal that does "
                         "not verify is neither continued nor sealed (`harness verify` says "
                         "why); use another --lot") from None
    complete = bool(journal.signatures) and journal.unsigned == 0 and \
        journal.end is not None and journal.end["status"] == "complete"
    sealed = paths.passport.exists()
    if complete and sealed:
        raise InputError(f"--resume: attempt {latest} of {unit} in lot {lot} is complete and "
                         f"sealed ({paths.passport.name}); nothing to resume")
    if not resume:
        what = "is complete but its passport was never sealed" if complete else \
            "was interrupted"
        verb = "seals it" if complete else "continues it"
        raise InputError(f"--lot {lot}: attempt {latest} of {unit} {what} "
                         f"({paths.journal.name}); `harness accept ... --lot {lot} --resume` "
                         f"{verb}, or use another --lot")
    return UnitStart(paths, "seal" if complete else "resume", supersedes=sealed)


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
                            head_message(journal.signatures[0].head)):
                    writer.append("started", unit=unit, attempt=attempt,
                                  journal=paths.journal.name)
                    added.append(f"{paths.journal.name} started")
            if not paths.passport.exists():
                continue
            digest = file_sha256(paths.passport)
            line = sealed.get((unit, attempt))
            if line is not None and line["passport_sha256"] == digest:
                continue
            check, doc = read_passport_file(paths.passport)
            if doc is None or check.state.value != "ok":
                continue
            seal = doc["seal"]
            if seal.get("key_id") != signer.key_id or not signer.verifies(
                    seal.get("signature"), signed_message(doc)) or doc.get("unit") != unit or \
                    doc.get("attempt") != attempt:
                continue
            writer.append("sealed", unit=unit, attempt=attempt, passport=paths.passport.name,
                          passport_sha256=digest, verdict=doc.get("verdict"))
            added.append(f"{paths.passport.name} sealed")
    return added
