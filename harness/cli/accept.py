"""``harness accept`` (the main job, run through pytest with the plugin), ``harness verify``,
``harness replay`` and ``harness report``."""

from __future__ import annotations

import argparse
import contextlib
import importlib.util
import json
import os
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

from harness.core.errors import InputError
from harness.station.canonical import canonical_bytes
from harness.station.journal import JournalError
from harness.station.seal import StorageError

if TYPE_CHECKING:
    from harness.station.verdicts import AcceptanceResult


def register(sub: Any) -> None:
    p = sub.add_parser("accept", help="run the acceptance of a plate (the main job)",
                       description="Step the table, read every unit, write sealed passports. "
                                   "Every option is checked before anything moves: a usage "
                                   "error is one line and exit code 2, with nothing written.")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--sim", action="store_true", help="the built-in simulated station")
    src.add_argument("--station", metavar="FILE", help="station configuration (TOML)")
    p.add_argument("--unit", metavar="SERIAL", action="append", default=[],
                   help="unit serial, in plate order (repeatable); with --sim the simulated "
                        "units' names (--unit A1 --unit A2: two units, A1 and A2)")
    p.add_argument("--runs", type=int, help="runs per unit (default: the station's, 4; at "
                                            "least what the product spec's checks compare)")
    p.add_argument("--reports-dir", metavar="DIR", help="output root")
    p.add_argument("--lot", metavar="NAME", help="lot name (default: time stamped); a lot "
                                                 "with these units' journals needs --resume")
    p.add_argument("--resume", action="store_true",
                   help="continue the interrupted journals of --lot NAME")
    p.add_argument("--operator-script", metavar="FILE", help="answers to operator prompts")
    p.add_argument("--operator", metavar="NAME",
                   help="the operator's name or badge, written into every passport's "
                        "traceability (default: terminal, or simulated operator with --sim)")
    p.add_argument("--link-fds", metavar="R,W",
                   help="the live stream and the operator's prompts over these inherited "
                        "pipes instead of the terminal (what harness serve uses; "
                        "harness.station.live)")
    p.add_argument("--sim-units", type=int, metavar="N",
                   help="simulated units (default: one per --unit, else 2)")
    p.add_argument("--sim-faulty-unit", action="append", default=[], metavar="SERIAL",
                   help="that simulated unit (one of the plate's) gets errors outside the "
                        "limits")
    p.add_argument("--sim-fault", action="append", default=[], metavar="NAME[@RUN:POSITION]",
                   help="inject a simulator fault at that run and position (1-based, within "
                        "the plan)")
    p.add_argument("--sim-truth", metavar="FILE",
                   help="write the simulated units' true parameters there as JSON")
    add_sim_station_options(p)
    p.add_argument("--db", metavar="URL",
                   help="results database for the sealed passports (default: HARNESS_DB, "
                        "the station file's [results] url, else <reports>/results.sqlite); "
                        "while it is away they wait in <lot>/results.queue.jsonl")
    p.add_argument("--no-html", action="store_true",
                   help="passports and journals only, no HTML pages (harness report renders "
                        "them later)")
    p.add_argument("--junitxml", type=Path, metavar="FILE",
                   help="also write pytest's JUnit XML report there (xunit2: one test case "
                        "per check group and unit, each unit's verdict and passport path as "
                        "test-suite properties)")
    p.add_argument("-v", "--verbose", action="store_true", help="pytest's per-test output")
    p.set_defaults(func=run_accept)

    v = sub.add_parser("verify", help="check the signatures of passports, journals and lots",
                       description="Check passports, journals or whole lot folders: the "
                                   "signature under a trusted public key, unit and lot against "
                                   "the file name and folder, the verdict against the checks, "
                                   "the spec hash against the spec text; for a journal its "
                                   "chain and means; for a lot its manifest of attempts. One "
                                   "line per file. Exit 0 all hold, 1 any check fails, 2 any "
                                   "unreadable.")
    v.add_argument("paths", nargs="+", type=Path, metavar="PATH",
                   help="a passport, a journal, a lot folder or a reports root (its lots)")
    _trusted_keys(v, "a public key file (.pub.json) or a folder of them")
    v.set_defaults(func=run_verify)

    r = sub.add_parser("replay", help="recompute a passport from its journal alone",
                       description="Verify a journal (as harness verify does) and recompute "
                                   "its passport from the journal alone: the same numbers as "
                                   "the acceptance. Prints it (unsigned without a key), or "
                                   "writes it signed with -o, only with the key of the station "
                                   "that signed the journal, never over an existing file. "
                                   "Exit 0 done, 1 the journal does not verify, 2 unreadable "
                                   "or a usage error.")
    r.add_argument("journal", type=Path, metavar="JOURNAL", help="a <unit>.journal.jsonl")
    r.add_argument("-o", "--output", type=Path, help="write the signed passport here (a new "
                                                     "file)")
    r.add_argument("--key-file", type=Path, help="the station's private key (a simulated "
                                                 "journal: its reports root's simulated key)")
    _trusted_keys(r, "public keys the journal's signature must verify under")
    r.set_defaults(func=run_replay)

    h = sub.add_parser("report", help="HTML report of a passport, or a lot summary of several",
                       description="Render a unit page from one passport, or a lot summary "
                                   "from several. A passport that does not verify (as harness "
                                   "verify does) gets a banner and exit 1.")
    h.add_argument("passports", nargs="+", type=Path, metavar="PASSPORT",
                   help="one passport: a unit page; several: the lot page")
    h.add_argument("-o", "--output", type=Path, required=True, help="HTML file to write")
    _trusted_keys(h, "public keys to verify with")
    h.set_defaults(func=run_report)


