"""Refusing a bad acceptance before anything moves.

``harness accept`` and the plugin under plain ``pytest suites --sim|--station FILE`` check the
same options here, before pytest collects, the station lock is taken, a port is opened or a
file is written: serials and lot, counts, the simulated stage and faults (a fault the plan in
force never reaches is refused, not silently skipped), the runs the product spec's checks
need, the operator script, the station key, and whether the lot can be started or resumed.
Each problem is one :class:`~harness.core.errors.InputError` line naming the option or key.

``--unit`` with ``--sim`` names the simulated units (in plate order) instead of SIM-0001…;
``--sim-units N`` must then agree with the number of serials.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

from harness.core.assembly import Assembly
from harness.core.errors import InputError
from harness.station.config import (
    STAGE_DRIVERS,
    PlanFile,
    ProductSpec,
    StationConfig,
    check_name,
    load_assembly,
    load_plan_file,
    load_product_spec,
    load_station,
    parse_plan,
)
from harness.station.keys import Signer, load_signer

_T = TypeVar("_T")
#: The simulated station's product spec, package data of ``harness`` (beside this package).
SIM_SPEC = Path(__file__).resolve().parent.parent / "data" / "sim_product_spec.toml"
#: The product spec of the simulated station's 3-D assemblies (``--sim-assembly``).
SIM_ASSEMBLY_SPEC = SIM_SPEC.with_name("sim_assembly_spec.toml")
SIM_STAGE = "zaber-ascii"
SIM_UNITS = 2
SIM_MAX_UNITS = 32
#: Options that only the simulated station takes (destination names).
SIM_ONLY = ("sim_units", "sim_seed", "sim_stage", "sim_faulty_unit", "sim_fault",
            "sim_time_scale", "sim_plan", "sim_assembly", "sim_truth")


@dataclass(frozen=True)
class AcceptRequest:
    """The options of one acceptance as given (None or empty: not given)."""

    sim: bool
    station: str | None
    units: tuple[str, ...]
    runs: int | None
    reports_dir: str | None
    lot: str | None
    resume: bool
    operator_script: str | None
    sim_units: int | None
    sim_seed: int | None
    sim_stage: str | None
    sim_faulty_units: tuple[str, ...]
    sim_faults: tuple[str, ...]
    sim_time_scale: float | None
    sim_plan: str | None
    sim_assembly: str | None = None
    sim_truth: str | None = None
    #: who runs the plate (``--operator``), written into every passport's traceability
    operator: str | None = None

    @classmethod
    def read(cls, get: Callable[[str], Any]) -> AcceptRequest:
        """From option values by destination name: argparse's ``lambda n: getattr(args, n)``
        or pytest's ``config.getoption``, which share the names."""
        return cls(
            sim=bool(get("sim")), station=get("station"), units=tuple(get("unit") or ()),
            runs=get("runs"), reports_dir=get("reports_dir"), lot=get("lot"),
            resume=bool(get("resume")), operator_script=get("operator_script"),
            sim_units=get("sim_units"), sim_seed=get("sim_seed"), sim_stage=get("sim_stage"),
            sim_faulty_units=tuple(get("sim_faulty_unit") or ()),
            sim_faults=tuple(get("sim_fault") or ()), sim_time_scale=get("sim_time_scale"),
            sim_plan=get("sim_plan"), sim_assembly=get("sim_assembly"),
            sim_truth=get("sim_truth"), operator=get("operator"))

    def given(self, name: str) -> bool:
        value = getattr(self, {"sim_faulty_unit": "sim_faulty_units",
                               "sim_fault": "sim_faults"}.get(name, name))
        return value not in (None, ())


@dataclass(frozen=True)
class Acceptance:
    """A request that passed every check: what the acceptance will do."""

    request: AcceptRequest
    #: the plate's serials in plate order (simulated: the given ones, else SIM-0001…)
    units: tuple[str, ...]
    runs: int
    #: positions per run of the plan in force
    positions: int
    reports_dir: Path
    spec: ProductSpec
    #: the real station's file (None on the simulated station)
    station: StationConfig | None
    #: ``--sim-plan``'s plan (None: the simulated station's default plan)
    plan_file: PlanFile | None
    sim_stage: str
    sim_seed: int
    #: plate indexes (0-based) of the ``--sim-faulty-unit`` units
    sim_faulty: tuple[int, ...]
    #: the real station's signing key (None on the simulated station, which signs with the key
    #: of its reports root, made on first use); never shown
    signer: Signer | None = field(repr=False)
    #: ``--sim-assembly``'s 3-D assembly (None: the two-axis unit) and the simulated station's
    #: mountings, run by run
    sim_assembly: Assembly | None = None
    sim_mountings: tuple[str, ...] | None = None


@dataclass(frozen=True)
class RunsNeed:
    """A group of the spec's checks that compares runs: how many it needs, and whether in each
    mounting (held-out runs are compensated with the other runs of their own mounting)."""

    checks: str
    runs: int
    per_mounting: bool


