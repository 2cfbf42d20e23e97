"""Station and product-spec configuration: the example files, every key's validation, plan
angle lists, gravity, serial/lot names, and fuzzing (every input is accepted or rejected with a
one-line InputError naming the file and a key, never another exception)."""

from __future__ import annotations

import copy
import math
import tomllib
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given
from hypothesis import strategies as st

from harness.core.errors import InputError
from harness.core.model import STANDARD_GRAVITY_MPS2, nominal_scale_mps2_per_code
from harness.station.canonical import sha256_hex
from harness.station.config import (
    LIMIT_UNITS,
    ProductSpec,
    StationConfig,
    check_name,
    load_product_spec,
    load_station,
    parse_product_spec,
    parse_station,
)

DATA = Path(__file__).parent / "data"
STATION_FILE = DATA / "station_example.toml"
PRODUCT_FILE = DATA / "product_example.toml"
SRC = "st.toml"
PSRC = "spec.toml"

STATION_KEYS = ("station_id", "gravity", "stage", "runs", "mountings", "plan", "i2c", "slot",
                "product_spec", "reports_dir", "key_file")
PRODUCT_KEYS = ("product", "limits", "decision", "convergence", "compensation")

_STATION = tomllib.loads(STATION_FILE.read_text("utf-8"))
_PRODUCT = tomllib.loads(PRODUCT_FILE.read_text("utf-8"))


def station() -> dict[str, Any]:
    """A fresh, mutable copy of the example station table."""
    return copy.deepcopy(_STATION)


def product() -> dict[str, Any]:
    return copy.deepcopy(_PRODUCT)


def parse(d: dict[str, Any], base: Path = DATA) -> StationConfig:
    return parse_station(d, SRC, "0" * 64, base)


def parse_p(d: dict[str, Any]) -> ProductSpec:
    return parse_product_spec(d, PSRC, "1" * 64)


def one_line(msg: str) -> None:
    assert msg, "empty message"
    assert len(msg.splitlines()) == 1, f"message spans lines: {msg!r}"


def rejected(fn: Any, d: dict[str, Any], key: str, source: str) -> str:
    """``fn(d)`` raises InputError whose one-line message names ``source`` and then ``key``."""
    with pytest.raises(InputError) as info:
        fn(d)
    msg = str(info.value)
    one_line(msg)
    assert msg.startswith(f"{source}: {key}"), f"expected {source}: {key}…, got {msg!r}"
    return msg


def reject(d: dict[str, Any], key: str) -> str:
    return rejected(parse, d, key, SRC)


def reject_p(d: dict[str, Any], key: str) -> str:
    return rejected(parse_p, d, key, PSRC)


Path_ = tuple[str | int, ...]


def get_in(d: Any, path: Path_) -> Any:
    for p in path:
        d = d[p]
    return d


def set_in(d: Any, path: Path_, value: Any) -> dict[str, Any]:
    get_in(d, path[:-1])[path[-1]] = value
    return d  # type: ignore[no-any-return]


def del_in(d: Any, path: Path_) -> dict[str, Any]:
    del get_in(d, path[:-1])[path[-1]]
    return d  # type: ignore[no-any-return]


def shown(path: Path_) -> str:
    """How the config names a key path in messages: ``slot[1].axis[0].address``."""
    out = ""
    for p in path:
        if isinstance(p, int):
            out += f"[{p}]"
        else:
            name = p if p and p.isprintable() else repr(p)
            out += f".{name}" if out else name
    return out


# ---------------------------------------------------------------------------------------------
# The example files


def test_example_station_loads() -> None:
    cfg = load_station(STATION_FILE)
    assert cfg.station_id == "line3-table1"
    assert cfg.source == str(STATION_FILE)
    assert cfg.sha256 == sha256_hex(STATION_FILE.read_bytes())
    assert cfg.stage == {"driver": "zaber-ascii", "url": "/dev/ttyUSB0", "baudrate": 115200,
                         "device": 1, "axis": 1, "deg_per_step": 0.000234375,
                         "move_timeout_s": 120.0}
    assert cfg.runs == 4 and cfg.mountings == ("A",)
    assert [cfg.mounting_of_run(r) for r in range(4)] == ["A"] * 4
    # the relative product spec resolves against the station file's folder; absolute paths stay
    assert cfg.product_spec == PRODUCT_FILE.resolve()
    assert cfg.reports_dir == Path("/srv/harness/reports")
    assert cfg.key_file == Path("/etc/harness/line3-table1.key")
    assert cfg.g_mps2 == pytest.approx(9.8152458, abs=1e-6)  # 55.75° N, 150 m (Somigliana)
    assert "55.75" in cfg.g_source and "150" in cfg.g_source
    assert cfg.plan.kind == "up-down" and len(cfg.plan.angles_deg) == 181
    assert cfg.plan.samples == 16 and cfg.plan.settle_s == 1.0
    assert [s.index for s in cfg.slots] == [0, 1]
    assert all(s.unit is None and s.bus == 1 for s in cfg.slots)
    assert [[(a.name, a.address) for a in s.axes] for s in cfg.slots] == [
        [("X", 0x48), ("Y", 0x49)], [("X", 0x4A), ("Y", 0x4B)]]
    for s in cfg.slots:
        x, y = s.axes
        assert x.phase_deg == {"A": 0.0} and y.phase_deg == {"A": 90.0}
        assert (x.data_rate_sps, x.pga, x.vdd_v, x.sensitivity_v_per_g) == (8, 1, 5.0, 1.0)
        assert x.k0_mps2_per_code == nominal_scale_mps2_per_code(
            vdd_v=5.0, sensitivity_v_per_g=1.0, data_rate_sps=8, pga=1)
        assert x.k0_mps2_per_code == pytest.approx(STANDARD_GRAVITY_MPS2 * 5.0 / 32768)
    # the product spec the station names exists and loads
    assert load_product_spec(cfg.product_spec).product.startswith("ADXL203")


