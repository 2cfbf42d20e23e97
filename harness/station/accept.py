"""One acceptance of a plate: journals, acquisition, passports. Used by the pytest plugin (and so
by ``harness accept``); ``harness replay`` uses :func:`passport_for_journal` alone.

Interruptions and faults (the guarantees the tests in ``tests/test_interruptions.py`` and
``tests/test_storage_faults.py`` prove):

- SIGKILL: every journal line fsynced before the kill stays; the journal verifies up to its
  last complete line, and ``--resume`` continues it without repeating completed runs.
- SIGINT/SIGTERM (:class:`InterruptGuard`): the stage is stopped, every journal ends
  "aborted", the passports say INCOMPLETE.
- Storage faults (:class:`GuardedWriter`): a journal write that fails stops the acquisition
  like a hardware fault (stage stopped, the other journals ended "error"), and the unit is
  ERROR with a message naming the file and the errno's meaning. A passport that cannot be
  written leaves no file at all (:func:`harness.station.seal.write_atomic`); its journal
  remains, and ``harness replay JOURNAL -o PASSPORT`` recomputes it once the disk is fixed.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import signal
import subprocess
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

from harness import __version__
from harness.core.errors import InputError
from harness.station.acquisition import AcquisitionError, ProgressFn, Station, run_acquisition
from harness.station.attempts import UnitPaths, UnitStart, plan_plate, reconcile_manifest
from harness.station.canonical import file_sha256
from harness.station.config import ProductSpec, check_name
from harness.station.journal import (
    Journal,
    JournalError,
    JournalWriter,
    PlateSignature,
    read_journal,
)
from harness.station.keys import Signer
from harness.station.lock import check_reports_dir
from harness.station.manifest import ManifestWriter
from harness.station.passport import build_passport
from harness.station.seal import StorageError


def unit_paths(reports_dir: Path, lot: str, unit: str, attempt: int = 1) -> UnitPaths:
    """Checked paths of one attempt: serial and lot match the strict pattern before anything
    touches the disk, and the result stays inside the reports folder."""
    check_name("unit serial", unit)
    check_name("lot", lot)
    root = reports_dir.resolve()
    folder = (root / lot).resolve()
    if folder.parent != root:
        raise InputError(f"lot {lot!r}: would leave the reports folder")
    return UnitPaths(folder, unit, attempt)


def git_revision() -> str:
    """The source tree's git revision, or "" outside a checkout (an installed package)."""
    here = Path(__file__).resolve().parent
    try:
        out = subprocess.run(["git", "-C", str(here), "rev-parse", "HEAD"], capture_output=True,
                             text=True, timeout=5, check=False)
    except (OSError, subprocess.SubprocessError):
        return ""
    return out.stdout.strip() if out.returncode == 0 else ""


def start_record(station: Station, unit: str, lot: str, spec: ProductSpec, *, attempt: int,
                 signer: Signer) -> dict[str, Any]:
    """Everything a replay needs besides the samples: station, chain, plan, the spec's text,
    the attempt and the signing key's id."""
    cfg = station.config
    axes = {c.axis.name: {
        "address": c.axis.address, "data_rate_sps": c.axis.data_rate_sps, "pga": c.axis.pga,
        "vdd_v": c.axis.vdd_v, "sensitivity_v_per_g": c.axis.sensitivity_v_per_g,
        "phase_deg": dict(c.axis.phase_deg), "k0_mps2_per_code": c.axis.k0_mps2_per_code,
    } for c in station.channels if c.unit == unit}
    return {
        "unit": unit,
        "lot": lot,
        "attempt": attempt,
        "station": {"id": cfg.station_id, "g_mps2": cfg.g_mps2, "g_source": cfg.g_source,
                    "instruments": station.instruments(unit), "operator": station.operator_name,
                    "simulated": signer.simulated},
        "signing": {"key_id": signer.key_id, "simulated": signer.simulated},
        "software": {"version": __version__, "git_revision": git_revision()},
        "hashes": {"station_config": cfg.sha256, "product_spec": spec.sha256},
        "plan": {"kind": cfg.plan.kind, "angles_deg": list(cfg.plan.angles_deg),
                 "samples": cfg.plan.samples, "settle_s": cfg.plan.settle_s, "runs": cfg.runs,
                 "mountings": list(cfg.mountings),
                 **({"holdout": [{"mounting": h.mounting, "angles_deg": list(h.angles_deg)}
                                 for h in cfg.holdout]} if cfg.holdout else {})},
        **({} if cfg.assembly is None else {"assembly": {
            "name": cfg.assembly.name,
            "axes": [{"name": a.name, "channel": a.channel, "direction": list(a.direction)}
                     for a in cfg.assembly.axes]}}),
        "axes": axes,
        "spec": {"text": spec.text, "sha256": spec.sha256, "source": spec.source},
        "utc_ms": int(time.time() * 1000),
    }