def runs_needed(spec: ProductSpec) -> tuple[RunsNeed, ...]:
    """The spec's checks that cannot judge a unit from one run: the repeatability limits (a
    spread max − min and a chi-square with runs − 1 degrees of freedom need two runs) and the
    held-out-run compensation (one run held out, at least one other of its mounting pooled)."""
    needs = []
    if any(name.startswith("repeatability_") for name in spec.limits):
        needs.append(RunsNeed("repeatability", 2, per_mounting=False))
    if spec.compensation_rms_mps2 > 0:
        needs.append(RunsNeed("compensation", 2, per_mounting=True))
    return tuple(needs)


def check_runs(spec: ProductSpec, runs: int, mountings: Sequence[str], what: str) -> None:
    """``runs`` (named ``what``, e.g. ``--runs 1``) must feed every check of the spec."""
    needs = runs_needed(spec)
    least = max([n.runs for n in needs], default=1)
    if runs < least:
        groups = " and ".join(n.checks for n in needs if n.runs > runs)
        raise InputError(f"{what}: expected at least {least} runs (the product spec's {groups} "
                         f"checks compare runs)")
    per_mounting = Counter(mountings[r % len(mountings)] for r in range(runs))
    for need in needs:
        short = sorted(m for m, n in per_mounting.items() if n < need.runs)
        if need.per_mounting and short:
            raise InputError(f"{what}: mounting {short[0]} gets {per_mounting[short[0]]} run(s), "
                             f"expected at least {need.runs} in each mounting (the product "
                             f"spec's {need.checks} check holds a run out against the others "
                             "of its mounting)")


def _counts(req: AcceptRequest) -> None:
    if req.runs is not None and req.runs < 1:
        raise InputError(f"--runs {req.runs}: expected a positive number of runs")
    if req.sim_units is not None and not 1 <= req.sim_units <= SIM_MAX_UNITS:
        raise InputError(f"--sim-units {req.sim_units}: expected 1..{SIM_MAX_UNITS}")
    scale = req.sim_time_scale
    if scale is not None and not (math.isfinite(scale) and scale > 0):
        raise InputError(f"--sim-time-scale {scale}: expected a positive number of station "
                         "seconds per second")


def check_names(req: AcceptRequest) -> None:
    """Serials (never twice) and lot match the strict name pattern."""
    seen: set[str] = set()
    for serial in req.units:
        check_name("unit serial", serial)
        if serial in seen:
            raise InputError(f"--unit {serial}: given twice")
        seen.add(serial)
    if req.lot is not None:
        check_name("lot", req.lot)
    if req.operator is not None:
        check_operator(req.operator)


#: The longest operator name or badge (characters).
OPERATOR_MAX = 64


def check_operator(name: str, option: str = "--operator") -> str:
    """An operator's name or badge as written into the passports: 1 to :data:`OPERATOR_MAX`
    printable characters, not only blanks; returned with its surrounding blanks removed."""
    text = name.strip()
    if not text or len(text) > OPERATOR_MAX or not text.isprintable():
        raise InputError(f"{option} {name!r}: expected a name or badge of 1 to {OPERATOR_MAX} "
                         "printable characters")
    return text


def _sim_units(req: AcceptRequest) -> tuple[tuple[str, ...], tuple[int, ...]]:
    """The simulated plate's names and the faulty units' places on it."""
    from drivers.registry import sim_serial

    if req.units:
        if req.sim_units is not None and req.sim_units != len(req.units):
            raise InputError(f"--sim-units {req.sim_units}: conflicts with the "
                             f"{len(req.units)} --unit serials, which name the simulated units")
        units = req.units
    else:
        units = tuple(sim_serial(i) for i in range(req.sim_units or SIM_UNITS))
    if len(units) > SIM_MAX_UNITS:
        raise InputError(f"--unit: {len(units)} serials, expected 1..{SIM_MAX_UNITS} on the "
                         "simulated plate")
    faulty = []
    for serial in req.sim_faulty_units:
        if serial not in units:
            raise InputError(f"--sim-faulty-unit {serial}: not on the simulated plate "
                             f"({', '.join(units)})")
        faulty.append(units.index(serial))
    return units, tuple(sorted(set(faulty)))


def _faults(req: AcceptRequest, stage: str, runs: int, positions: int, plan: str) -> None:
    from drivers.registry import parse_sim_fault

    for spec in req.sim_faults:
        try:
            fault = parse_sim_fault(spec, stage)
        except ValueError as exc:
            raise InputError(f"--sim-fault: {exc}") from None
        if fault.run >= runs:
            raise InputError(f"--sim-fault {spec}: run {fault.run + 1} is never reached "
                             f"(the acceptance has {runs} runs)")
        if fault.position >= positions:
            raise InputError(f"--sim-fault {spec}: position {fault.position + 1} is never "
                             f"reached ({plan} has {positions} positions per run)")


def _lot(req: AcceptRequest, reports: Path, units: Sequence[str]) -> None:
    """What the acceptance does with each unit in the lot (a new attempt, a resume, a sealing
    of a complete journal) must be possible; InputError naming the command otherwise."""
    if req.lot is None:
        if req.resume:
            raise InputError("--resume: expected --lot NAME, the lot to continue")
        return
    from harness.station.attempts import plan_plate

    folder = reports / req.lot
    if req.resume and not folder.is_dir():
        raise InputError(f"--resume: lot {req.lot} in {reports} does not exist; nothing to "
                         "continue")
    plan_plate(folder, req.lot, units, req.resume)


