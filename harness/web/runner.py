"""The operator station's lots: each one is ``harness accept`` in a process of its own, with the
live stream and the operator's prompts over a pair of pipes (:mod:`harness.station.live`). So
the browser station has no acquisition path of its own: the same plate run, journals, checks,
passports and exit code as at the terminal.

The acceptance process is the run's owner, not the server: it runs in a session of its own
(a Ctrl-C or a crash of the server does not signal it) and writes its output to
``<reports>/serve-logs/<lot>.log``. If the server goes away the run goes on; a prompt asked
after that ends as an operator abort (journals "aborted", passports INCOMPLETE), which
``--resume`` continues, from the station's page or the terminal.
"""

from __future__ import annotations

import contextlib
import datetime as dt
import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from harness.core.errors import HarnessError, InputError
from harness.station.config import check_name
from harness.station.preflight import check_operator
from harness.web.lots import recent_lots, recent_lots_db, resumable_lots
from harness.web.state import StationView

#: Folder of the acceptance processes' output, under the reports root.
LOG_DIR = "serve-logs"


class Busy(HarnessError):
    """A lot is running (the station does one at a time)."""


@dataclass(frozen=True)
class StationSetup:
    """How ``harness serve`` runs a lot: the ``harness accept`` options common to every lot
    (``--sim`` with its options, or ``--station FILE``), the reports root, and the slots."""

    accept_args: tuple[str, ...]
    reports_dir: Path
    slots: int
    sim: bool
    #: with --sim: the serials that get errors outside the limits when they are on the plate
    sim_faulty: tuple[str, ...] = ()
    station_info: dict[str, Any] = field(default_factory=dict)
    #: checks a lot's ``harness accept`` arguments as the command would (InputError, one
    #: line), before anything starts; None: the acceptance process checks them itself
    check_argv: Callable[[Sequence[str]], None] | None = None
    #: the station id its passports carry and the results database its lots go to (None:
    #: the recent lots come from the lots' manifests)
    station_id: str = ""
    results_url: str | None = None


def lot_argv(setup: StationSetup, serials: Sequence[str], lot: str, resume: bool,
             operator: str) -> list[str]:
    """The ``harness accept`` arguments of one lot."""
    argv = ["accept", *setup.accept_args, "--reports-dir", str(setup.reports_dir)]
    for s in serials:
        argv += ["--unit", s]
    for s in setup.sim_faulty:
        if s in serials:
            argv += ["--sim-faulty-unit", s]
    argv += ["--lot", lot, "--operator", operator]
    if resume:
        argv.append("--resume")
    return argv


