"""The vectorised SPC equals a straightforward loop: the X̄–S chart from subgroups laid end to
end against one numpy call per subgroup, and ``spc_from_records`` against a plain
re-computation of its groups, subgroups and station-health means on messy random records
(interleaved lots, several products and stations, retests, 3-D axes, nulls, NaN and infinity,
integers, missing numbers, attempts without axes), to the last bit."""

from __future__ import annotations

import gc
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from harness.core import spc
from harness.core.errors import InputError
from harness.station.results.db import default_url, init_db, make_engine
from harness.station.results.query import query_attempts
from harness.station.spc import PARAMETERS, spc_from_records


def _reference_moments(groups: list[list[float]]) -> tuple[list[float], list[float]]:
    return ([float(np.asarray(g).mean()) for g in groups],
            [float(np.asarray(g).std(ddof=1)) for g in groups])


@pytest.mark.parametrize("seed", range(5))
def test_the_flat_xbar_s_chart_equals_one_numpy_call_per_subgroup(seed: int) -> None:
    rng = np.random.default_rng(seed)
    sizes = rng.choice([2, 3, 7, 8, 9, 50, 129, 300], size=40)
    groups = [(rng.normal(0.1, 1.0, n) * 10.0 ** rng.integers(-3, 4)).tolist() for n in sizes]
    chart = spc.xbar_s_chart_flat(np.concatenate(groups), sizes)
    means, sds = _reference_moments(groups)
    assert list(chart.means) == means
    assert list(chart.sds) == sds
    assert chart.sizes == tuple(int(n) for n in sizes)
    c4s = np.array([spc.c4(int(n)) for n in sizes])
    assert chart.sigma == float(np.mean(np.array(sds) / c4s))
    assert chart == spc.xbar_s_chart(groups)


def test_the_flat_xbar_s_chart_refuses_what_the_chart_refuses() -> None:
    with pytest.raises(ValueError, match="at least 2 subgroups"):
        spc.xbar_s_chart_flat([1.0, 2.0, 3.0], [2, 1])
    with pytest.raises(ValueError, match="at least 2 subgroups"):
        spc.xbar_s_chart_flat([1.0, 2.0, 3.0, math.nan], [2, 2])
    with pytest.raises(ValueError, match="at least 2 subgroups"):
        spc.xbar_s_chart_flat([1.0, 2.0, 3.0], [2, 2])


def _number(rng: np.random.Generator, loc: float, scale: float) -> Any:
    u = rng.random()
    if u < 0.04:
        return None
    if u < 0.06:
        return math.nan
    if u < 0.07:
        return math.inf
    if u < 0.10:
        return round(rng.normal(loc, scale))
    return float(rng.normal(loc, scale))


def _messy_records(seed: int) -> list[dict[str, Any]]:
    rng = np.random.default_rng(seed)
    out: list[dict[str, Any]] = []
    for _ in range(600):
        station = str(rng.choice(["S1", "S2"]))
        product = str(rng.choice(["P", "Q"]))
        unit = f"U{int(rng.integers(0, 420)):04d}"
        axes: dict[str, Any] = {}
        for axis in rng.choice(["X", "Y", "Z"], size=int(rng.integers(0, 4)), replace=False):
            entry: dict[str, Any] = {
                "bias_mps2": _number(rng, 0.02, 0.08),
                "scale_error_ppm": _number(rng, -500.0, 2000.0),
                "misalignment_deg": _number(rng, 0.1, 0.5),
                "table_zero_deg": _number(rng, 0.0, 0.05),
                "residual_rms_mps2": _number(rng, 0.01, 0.001)}
            if rng.random() < 0.2:  # a 3-D assembly's axis
                entry["direction_error_deg"] = _number(rng, 0.3, 0.1)
            if rng.random() < 0.1:
                del entry["bias_mps2"]
            axes[str(axis)] = entry
        lot = f"L{int(rng.integers(0, 25)):02d}"
        out.append({
            "unit": unit, "attempt": int(rng.integers(1, 3)), "resumed": int(rng.integers(0, 2)),
            "lot": lot, "product": product, "station_id": station,
            "started_utc_ms": int(rng.integers(0, 300)) * 1000,  # ties are common
            "verdict": str(rng.choice(["PASS", "FAIL", "ERROR"])),
            "station_time_s": None if rng.random() < 0.1 else float(rng.normal(1200.0, 3.0)),
            "retries": int(rng.integers(0, 2)),
            "passport_path": f"r/{lot}/{unit}.passport.json",
            "limits": {"bias_mps2": 0.6, "scale_error_ppm": 15000.0,
                       "misalignment_deg": 3.5 if rng.random() < 0.9 else 3.0},
            "axes": axes})
    return out


def _finite(v: Any) -> float | None:
    return float(v) if v is not None and math.isfinite(v) else None


