"""Station and product-spec configuration (TOML, read with tomllib) into frozen values.

Every problem is one line naming the file, the key and what was expected; unknown keys are
errors, never ignored, so a typo cannot silently fall back to a default.
"""

from __future__ import annotations

import dataclasses
import math
import re
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from harness.core.assembly import Assembly, named_assembly, parse_assembly
from harness.core.configtypes import AxisConfig as AxisConfig
from harness.core.configtypes import HoldoutConfig as HoldoutConfig
from harness.core.configtypes import Limit as Limit
from harness.core.configtypes import PlanConfig as PlanConfig
from harness.core.configtypes import ProductSpec as ProductSpec
from harness.core.configtypes import SlotConfig as SlotConfig
from harness.core.configtypes import StationConfig as StationConfig
from harness.core.configtypes import TableConfig as TableConfig
from harness.core.errors import InputError
from harness.core.frames import MOUNTINGS_3D, identified_span
from harness.core.model import (
    ADS1100_MIN_CODE,
    ADS1100_PGA,
    STANDARD_GRAVITY_MPS2,
    normal_gravity_mps2,
)
from harness.core.tables import Table as _Table
from harness.core.tables import finite as _finite
from harness.station.canonical import sha256_hex

#: Unit serials and lot names: letters, digits, '-' and '_', 1–32 characters, ASCII only.
NAME_PATTERN = re.compile(r"[A-Za-z0-9][A-Za-z0-9_-]{0,31}")
STAGE_DRIVERS: tuple[str, ...] = ("zaber-ascii", "smc100", "cia402", "manual")
PLAN_KINDS: tuple[str, ...] = ("sweep", "up-down", "full-circle", "list")
#: How the ADS1100s are read: single-shot conversions started after the table has settled (no
#: discarded conversion, no pacing margin, a stopped converter is detected), or continuous mode
#: paced by time (the chip has no data-ready flag then).
ADC_MODES: tuple[str, ...] = ("single-shot", "continuous")


def check_name(kind: str, value: object) -> str:
    """A unit serial or lot name, checked before anything touches the disk."""
    if not isinstance(value, str) or not NAME_PATTERN.fullmatch(value) or not value.isascii():
        shown = repr(value)[:40]
        raise InputError(f"{kind} {shown}: expected 1-32 ASCII letters, digits, '-' or '_', "
                         "starting with a letter or digit")
    return value


def _load_toml(path: Path, what: str) -> tuple[dict[str, Any], bytes]:
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise InputError(f"{what} {path}: no such file") from None
    except OSError as exc:
        raise InputError(f"{what} {path}: cannot read ({exc.strerror})") from None
    try:
        return tomllib.loads(data.decode("utf-8")), data
    except UnicodeDecodeError:
        raise InputError(f"{path}: not UTF-8 text") from None
    except ValueError as exc:  # TOMLDecodeError, or an integer beyond int's digit limit
        raise InputError(f"{path}: not valid TOML ({exc})") from None


# ---------------------------------------------------------------------------------------------
# Product spec


#: Limit keys of the spec file and their units.
LIMIT_UNITS: dict[str, str] = {
    "bias_mps2": "m/s^2",
    "scale_error_ppm": "ppm",
    "misalignment_deg": "deg",
    "residual_rms_mps2": "m/s^2",
    "repeatability_bias_mps2": "m/s^2",
    "repeatability_scale_error_ppm": "ppm",
    "repeatability_misalignment_deg": "deg",
}


def parse_product_spec(data: Mapping[str, Any], source: str, digest: str) -> ProductSpec:
    top = _Table(source, "", dict(data))
    product = top.string("product")
    lim = top.table("limits")
    limits = {k: Limit(k, lim.number(k, positive=True), unit) for k, unit in LIMIT_UNITS.items()}
    lim.done()
    dec = top.table("decision", {})
    guard = dec.number("guard_band_u", 2.0, lo=0.0, hi=10.0)
    p_min = dec.number("repeatability_p_min", 1e-3, lo=1e-9, hi=0.5)
    dec.done()
    conv = top.table("convergence", {})
    max_n = conv.integer("max_n", lo=3, hi=100000) if conv.has("max_n") else None
    max_fraction = conv.number("max_fraction", 0.99, lo=0.01, hi=1.0)
    min_positions = conv.integer("min_positions", 30, lo=3, hi=100000)
    tol_u = conv.number("tolerance_u", 1.0, positive=True)
    conv.done()
    comp = top.table("compensation", {})
    comp_rms = comp.number("rms_mps2", positive=True)
    factor = comp.number("factor", 10.0, lo=1.0)
    comp.done()
    asm = top.table("assembly", {})
    vector = asm.number("vector_error_mps2", positive=True) if asm.has("vector_error_mps2") \
        else None
    vector_factor = asm.number("factor", 10.0, lo=1.0)
    k2_limit = asm.number("k2_limit_per_g", positive=True) if asm.has("k2_limit_per_g") \
        else None
    asm.done()
    top.done()
    return ProductSpec(product, limits, guard, p_min, max_n, tol_u, comp_rms, factor, digest,
                       source, dict(data), max_fraction, min_positions,
                       vector_error_mps2=vector, vector_error_factor=vector_factor,
                       k2_limit_per_g=k2_limit)


