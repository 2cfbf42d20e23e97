"""SPC over attempt records (the objects ``harness db query --json`` lists): per product,
station, axis and parameter the I-MR and X̄–S charts (subgroups = lots) with the Western
Electric rules and Cp, Cpk, Ppk against the spec's symmetric limits; yield and first-pass yield
per product; station health over time with CUSUM drift alarms.

Which attempts count where:

* **capability and charts** use each unit's *current* attempt — its latest (highest
  ``started_utc_ms``, then ``attempt``, then ``resumed``) — so a retested unit counts once, with
  the numbers that now stand for it; a FAIL's numbers count (a capability without the failures
  would flatter the process); ERROR/INCOMPLETE attempts carry null numbers and drop out. Values
  are taken in the order the attempts started: the within-σ (MR̄/d2) and the rules depend on it.
* **yield** is the share of units whose current attempt is PASS; **first-pass yield** the share
  whose attempt 1 is PASS (of the units whose attempt 1 is in the selection).
* **station health** uses *every* attempt (the station measured the table on each), lot by
  lot in the order the lots started: the table zero (mean over the lot's attempts and axes of
  ``table_zero_deg``, reversal plans only, °), the residual RMS (mean, m/s²), the station time
  per unit (mean ``station_time_s``, s) and the retries (summed per lot), each with a CUSUM
  drift alarm (:func:`harness.core.spc.cusum_drift`). The table zero is judged against
  ``limits.table_zero_deg`` if the spec has one, else ``limits.misalignment_deg`` (the table
  zero is part of every misalignment a single mounting measures).

:func:`spc_from_records` is the single entry point; records are validated first and a bad one
is refused with one line naming its index and field.
"""

from __future__ import annotations

import datetime as dt
import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from operator import attrgetter, itemgetter
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from harness.core.errors import InputError
from harness.core.spc import (
    Capability,
    DriftAlarm,
    IMRChart,
    XbarSChart,
    YieldSummary,
    capability,
    cusum_drift,
    imr_chart,
    xbar_s_chart_flat,
    yield_summary,
)
from harness.station.gcpause import collector_paused

#: The per-axis parameters charted, in the passport's number names.
PARAMETERS: tuple[str, ...] = ("bias_mps2", "scale_error_ppm", "misalignment_deg",
                               "direction_error_deg")
#: Where a parameter's spec limit is looked up when the spec has none of its own name: a 3-D
#: assembly's direction error is what its misalignment limit bounds.
LIMIT_FALLBACK: Mapping[str, str] = {"direction_error_deg": "misalignment_deg",
                                     "table_zero_deg": "misalignment_deg"}
#: Most points an I-MR or X̄–S result keeps for plotting (the latest); the statistics use all.
PLOT_POINTS = 2000

#: The per-axis numbers SPC reads (each a number or null in a record).
_AXIS_NUMBERS = (*PARAMETERS, "table_zero_deg", "residual_rms_mps2")
_REQUIRED: tuple[tuple[str, type | tuple[type, ...]], ...] = (
    ("unit", str), ("attempt", int), ("lot", str), ("product", str), ("station_id", str),
    ("started_utc_ms", int), ("verdict", str), ("axes", dict), ("limits", dict))
#: The required fields' exact types in :data:`_REQUIRED`'s order, and the one call that reads
#: them all: the common record is checked in one step.
_REQUIRED_TYPES = tuple(kind for _, kind in _REQUIRED)
_get_required = itemgetter(*(key for key, _ in _REQUIRED))
_get_axis_numbers = itemgetter(*_AXIS_NUMBERS)
#: The exact types an axis number may have without a closer look.
_PLAIN_NUMBER_TYPES = frozenset((float, int, type(None)))


class Attempt(NamedTuple):
    """One validated attempt record (the fields SPC reads; ``record`` is its index in the
    list). Its axes' numbers are rows ``row0``, ``row0 + 1``, … of the batch's
    :class:`_Numbers`, one per name in ``axes``. An immutable tuple rather than a frozen
    dataclass: 10⁵ of them are built per report, at a third of the cost."""

    record: int
    unit: str
    attempt: int
    resumed: int
    lot: str
    product: str
    station: str
    started_utc_ms: int
    verdict: str
    station_time_s: float | None
    retries: int
    passport_path: str | None
    limits: Mapping[str, Any]
    axes: tuple[str, ...]
    row0: int