class LotRunner:
    """One lot at a time: starts it, relays the stream into the :class:`StationView`, answers
    prompts, aborts. Thread-safe: ``lock`` guards ``view``, whose ``version`` counts the
    changes the event streams follow."""

    def __init__(self, setup: StationSetup, *, python: str = sys.executable) -> None:
        self.setup = setup
        self.view = StationView(station=dict(setup.station_info, slots=setup.slots))
        self.lock = threading.RLock()
        self._python = python
        self._proc: subprocess.Popen[bytes] | None = None
        self._answers: IO[str] | None = None
        self.refresh_lots()

    # --- what the page asks -------------------------------------------------------------

    def sign_in(self, name: str) -> None:
        operator = check_operator(name, "operator")
        with self.lock:
            if self.view.running:
                raise Busy("a lot is running: the operator changes after it")
            self.view.operator = operator
            self.view.changed()

    def sign_out(self) -> None:
        with self.lock:
            if self.view.running:
                raise Busy("a lot is running: sign out after it")
            self.view.operator = None
            self.view.changed()

    def check_serials(self, serials: Sequence[str]) -> list[str]:
        """The plate's serials, one per slot, checked as ``harness accept`` checks them; the
        one-line error names the slot."""
        if len(serials) != self.setup.slots:
            raise InputError(f"serials: expected {self.setup.slots}, one per slot, got "
                             f"{len(serials)}")
        out = [str(s).strip() for s in serials]
        seen: dict[str, int] = {}
        for slot, s in enumerate(out, 1):
            if not s:
                raise InputError(f"slot {slot}: no unit serial")
            try:
                check_name("unit serial", s)
            except InputError as exc:
                raise InputError(f"slot {slot}: {exc}") from None
            if s in seen:
                raise InputError(f"slot {slot}: {s} is in slot {seen[s]} already")
            seen[s] = slot
        return out

    def start(self, serials: Sequence[str], *, resume_lot: str | None = None) -> str:
        """Start a lot (or resume ``resume_lot``) with the signed-in operator; the lot's name.
        Every option is checked first, as ``harness accept`` checks it: nothing starts on a
        usage error."""
        with self.lock:
            if self.view.running:
                raise Busy(f"lot {self.view.lot['name'] if self.view.lot else ''} is running; "
                           "one lot at a time")
            operator = self.view.operator
            if operator is None:
                raise InputError("operator: sign in first")
            plate = list(serials) if resume_lot is not None else self.check_serials(serials)
            lot = resume_lot or self._new_lot_name()
            argv = lot_argv(self.setup, plate, lot, resume_lot is not None, operator)
            if self.setup.check_argv is not None:
                self.setup.check_argv(argv)
            self._spawn(argv, lot, plate, resume=resume_lot is not None)
        return lot

    def resume(self, lot: str) -> str:
        check_name("lot", lot)
        with self.lock:
            entry = next((e for e in self.view.resumable if e["lot"] == lot), None)
        if entry is None:
            raise InputError(f"lot {lot}: not an interrupted lot of this station")
        return self.start(entry["units"], resume_lot=lot)

    def answer(self, n: int, answer: str) -> None:
        with self.lock:
            prompt = self.view.prompt
            if prompt is None or prompt["n"] != n or self._answers is None:
                raise Busy(f"prompt {n}: not the question asked now")
            self._send_answer(n, answer)
            self.view.answered(n)

    def abort(self) -> None:
        """Stop the lot: the stage to rest, the journals "aborted", the passports INCOMPLETE
        (``--resume`` continues them)."""
        with self.lock:
            proc = self._proc
            if proc is None or proc.poll() is not None or not self.view.running:
                raise Busy("no lot is running")
            assert self.view.lot is not None
            self.view.lot["state"] = "aborting"
            prompt = self.view.prompt
            if prompt is not None and self._answers is not None:
                self._send_answer(prompt["n"], "abort")
                self.view.answered(prompt["n"])
            else:
                os.kill(proc.pid, signal.SIGINT)
            self.view.event("abort", "abort asked at the operator station", time.time())

    def refresh_lots(self) -> None:
        with self.lock:
            self._set_lots()
            self.view.changed()

    def _set_lots(self) -> None:
        reports = self.setup.reports_dir
        self.view.resumable = resumable_lots(reports)
        from_db = None if self.setup.results_url is None else recent_lots_db(
            self.setup.results_url, self.setup.station_id)
        if from_db is not None:  # the lot pages are this station's own files
            for entry in from_db:
                if (reports / entry["lot"] / "index.html").exists():
                    entry["page"] = f"/reports/{entry['lot']}/index.html"
        self.view.recent_lots = from_db if from_db else recent_lots(reports)

    # --- the process -----------------------------------------------------------------------

    def _new_lot_name(self) -> str:
        stamp = dt.datetime.now(dt.UTC).strftime("%Y%m%d-%H%M%S")
        base = f"{'SIM' if self.setup.sim else 'LOT'}-{stamp}"
        lot, k = base, 1
        while (self.setup.reports_dir / lot).exists():
            k += 1
            lot = f"{base}-{k}"
        return lot

    def _send_answer(self, n: int, answer: str) -> None:
        assert self._answers is not None
        try:
            self._answers.write(json.dumps({"type": "answer", "n": n, "answer": answer}) + "\n")
            self._answers.flush()
        except (OSError, ValueError):
            raise Busy("the acceptance process is gone") from None

    def _spawn(self, accept: list[str], lot: str, plate: list[str], *, resume: bool) -> None:
        logs = self.setup.reports_dir / LOG_DIR
        logs.mkdir(exist_ok=True)
        log = open(logs / f"{lot}.log", "ab")  # noqa: SIM115 - the process owns it
        offset = log.tell()  # a resumed lot's log goes on after the earlier run's
        to_child_r, to_child_w = os.pipe()
        from_child_r, from_child_w = os.pipe()
        argv = [self._python, "-m", "harness.cli", *accept,
                "--link-fds", f"{to_child_r},{from_child_w}"]
        try:
            proc = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=log, stderr=log,
                                    pass_fds=(to_child_r, from_child_w),
                                    start_new_session=True, close_fds=True)
        except OSError as exc:
            for fd in (to_child_r, to_child_w, from_child_r, from_child_w):
                os.close(fd)
            log.close()
            raise HarnessError(f"acceptance process: cannot start ({exc.strerror})") from None
        os.close(to_child_r)
        os.close(from_child_w)
        log.close()
        self._proc = proc
        self._answers = os.fdopen(to_child_w, "w", encoding="utf-8")
        self.view.start_lot(lot, plate, resume=resume, now=time.time())
        threading.Thread(target=self._relay,
                         args=(proc, from_child_r, logs / f"{lot}.log", offset),
                         name=f"lot-{lot}", daemon=True).start()

    def _relay(self, proc: subprocess.Popen[bytes], fd: int, log_path: Path, offset: int
               ) -> None:
        with os.fdopen(fd, "r", encoding="utf-8", errors="replace") as stream:
            for line in stream:
                try:
                    msg = json.loads(line)
                except ValueError:
                    continue
                if isinstance(msg, dict):
                    with self.lock:
                        self.view.apply(msg, time.time())
        code = proc.wait()
        message = _last_line(log_path, offset) if code != 0 else None
        with self.lock:
            if self._answers is not None:
                with contextlib.suppress(OSError):
                    self._answers.close()
                self._answers = None
            self._set_lots()  # with the verdicts: a page never sees the lot done but listed
            self.view.finish(code, message)


def _last_line(path: Path, offset: int) -> str | None:
    """The acceptance's one-line reason (``harness accept: ...``) from its output after
    ``offset`` (bytes)."""
    try:
        with path.open("rb") as fh:
            fh.seek(offset)
            lines = fh.read().decode("utf-8", errors="replace").splitlines()
    except OSError:
        return None
    for line in reversed(lines):
        if line.startswith("harness accept: "):
            return line.removeprefix("harness accept: ")
    return None