@dataclass
class UnitOutcome:
    """What the acceptance produced for one unit (the passport not yet sealed)."""

    unit: str
    paths: UnitPaths
    passport: dict[str, Any]
    status: str
    error: str | None = None
    #: the unit's journal could not be written (the message names the file and errno meaning)
    storage_error: str | None = None


def passport_for_journal(path: Path, *, allow_torn_tail: bool = False) -> dict[str, Any]:
    """Recompute a unit's (unsealed) passport from its journal file alone."""
    journal = read_journal(path, allow_torn_tail=allow_torn_tail)
    return build_passport(journal, journal_sha256=file_sha256(path),
                          finished_utc_ms=_finished_ms(journal))


def _finished_ms(journal: Journal) -> int:
    end = journal.end
    return int(end["utc_ms"]) if end is not None else int(journal.start["utc_ms"])


# --- interruptions ---------------------------------------------------------------------------


class InterruptGuard:
    """What SIGINT and SIGTERM do to one acceptance (installed from the main thread).

    Until the acquisition is over, the first signal raises ``KeyboardInterrupt("interrupted
    by SIGTERM")`` in the main thread:
    :func:`~harness.station.acquisition.run_acquisition` catches it, stops the stage and ends
    every journal "aborted", and the passports say INCOMPLETE. Inside a journal append the
    interrupt waits until the record is whole (an interrupt between writing a line and chaining
    its hash would leave a journal that no longer verifies).

    After that first signal, and from the moment the last journal :meth:`register`-ed with the
    guard has its end record (or the acquisition is otherwise over), signals are only recorded
    (:attr:`received`): the journals are ended and the passports computed, tested and sealed
    without being cut short. :meth:`restore` puts the previous handlers back.
    """

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self) -> None:
        self.received: list[str] = []
        self._previous: dict[int, Any] = {}
        self._raising = False
        self._critical = 0
        self._pending: KeyboardInterrupt | None = None
        self._open_journals: set[int] = set()

    def install(self, *, raising: bool = True) -> InterruptGuard:
        """Take over SIGINT and SIGTERM; ``raising=False`` only records them (for sealing)."""
        if self._previous:
            return self
        try:
            for s in self.SIGNALS:
                self._previous[s] = signal.signal(s, self._handle)
        except ValueError:  # not the main thread: signals stay as they are
            self.restore()
            return self
        self._raising = raising
        return self

    @property
    def installed(self) -> bool:
        return bool(self._previous)

    def _handle(self, signum: int, frame: object) -> None:
        name = signal.Signals(signum).name
        self.received.append(name)
        if not self._raising:
            return
        self._raising = False
        interrupt = KeyboardInterrupt(f"interrupted by {name}")
        if self._critical:
            self._pending = interrupt
            return
        raise interrupt

    def register(self, writer: GuardedWriter) -> None:
        """``writer`` appends under this guard; when every registered journal has ended (or
        failed), the acquisition is over as far as signals go."""
        writer.guard = self
        self._open_journals.add(id(writer))

    def journal_done(self, writer: GuardedWriter) -> None:
        self._open_journals.discard(id(writer))
        if not self._open_journals:
            self.acquisition_over()

    def acquisition_over(self) -> None:
        """From now on signals are recorded, never raised."""
        self._raising = False
        self._pending = None

    def restore(self) -> None:
        self._raising = False
        previous, self._previous = self._previous, {}
        for s, handler in previous.items():
            signal.signal(s, handler)

    def __enter__(self) -> None:
        self._critical += 1

    def __exit__(self, kind: type[BaseException] | None, exc: BaseException | None,
                 tb: object) -> None:
        self._critical -= 1
        if self._critical == 0 and self._pending is not None:
            pending, self._pending = self._pending, None
            if kind is None:
                raise pending


# --- journals that turn storage faults into StorageError ------------------------------------


def _strerror(exc: OSError) -> str:
    return exc.strerror or (os.strerror(exc.errno) if exc.errno else str(exc) or "I/O error")