def _number(rec: Mapping[str, Any], key: str, where: str) -> float | None:
    v = rec.get(key)
    if v is None:
        return None
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise InputError(f"{where}: field '{key}' must be a number or null, got {v!r}")
    return float(v)


def _check_required(rec: Mapping[str, Any], where: str) -> None:
    try:
        if tuple(map(type, _get_required(rec))) == _REQUIRED_TYPES:
            return  # every field present with exactly its type: nothing to say
    except KeyError:
        pass  # the loop names the missing field
    for key, kind in _REQUIRED:
        if key not in rec:
            raise InputError(f"{where}: field '{key}' is missing")
        v = rec[key]
        if isinstance(v, bool) or not isinstance(v, kind):
            names = kind.__name__ if isinstance(kind, type) else "/".join(k.__name__ for k in kind)
            raise InputError(f"{where}: field '{key}' must be {names}, got {v!r}")


def _check_axis(entry: Any, name: str, where: str) -> tuple[Any, ...]:
    """The axis's numbers in :data:`_AXIS_NUMBERS`' order, each refused unless a number or
    null (the careful path, for what the common one does not take)."""
    if not isinstance(entry, Mapping):
        raise InputError(f"{where}: field 'axes.{name}' must be an object, got {entry!r}")
    row = tuple(entry.get(key) for key in _AXIS_NUMBERS)
    for key, v in zip(_AXIS_NUMBERS, row, strict=True):
        if v is not None and (isinstance(v, bool) or not isinstance(v, (int, float))):
            raise InputError(f"{where}: field 'axes.{name}.{key}' must be a number or "
                             f"null, got {v!r}")
    return row


def _attempt(i: int, rec: Any, rows: list[tuple[Any, ...]]) -> Attempt:
    """Record ``i`` validated; its axes' numbers are appended to ``rows``, one tuple per axis
    (a tuple, not a list: the collector stops tracking a tuple of numbers, so 10⁵ records'
    rows do not make every collection longer)."""
    where = f"record {i}"
    if not isinstance(rec, Mapping):
        raise InputError(f"{where}: expected a JSON object (an attempt record), got "
                         f"{type(rec).__name__}")
    _check_required(rec, where)
    row0 = len(rows)
    axes = rec["axes"]
    for name, entry in axes.items():
        try:  # the common case: a dict with all six, plain numbers, in one call
            row = _get_axis_numbers(entry) if type(entry) is dict else None
        except KeyError:
            row = None
        if row is None or not _PLAIN_NUMBER_TYPES.issuperset(map(type, row)):
            row = _check_axis(entry, name, where)
        rows.append(row)
    resumed = rec.get("resumed", 0) or 0
    retries = rec.get("retries", 0) or 0
    if isinstance(resumed, bool) or not isinstance(resumed, int):
        raise InputError(f"{where}: field 'resumed' must be an integer, got {resumed!r}")
    if isinstance(retries, bool) or not isinstance(retries, int):
        raise InputError(f"{where}: field 'retries' must be an integer, got {retries!r}")
    path = rec.get("passport_path")
    return Attempt(i, rec["unit"], rec["attempt"], resumed, rec["lot"], rec["product"],
                   rec["station_id"], rec["started_utc_ms"], rec["verdict"],
                   _number(rec, "station_time_s", where), retries,
                   path if isinstance(path, str) else None, rec["limits"], tuple(axes), row0)


@dataclass(frozen=True)
class _Numbers:
    """The axes' numbers of a batch of records: ``values`` a row per axis and a column per
    :data:`_AXIS_NUMBERS` name (each in its own unit), NaN for a null or non-finite number —
    what SPC leaves out; ``three_d`` per row whether the axis is a 3-D assembly's (its
    ``direction_error_deg`` is not null)."""

    values: NDArray[np.float64]
    three_d: NDArray[np.bool_]


def _number_table(rows: list[tuple[Any, ...]]) -> _Numbers:
    values = np.array(rows, dtype=float).reshape(len(rows), len(_AXIS_NUMBERS))
    values[~np.isfinite(values)] = np.nan
    col = _AXIS_NUMBERS.index("direction_error_deg")
    three_d = np.fromiter((r[col] is not None for r in rows), dtype=bool, count=len(rows))
    return _Numbers(values, three_d)