def test_example_product_loads() -> None:
    spec = load_product_spec(PRODUCT_FILE)
    assert spec.product == "ADXL203 dual-axis cube assembly, rev. B"
    assert spec.sha256 == sha256_hex(PRODUCT_FILE.read_bytes())
    assert set(spec.limits) == set(LIMIT_UNITS)
    assert spec.limits["bias_mps2"].limit == 0.6 and spec.limits["bias_mps2"].unit == "m/s^2"
    assert spec.limits["scale_error_ppm"].unit == "ppm"
    assert spec.limits["repeatability_misalignment_deg"].limit == 0.05
    assert (spec.guard_band_u, spec.repeatability_p_min) == (2.0, 0.001)
    assert (spec.convergence_max_n, spec.convergence_tolerance_u) == (None, 1.0)
    assert (spec.convergence_max_fraction, spec.convergence_min_positions) == (0.99, 30)
    assert spec.convergence_limit(91) == 90 and spec.convergence_limit(181) == 179
    assert (spec.compensation_rms_mps2, spec.compensation_factor) == (0.003, 5.0)
    assert spec.content == _PRODUCT
    d = spec.to_dict()
    assert d["sha256"] == spec.sha256 and d["limits"]["misalignment_deg"] == {
        "limit": 3.5, "unit": "deg"}


def test_the_shipped_sim_product_spec_loads() -> None:
    spec = load_product_spec(Path(__file__).parents[1] / "harness" / "data"
                             / "sim_product_spec.toml")
    assert set(spec.limits) == set(LIMIT_UNITS)


def minimal_station() -> dict[str, Any]:
    return {"station_id": "s1", "stage": {"driver": "manual"},
            "slot": [{"axis": [{"name": "X", "address": 0x48}]}], "product_spec": "p.toml"}


def test_station_defaults(tmp_path: Path) -> None:
    cfg = parse(minimal_station(), base=tmp_path)
    assert cfg.g_mps2 == STANDARD_GRAVITY_MPS2 and cfg.g_source == "standard gravity"
    assert cfg.runs == 4 and cfg.mountings == ("A",)
    assert cfg.plan.kind == "sweep" and cfg.plan.angles_deg == tuple(float(a) for a in range(91))
    assert (cfg.plan.samples, cfg.plan.settle_s) == (16, 1.0)
    assert cfg.reports_dir == (tmp_path / "reports").resolve()
    assert cfg.product_spec == (tmp_path / "p.toml").resolve()
    assert cfg.key_file is None
    (slot,) = cfg.slots
    assert slot.bus == 1 and slot.unit is None
    (ax,) = slot.axes
    assert (ax.data_rate_sps, ax.pga, ax.vdd_v, ax.sensitivity_v_per_g) == (8, 1, 5.0, 1.0)
    assert ax.phase_deg == {"A": 0.0}  # phase_deg is optional (it was wrongly required)


def test_product_defaults() -> None:
    d = {"product": "P", "limits": dict.fromkeys(LIMIT_UNITS, 1.0),
         "compensation": {"rms_mps2": 0.01}}
    spec = parse_p(d)
    assert (spec.guard_band_u, spec.repeatability_p_min) == (2.0, 1e-3)
    assert (spec.convergence_max_n, spec.convergence_tolerance_u) == (None, 1.0)
    assert (spec.convergence_max_fraction, spec.convergence_min_positions) == (0.99, 30)
    assert spec.compensation_factor == 10.0
    assert all(lim.limit == 1.0 for lim in spec.limits.values())


def test_convergence_limit_scales_with_the_plan_and_an_absolute_max_n_caps_it() -> None:
    d = product()
    d["convergence"] = {"max_n": 90, "max_fraction": 0.5}
    spec = parse_p(d)
    assert spec.convergence_limit(100) == 50 and spec.convergence_limit(400) == 90


def test_i2c_default_bus_and_per_slot_bus() -> None:
    d = station()
    d["i2c"]["bus"] = 3
    del d["slot"][0]["bus"]
    d["slot"][1]["bus"] = 4
    cfg = parse(d)
    assert [s.bus for s in cfg.slots] == [3, 4]


def test_unit_serials_in_slots() -> None:
    d = station()
    d["slot"][0]["unit"] = "SN0001"
    d["slot"][1]["unit"] = "SN0002"
    assert [s.unit for s in parse(d).slots] == ["SN0001", "SN0002"]


def test_phase_per_mounting() -> None:
    d = station()
    d["mountings"] = ["A", "B", "A", "B"]
    d["slot"][0]["axis"][0]["phase_deg"] = {"A": 0.0, "B": 180.0}
    d["slot"][0]["axis"][1]["phase_deg"] = {"B": 270}
    cfg = parse(d)
    assert cfg.mountings == ("A", "B", "A", "B")
    assert [cfg.mounting_of_run(r) for r in range(4)] == ["A", "B", "A", "B"]
    x, y = cfg.slots[0].axes
    assert x.phase_deg == {"A": 0.0, "B": 180.0}
    assert y.phase_deg == {"A": 0.0, "B": 270.0}
    assert cfg.slots[1].axes[1].phase_deg == {"A": 90.0, "B": 90.0}


# ---------------------------------------------------------------------------------------------
# Files