def _reference_groups(records: list[dict[str, Any]]) -> dict[tuple[str, ...], list[tuple[
        float, dict[str, Any]]]]:
    """Each parameter's (value, record) points, the straightforward way."""
    order = sorted(range(len(records)), key=lambda i: (
        records[i]["started_utc_ms"], records[i]["attempt"], records[i]["resumed"], i))
    current: dict[tuple[str, str], dict[str, Any]] = {}
    for i in order:
        current[(records[i]["product"], records[i]["unit"])] = records[i]
    cur = sorted(current.values(), key=lambda r: (
        r["started_utc_ms"], r["attempt"], r["resumed"],
        next(i for i, x in enumerate(records) if x is r)))
    groups: dict[tuple[str, ...], list[tuple[float, dict[str, Any]]]] = {}
    for r in cur:
        for axis, entry in r["axes"].items():
            three_d = entry.get("direction_error_deg") is not None
            for name in PARAMETERS:
                v = _finite(entry.get(name))
                if v is None or (three_d and name == "misalignment_deg"):
                    continue
                groups.setdefault((r["product"], r["station_id"], axis, name), []).append((v, r))
    return dict(sorted(groups.items()))


@pytest.mark.parametrize("seed", range(4))
def test_spc_from_records_equals_a_straightforward_loop(seed: int) -> None:
    records = _messy_records(seed)
    report = spc_from_records(records)
    ref = _reference_groups(records)
    assert [(p.product, p.station, p.axis, p.parameter) for p in report.parameters] == list(ref)
    for p, points in zip(report.parameters, ref.values(), strict=True):
        x = [v for v, _ in points]
        assert p.values == tuple(x) and p.offset == 0
        assert p.units == tuple(r["unit"] for _, r in points)
        assert p.lots == tuple(r["lot"] for _, r in points)
        assert p.capability == spc.capability(x, points[-1][1]["limits"].get(
            p.parameter, points[-1][1]["limits"]["misalignment_deg"]))
        assert p.imr == (spc.imr_chart(x) if len(x) >= 2 else None)
        by_lot: dict[str, list[float]] = {}
        for v, r in points:
            by_lot.setdefault(r["lot"], []).append(v)
        sub = {lot: vs for lot, vs in by_lot.items() if len(vs) >= 2}
        assert p.subgroup_lots == tuple(sub)
        assert p.xbar_s == (spc.xbar_s_chart(list(sub.values())) if len(sub) >= 2 else None)


@pytest.mark.parametrize("seed", range(4))
def test_the_station_health_means_equal_a_straightforward_loop(seed: int) -> None:
    records = _messy_records(seed)
    report = spc_from_records(records)
    for health in report.health:
        mine = sorted((i, r) for i, r in enumerate(records) if r["station_id"] == health.station)
        mine.sort(key=lambda ir: (ir[1]["started_utc_ms"], ir[1]["attempt"],
                                  ir[1]["resumed"], ir[0]))
        by_lot: dict[str, list[dict[str, Any]]] = {}
        for _, r in mine:
            by_lot.setdefault(r["lot"], []).append(r)
        series = {s.name: s for s in health.series}
        for name in ("table_zero_deg", "residual_rms_mps2"):
            want = []
            for group in by_lot.values():
                vs = [v for r in group for e in r["axes"].values()
                      if (v := _finite(e.get(name))) is not None]
                want.append(sum(vs) / len(vs) if vs else math.nan)
            got = series[name].values
            assert series[name].lots == tuple(by_lot)
            assert len(got) == len(want)
            assert all(a == b or (math.isnan(a) and math.isnan(b))
                       for a, b in zip(got, want, strict=True))


@pytest.mark.parametrize("enabled", [True, False])
def test_the_collector_is_as_it_was_after_a_report_and_after_a_refusal(enabled: bool) -> None:
    was = gc.isenabled()
    try:
        (gc.enable if enabled else gc.disable)()
        spc_from_records(_messy_records(0)[:50])
        assert gc.isenabled() is enabled
        with pytest.raises(InputError, match="record 1: field 'lot' must be str"):
            spc_from_records([_messy_records(0)[0], {**_messy_records(0)[1], "lot": 3}])
        assert gc.isenabled() is enabled
    finally:
        (gc.enable if was else gc.disable)()


@pytest.mark.parametrize("enabled", [True, False])
def test_the_collector_is_as_it_was_after_a_query(enabled: bool, tmp_path: Path) -> None:
    engine = make_engine(default_url(tmp_path))
    was = gc.isenabled()
    try:
        init_db(engine)
        (gc.enable if enabled else gc.disable)()
        assert query_attempts(engine) == []
        assert gc.isenabled() is enabled
    finally:
        (gc.enable if was else gc.disable)()
        engine.dispose()