def load_product_spec(path: Path) -> ProductSpec:
    data, raw = _load_toml(path, "product spec")
    spec = parse_product_spec(data, str(path), sha256_hex(raw))
    try:
        return dataclasses.replace(spec, text=raw.decode("utf-8"))
    except UnicodeDecodeError:  # _load_toml refused it already
        raise InputError(f"{path}: not UTF-8 text") from None


def spec_from_text(text: str, source: str) -> ProductSpec:
    """The spec whose file text is ``text``; its hash recomputed from the text."""
    try:
        data = tomllib.loads(text)
    except ValueError as exc:
        raise InputError(f"{source}: not valid TOML ({exc})") from None
    raw = text.encode("utf-8")
    return dataclasses.replace(parse_product_spec(data, source, sha256_hex(raw)), text=text)


# ---------------------------------------------------------------------------------------------
# Station


def _plan(t: _Table) -> PlanConfig:
    kind = t.string("kind", "sweep")
    if kind not in PLAN_KINDS:
        raise t.fail("kind", f"expected one of {', '.join(PLAN_KINDS)}, got {kind!r}")
    samples = t.integer("samples", 16, lo=1, hi=100000)
    settle = t.number("settle_s", 1.0, lo=0.0, hi=3600.0)
    adc_mode = t.string("adc_mode", "single-shot")
    if adc_mode not in ADC_MODES:
        raise t.fail("adc_mode", f"expected one of {', '.join(ADC_MODES)}, got {adc_mode!r}")
    if kind == "list":
        raw = t.raw("angles_deg")
        if not isinstance(raw, list) or len(raw) < 3:
            raise t.fail("angles_deg", "expected a list of at least 3 angles")
        angles = []
        for i, a in enumerate(raw):
            f = _finite(a)
            if f is None:
                raise t.fail(f"angles_deg[{i}]", f"expected a finite number, got {a!r}")
            angles.append(f)
    else:
        default_stop = 360.0 if kind == "full-circle" else 90.0
        start = t.number("start_deg", 0.0, lo=-360.0, hi=360.0)
        stop = t.number("stop_deg", default_stop, lo=-360.0, hi=720.0)
        step = t.number("step_deg", 4.0 if kind == "full-circle" else 1.0, positive=True)
        if stop <= start:
            raise t.fail("stop_deg", f"expected more than start_deg ({start})")
        ratio = (stop - start) / step  # inf for a subnormal step: check before floor()
        if not ratio + 1e-9 < 100000:
            raise t.fail("step_deg", "too many positions")
        count = math.floor(ratio + 1e-9) + 1
        angles = [start + i * step for i in range(count)]
        if kind == "full-circle" and math.isclose(angles[-1] - start, 360.0):
            angles.pop()  # 360° is 0° again
        if kind == "up-down":
            angles = angles + angles[-2::-1]
        if len(angles) < 3:
            raise t.fail("step_deg", "the sweep has fewer than 3 positions")
    t.done()
    return PlanConfig(kind, tuple(angles), samples, settle, adc_mode)


def _table(t: _Table) -> TableConfig:
    lo = t.number("min_deg", lo=-360.0, hi=360.0)
    hi = t.number("max_deg", lo=-360.0, hi=720.0)
    if hi <= lo:
        raise t.fail("max_deg", f"expected more than min_deg ({lo})")
    speed = t.number("max_speed_deg_s", positive=True)
    accel = t.number("accel_deg_s2", positive=True) if t.has("accel_deg_s2") else None
    in_pos = t.number("in_position_s", 0.0, lo=0.0, hi=60.0)
    t.done()
    return TableConfig(lo, hi, speed, accel, in_pos)