class GuardedWriter(JournalWriter):
    """A journal writer for the acquisition: an OSError (disk full, read-only, I/O error) is a
    :class:`StorageError` naming the file and the errno's meaning, raised once; after it the
    writer is dead (:attr:`fault` set) and further calls do nothing, so the acquisition can
    still stop the stage and end the other units' journals. An ``end`` record and
    :meth:`close` never raise: they run in the acquisition's clean-up, where an exception
    would leave the other journals without their end. Every line written before the fault
    stays (a torn last line is what ``read_journal(allow_torn_tail=True)`` and ``--resume``
    accept).

    ``skip_runs``: runs this unit completed before a resume. When the plate must repeat such a
    run for another unit (killed between the two units' ``run_end`` lines), this unit's
    records of it are not written: its journal keeps the first, complete measurement.
    """

    RUN_RECORDS = frozenset({"run_start", "position", "run_end", "event"})

    def __init__(self, path: Path, fh: IO[bytes], seq: int, prev: str, signer: Signer) -> None:
        super().__init__(path, fh, seq, prev, signer)
        self.fault: str | None = None
        self.ended = False
        self.end_status = ""
        self.end_message = ""
        self.closed = False
        self.guard: InterruptGuard | None = None
        self.skip_runs: frozenset[int] = frozenset()
        #: told every record once it is written (a live front end); never fails the write
        self.tap: Callable[[str, Mapping[str, Any]], None] | None = None

    def _failed(self, exc: OSError, *, raise_it: bool) -> None:
        self.fault = f"{self.path}: journal write failed ({_strerror(exc)})"
        if self.guard is not None:
            self.guard.journal_done(self)
        if raise_it:
            raise StorageError(self.fault) from None

    def append(self, record_type: str, /, **fields: Any) -> None:
        if self.fault is not None:
            return
        if record_type in self.RUN_RECORDS and fields.get("run") in self.skip_runs:
            return
        with self.guard if self.guard is not None else contextlib.nullcontext():
            try:
                super().append(record_type, **fields)
            except OSError as exc:
                self._failed(exc, raise_it=record_type != "end")
                return
            if self.tap is not None:
                with contextlib.suppress(Exception):
                    self.tap(record_type, fields)
            if record_type == "end":
                self.ended = True
                self.end_status = str(fields.get("status", ""))
                self.end_message = str(fields.get("message", ""))
                if self.guard is not None:
                    self.guard.journal_done(self)

    @property
    def pending_head(self) -> str | None:
        return None if self.fault is not None else super().pending_head

    def sync(self, plate: PlateSignature | None = None) -> None:
        if self.fault is not None:
            return
        with self.guard if self.guard is not None else contextlib.nullcontext():
            try:
                super().sync(plate)
            except OSError as exc:
                self._failed(exc, raise_it=True)

    def close(self) -> None:
        if self.closed:
            return
        with self.guard if self.guard is not None else contextlib.nullcontext():
            self.closed = True
            if self.fault is None:
                try:
                    JournalWriter.sync(self)  # the base's: its OSError is handled here
                    self._fh.close()
                    return
                except OSError as exc:
                    self._failed(exc, raise_it=False)
            with contextlib.suppress(OSError, ValueError):
                self._fh.close()


def _open_journal(station: Station, unit: str, start: UnitStart, lot: str, spec: ProductSpec,
                  signer: Signer, guard: InterruptGuard | None
                  ) -> tuple[GuardedWriter, list[int]]:
    path = start.paths.journal
    if start.action == "resume":
        try:
            writer, journal = GuardedWriter.resume(path, signer)
        except OSError as exc:
            raise StorageError(f"{path}: cannot reopen the journal ({_strerror(exc)})") from None
        assert isinstance(writer, GuardedWriter)
        if guard is not None:
            guard.register(writer)
        first = journal.start
        if first["hashes"]["station_config"] != station.config.sha256:
            writer.close()
            raise InputError(f"{path}: station configuration changed since the "
                             "interrupted run; cannot resume")
        if first["hashes"]["product_spec"] != spec.sha256:
            writer.close()
            raise InputError(f"{path}: product spec changed; cannot resume")
        writer.append("event", kind="resume", device="harness",
                      message=f"resumed after {len(journal.completed_runs())} completed runs",
                      t_s=station.clock.now())
        writer.sync()
        return writer, journal.completed_runs()
    record = start_record(station, unit, lot, spec, attempt=start.paths.attempt, signer=signer)
    try:
        created = GuardedWriter.create(path, record, signer)
    except FileExistsError:
        raise InputError(f"{path}: exists already (another acceptance of this lot began it)"
                         ) from None
    except OSError as exc:  # O_CREAT|O_EXCL refused: nothing of ours to clean up
        raise StorageError(f"{path}: cannot create the journal ({_strerror(exc)})") from None
    except StorageError:  # created, but its start record could not be written: remove it, so
        with contextlib.suppress(OSError):  # a rerun after the disk is fixed starts afresh
            path.unlink()
        raise
    assert isinstance(created, GuardedWriter)
    if guard is not None:
        guard.register(created)
    return created, []