def test_load_errors_are_one_line(tmp_path: Path) -> None:
    cases = {
        "missing.toml": None,
        "bad.toml": b"station_id = \n",
        "latin1.toml": "station_id = \"caf\xe9\"\n".encode("latin-1"),
        "bigint.toml": b"runs = 1" + b"0" * 5000 + b"\n",  # beyond int's digit limit
        "table.toml": b"[slot]\nunit = 1\n[slot]\nunit = 2\n",  # duplicate table
    }
    for name, content in cases.items():
        path = tmp_path / name
        if content is not None:
            path.write_bytes(content)
        for loader in (load_station, load_product_spec):
            with pytest.raises(InputError) as info:
                loader(path)
            one_line(str(info.value))
            assert str(path) in str(info.value)


def test_huge_integer_literal_is_an_input_error(tmp_path: Path) -> None:
    # 400 digits: tomllib parses it, float() overflows
    d = product()
    d["limits"]["bias_mps2"] = 10**400
    reject_p(d, "limits.bias_mps2")
    d = station()
    d["plan"] = {"kind": "list", "angles_deg": [0, 1, -(10**400)]}
    reject(d, "plan.angles_deg[2]")
    path = tmp_path / "p.toml"
    text = PRODUCT_FILE.read_text().replace("bias_mps2 = 0.6", "bias_mps2 = 1" + "0" * 400)
    path.write_text(text)
    with pytest.raises(InputError, match=r"limits\.bias_mps2: expected a finite number"):
        load_product_spec(path)


# ---------------------------------------------------------------------------------------------
# Every key's validation (station)

BAD_STATION: list[tuple[Path_, Any]] = [
    (("station_id",), 5), (("station_id",), ""), (("station_id",), "a/b"),
    (("station_id",), "-x"), (("station_id",), "A" * 33), (("station_id",), "st\u0410"),
    (("runs",), 0), (("runs",), 101), (("runs",), 1.5), (("runs",), True), (("runs",), "4"),
    (("mountings",), []), (("mountings",), ["E"]), (("mountings",), "A"),
    (("mountings",), [1]), (("mountings",), ["A", "B"]), (("mountings",), ["a"]),
    (("mountings",), [["A"]]), (("mountings",), ["A"] * 5),
    (("gravity",), 9.81), (("gravity",), "x"),
    (("gravity", "latitude_deg"), 91), (("gravity", "latitude_deg"), -90.5),
    (("gravity", "latitude_deg"), math.nan), (("gravity", "latitude_deg"), "55"),
    (("gravity", "height_m"), 9001), (("gravity", "height_m"), -501),
    (("gravity", "height_m"), math.inf), (("gravity", "height_m"), False),
    (("stage",), 3), (("stage",), []), (("stage", "driver"), "zaber"),
    (("stage", "driver"), 3), (("stage", "driver"), ""), (("stage", "driver"), "Manual"),
    (("plan",), "sweep"), (("plan", "kind"), "spiral"), (("plan", "kind"), 1),
    (("plan", "kind"), ""),
    (("plan", "samples"), 0), (("plan", "samples"), 100001), (("plan", "samples"), 16.0),
    (("plan", "settle_s"), -0.1), (("plan", "settle_s"), 3600.5),
    (("plan", "settle_s"), math.nan), (("plan", "settle_s"), "1"),
    (("plan", "start_deg"), -361), (("plan", "start_deg"), 361),
    (("plan", "stop_deg"), 721), (("plan", "stop_deg"), 0.0), (("plan", "stop_deg"), -5),
    (("plan", "step_deg"), 0), (("plan", "step_deg"), -1), (("plan", "step_deg"), math.inf),
    (("plan", "step_deg"), 1e-320),  # subnormal: span/step is inf (crashed in floor())
    (("plan", "step_deg"), 1e-4),  # 900001 positions
    (("i2c",), 1), (("i2c", "bus"), -1), (("i2c", "bus"), 256), (("i2c", "bus"), "1"),
    (("slot",), []), (("slot",), {}), (("slot",), 3), (("slot", 0), 3),
    (("slot", 0, "bus"), 256), (("slot", 0, "bus"), 1.0),
    (("slot", 0, "unit"), "a/b"), (("slot", 0, "unit"), ""), (("slot", 0, "unit"), 7),
    (("slot", 1, "axis"), []), (("slot", 1, "axis"), {}), (("slot", 1, "axis", 0), "X"),
    (("slot", 1, "axis", 0, "name"), "1X"), (("slot", 1, "axis", 0, "name"), ""),
    (("slot", 1, "axis", 0, "name"), "X" * 17), (("slot", 1, "axis", 0, "name"), 5),
    (("slot", 1, "axis", 0, "name"), "X Y"),
    (("slot", 1, "axis", 0, "address"), 0x47), (("slot", 1, "axis", 0, "address"), 0x50),
    (("slot", 1, "axis", 0, "address"), "0x4A"), (("slot", 1, "axis", 0, "address"), 74.0),
    (("slot", 1, "axis", 0, "data_rate_sps"), 64), (("slot", 1, "axis", 0, "data_rate_sps"), 8.0),
    (("slot", 1, "axis", 0, "pga"), 3), (("slot", 1, "axis", 0, "pga"), 0),
    (("slot", 1, "axis", 0, "vdd_v"), 2.6), (("slot", 1, "axis", 0, "vdd_v"), 5.6),
    (("slot", 1, "axis", 0, "sensitivity_v_per_g"), 0),
    (("slot", 1, "axis", 0, "sensitivity_v_per_g"), -1.0),
    (("slot", 1, "axis", 0, "phase_deg"), 361), (("slot", 1, "axis", 0, "phase_deg"), "0"),
    (("slot", 1, "axis", 0, "phase_deg"), [0.0]),
    (("slot", 1, "axis", 0, "phase_deg"), {"A": 400.0}),
    (("slot", 1, "axis", 0, "phase_deg"), {"A": "0"}),
    (("product_spec",), ""), (("product_spec",), 5), (("product_spec",), "a\x00b"),
    (("reports_dir",), ""), (("reports_dir",), ["r"]), (("reports_dir",), "r\x00"),
    (("key_file",), ""), (("key_file",), 5), (("key_file",), "k\x00ey"),
]