def _axis(t: _Table, mountings: tuple[str, ...]) -> AxisConfig:
    name = t.string("name")
    if not re.fullmatch(r"[A-Za-z][A-Za-z0-9_]{0,15}", name):
        raise t.fail("name", f"expected a short identifier, got {name!r}")
    address = t.integer("address", lo=0x48, hi=0x4F)
    rate = t.integer("data_rate_sps", 8)
    if rate not in ADS1100_MIN_CODE:
        raise t.fail("data_rate_sps", f"expected one of 8, 16, 32, 128, got {rate}")
    pga = t.integer("pga", 1)
    if pga not in ADS1100_PGA:
        raise t.fail("pga", f"expected one of 1, 2, 4, 8, got {pga}")
    vdd = t.number("vdd_v", 5.0, lo=2.7, hi=5.5)
    sens = t.number("sensitivity_v_per_g", 1.0, positive=True)
    raw_phase = t.raw("phase_deg", 0.0)
    if isinstance(raw_phase, dict):
        pt = _Table(t.source, f"{t.where}.phase_deg", raw_phase)
        phase = {m: pt.number(m, 0.0, lo=-360.0, hi=360.0) for m in mountings}
        pt.done()
    else:
        value = t.number("phase_deg", 0.0, lo=-360.0, hi=360.0)
        phase = dict.fromkeys(mountings, value)
    t.done()
    return AxisConfig(name, address, rate, pga, vdd, sens, phase)


def parse_station(data: Mapping[str, Any], source: str, digest: str, base: Path
                  ) -> StationConfig:
    top = _Table(source, "", dict(data))
    station_id = check_name(f"{source}: station_id", top.string("station_id"))
    grav = top.table("gravity", {})
    if grav.has("g_mps2") and (grav.has("latitude_deg") or grav.has("height_m")):
        raise grav.fail("g_mps2", "give either g_mps2 or latitude_deg/height_m, not both")
    if grav.has("latitude_deg"):
        lat = grav.number("latitude_deg", lo=-90.0, hi=90.0)
        h = grav.number("height_m", 0.0, lo=-500.0, hi=9000.0)
        g = normal_gravity_mps2(lat, h)
        g_source = f"normal gravity at {lat}° latitude, {h} m"
    else:
        if grav.has("height_m"):
            raise grav.fail("height_m", "needs latitude_deg")
        g = grav.number("g_mps2", STANDARD_GRAVITY_MPS2, lo=9.7, hi=9.9)
        g_source = "given" if grav.has("g_mps2") else "standard gravity"
    grav.done()
    stage_t = top.table("stage")
    driver = stage_t.string("driver")
    if driver not in STAGE_DRIVERS:
        raise stage_t.fail("driver", f"expected one of {', '.join(STAGE_DRIVERS)}, "
                           f"got {driver!r}")
    # driver parameters are checked by the driver's own config parser; keep them verbatim
    stage = dict(stage_t.data)
    stage_t.used.update(stage)
    runs = top.integer("runs", 4, lo=1, hi=100)
    assembly = _assembly(top, base)
    allowed = tuple(MOUNTINGS_3D) if assembly is not None else ("A", "B", "C", "D")
    raw_m = top.raw("mountings", ["A"])
    if (not isinstance(raw_m, list) or not raw_m
            or not all(isinstance(m, str) and m in allowed for m in raw_m)):
        raise top.fail("mountings", f"expected a list of mounting names "
                       f"({', '.join(allowed)}), got {raw_m!r}")
    mountings = tuple(raw_m)
    if len(mountings) not in (1, runs):
        raise top.fail("mountings", f"expected 1 or {runs} (runs) entries, got {len(mountings)}")
    plan = _plan(top.table("plan", {}))
    if assembly is not None:
        span = identified_span(list(dict.fromkeys(mountings)), plan.angles_deg)
        if not span.complete:
            missing = ", ".join(f"({', '.join(f'{c:g}' for c in d)})" for d in span.unidentified)
            raise top.fail("mountings", f"{' '.join(dict.fromkeys(mountings))} with this plan "
                           f"never show gravity along {missing}: the assembly's directions "
                           "are not identified (add a mounting that turns the cube, e.g. "
                           "tilt-x)")
    holdout = tuple(_holdout(h, assembly) for h in top.tables("holdout")) \
        if top.has("holdout") else ()
    table: TableConfig | None = None
    if top.has("table"):
        tt = top.table("table")
        table = _table(tt)
        outside = [a for a in (*plan.angles_deg, *(x for h in holdout for x in h.angles_deg))
                   if not table.min_deg - 1e-9 <= a <= table.max_deg + 1e-9]
        if outside:
            raise tt.fail("max_deg" if outside[0] > table.max_deg else "min_deg",
                          f"the plan goes to {outside[0]:g}°, outside the table's travel "
                          f"[{table.min_deg:g}, {table.max_deg:g}]°")
    i2c = top.table("i2c", {})
    default_bus = i2c.integer("bus", 1, lo=0, hi=255)
    simulated_i2c = i2c.boolean("simulated", False)
    i2c.done()
    slots: list[SlotConfig] = []
    seen: dict[tuple[int, int], str] = {}
    for i, st in enumerate(top.tables("slot")):
        unit = st.raw("unit", None)
        if unit is not None:
            unit = check_name(f"{source}: {st.where}.unit", unit)
        bus = st.integer("bus", default_bus, lo=0, hi=255)
        axes = tuple(_axis(a, tuple(dict.fromkeys(mountings))) for a in st.tables("axis"))
        names = [a.name for a in axes]
        if len(set(names)) != len(names):
            raise st.fail("axis", f"axis names repeat: {names}")
        if assembly is not None:
            by_channel = [a.name for a in sorted(assembly.axes, key=lambda a: a.channel)]
            if names != by_channel:
                raise st.fail("axis", f"expected the assembly {assembly.name!r}'s axes in "
                              f"channel order ({', '.join(by_channel)}), got {', '.join(names)}")
        for a in axes:
            where = f"{st.where} axis {a.name}"
            if (bus, a.address) in seen:
                raise st.fail("axis", f"address 0x{a.address:02X} on bus {bus} is used by "
                              f"{seen[(bus, a.address)]} already")
            seen[(bus, a.address)] = where
        st.done()
        slots.append(SlotConfig(i, unit, bus, axes))
    serials = [s.unit for s in slots if s.unit]
    if len(set(serials)) != len(serials):
        raise top.fail("slot", "a unit serial appears in two slots")
    results_url = _results_url(top.table("results")) if top.has("results") else None
    spec = top.string("product_spec")
    reports = top.string("reports_dir", "reports")
    key = top.raw("key_file", None)
    if key is not None and (not isinstance(key, str) or not key):
        raise top.fail("key_file", "expected a path string")
    for name, value in (("product_spec", spec), ("reports_dir", reports), ("key_file", key)):
        if value is not None and "\x00" in value:  # Path.resolve() raises ValueError on NUL
            raise top.fail(name, "expected a path without NUL characters")
    top.done()
    return StationConfig(
        station_id=station_id, g_mps2=g, g_source=g_source, stage=stage, slots=tuple(slots),
        plan=plan, runs=runs, mountings=mountings, table=table,
        product_spec=(base / spec).resolve(), reports_dir=(base / reports).resolve(),
        key_file=None if key is None else (base / key).resolve(), sha256=digest, source=source,
        simulated_i2c=simulated_i2c, assembly=assembly, holdout=holdout,
        extra={} if results_url is None else {"results_url": results_url})