def add_sim_station_options(p: Any) -> None:
    """The simulated station's options that every lot on it shares (harness accept and
    harness serve)."""
    p.add_argument("--sim-seed", type=int, metavar="S", help="simulation seed (default 0)")
    p.add_argument("--sim-stage", metavar="NAME",
                   help="zaber-ascii (default), smc100, cia402 or manual")
    p.add_argument("--sim-time-scale", type=float, metavar="X",
                   help="X station seconds per wall-clock second (default: as fast as possible)")
    p.add_argument("--sim-assembly", metavar="NAME|FILE",
                   help="simulated units of a 3-D assembly: orthogonal-4, paper-optimum or a "
                        "TOML file with an [assembly] table (default: the two-axis unit)")
    p.add_argument("--sim-plan", metavar="FILE",
                   help="plan file for the simulated station (written by harness plan "
                        "--write-plan; default: the paper's plan)")


def _trusted_keys(parser: Any, what: str) -> None:
    parser.add_argument("--trusted-keys", type=Path, metavar="KEYS",
                        help=f"{what} (else HARNESS_TRUSTED_KEYS); a simulated reports root "
                             "trusts its own simulated key")


def _pytest_args(args: argparse.Namespace) -> list[str]:
    # found, not imported: a package imported before pytest starts cannot be assertion-rewritten
    spec = importlib.util.find_spec("suites")
    assert spec is not None and spec.submodule_search_locations is not None
    out = [str(Path(next(iter(spec.submodule_search_locations))).resolve()),
           "-p", "fixtures.plugin", "-p", "no:cacheprovider",
           "-o", "addopts=", "-q" if not args.verbose else "-v", "-rN"]
    out += ["--sim"] if args.sim else ["--station", args.station]
    for u in args.unit:
        out += ["--unit", u]
    for flag, value in (("--runs", args.runs), ("--reports-dir", args.reports_dir),
                        ("--lot", args.lot), ("--operator-script", args.operator_script),
                        ("--operator", args.operator), ("--link-fds", args.link_fds),
                        ("--sim-units", args.sim_units), ("--sim-seed", args.sim_seed),
                        ("--sim-stage", args.sim_stage),
                        ("--sim-time-scale", args.sim_time_scale),
                        ("--sim-plan", args.sim_plan),
                        ("--sim-assembly", args.sim_assembly), ("--sim-truth", args.sim_truth),
                        ("--db", args.db)):
        if value is not None:
            out += [flag, str(value)]
    if args.resume:
        out.append("--resume")
    if args.no_html:
        out.append("--no-html")
    if args.junitxml is not None:
        # the family the schemas in the tests validate, whatever an ini file in force says
        out += [f"--junitxml={args.junitxml}", "-o", "junit_family=xunit2"]
    for u in args.sim_faulty_unit:
        out += ["--sim-faulty-unit", u]
    for f in args.sim_fault:
        out += ["--sim-fault", f]
    return out