@pytest.mark.parametrize(("path", "value"), BAD_STATION, ids=lambda x: repr(x)[:40])
def test_bad_station_value(path: Path_, value: Any) -> None:
    msg = reject(set_in(station(), path, value), shown(path))
    if isinstance(value, str) and value and path[-1] in ("station_id", "unit"):
        assert repr(value)[:10] in msg


REQUIRED_STATION: list[Path_] = [
    ("station_id",), ("stage",), ("stage", "driver"), ("slot",), ("slot", 1, "axis"),
    ("slot", 0, "axis", 1, "name"), ("slot", 0, "axis", 1, "address"), ("product_spec",),
]


@pytest.mark.parametrize("path", REQUIRED_STATION, ids=shown)
def test_missing_required_station_key(path: Path_) -> None:
    msg = reject(del_in(station(), path), shown(path))
    assert msg.endswith("missing")


OPTIONAL_STATION: list[Path_] = [
    ("runs",), ("mountings",), ("gravity",), ("plan",), ("i2c",), ("reports_dir",),
    ("key_file",), ("plan", "kind"), ("plan", "samples"), ("plan", "settle_s"),
    ("plan", "start_deg"), ("plan", "stop_deg"), ("plan", "step_deg"), ("i2c", "bus"),
    ("slot", 0, "bus"), ("slot", 0, "axis", 0, "data_rate_sps"), ("slot", 0, "axis", 0, "pga"),
    ("slot", 0, "axis", 0, "vdd_v"), ("slot", 0, "axis", 0, "sensitivity_v_per_g"),
    ("slot", 0, "axis", 0, "phase_deg"), ("stage", "url"),  # stage keys: the driver's business
]


@pytest.mark.parametrize("path", OPTIONAL_STATION, ids=shown)
def test_optional_station_key(path: Path_) -> None:
    parse(del_in(station(), path))


UNKNOWN_AT: list[Path_] = [
    (), ("gravity",), ("plan",), ("i2c",), ("slot", 0), ("slot", 1), ("slot", 0, "axis", 0),
    ("slot", 1, "axis", 1),
]


@pytest.mark.parametrize("where", UNKNOWN_AT, ids=lambda p: shown(p) or "top")
@pytest.mark.parametrize("key", ["colour", "sample", "Runs", "a\nb", "ключ", ""])
def test_unknown_station_key_at_every_level(where: Path_, key: str) -> None:
    d = station()
    get_in(d, where)[key] = 1
    msg = reject(d, shown((*where, key)))
    assert msg.endswith(": unknown key")


def test_unknown_key_in_a_phase_table() -> None:
    d = station()
    d["slot"][0]["axis"][0]["phase_deg"] = {"A": 0.0, "B": 1.0}  # B is not a mounting here
    reject(d, "slot[0].axis[0].phase_deg.B: unknown key")


def test_unknown_plan_keys_depend_on_the_kind() -> None:
    d = station()
    d["plan"]["angles_deg"] = [0, 45, 90]  # only for kind = "list"
    reject(d, "plan.angles_deg: unknown key")
    d = station()
    d["plan"] = {"kind": "list", "angles_deg": [0, 45, 90], "step_deg": 1.0}
    reject(d, "plan.step_deg: unknown key")


def test_stage_parameters_are_kept_verbatim_for_the_driver() -> None:
    d = station()
    d["stage"]["vendor_option"] = {"x": [1, 2]}
    assert parse(d).stage["vendor_option"] == {"x": [1, 2]}


def test_duplicate_addresses_on_one_bus() -> None:
    d = station()
    d["slot"][1]["axis"][0]["address"] = 0x48  # slot 0's X
    msg = reject(d, "slot[1].axis")
    assert "0x48" in msg and "bus 1" in msg and "slot[0] axis X" in msg
    d = station()
    d["slot"][0]["axis"][1]["address"] = 0x48  # inside one slot
    assert "0x48" in reject(d, "slot[0].axis")
    # the same addresses on another bus are a different device
    d = station()
    d["slot"][1]["bus"] = 2
    d["slot"][1]["axis"][0]["address"] = 0x48
    d["slot"][1]["axis"][1]["address"] = 0x49
    cfg = parse(d)
    assert [(s.bus, [a.address for a in s.axes]) for s in cfg.slots] == [
        (1, [0x48, 0x49]), (2, [0x48, 0x49])]


def test_duplicate_axis_names_in_a_slot() -> None:
    d = station()
    d["slot"][0]["axis"][1]["name"] = "X"
    assert "repeat" in reject(d, "slot[0].axis")


def test_duplicate_serials() -> None:
    d = station()
    d["slot"][0]["unit"] = "SN0001"
    d["slot"][1]["unit"] = "SN0001"
    reject(d, "slot: a unit serial appears in two slots")
    d["slot"][1]["unit"] = "SN0002"
    parse(d)