def check_acceptance(req: AcceptRequest, cwd: Path | None = None) -> Acceptance:
    """Check every option of ``req``; raises InputError (one line, naming the option or key)
    for the first problem. Reads the station, spec, plan, script and key files; writes
    nothing and opens no device."""
    cwd = cwd if cwd is not None else Path.cwd()
    check_names(req)
    if not req.sim:
        given = [n for n in SIM_ONLY if req.given(n)]
        if given:
            raise InputError(f"--{given[0].replace('_', '-')}: only with --sim")
    _counts(req)
    station: StationConfig | None = None
    plan_file: PlanFile | None = None
    faulty: tuple[int, ...] = ()
    mountings: tuple[str, ...] = ("A",)
    stage = req.sim_stage or SIM_STAGE
    sim_assembly: Assembly | None = None
    if req.sim:
        from drivers.registry import sim_plan, sim_runs

        if stage not in STAGE_DRIVERS:
            raise InputError(f"--sim-stage {stage!r}: expected one of {', '.join(STAGE_DRIVERS)}")
        units, faulty = _sim_units(req)
        if req.sim_plan is not None:
            plan_file = _named("--sim-plan", lambda: load_plan_file(Path(str(req.sim_plan))))
            plan, plan_name = parse_plan(plan_file.plan, plan_file.source), req.sim_plan
        else:
            plan, plan_name = parse_plan(sim_plan(), "simulated station"), "the simulated plan"
        runs_given = sim_runs()
        sim_assembly = None if req.sim_assembly is None else load_assembly(
            req.sim_assembly, cwd, "--sim-assembly")
        spec = load_product_spec(SIM_SPEC if sim_assembly is None else SIM_ASSEMBLY_SPEC)
        if sim_assembly is not None:
            from drivers.registry import sim_mountings_3d

            mountings = tuple(sim_mountings_3d(
                sim_assembly, plan.angles_deg,
                runs=req.runs if req.runs is not None else runs_given, samples=plan.samples,
                data_rate_sps=8 if plan_file is None else plan_file.data_rate_sps))
        reports = Path(req.reports_dir) if req.reports_dir else cwd / "reports"
        signer = None
    else:
        if req.station is None:
            raise InputError("no station: pass --sim or --station FILE")
        from harness.station.build import assign_units

        station = load_station(Path(req.station))
        units = tuple(u for u in assign_units(station, list(req.units)) if u)
        if not units:
            raise InputError("--unit: none given, and the station's slots name no unit")
        plan, plan_name = station.plan, f"{station.source}'s plan"
        runs_given, mountings = station.runs, station.mountings
        spec = load_product_spec(station.product_spec)
        reports = Path(req.reports_dir) if req.reports_dir else station.reports_dir
        signer = _station_signer(station)
    runs = req.runs if req.runs is not None else runs_given
    what = f"--runs {runs}" if req.runs is not None else \
        f"{station.source if station else 'simulated station'}: runs = {runs}"
    check_runs(spec, runs, mountings, what)
    positions = len(plan.angles_deg)
    _faults(req, stage, runs, positions, plan_name)
    if req.operator_script is not None:
        from drivers.registry import load_operator_script

        script = req.operator_script
        _named("--operator-script", lambda: load_operator_script(script))
    if reports.is_dir() or req.resume:  # a missing folder is the reports-folder check's
        _lot(req, reports, units)
    return Acceptance(req, units, runs, positions, reports, spec, station, plan_file, stage,
                      req.sim_seed or 0, faulty, signer,
                      sim_assembly=sim_assembly if req.sim else None,
                      sim_mountings=mountings if req.sim and sim_assembly is not None else None)


def _named(option: str, read: Callable[[], _T]) -> _T:
    """``read()``, its InputError prefixed with the option that named the file."""
    try:
        return read()
    except InputError as exc:
        raise InputError(f"{option}: {exc}") from None


def _station_signer(station: StationConfig) -> Signer:
    """The station's Ed25519 key (``key_file``): a station signs every record it writes."""
    if station.key_file is None:
        raise InputError(f"{station.source}: key_file: none given; a station signs its "
                         "journals and passports (`harness keys init DIR --station-id "
                         f"{station.station_id}` makes a key)")
    label = f"{station.source}: key_file {station.key_file}"
    signer = load_signer(station.key_file, label=label)
    public = station.key_file.with_name(station.key_file.name.removesuffix(".key") + ".pub.json")
    if public.is_file():  # the pair's public half says whose key it is
        from harness.station.keys import read_public_key

        key = read_public_key(public)
        if key.key_id != signer.key_id:
            raise InputError(f"{label}: does not match its public key {public.name}")
        if key.station_id != station.station_id:
            raise InputError(f"{label}: the key of station {key.station_id}, not of "
                             f"{station.station_id} ({public.name})")
    return signer