def parse_since(since: str | dt.date | dt.datetime | None) -> int | None:
    """``--since`` as UTC milliseconds: an ISO date (midnight UTC) or date-time (naive = UTC)."""
    if since is None:
        return None
    if isinstance(since, str):
        try:
            since = dt.datetime.fromisoformat(since.strip())
        except ValueError:
            raise InputError(f"--since: expected an ISO date or date-time (2026-12-01 or "
                             f"2026-12-01T08:00), got {since!r}") from None
    if not isinstance(since, dt.datetime):
        since = dt.datetime(since.year, since.month, since.day)
    if since.tzinfo is None:
        since = since.replace(tzinfo=dt.UTC)
    return int(since.timestamp() * 1000)


# -- results ------------------------------------------------------------------------------------

@dataclass(frozen=True)
class ParameterSpc:
    """SPC of one parameter of one axis of a product on a station, from current attempts in the
    order they started. ``values``, ``units`` and ``lots`` are the last :data:`PLOT_POINTS`
    points (for plots; not in ``to_dict``); ``alarms`` name every Western Electric hit (``I``
    and ``Xbar`` charts) and out-of-limit moving range (``MR``) or subgroup s (``S``)."""

    product: str
    station: str
    axis: str
    parameter: str
    capability: Capability
    imr: IMRChart | None
    xbar_s: XbarSChart | None
    subgroup_lots: tuple[str, ...]
    alarms: tuple[Mapping[str, Any], ...]
    values: tuple[float, ...] = field(repr=False)
    units: tuple[str, ...] = field(repr=False)
    lots: tuple[str, ...] = field(repr=False)
    offset: int = 0

    def to_dict(self) -> dict[str, Any]:
        """The ``--json`` contract: n, mean, sd, cp, cpk, cpk_ci95, ppk, alarms, and more."""
        cap = self.capability.to_dict()
        return {"product": self.product, "station": self.station, "axis": self.axis,
                "parameter": self.parameter, "limit": cap["limit"], "n": cap["n"],
                "mean": cap["mean"], "sd": cap["sd"], "cp": cap["cp"], "cpk": cap["cpk"],
                "cpk_ci95": cap["cpk_ci95"], "ppk": cap["ppk"], "alarms": list(self.alarms),
                "cp_ci95": cap["cp_ci95"], "pp": cap["pp"], "ppk_ci95": cap["ppk_ci95"],
                "sigma_within": cap["sigma_within"], "nu_within": cap["nu_within"],
                "imr": None if self.imr is None else _chart_summary(self.imr.to_dict()),
                "xbar_s": None if self.xbar_s is None else {
                    **_chart_summary(self.xbar_s.to_dict()), "lots": list(self.subgroup_lots)}}


def _chart_summary(d: dict[str, Any]) -> dict[str, Any]:
    # the rule hits are already in ``alarms`` with unit and lot names
    return {k: v for k, v in d.items() if k not in ("rules", "mr_beyond", "s_beyond")}


@dataclass(frozen=True)
class ProductYield:
    """Yield and first-pass yield of one product's units."""

    product: str
    summary: YieldSummary

    def to_dict(self) -> dict[str, Any]:
        return {"product": self.product, **self.summary.to_dict()}


@dataclass(frozen=True)
class HealthSeries:
    """One station-health series in time order: ``per`` is ``lot`` (one point per lot),
    ``labels`` and ``lots`` the lot of each point, ``values`` in ``unit``; ``limit`` the spec
    limit it is judged against (None: none applies) and ``drift`` its CUSUM alarm."""

    name: str
    unit: str
    per: str
    labels: tuple[str, ...]
    lots: tuple[str, ...]
    values: tuple[float, ...]
    limit: float | None
    drift: DriftAlarm

    def to_dict(self) -> dict[str, Any]:
        first = self.drift.first_alarm
        return {"name": self.name, "unit": self.unit, "per": self.per, "n": len(self.values),
                "limit": self.limit,
                "alarm": None if first is None else {
                    "index": first, "label": self.labels[first], "lot": self.lots[first],
                    "value": self.values[first], "direction": self.drift.direction},
                "drift": {k: v for k, v in self.drift.to_dict().items() if k != "alarms"}}