@pytest.mark.parametrize(("runs", "mountings", "ok"), [
    (4, ["A"], True), (4, ["A", "B", "C", "D"], True), (4, ["A", "A", "B", "B"], True),
    (2, ["A", "B"], True), (1, ["D"], True), (4, ["A", "B"], False), (2, ["A", "B", "C"], False),
    (3, ["A", "B", "C", "D"], False), (100, ["A"], True),
])
def test_mountings_count_against_runs(runs: int, mountings: list[str], ok: bool) -> None:
    d = station()
    d["runs"], d["mountings"] = runs, mountings
    if ok:
        cfg = parse(d)
        assert [cfg.mounting_of_run(r) for r in range(runs)] == (
            mountings if len(mountings) == runs else mountings * runs)
    else:
        msg = reject(d, "mountings")
        assert f"expected 1 or {runs} (runs) entries, got {len(mountings)}" in msg


def test_mountings_count_is_checked_against_the_default_runs() -> None:
    d = station()
    del d["runs"]
    d["mountings"] = ["A", "B"]
    reject(d, "mountings")
    d["mountings"] = ["A", "B", "A", "B"]
    assert parse(d).runs == 4


# ---------------------------------------------------------------------------------------------
# Plans


def plan_angles(plan: dict[str, Any]) -> tuple[float, ...]:
    d = station()
    d["plan"] = plan
    return parse(d).plan.angles_deg


def test_plan_sweep() -> None:
    assert plan_angles({"kind": "sweep"}) == tuple(float(a) for a in range(91))
    assert plan_angles({}) == tuple(float(a) for a in range(91))
    a = plan_angles({"kind": "sweep", "start_deg": -30, "stop_deg": 30, "step_deg": 7.5})
    assert a == (-30.0, -22.5, -15.0, -7.5, 0.0, 7.5, 15.0, 22.5, 30.0)
    # a step that does not divide the span stops short of stop_deg
    assert plan_angles({"stop_deg": 10, "step_deg": 3}) == (0.0, 3.0, 6.0, 9.0)
    # floating steps: 0.1 reaches 1.0 (11 positions), not 10
    a = plan_angles({"stop_deg": 1.0, "step_deg": 0.1})
    assert len(a) == 11 and a[-1] == pytest.approx(1.0)
    assert all(isinstance(x, float) for x in a)


def test_plan_up_down() -> None:
    a = plan_angles({"kind": "up-down"})
    assert len(a) == 181
    assert a[:91] == tuple(float(x) for x in range(91))
    assert a[90] == 90.0 and a.count(90.0) == 1
    assert a[91:] == tuple(float(x) for x in range(89, -1, -1))
    assert a == a[::-1]
    assert plan_angles({"kind": "up-down", "stop_deg": 2}) == (0.0, 1.0, 2.0, 1.0, 0.0)
    # two positions up and one back are the minimum of 3
    assert plan_angles({"kind": "up-down", "step_deg": 89.0}) == (0.0, 89.0, 0.0)


def test_plan_full_circle() -> None:
    a = plan_angles({"kind": "full-circle"})  # defaults: 0..360 step 4
    assert len(a) == 90
    assert a[0] == 0.0 and a[-1] == 356.0 and 360.0 not in a
    assert a == tuple(4.0 * i for i in range(90))
    b = plan_angles({"kind": "full-circle", "start_deg": -180, "stop_deg": 180, "step_deg": 4})
    assert len(b) == 90 and b[0] == -180.0 and b[-1] == 176.0
    # when the step does not land on 360, nothing is dropped
    c = plan_angles({"kind": "full-circle", "step_deg": 7})
    assert len(c) == 52 and c[-1] == 357.0
    # a 0..90 "full circle" keeps its end
    assert plan_angles({"kind": "full-circle", "stop_deg": 90, "step_deg": 30}) == (
        0.0, 30.0, 60.0, 90.0)


def test_plan_list() -> None:
    assert plan_angles({"kind": "list", "angles_deg": [0, 90, 180, 270.5]}) == (
        0.0, 90.0, 180.0, 270.5)
    assert plan_angles({"kind": "list", "angles_deg": [5, -5, 5]}) == (5.0, -5.0, 5.0)
    for bad, key in (([0, 1], "plan.angles_deg"), ("0,1,2", "plan.angles_deg"),
                     ([0, 1, "2"], "plan.angles_deg[2]"), ([0, math.nan, 2], "plan.angles_deg[1]"),
                     ([0, 1, True], "plan.angles_deg[2]"), ([math.inf, 1, 2], "plan.angles_deg[0]"),
                     ([[0], 1, 2], "plan.angles_deg[0]")):
        d = station()
        d["plan"] = {"kind": "list", "angles_deg": bad}
        reject(d, key)
    d = station()
    d["plan"] = {"kind": "list"}
    reject(d, "plan.angles_deg: missing")


@pytest.mark.parametrize("plan", [
    {"kind": "sweep", "stop_deg": 1.0},  # 2 positions
    {"kind": "sweep", "step_deg": 60.0},
    {"kind": "full-circle", "step_deg": 180.0},  # 0 and 180
    {"kind": "up-down", "step_deg": 91.0},  # 0 then back: 1 position
])
def test_plans_with_fewer_than_3_positions(plan: dict[str, Any]) -> None:
    d = station()
    d["plan"] = plan
    reject(d, "plan.step_deg")


# ---------------------------------------------------------------------------------------------
# Gravity