def _check_junitxml(path: Path) -> None:
    """``--junitxml FILE`` names a file pytest can write at the session's end: refused now,
    in one line, rather than after the plate was measured (pytest creates missing folders)."""
    if path.is_dir():
        raise InputError(f"--junitxml {path}: a folder; expected a file name")
    folder = next((p for p in path.absolute().parents if p.exists()), None)
    if folder is None or not folder.is_dir():
        raise InputError(f"--junitxml {path}: {folder} is not a folder; expected a file "
                         "name in a folder")
    if not os.access(folder, os.W_OK | os.X_OK) or (path.exists() and
                                                    not os.access(path, os.W_OK)):
        raise InputError(f"--junitxml {path}: not writable; expected a file name in a "
                         "writable folder")


@contextlib.contextmanager
def _harness_plugin_only() -> Iterator[None]:
    """pytest loads the harness plugin alone (``-p fixtures.plugin``), no plugin by entry
    point: the acceptance does not depend on whatever else is installed, and pytest does not
    mark every package of this distribution for assertion rewriting, which on a regular
    (non-editable) install warns about ``harness`` and ``drivers``, imported already."""
    name = "PYTEST_DISABLE_PLUGIN_AUTOLOAD"
    before = os.environ.get(name)
    os.environ[name] = "1"
    try:
        yield
    finally:
        if before is None:
            del os.environ[name]
        else:
            os.environ[name] = before


class _Collector:
    """Holds the in-process pytest session's config, whose acceptance run has the verdicts
    (even when a signal cut pytest's own end short)."""

    def __init__(self) -> None:
        self.config: Any = None

    def pytest_configure(self, config: Any) -> None:
        self.config = config

    def run(self) -> AcceptanceResult | None:
        from harness.station.verdicts import RESULT_KEY

        return None if self.config is None else self.config.stash.get(RESULT_KEY, None)


def run_accept(args: argparse.Namespace) -> int:
    """Exit 0 all PASS, 1 any FAIL, 2 any ERROR/INCOMPLETE or a usage error; whenever it is 2,
    one line on stderr says why (a usage error naming the option or key, a storage fault naming
    the file, a busy station naming its holder, an interrupt, or the first unit's reason)."""
    from harness.station.accept import InterruptGuard
    from harness.station.lock import check_reports_dir, sim_station_lock, station_lock
    from harness.station.preflight import AcceptRequest, check_acceptance

    # before pytest and the numeric stack load: a usage, storage or busy-station error is
    # reported within a fraction of a second, and a second run never opens the station's ports
    checked = check_acceptance(AcceptRequest.read(lambda name: getattr(args, name)))
    if args.db is not None:
        from harness.station.results.db import check_url

        check_url(args.db, "--db")
    if args.junitxml is not None:
        _check_junitxml(args.junitxml)
    if args.link_fds is not None:
        from harness.station.live import parse_link_fds

        parse_link_fds(args.link_fds)
    reports = checked.reports_dir
    if args.sim and args.reports_dir is None:
        try:
            reports.mkdir(exist_ok=True)
        except OSError as exc:
            raise StorageError(f"reports folder {reports.resolve()}: cannot create "
                               f"({exc.strerror})") from None
    check_reports_dir(reports)  # a folder the user names is never created
    lock = sim_station_lock(reports) if checked.station is None else \
        station_lock(checked.station.station_id)
    import pytest

    collector = _Collector()
    # SIGTERM stops pytest like SIGINT (the plugin guards the acquisition and the sealing);
    # once pytest is done, signals are only recorded: the exit code is the verdicts'
    signals = InterruptGuard().install()
    try:
        with _harness_plugin_only():
            code = int(pytest.main(_pytest_args(args), plugins=[collector]))
    except KeyboardInterrupt:  # after the passports were sealed, in pytest's own summary
        code = int(pytest.ExitCode.INTERRUPTED)
    finally:
        signals.acquisition_over()
        lock.release()
    try:
        return _exit_code(collector.run(), code, signals.received)
    finally:
        signals.restore()


def _exit_code(run: Any, pytest_code: int, received: list[str]) -> int:
    verdicts = list(run.verdicts) if run is not None else []
    if not verdicts:
        why = run.setup_error if run is not None else None
        if why is None and received:
            why = f"interrupted by {received[0]} before the acquisition began; nothing was measured"
        print(f"harness accept: {why or f'pytest exited with {pytest_code} before any verdict'}",
              file=sys.stderr)
        return 2
    kinds = {v.verdict for v in verdicts}
    if kinds & {"ERROR", "INCOMPLETE"}:
        first = next(v for v in verdicts if v.verdict in ("ERROR", "INCOMPLETE"))
        why = run.problem or f"{first.unit} {first.verdict}: {first.reason}"
        print(f"harness accept: {' '.join(str(why).split())}", file=sys.stderr)
        return 2
    return 1 if "FAIL" in kinds else 0