def _remove_stale_temp_files(folder: Path, units: Sequence[str]) -> None:
    """Temp files of these units' passports and pages left by a killed run (the atomic writes
    never leave a half-written passport or page, only such a temp file beside it)."""
    for u in units:
        for tmp in folder.glob(f".{u}.*.tmp"):
            with contextlib.suppress(OSError):
                tmp.unlink()


def _end_unended(station: Station, writers: Mapping[str, GuardedWriter], status: str,
                 message: str) -> None:
    """Journals the acquisition could not end (an interrupt in its own clean-up, or a fault
    before it began) get their event and end record; every journal is closed."""
    unended = [w for w in writers.values() if not w.ended and w.fault is None and not w.closed]
    if unended:
        with contextlib.suppress(Exception):  # a stop after a fault must not hide the fault
            station.positioner.stop()
        t_s, utc = station.clock.now(), int(time.time() * 1000)
        kind = "abort" if status == "aborted" else "fault"
        for w in unended:
            w.append("event", kind=kind, device="harness", message=message, t_s=t_s)
            w.append("end", status=status, message=message, t_s=t_s, utc_ms=utc,
                     retries=station.retries())
    for w in writers.values():
        w.close()


def _storage_passport(path: Path, fault: str, t_s: float) -> dict[str, Any]:
    """The passport of a unit whose journal failed: what the journal holds, the fault as an
    event; {} when not even the start record can be read."""
    try:
        journal = read_journal(path, allow_torn_tail=True)
        digest = file_sha256(path)
    except (JournalError, OSError):
        return {}
    event = {"type": "event", "kind": "fault", "device": "storage", "message": fault,
             "t_s": t_s}
    return build_passport(journal, journal_sha256=digest, finished_utc_ms=int(time.time() * 1000),
                          extra_events=[event])