@dataclass(frozen=True)
class StationHealth:
    """Station health of one station: its series (table zero, residual RMS, station time per
    attempt, retries per lot) with drift alarms."""

    station: str
    series: tuple[HealthSeries, ...]

    def to_dict(self) -> dict[str, Any]:
        return {"station": self.station, "series": [s.to_dict() for s in self.series]}


@dataclass(frozen=True)
class SpcReport:
    """Everything ``harness spc`` shows. ``unit_pages`` / ``lot_pages`` map a current attempt's
    unit (``product/unit``) and a lot (``product/lot``) to its HTML page beside the passport."""

    product: str | None
    station: str | None
    since_utc_ms: int | None
    n_records: int
    n_units: int
    parameters: tuple[ParameterSpc, ...]
    yields: tuple[ProductYield, ...]
    health: tuple[StationHealth, ...]
    unit_pages: Mapping[str, str] = field(repr=False)
    lot_pages: Mapping[str, str] = field(repr=False)

    @property
    def drift_alarms(self) -> tuple[tuple[str, HealthSeries], ...]:
        """(station, series) of every health series whose drift alarm fired."""
        return tuple((h.station, s) for h in self.health for s in h.series if s.drift.alarmed)

    def to_dict(self) -> dict[str, Any]:
        return {"filters": {"product": self.product, "station": self.station,
                            "since_utc_ms": self.since_utc_ms},
                "basis": "capability and charts: each unit's current (latest) attempt; "
                         "station health: every attempt",
                "n_records": self.n_records, "n_units": self.n_units,
                "parameters": [p.to_dict() for p in self.parameters],
                "yield": [y.to_dict() for y in self.yields],
                "station_health": [h.to_dict() for h in self.health],
                "drift_alarms": [{"station": st, "series": s.name,
                                  "label": s.labels[s.drift.first_alarm or 0]}
                                 for st, s in self.drift_alarms]}


# -- computation --------------------------------------------------------------------------------

def _limit(limits: Mapping[str, Any], name: str) -> float | None:
    for key in (name, LIMIT_FALLBACK.get(name)):
        if key is None:
            continue
        v = limits.get(key)
        if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v > 0:
            return float(v)
    return None


_order = attrgetter("started_utc_ms", "attempt", "resumed", "record")


def _first_appearance_groups(codes: NDArray[np.int64]) -> tuple[
        NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]:
    """Points grouped by their code, the groups in the order of their first point and each
    group's points in their own order: (the points' indexes in that order, each group's code,
    each group's size)."""
    uniq, first, inverse, counts = np.unique(codes, return_index=True, return_inverse=True,
                                             return_counts=True)
    by_first = np.argsort(first, kind="stable")
    rank = np.empty(uniq.size, dtype=np.int64)
    rank[by_first] = np.arange(uniq.size)
    order = np.argsort(rank[inverse.ravel()], kind="stable")
    return order, uniq[by_first], counts[by_first]


@dataclass(frozen=True)
class _Points:
    """One parameter's points, in the order the attempts started: ``values`` (the parameter's
    unit) and ``which``, per point, the index of its attempt in ``attempts``; ``lot_codes``
    gives each of ``attempts`` its lot as an index into ``lot_names``."""

    values: NDArray[np.float64]
    which: NDArray[np.int64]
    attempts: Sequence[Attempt]
    lot_codes: NDArray[np.int64]
    lot_names: Sequence[str]

    def who(self, i: int) -> tuple[str, str]:
        """(unit, lot) of point ``i``."""
        a = self.attempts[int(self.which[i])]
        return a.unit, a.lot