def run_verify(args: argparse.Namespace) -> int:
    from harness.station.keys import trust_from
    from harness.station.verify import verify_paths

    trust = trust_from(args.trusted_keys)
    worst = 0
    for found in verify_paths(list(args.paths), trust):
        print(found.line())
        worst = max(worst, found.code)
    return worst


def run_replay(args: argparse.Namespace) -> int:
    from harness.station.accept import passport_for_journal
    from harness.station.keys import load_signer, sim_key_dir, trust_from
    from harness.station.seal import ExistsError, seal, write_passport
    from harness.station.verify import verify_journal

    trust = trust_from(args.trusted_keys)
    signer = None if args.key_file is None else load_signer(args.key_file)
    _refuse_passport(args.journal)
    if args.output is not None and args.output.exists():
        raise ExistsError(f"{args.output}: exists already; replay never replaces a passport")
    found = verify_journal(args.journal, trust)
    if found.code != 0:
        print(f"harness replay: journal does not verify: {found.line()}", file=sys.stderr)
        return found.code
    try:
        doc = passport_for_journal(args.journal)
    except JournalError as exc:
        raise InputError(f"journal does not verify: {exc}") from None
    signed_by = json.loads(args.journal.read_bytes().split(b"\n", 1)[0])["signing"]["key_id"]
    if signer is None and found.simulated:  # the simulated station's own key, beside its lot
        root = args.journal.resolve().parent.parent
        private = sim_key_dir(root) / "sim.key"
        if private.exists():
            signer = load_signer(private, simulated=True)
    if signer is not None and signer.key_id != signed_by:
        raise InputError(f"--key-file: key {signer.key_id}, but the journal was signed by "
                         f"{signed_by}: a passport is signed only by the station that measured "
                         "the unit")
    if args.output is not None:
        if signer is None:
            raise InputError("-o: needs --key-file, the key of the station that signed the "
                             "journal (an unsigned passport never verifies)")
        write_passport(args.output, doc, signer)
        print(f"{args.output}: {doc['verdict']}")
    else:
        sys.stdout.write(canonical_bytes(seal(doc, signer)).decode("utf-8") + "\n")
    return 0


def _refuse_passport(path: Path) -> None:
    """A passport given where a journal belongs is named as such, not parsed line by line."""
    try:
        doc = json.loads(path.read_bytes())
    except (OSError, ValueError, RecursionError):
        return  # not one JSON document: the journal reader says what is wrong with it
    if isinstance(doc, dict) and "seal" in doc and "verdict" in doc:
        raise InputError(f"journal does not verify: {path}: line 1: a passport, not a journal: "
                         "`harness verify` checks its seal, `harness report` renders it")


def run_report(args: argparse.Namespace) -> int:
    """Exit 0 when every passport verifies, 1 when one does not (the page is written with a
    banner saying so), 2 for a file that is not a passport."""
    from harness.station.keys import trust_from
    from harness.station.report import lot_page, unit_page, write_text_atomic
    from harness.station.seal import JOURNAL_NOT_PASSPORT
    from harness.station.verify import verify_passport

    trust = trust_from(args.trusted_keys)
    docs, problems = [], {}
    for path in args.passports:
        found = verify_passport(path, trust)
        if JOURNAL_NOT_PASSPORT in found.problems:
            raise InputError(f"{path}: {JOURNAL_NOT_PASSPORT}")
        try:
            doc = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError, RecursionError) as exc:  # also deep nesting, huge ints
            raise InputError(f"{path}: cannot read a passport ({exc.__class__.__name__})"
                             ) from None
        if found.code != 0:  # by file: each attempt of a unit has its own banner
            problems[path.name] = f"{path.name}: {'; '.join(found.problems)}"
        docs.append(doc)
    try:
        if len(docs) == 1:
            text = unit_page(docs[0], next(iter(problems.values()), None))
        else:
            text = lot_page(docs, f"Lot {docs[0]['lot']}", problems)
    except (KeyError, TypeError, AttributeError) as exc:
        raise InputError(f"not a passport: missing {exc}") from None
    write_text_atomic(args.output, text)
    print(args.output)
    for why in problems.values():
        print(f"harness report: does not verify: {why}", file=sys.stderr)
    return 1 if problems else 0