@pytest.mark.parametrize(("lat", "h", "g"), [
    (0.0, 0.0, 9.7803253359),  # WGS 84 normal gravity at the equator
    (90.0, 0.0, 9.8321849378),  # at the poles
    (-90.0, 0.0, 9.8321849378),
    (45.0, 0.0, 9.8061977694),
    (-45.0, 0.0, 9.8061977694),
    (45.0, 1000.0, 9.8061977694 - 3.086e-3),  # free-air gradient
    (45.0, -400.0, 9.8061977694 + 400 * 3.086e-6),
])
def test_latitude_and_height_give_normal_gravity(lat: float, h: float, g: float) -> None:
    d = station()
    d["gravity"] = {"latitude_deg": lat, "height_m": h}
    cfg = parse(d)
    assert cfg.g_mps2 == pytest.approx(g, abs=2e-6)
    assert "normal gravity" in cfg.g_source


def test_latitude_alone_means_height_zero() -> None:
    d = station()
    d["gravity"] = {"latitude_deg": 0}
    assert parse(d).g_mps2 == pytest.approx(9.7803253359, abs=1e-6)


def test_given_g() -> None:
    d = station()
    d["gravity"] = {"g_mps2": 9.8157}
    cfg = parse(d)
    assert cfg.g_mps2 == 9.8157 and cfg.g_source == "given"
    for bad in (9.6, 9.95, 0, "9.81", math.nan, True):
        d["gravity"] = {"g_mps2": bad}
        reject(d, "gravity.g_mps2")


@pytest.mark.parametrize("extra", [{"latitude_deg": 45.0}, {"height_m": 10.0},
                                   {"latitude_deg": 45.0, "height_m": 10.0}])
def test_both_g_and_latitude_is_an_error(extra: dict[str, float]) -> None:
    d = station()
    d["gravity"] = {"g_mps2": 9.81, **extra}
    assert "not both" in reject(d, "gravity.g_mps2")


def test_height_without_latitude_is_named_as_such() -> None:
    d = station()
    d["gravity"] = {"height_m": 100.0}
    assert "needs latitude_deg" in reject(d, "gravity.height_m")


# ---------------------------------------------------------------------------------------------
# Product spec validation


BAD_PRODUCT: list[tuple[Path_, Any]] = [
    (("product",), ""), (("product",), 5), (("product",), ["P"]),
    (("limits",), 1.0), (("limits",), []),
    *[(("limits", k), v) for k in LIMIT_UNITS for v in (0, -1.0, math.nan, math.inf, "1", True)],
    (("decision",), "x"), (("decision", "guard_band_u"), -0.1),
    (("decision", "guard_band_u"), 10.5), (("decision", "guard_band_u"), "2"),
    (("decision", "repeatability_p_min"), 0), (("decision", "repeatability_p_min"), 0.6),
    (("decision", "repeatability_p_min"), 1e-10), (("decision", "repeatability_p_min"), math.nan),
    (("convergence",), 1), (("convergence", "max_n"), 2), (("convergence", "max_n"), 100001),
    (("convergence", "max_n"), 90.0), (("convergence", "max_n"), False),
    (("convergence", "tolerance_u"), 0), (("convergence", "tolerance_u"), -1),
    (("convergence", "tolerance_u"), math.inf),
    (("convergence", "max_fraction"), 0), (("convergence", "max_fraction"), 1.5),
    (("convergence", "min_positions"), 2), (("convergence", "min_positions"), 30.0),
    (("compensation",), []), (("compensation", "rms_mps2"), 0),
    (("compensation", "rms_mps2"), "0.003"), (("compensation", "factor"), 0.5),
    (("compensation", "factor"), math.nan),
]


@pytest.mark.parametrize(("path", "value"), BAD_PRODUCT, ids=lambda x: repr(x)[:40])
def test_bad_product_value(path: Path_, value: Any) -> None:
    reject_p(set_in(product(), path, value), shown(path))


@pytest.mark.parametrize("path", [("product",), ("limits",), ("compensation",),
                                  ("compensation", "rms_mps2"),
                                  *[("limits", k) for k in LIMIT_UNITS]], ids=shown)
def test_missing_required_product_key(path: Path_) -> None:
    assert reject_p(del_in(product(), path), shown(path)).endswith("missing")


@pytest.mark.parametrize("path", [("decision",), ("convergence",), ("decision", "guard_band_u"),
                                  ("decision", "repeatability_p_min"),
                                  ("convergence", "max_fraction"),
                                  ("convergence", "min_positions"),
                                  ("convergence", "tolerance_u"), ("compensation", "factor")],
                         ids=shown)
def test_optional_product_key(path: Path_) -> None:
    parse_p(del_in(product(), path))


@pytest.mark.parametrize("where", [(), ("limits",), ("decision",), ("convergence",),
                                   ("compensation",)], ids=lambda p: shown(p) or "top")
@pytest.mark.parametrize("key", ["bias", "limit", "a\tb", "\x00"])
def test_unknown_product_key_at_every_level(where: Path_, key: str) -> None:
    d = product()
    get_in(d, where)[key] = 1.0
    assert reject_p(d, shown((*where, key))).endswith(": unknown key")


# ---------------------------------------------------------------------------------------------
# Names of units and lots

GOOD_NAMES = ["SN0001", "a", "0", "A" * 32, "lot_2024-06", "0abc", "SIM-0001", "x-_-y", "Z9"]
BAD_NAMES: list[Any] = [
    "", "-x", "-", "_x", "a/b", "/abs", "a\\b", "..", ".", "../x", "a..b", ".hidden", "SN.1",
    "a\x00b", "\x00", "a\nb", "SN1\n", "a\tb", "a\rb", "\x7f", "a\x1bb", "SN\u0410",  # Cyrillic А
    "\u0410BC", "SN\u04271", "SN\uff101",  # fullwidth digit
    "\u212aELVIN",  # Kelvin sign, folds to K
    "caf\u00e9", "SN\u200b1",  # zero-width space
    "A" * 33, "S" * 200, " SN1", "SN1 ", "SN 1", "SN:1", "SN*", "SN?", "~root", "$HOME", "C:",
    5, None, b"SN1", ["SN1"], 1.5,
]