def _parameter_spc(product: str, station: str, axis: str, parameter: str, points: _Points,
                   limit: float | None) -> ParameterSpc:
    x = points.values
    cap = capability(x, limit)
    alarms: list[dict[str, Any]] = []
    imr = imr_chart(x) if x.size >= 2 else None
    if imr is not None:
        for hit in imr.rules:
            unit, lot = points.who(hit.index)
            alarms.append({"chart": "I", "rule": hit.rule, "index": hit.index, "side": hit.side,
                           "unit": unit, "lot": lot})
        for i in imr.mr_beyond:
            unit, lot = points.who(i)
            alarms.append({"chart": "MR", "rule": 1, "index": i, "side": 1, "unit": unit,
                           "lot": lot})
    # X̄–S subgroups: the lots, in the order of their first current attempt
    order, lot_codes, sizes = _first_appearance_groups(points.lot_codes[points.which])
    kept = sizes >= 2
    in_kept = np.repeat(kept, sizes)  # the points are grouped lot by lot in that order
    sub_lots = tuple(points.lot_names[c] for c in lot_codes[kept].tolist())
    xbs = (xbar_s_chart_flat(x[order][in_kept], sizes[kept]) if len(sub_lots) >= 2
           else None)
    if xbs is not None:
        for hit in xbs.rules:
            alarms.append({"chart": "Xbar", "rule": hit.rule, "index": hit.index,
                           "side": hit.side, "unit": None, "lot": sub_lots[hit.index]})
        for i in xbs.s_beyond:
            alarms.append({"chart": "S", "rule": 1, "index": i, "side": 0, "unit": None,
                           "lot": sub_lots[i]})
    start = max(0, x.size - PLOT_POINTS)
    tail = [points.attempts[w] for w in points.which[start:].tolist()]
    return ParameterSpc(product, station, axis, parameter, cap, imr, xbs, sub_lots,
                        tuple(alarms), tuple(x[start:].tolist()), tuple(a.unit for a in tail),
                        tuple(a.lot for a in tail), start)


def _parameter_points(cur: Sequence[Attempt], numbers: _Numbers) -> list[
        tuple[tuple[str, str, str, str], _Points]]:
    """Every parameter's points from the current attempts (in start order), sorted by
    (product, station, axis, parameter); a parameter without a finite value has none."""
    lot_code: dict[str, int] = {}
    codes = np.fromiter((lot_code.setdefault(a.lot, len(lot_code)) for a in cur),
                        dtype=np.int64, count=len(cur))
    lot_names = tuple(lot_code)
    # per (product, station, axis): the attempts' indexes in ``cur`` and their number rows
    by_axis: dict[tuple[str, str, str], tuple[list[int], list[int]]] = {}
    for k, a in enumerate(cur):
        for j, axis in enumerate(a.axes):
            key = (a.product, a.station, axis)
            got = by_axis.get(key)
            if got is None:
                got = by_axis[key] = ([], [])
            got[0].append(k)
            got[1].append(a.row0 + j)
    out = []
    for (product, station, axis), (which, rows) in by_axis.items():
        which_a = np.array(which, dtype=np.int64)
        table = numbers.values[rows]
        flat = ~numbers.three_d[rows]
        for col, name in enumerate(PARAMETERS):
            ok = ~np.isnan(table[:, col])
            # a 3-D axis's misalignment_deg is its direction error under the per-axis name:
            # charted once, as direction_error_deg
            if name == "misalignment_deg":
                ok &= flat
            if ok.any():
                out.append(((product, station, axis, name),
                            _Points(table[ok, col], which_a[ok], cur, codes, lot_names)))
    out.sort(key=lambda kp: kp[0])
    return out


def _mean(values: list[float]) -> float:
    return sum(values) / len(values) if values else math.nan


def _lot_means(groups: Sequence[Sequence[Attempt]], column: NDArray[np.float64]) -> list[float]:
    """Per group of attempts, the mean of ``column``'s finite numbers over their axes (NaN:
    none), summed in the attempts' and axes' order as a plain loop would."""
    ordered = [a for g in groups for a in g]
    n_axes = np.fromiter((len(a.axes) for a in ordered), dtype=np.int64, count=len(ordered))
    row0 = np.fromiter((a.row0 for a in ordered), dtype=np.int64, count=len(ordered))
    ends = np.cumsum(n_axes)
    # the attempts' rows of the number table, laid end to end
    values = column[np.arange(int(ends[-1]) if ends.size else 0)
                    - np.repeat(ends - n_axes - row0, n_axes)]
    bounds = np.concatenate(([0], ends))[np.cumsum([0, *map(len, groups)])].tolist()
    out = []
    for lo, hi in itertools.pairwise(bounds):
        seg = values[lo:hi]
        # a list's sum: the same additions in the same order as the per-attempt loop had
        out.append(_mean(seg[~np.isnan(seg)].tolist()))
    return out