def run_plate(station: Station, spec: ProductSpec, units: Sequence[str], lot: str,
              reports_dir: Path, *, signer: Signer, resume: bool = False,
              progress: ProgressFn | None = None,
              guard: InterruptGuard | None = None,
              tap: Callable[[str], Callable[[str, Mapping[str, Any]], None]] | None = None
              ) -> list[UnitOutcome]:
    """Acquire every unit of the plate and compute its passport from its journal.

    Each unit gets a new attempt, or with ``resume`` continues its interrupted one; a journal
    that ended complete without a passport (killed while sealing) is not acquired again, only
    its passport computed. A storage fault while opening the journals raises
    :class:`StorageError`; during the acquisition it stops the acquisition (stage stopped, the
    other journals ended "error") and the faulted unit's outcome carries ``storage_error``.
    ``guard`` is told when the acquisition is over, and holds interrupts back while a journal
    record is being written. ``tap(unit)``, when given, is the observer each of the unit's
    journal records is shown to once written (:mod:`harness.station.live`).
    """
    check_reports_dir(reports_dir)
    folder = unit_paths(reports_dir, lot, units[0]).folder
    try:
        folder.mkdir(exist_ok=True)
    except OSError as exc:
        raise StorageError(f"{folder}: cannot create the lot folder ({_strerror(exc)})") from None
    try:  # a kill between writing a file and its manifest line left the line out
        reconcile_manifest(folder, units, signer)
    except OSError as exc:
        raise StorageError(f"{folder}: cannot write the lot manifest ({_strerror(exc)})"
                           ) from None
    starts = plan_plate(folder, lot, units, resume)
    paths = {u: starts[u].paths for u in units}
    manifest = ManifestWriter(folder, signer)
    writers: dict[str, GuardedWriter] = {}
    completed: dict[str, list[int]] = {}
    try:
        for u in units:
            if starts[u].action == "seal":
                continue
            writers[u], completed[u] = _open_journal(station, u, starts[u], lot, spec, signer,
                                                     guard)
            if starts[u].action == "new":
                manifest.append("started", unit=u, attempt=paths[u].attempt,
                                journal=paths[u].journal.name)
    except OSError as exc:
        for w in writers.values():
            w.close()
        if guard is not None:
            guard.acquisition_over()
        raise StorageError(f"{folder}: cannot write the lot manifest ({_strerror(exc)})"
                           ) from None
    except BaseException:
        for w in writers.values():
            w.close()
        if guard is not None:
            guard.acquisition_over()
        raise
    for u, w in writers.items():
        w.skip_runs = frozenset(completed[u])
        if tap is not None:
            w.tap = tap(u)
    _remove_stale_temp_files(folder, units)
    status, error = "complete", None
    try:
        if writers:
            run_acquisition(station, writers, completed_runs=completed, progress=progress)
    except AcquisitionError as exc:
        status, error = exc.status, str(exc)
    except StorageError as exc:  # a journal failed while the acquisition ended after a fault
        status, error = "error", str(exc)
    except KeyboardInterrupt as exc:
        ended = [w for w in writers.values() if w.fault is None]
        if ended and all(w.ended for w in ended):  # it came once every journal was ended:
            status = ended[0].end_status         # the journals say how the acquisition ended
            error = None if status == "complete" else ended[0].end_message
        else:  # it landed in the acquisition's own clean-up
            status, error = "aborted", str(exc) or "interrupted"
    except BaseException as exc:
        if guard is not None:
            guard.acquisition_over()
        _end_unended(station, writers, "error", f"{exc.__class__.__name__}: {exc}")
        raise
    if guard is not None:
        guard.acquisition_over()
    _end_unended(station, writers, "aborted" if status == "complete" else status,
                 error or "interrupted")
    outcomes = []
    for u in units:
        if u not in writers:  # sealed from its complete journal
            doc = passport_for_journal(paths[u].journal)
            outcomes.append(UnitOutcome(u, _named_by(paths[u], doc), doc, "complete"))
            continue
        fault = writers[u].fault
        if fault is not None:
            doc = _storage_passport(paths[u].journal, fault, station.clock.now())
            outcomes.append(UnitOutcome(u, _named_by(paths[u], doc), doc, "error", fault,
                                        storage_error=fault))
            continue
        doc = passport_for_journal(paths[u].journal)
        outcomes.append(UnitOutcome(u, _named_by(paths[u], doc), doc, status, error))
    return outcomes


def _named_by(paths: UnitPaths, doc: Mapping[str, Any]) -> UnitPaths:
    """The paths of the passport the journal's state gives (its ``resumed`` count)."""
    resumed = doc.get("resumed", paths.resumed)
    return dataclasses.replace(paths, resumed=resumed if isinstance(resumed, int) else 0)


# --- the results database ----------------------------------------------------------------------


def record_results(folder: Path, sealed: Sequence[tuple[str, str]], reports_dir: Path,
                   db_url: str) -> str | None:
    """Queue the lot's newly sealed passports ((file name, seal sha256) in ``folder``) in
    ``<lot>/results.queue.jsonl`` (fsynced), then upload everything that waits in the reports
    root's queues to ``db_url``. Never raises: a database away, or a queue that cannot be
    written, is one warning line (returned) and the acceptance stands."""
    from harness.station.results import queue
    from harness.station.results.db import shown

    try:
        queue.enqueue(folder, list(sealed))
    except OSError as exc:
        return (f"results queue {folder / queue.QUEUE_NAME}: cannot write ({_strerror(exc)}); "
                "`harness db ingest` the lot's passports later")
    try:
        from harness.station.keys import trust_from
        from harness.station.results.db import init_db, make_engine
        from harness.station.results.ingest import ingest_passport

        trust = trust_from(None)
        engine = make_engine(db_url)
        try:
            init_db(engine)
            result = queue.sync(reports_dir, lambda p: (
                (r := ingest_passport(engine, p, trust)).status, r.line()))
        finally:
            engine.dispose()
    except Exception as exc:  # any database failure: the passports wait in the queue
        waiting = sum(len(queue.read_queue(f)[0]) for f in queue.queue_folders(reports_dir))
        why = " ".join(str(exc).split())[:200] or exc.__class__.__name__
        return (f"results database {shown(db_url)} not "
                f"reached ({why}); {waiting} passports wait in the lots' "
                f"{queue.QUEUE_NAME}: `harness db sync` uploads them")
    if result.refused:
        return f"results database: {result.refused} queued passports refused: {result.lines[0]}"
    return None