@pytest.mark.parametrize("name", GOOD_NAMES)
def test_check_name_accepts(name: str) -> None:
    assert check_name("unit serial", name) == name


@pytest.mark.parametrize("name", BAD_NAMES, ids=lambda n: repr(n)[:30])
def test_check_name_rejects(name: Any) -> None:
    with pytest.raises(InputError) as info:
        check_name("unit serial", name)
    msg = str(info.value)
    one_line(msg)
    assert msg.startswith("unit serial ")
    assert "\x00" not in msg and "\x1b" not in msg


@pytest.mark.parametrize("name", [n for n in BAD_NAMES if isinstance(n, str)][:20])
def test_a_bad_serial_in_a_station_file_names_the_file_and_key(name: str) -> None:
    d = station()
    d["slot"][1]["unit"] = name
    reject(d, "slot[1].unit")


@given(st.text(max_size=40))
def test_check_name_is_the_strict_pattern(name: str) -> None:
    ok = (1 <= len(name) <= 32 and name[0] != "-" and name[0] != "_"
          and all(c.isascii() and (c.isalnum() or c in "-_") for c in name))
    try:
        check_name("lot", name)
    except InputError as exc:
        assert not ok
        one_line(str(exc))
    else:
        assert ok


# ---------------------------------------------------------------------------------------------
# Fuzzing: accepted, or one InputError naming the file and a key; never another exception

LEAVES = st.one_of(
    st.integers(), st.sampled_from([0, 1, -1, 0x48, 2**63, -(2**63) - 1, 10**400]),
    st.floats(allow_nan=True, allow_infinity=True), st.booleans(),
    st.text(max_size=12), st.sampled_from(["", "A", "X", "sweep", "list", "up-down",
                                           "full-circle", "zaber-ascii", "manual", "a\x00"]),
)
KEYS = st.one_of(st.text(max_size=8),
                 st.sampled_from([*STATION_KEYS, *PRODUCT_KEYS, "driver", "kind", "axis",
                                  "address", "name", "unit", "bus", "phase_deg", "angles_deg",
                                  "g_mps2", "latitude_deg", "height_m", *LIMIT_UNITS]))
VALUES = st.recursive(LEAVES, lambda inner: st.one_of(
    st.lists(inner, max_size=4), st.dictionaries(KEYS, inner, max_size=5)), max_leaves=20)


def check_outcome(fn: Any, d: dict[str, Any], source: str, known: tuple[str, ...]) -> bool:
    """Runs ``fn(d)``; True when accepted. A rejection is one line naming the file and a key."""
    try:
        fn(d)
    except InputError as exc:
        msg = str(exc)
        one_line(msg)
        assert msg.startswith(f"{source}: "), msg
        rest = msg[len(source) + 2:]
        names = {*known, *(shown((k,)) for k in d)}
        assert any(rest.startswith(n) for n in names), msg
        return False
    return True


@given(st.dictionaries(KEYS, VALUES, max_size=8))
def test_fuzz_random_station_structures(d: dict[str, Any]) -> None:
    check_outcome(parse, d, SRC, STATION_KEYS)


@given(st.dictionaries(KEYS, VALUES, max_size=6))
def test_fuzz_random_product_structures(d: dict[str, Any]) -> None:
    check_outcome(parse_p, d, PSRC, PRODUCT_KEYS)


def all_paths(d: Any, prefix: Path_ = ()) -> list[Path_]:
    """Every key path (and list index) of a nested TOML value."""
    out: list[Path_] = []
    items: Any = d.items() if isinstance(d, dict) else enumerate(d) if isinstance(d, list) else ()
    for k, v in items:
        out.append((*prefix, k))
        out.extend(all_paths(v, (*prefix, k)))
    return out


def table_paths(d: Any, prefix: Path_ = ()) -> list[Path_]:
    """Every table (dict) of a nested TOML value, the top level included."""
    out: list[Path_] = [prefix] if isinstance(d, dict) else []
    items: Any = d.items() if isinstance(d, dict) else enumerate(d) if isinstance(d, list) else ()
    for k, v in items:
        out.extend(table_paths(v, (*prefix, k)))
    return out


MUTATIONS = st.sampled_from(["drop", "retype", "unknown"])
#: Every key either file format knows, at any level.
ALL_KNOWN = {*STATION_KEYS, *PRODUCT_KEYS, *LIMIT_UNITS, "g_mps2", "latitude_deg", "height_m",
             "driver", "kind", "samples", "settle_s", "start_deg", "stop_deg", "step_deg",
             "angles_deg", "bus", "unit", "axis", "name", "address", "data_rate_sps", "pga",
             "vdd_v", "sensitivity_v_per_g", "phase_deg", "guard_band_u", "repeatability_p_min",
             "max_n", "max_fraction", "min_positions", "tolerance_u", "rms_mps2", "factor",
             "A", "B", "C", "D", "adc_mode", "table", "min_deg", "max_deg", "max_speed_deg_s",
             "accel_deg_s2", "in_position_s"}