def _health(station: str, attempts: list[Attempt], numbers: _Numbers) -> StationHealth:
    """Per lot, in the order the lots started: the mean table zero, residual RMS and station
    time of the lot's attempts, and the retries summed over them. Lot by lot, not attempt by
    attempt: a station drifts over days, and a CUSUM over 10⁵ single attempts would raise a
    false alarm every few hundred (its in-control ARL) whatever the station did."""
    by_lot: dict[str, list[Attempt]] = {}
    for a in attempts:
        by_lot.setdefault(a.lot, []).append(a)
    lots = tuple(by_lot)
    groups = list(by_lot.values())
    tz = _lot_means(groups, numbers.values[:, _AXIS_NUMBERS.index("table_zero_deg")])
    rms = _lot_means(groups, numbers.values[:, _AXIS_NUMBERS.index("residual_rms_mps2")])
    times = [_mean([a.station_time_s for a in g if a.station_time_s is not None])
             for g in groups]
    retries = [float(sum(a.retries for a in g)) for g in groups]
    limit_tz = _limit(attempts[-1].limits, "table_zero_deg") if attempts else None
    series = []
    for name, unit, vals, lim in (("table_zero_deg", "deg", tz, limit_tz),
                                  ("residual_rms_mps2", "m/s²", rms, None),
                                  ("station_time_s", "s", times, None),
                                  ("retries_per_lot", "retries", retries, None)):
        if all(math.isnan(v) for v in vals):
            continue
        # drift is judged from the series' own start (a station's table zero need not be
        # nil, only steady); a zero that is off from the first lot is the limit's business
        series.append(HealthSeries(name, unit, "lot", lots, lots, tuple(vals), lim,
                                   cusum_drift(vals)))
    return StationHealth(station, tuple(series))


def _page(passport_path: str | None) -> str | None:
    if not passport_path or not passport_path.endswith(".passport.json"):
        return None
    return passport_path[: -len(".passport.json")] + ".html"


def spc_from_records(records: Sequence[Any], product: str | None = None,
                     station: str | None = None,
                     since: str | dt.date | dt.datetime | None = None) -> SpcReport:
    """SPC of attempt records (a list of ``harness db query --json`` objects), selected by
    product, station id and start time (``since``: attempts started at or after it)."""
    if isinstance(records, (str, bytes)) or not isinstance(records, Sequence):
        raise InputError("records: expected a JSON list of attempt records")
    since_ms = parse_since(since)
    with collector_paused():
        return _spc(records, product, station, since_ms)


def _spc(records: Sequence[Any], product: str | None, station: str | None,
         since_ms: int | None) -> SpcReport:
    rows: list[tuple[Any, ...]] = []
    attempts = [_attempt(i, r, rows) for i, r in enumerate(records)]
    numbers = _number_table(rows)
    chosen = [a for a in attempts
              if (product is None or a.product == product)
              and (station is None or a.station == station)
              and (since_ms is None or a.started_utc_ms >= since_ms)]
    chosen.sort(key=_order)

    current: dict[tuple[str, str], Attempt] = {}
    first: dict[tuple[str, str], Attempt] = {}
    for a in chosen:  # in start order: the last one seen is the latest
        key = (a.product, a.unit)
        current[key] = a
        if a.attempt == 1:
            first[key] = a  # the latest resumption of attempt 1 stands for it
    cur = sorted(current.values(), key=_order)

    # the latest attempt's spec stands for the group
    params = tuple(_parameter_spc(*key, pts,
                                  _limit(pts.attempts[int(pts.which[-1])].limits, key[3]))
                   for key, pts in _parameter_points(cur, numbers))

    yields = []
    for prod in sorted({k[0] for k in current}):
        keys = [k for k in current if k[0] == prod]
        yields.append(ProductYield(prod, yield_summary(
            [current[k].verdict for k in keys],
            [first[k].verdict if k in first else None for k in keys])))

    by_station: dict[str, list[Attempt]] = {}
    for a in chosen:
        by_station.setdefault(a.station, []).append(a)
    health = tuple(_health(st, atts, numbers) for st, atts in sorted(by_station.items()))

    unit_pages: dict[str, str] = {}
    lot_pages: dict[str, str] = {}
    for a in chosen:
        page = _page(a.passport_path)
        if page is None:
            continue
        if current.get((a.product, a.unit)) is a:
            unit_pages[f"{a.product}/{a.unit}"] = page
        lot_pages.setdefault(f"{a.product}/{a.lot}",
                             page.rsplit("/", 1)[0] + "/index.html" if "/" in page
                             else "index.html")
    return SpcReport(product, station, since_ms, len(attempts), len(current), params,
                     tuple(yields), health, unit_pages, lot_pages)