def _results_url(t: _Table) -> str:
    """``[results] url``: the results database of this station (an sqlite:/// or
    postgresql+psycopg:// URL; ``--db`` and ``HARNESS_DB`` override it)."""
    url = t.string("url")
    if not re.match(r"(sqlite|postgresql\+psycopg)://", url) or "\x00" in url:
        raise t.fail("url", f"expected an sqlite:///FILE or postgresql+psycopg://USER@HOST/DB "
                     f"URL, got {url[:60]!r}")
    t.done()
    return url


def load_assembly(value: str, base: Path, what: str) -> Assembly | None:
    """A built-in assembly's name or a TOML file (``.toml``, relative to ``base``) holding one
    ``[assembly]`` table; "two-axis" (today's per-axis unit) gives None. ``what`` names the
    option or key in every error."""
    if value.endswith(".toml"):
        path = (base / value).resolve()
        data, _ = _load_toml(path, "assembly file")
        if "assembly" not in data or len(data) != 1:
            raise InputError(f"{what}: {path}: expected one [assembly] table and nothing else")
        assembly = parse_assembly(data["assembly"], str(path), "assembly")
    else:
        try:
            assembly = named_assembly(value)
        except InputError as exc:
            raise InputError(f"{what}: {exc}, or a .toml file") from None
    return None if assembly.name == "two-axis" and not value.endswith(".toml") else assembly