def mutate(data: st.DataObject, d: dict[str, Any]) -> tuple[str, Path_, Any]:
    """Drop a key (or list entry), give a key a value of another type, or add an unknown key;
    returns what was done, where, and the new value."""
    kind = data.draw(MUTATIONS)
    if kind == "unknown":
        where = data.draw(st.sampled_from(table_paths(d)))
        key = data.draw(st.text(max_size=6).filter(lambda k: k not in ALL_KNOWN))
        value = data.draw(VALUES)
        get_in(d, where)[key] = value
        return kind, (*where, key), value
    path = data.draw(st.sampled_from(all_paths(d)))
    if kind == "drop":
        parent = get_in(d, path[:-1])
        if isinstance(parent, list):
            parent.pop(path[-1])  # type: ignore[arg-type]
        else:
            del parent[path[-1]]
        return kind, path, None
    old = get_in(d, path)
    new = data.draw(VALUES.filter(lambda v: type(v) is not type(old)))
    set_in(d, path, new)
    return kind, path, new


@given(st.data())
def test_fuzz_mutations_of_the_example_station(data: st.DataObject) -> None:
    d = station()
    kind, path, _ = mutate(data, d)
    ok = check_outcome(parse, d, SRC, STATION_KEYS)
    if kind == "unknown":
        # unknown keys are errors at every level, except the stage's (kept for the driver)
        assert ok == (path[0] == "stage"), (path, ok)
        if not ok:
            with pytest.raises(InputError) as info:
                parse(d)
            assert str(info.value) == f"{SRC}: {shown(path)}: unknown key"
    if kind == "retype" and len(path) == 1 and path[0] in (
            "station_id", "runs", "product_spec", "stage", "slot", "plan", "gravity"):
        assert not ok  # these keys have exactly one acceptable type


@given(st.data())
def test_fuzz_mutations_of_the_example_product(data: st.DataObject) -> None:
    d = product()
    kind, path, new = mutate(data, d)
    ok = check_outcome(parse_p, d, PSRC, PRODUCT_KEYS)
    if kind == "unknown":
        assert not ok
    number = not isinstance(new, bool) and isinstance(new, int | float)
    if kind == "retype" and (len(path) == 1 or not number):
        assert not ok  # every value is a table, a string or a number
    if kind == "retype" and not ok:
        # the spec's keys do not depend on each other: the error names the changed key
        with pytest.raises(InputError) as info:
            parse_p(d)
        assert str(info.value).startswith(f"{PSRC}: {shown(path)}")


# A small TOML writer: top-level keys with inline values, so the fuzzed tables go through
# tomllib exactly as a station file would.


def toml_str(s: str) -> str:
    out = []
    for c in s:
        if c in '"\\':
            out.append("\\" + c)
        elif ord(c) < 0x20 or ord(c) == 0x7F:
            out.append(f"\\u{ord(c):04x}")
        else:
            out.append(c)
    return '"' + "".join(out) + '"'


def toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return toml_str(v)
    if isinstance(v, list):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{toml_str(k)} = {toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(v)


def to_toml(d: dict[str, Any]) -> str:
    return "".join(f"{toml_str(k)} = {toml_value(v)}\n" for k, v in d.items())


def test_the_toml_writer_round_trips_the_examples() -> None:
    assert tomllib.loads(to_toml(station())) == _STATION
    assert tomllib.loads(to_toml(product())) == _PRODUCT


@given(st.data())
def test_fuzz_rendered_toml(data: st.DataObject) -> None:
    if data.draw(st.booleans()):
        d = station()
        mutate(data, d)
        check_outcome(parse, tomllib.loads(to_toml(d)), SRC, STATION_KEYS)
    else:
        d = data.draw(st.dictionaries(KEYS, VALUES, max_size=6))
        check_outcome(parse_p, tomllib.loads(to_toml(d)), PSRC, PRODUCT_KEYS)


# --- the table's motion and the ADC mode (station time, planner) -----------------------------


def test_plan_reads_single_shot_by_default_and_continuous_on_request() -> None:
    assert parse(station()).plan.adc_mode == "single-shot"
    assert parse(station()).plan.single_shot
    d = set_in(station(), ("plan", "adc_mode"), "continuous")
    assert not parse(d).plan.single_shot
    reject(set_in(station(), ("plan", "adc_mode"), "burst"), "plan.adc_mode")


TABLE = {"min_deg": 0.0, "max_deg": 90.0, "max_speed_deg_s": 30.0, "accel_deg_s2": 120.0,
         "in_position_s": 0.05}


def test_table_section_is_optional_and_read_when_given() -> None:
    assert parse(station()).table is None
    t = parse(set_in(station(), ("table",), dict(TABLE))).table
    assert t is not None and (t.min_deg, t.max_deg, t.max_speed_deg_s) == (0.0, 90.0, 30.0)
    assert (t.accel_deg_s2, t.in_position_s) == (120.0, 0.05)
    no_accel = {k: v for k, v in TABLE.items() if k not in ("accel_deg_s2", "in_position_s")}
    t = parse(set_in(station(), ("table",), no_accel)).table
    assert t is not None and t.accel_deg_s2 is None and t.in_position_s == 0.0


@pytest.mark.parametrize(("key", "value"), [("min_deg", "0"), ("max_deg", -10.0),
                                            ("max_speed_deg_s", 0.0), ("accel_deg_s2", -1.0),
                                            ("in_position_s", math.inf), ("speed", 1.0)])
def test_bad_table_values_are_named(key: str, value: Any) -> None:
    reject(set_in(station(), ("table",), {**TABLE, key: value}), f"table.{key}")


def test_a_plan_outside_the_tables_travel_is_refused() -> None:
    d = set_in(station(), ("table",), {**TABLE, "max_deg": 60.0})
    assert "outside the table's travel" in reject(d, "table.max_deg")