def _assembly(top: _Table, base: Path) -> Assembly | None:
    """``assembly``: a built-in name, a TOML file with an ``[assembly]`` table (relative to the
    station file), or the table itself; absent (or "two-axis"): today's per-axis unit."""
    if not top.has("assembly"):
        return None
    raw = top.raw("assembly")
    if isinstance(raw, dict):
        return parse_assembly(raw, top.source, "assembly")
    if isinstance(raw, str) and raw:
        return load_assembly(raw, base, f"{top.source}: assembly")
    raise top.fail("assembly", f"expected a built-in name, a .toml file or a table, "
                   f"got {raw!r}")


def _holdout(t: _Table, assembly: Assembly | None) -> HoldoutConfig:
    if assembly is None:
        raise t.fail("mounting", "held-out orientations need an assembly (the vector they "
                     "check is the assembly's)")
    mounting = t.string("mounting")
    if mounting not in MOUNTINGS_3D:
        raise t.fail("mounting", f"expected one of {', '.join(MOUNTINGS_3D)}, got {mounting!r}")
    raw = t.raw("angles_deg")
    if (not isinstance(raw, list) or not raw or len(raw) > 1000
            or not all(isinstance(a, int | float) and not isinstance(a, bool)
                       and math.isfinite(a) and -360.0 <= a <= 720.0 for a in raw)):
        raise t.fail("angles_deg", f"expected a list of 1–1000 angles in degrees, got {raw!r}")
    t.done()
    return HoldoutConfig(mounting, tuple(float(a) for a in raw))


def load_station(path: Path) -> StationConfig:
    data, raw = _load_toml(path, "station file")
    return parse_station(data, str(path), sha256_hex(raw), path.resolve().parent)



# ---------------------------------------------------------------------------------------------
# Plan files: a station's [plan] and the axes' data rate (written by ``harness plan``)
#
# The file is shaped like the station file's own tables: ``[plan]`` pastes into it as it is,
# and ``[axis]`` holds the keys to set on every ``[[slot.axis]]``. Files written before
# ``[axis]`` existed carry ``data_rate_sps`` at the top level; they are still read.


@dataclass(frozen=True)
class PlanFile:
    """A ``[plan]`` table (as a station file has it) and the data rate of every axis, SPS."""

    plan: dict[str, Any]
    data_rate_sps: int
    source: str


def parse_plan_file(data: Mapping[str, Any], source: str) -> PlanFile:
    top = _Table(source, "", dict(data))
    where = top
    if top.has("axis"):
        if top.has("data_rate_sps"):
            raise top.fail("data_rate_sps", "give it in [axis] only (the top-level key is the "
                           "older form of the same setting)")
        where = top.table("axis")
    rate = where.integer("data_rate_sps", 8)
    if rate not in ADS1100_MIN_CODE:
        raise where.fail("data_rate_sps", f"expected one of 8, 16, 32, 128, got {rate}")
    if where is not top:
        where.done()
    raw = top.raw("plan")
    if not isinstance(raw, dict):
        raise top.fail("plan", f"expected a table, got {raw!r}")
    _plan(_Table(source, "plan", raw))  # checked here, so errors name this file
    top.done()
    return PlanFile(dict(raw), rate, source)


def parse_plan(data: Mapping[str, Any], source: str) -> PlanConfig:
    """A ``[plan]`` table on its own (a plan file's, or the simulated station's default)."""
    return _plan(_Table(source, "plan", dict(data)))


def load_plan_file(path: Path) -> PlanFile:
    data, _ = _load_toml(path, "plan file")
    return parse_plan_file(data, str(path))


def plan_file_text(plan: Mapping[str, Any], data_rate_sps: int, comment: str = "") -> str:
    """TOML text of a plan file (numbers, strings and lists of numbers only): ``[plan]`` to
    paste into the station file, ``[axis]`` with the keys to set on every ``[[slot.axis]]``."""
    def value(v: Any) -> str:
        if isinstance(v, bool) or not isinstance(v, int | float | str | list):
            raise InputError(f"plan file: cannot write {v!r}")
        if isinstance(v, str):
            return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
        if isinstance(v, list):
            return "[" + ", ".join(value(x) for x in v) + "]"
        return repr(float(v)) if isinstance(v, float) else str(v)

    lines = [f"# {line}" for line in comment.splitlines()]
    lines += ["# Paste [plan] into the station file; set the keys of [axis] on every "
              "[[slot.axis]].", "", "[plan]"]
    lines += [f"{k} = {value(v)}" for k, v in plan.items()]
    lines += ["", "[axis]", f"data_rate_sps = {int(data_rate_sps)}"]
    return "\n".join(lines) + "\n"
