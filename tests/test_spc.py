"""SPC: the chart constants against the standard tables, the Western Electric rules on textbook
sequences and against a brute-force reading of their definitions, capability numbers of
``spc_from_records`` against an independent numpy computation, the coverage of the 95 %
intervals, the drift alarm on a table zero creeping lot by lot, the dashboard and the command."""

from __future__ import annotations

import argparse
import datetime as dt
import json
import math
from html.parser import HTMLParser
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from benchmarks.bench_spc import LIMITS, simulated_records
from harness.cli import spc as spc_cli
from harness.core import spc
from harness.core.errors import HarnessError, InputError
from harness.station.dashboard import dashboard_html, write_dashboard
from harness.station.spc import spc_from_records

# -- constants ----------------------------------------------------------------------------------

# Montgomery, Introduction to Statistical Quality Control, Appendix VI (to the table's digits)
TABLE = {2: (0.7979, 2.659, 0.0, 3.267), 5: (0.9400, 1.427, 0.0, 2.089),
         6: (0.9515, 1.287, 0.030, 1.970), 10: (0.9727, 0.975, 0.284, 1.716),
         25: (0.9896, 0.606, 0.565, 1.435)}


@pytest.mark.parametrize("n", sorted(TABLE))
def test_xbar_s_constants_match_the_standard_table(n: int) -> None:
    c4, a3, b3, b4 = TABLE[n]
    assert spc.c4(n) == pytest.approx(c4, abs=5e-5)
    assert spc.a3(n) == pytest.approx(a3, abs=5e-4)
    assert spc.b3(n) == pytest.approx(b3, abs=5e-4)
    assert spc.b4(n) == pytest.approx(b4, abs=5e-4)


def test_individuals_constants_are_the_textbook_2_66_and_3_267() -> None:
    assert abs(spc.D2_PAIR - 1.128) < 5e-4
    assert abs(spc.D3_PAIR - 0.853) < 5e-4
    assert round(spc.E2, 2) == 2.66
    assert round(spc.D4_PAIR, 3) == 3.267


def test_imr_limits_are_mean_plus_minus_e2_mr_bar() -> None:
    x = [1.0, 3.0, 2.0, 5.0, 4.0]
    chart = spc.imr_chart(x)
    mr_bar = (2 + 1 + 3 + 1) / 4
    assert chart.mr_bar == mr_bar and chart.center == 3.0
    assert chart.i_ucl == pytest.approx(3.0 + spc.E2 * mr_bar)
    assert chart.i_lcl == pytest.approx(3.0 - spc.E2 * mr_bar)
    assert chart.mr_ucl == pytest.approx(spc.D4_PAIR * mr_bar)


def test_xbar_s_with_equal_sizes_uses_a3_b3_b4() -> None:
    rng = np.random.default_rng(5)
    groups = rng.normal(10.0, 2.0, (12, 6))
    chart = spc.xbar_s_chart(groups.tolist())
    s_bar = groups.std(axis=1, ddof=1).mean()
    grand = groups.mean()
    assert chart.s_bar == pytest.approx(s_bar, rel=1e-12)
    assert chart.xbar_ucl[0] == pytest.approx(grand + spc.a3(6) * s_bar, rel=1e-12)
    assert chart.xbar_lcl[3] == pytest.approx(grand - spc.a3(6) * s_bar, rel=1e-12)
    assert chart.s_ucl[0] == pytest.approx(spc.b4(6) * s_bar, rel=1e-12)
    assert chart.s_lcl[0] == pytest.approx(spc.b3(6) * s_bar, rel=1e-12)


def test_the_moving_range_degrees_of_freedom_match_the_variance_of_sigma_hat() -> None:
    rng = np.random.default_rng(11)
    n = 40
    x = rng.normal(0.0, 1.0, (20000, n))
    sigma_hat = np.abs(np.diff(x, axis=1)).mean(axis=1) / spc.D2_PAIR
    nu_mc = 1.0 / (2.0 * sigma_hat.var())
    assert spc.moving_range_dof(n) == pytest.approx(nu_mc, rel=0.05)
    assert 0.55 * (n - 1) < spc.moving_range_dof(n) < 0.65 * (n - 1)


# -- Western Electric rules ---------------------------------------------------------------------

def _hits(z: list[float]) -> set[tuple[int, int, int]]:
    return {(h.rule, h.index, h.side) for h in spc.western_electric(z)}


def test_rule_1_one_point_beyond_three_sigma() -> None:
    assert _hits([0.0, 0.2, 3.5, 0.1]) == {(1, 2, 1)}
    assert (1, 1, -1) in _hits([0.0, -3.1, 0.0])
    assert not any(r == 1 for r, _, _ in _hits([2.99, -2.99]))


def test_rule_2_two_of_three_beyond_two_sigma_on_one_side() -> None:
    assert (2, 3, 1) in _hits([0.0, 2.5, 0.5, 2.2])
    assert not any(r == 2 for r, _, _ in _hits([2.5, 0.0, 0.0, 2.2]))  # 4 apart: no
    assert not any(r == 2 for r, _, _ in _hits([2.5, -2.5, 0.0]))  # opposite sides: no
    assert (2, 2, -1) in _hits([-2.1, 0.3, -2.6])


def test_rule_3_four_of_five_beyond_one_sigma_on_one_side() -> None:
    assert (3, 4, 1) in _hits([1.5, 1.5, 0.0, 1.5, 1.5])
    assert not any(r == 3 for r, _, _ in _hits([1.5, 1.5, 0.0, 0.0, 1.5, 1.5]))
    assert (3, 5, -1) in _hits([0.0, -1.2, -1.1, -1.3, 0.2, -1.4])


def test_rule_4_eight_in_a_row_on_one_side() -> None:
    assert _hits([0.5] * 8) == {(4, 7, 1)}
    assert _hits([0.5] * 7) == set()
    assert _hits([-0.3] * 9) == {(4, 7, -1), (4, 8, -1)}
    assert _hits([0.5] * 7 + [-0.1] + [0.5]) == set()


def _reference(z: list[float]) -> set[tuple[int, int, int]]:
    """The rules read off their definitions, one window at a time."""
    out = set()
    for i in range(len(z)):
        for side in (1, -1):
            s = [side * v for v in z[: i + 1]]
            if s[i] > 3:
                out.add((1, i, side))
            if s[i] > 2 and sum(v > 2 for v in s[-3:]) >= 2:
                out.add((2, i, side))
            if s[i] > 1 and sum(v > 1 for v in s[-5:]) >= 4:
                out.add((3, i, side))
            if i >= 7 and all(v > 0 for v in s[-8:]):
                out.add((4, i, side))
    return out


@settings(max_examples=150, deadline=None)
@given(st.lists(st.floats(-4.5, 4.5, allow_nan=False), max_size=40))
def test_the_rules_agree_with_their_definitions(z: list[float]) -> None:
    assert _hits(z) == _reference(z)
    assert _hits([-v for v in z]) == {(r, i, -s) for r, i, s in _reference(z)}


# -- capability ---------------------------------------------------------------------------------

def _independent(records: list[dict[str, Any]]) -> dict[tuple[str, str, str], dict[str, float]]:
    """Cp, Cpk, Ppk per (station, axis, parameter), by hand: latest attempt per unit, numbers
    in start order, σ_within = mean |Δx| / (2/√π), sd with n − 1."""
    latest: dict[str, dict[str, Any]] = {}
    for r in sorted(records, key=lambda r: (r["started_utc_ms"], r["attempt"], r["resumed"])):
        latest[r["unit"]] = r
    cur = sorted(latest.values(), key=lambda r: r["started_utc_ms"])
    out = {}
    for axis in cur[0]["axes"]:
        for name in ("bias_mps2", "scale_error_ppm", "misalignment_deg"):
            x = np.array([r["axes"][axis][name] for r in cur
                          if r["axes"][axis][name] is not None])
            lim = cur[-1]["limits"][name]
            sw = np.mean(np.abs(x[1:] - x[:-1])) / (2.0 / np.sqrt(np.pi))
            s = np.sqrt(np.sum((x - x.mean()) ** 2) / (x.size - 1))
            m = abs(x.mean())
            nu = spc.moving_range_dof(x.size)
            out[(cur[0]["station_id"], axis, name)] = {
                "n": x.size, "mean": x.mean(), "sd": s, "cp": lim / (3 * sw),
                "cpk": (lim - m) / (3 * sw), "ppk": (lim - m) / (3 * s),
                "cpk_half": 1.959963984540054 * np.sqrt(1 / (9 * x.size)
                                                        + ((lim - m) / (3 * sw)) ** 2
                                                        / (2 * nu))}
    return out


@settings(max_examples=12, deadline=None)
@given(st.integers(0, 2**31), st.integers(5, 300), st.floats(0.0, 0.3))
def test_cpk_of_every_parameter_equals_an_independent_computation(
        seed: int, n: int, retests: float) -> None:
    records = simulated_records(n, seed=seed, lot_size=17, retest_fraction=retests)
    # an ERROR attempt without numbers must drop out of the capability
    records[0]["axes"]["X"]["bias_mps2"] = None
    # and the JSON round trip is what the command prints
    got = json.loads(json.dumps(spc_from_records(records).to_dict()))
    want = _independent(records)
    assert len(got["parameters"]) == len(want) == 9
    for p in got["parameters"]:
        ref = want[(p["station"], p["axis"], p["parameter"])]
        assert p["n"] == ref["n"]
        for key in ("mean", "sd", "cp", "cpk", "ppk"):
            assert math.isclose(p[key], ref[key], rel_tol=1e-9, abs_tol=1e-12), key
        lo, hi = p["cpk_ci95"]
        assert math.isclose(hi - p["cpk"], ref["cpk_half"], rel_tol=1e-9)
        assert math.isclose(p["cpk"] - lo, ref["cpk_half"], rel_tol=1e-9)


def test_a_retest_replaces_the_first_attempt_in_capability_but_not_in_first_pass_yield() -> None:
    records = simulated_records(40, seed=2, retest_fraction=0.0)
    retest = json.loads(json.dumps(records[5]))
    retest.update(attempt=2, started_utc_ms=records[-1]["started_utc_ms"] + 1000,
                  verdict="PASS")
    records[5]["verdict"] = "FAIL"
    retest["axes"]["X"]["bias_mps2"] = 0.5
    report = spc_from_records([*records, retest])
    bias_x = next(p for p in report.parameters if (p.axis, p.parameter) == ("X", "bias_mps2"))
    assert bias_x.capability.n == 40
    assert bias_x.values[-1] == 0.5  # the retest is the unit's current number, last in order
    (y,) = report.yields
    assert (y.summary.n_units, y.summary.n_pass, y.summary.n_first_pass) == (40, 40, 39)
    assert y.summary.first_pass_yield == pytest.approx(39 / 40)


def test_a_3d_axis_is_charted_by_its_direction_error_once() -> None:
    records = simulated_records(20, seed=7)
    for r in records:
        for entry in r["axes"].values():
            entry["direction_error_deg"] = abs(entry["misalignment_deg"])
            entry["misalignment_deg"] = entry["direction_error_deg"]
    names = {p.parameter for p in spc_from_records(records).parameters}
    assert names == {"bias_mps2", "scale_error_ppm", "direction_error_deg"}
    report = spc_from_records(records)
    d = next(p for p in report.parameters if p.parameter == "direction_error_deg")
    assert d.capability.limit == LIMITS["misalignment_deg"]  # its limit is the spec's


def test_since_keeps_later_attempts_and_first_pass_yield_only_where_attempt_1_is_in() -> None:
    records = simulated_records(30, seed=4, retest_fraction=0.0)
    cut = records[10]["started_utc_ms"]
    retest = dict(records[2], attempt=2, started_utc_ms=records[-1]["started_utc_ms"] + 1)
    since = dt.datetime.fromtimestamp(cut / 1000, tz=dt.UTC)
    report = spc_from_records([*records, retest], since=since)
    (y,) = report.yields
    assert y.summary.n_units == 21  # 20 units from the cut on, and the retested one
    assert y.summary.n_first_units == 20


@pytest.mark.parametrize("n", [30, 120])
def test_the_95_percent_intervals_cover_the_true_index(n: int) -> None:
    rng = np.random.default_rng(n)
    limit, mu, sigma = 1.0, 0.15, 0.2
    true_c = (limit - mu) / (3 * sigma)
    true_cp = limit / (3 * sigma)
    reps = 600
    cover = {"cp": 0, "cpk": 0, "ppk": 0}
    for _ in range(reps):
        c = spc.capability(rng.normal(mu, sigma, n), limit)
        assert c.cp_ci95 and c.cpk_ci95 and c.ppk_ci95
        cover["cp"] += c.cp_ci95[0] <= true_cp <= c.cp_ci95[1]
        cover["cpk"] += c.cpk_ci95[0] <= true_c <= c.cpk_ci95[1]
        cover["ppk"] += c.ppk_ci95[0] <= true_c <= c.ppk_ci95[1]
    for key, hits in cover.items():
        # binomial sd of the coverage at 600 trials is 0.9 %: ±2.7 % is three of them
        assert abs(hits / reps - 0.95) < 0.027, (key, hits / reps)


def test_capability_is_undefined_rather_than_infinite() -> None:
    c = spc.capability([0.1, 0.1, 0.1], 1.0)
    assert c.cp is None and c.cpk is None and c.ppk is None and c.sd == 0.0
    assert spc.capability([0.2], 1.0).cpk is None
    assert spc.capability([0.2, 0.3, 0.1], None).cpk is None
    json.dumps(c.to_dict(), allow_nan=False)


# -- drift alarm --------------------------------------------------------------------------------

def test_siegmund_arl_matches_the_published_cusum_table() -> None:
    # Montgomery Table 9.3 (k = ½, h = 5): ARL₀ 465, ARL for a 1σ shift 10.4
    assert spc.two_sided_arl(0.0) == pytest.approx(465, rel=0.02)
    assert spc.two_sided_arl(1.0) == pytest.approx(10.4, rel=0.02)


def test_self_starting_scores_are_standard_normal_on_a_steady_series() -> None:
    rng = np.random.default_rng(8)
    u = np.concatenate([spc.self_starting_scores(rng.normal(1192.0, 2.0, 25))[2:]
                        for _ in range(800)])
    assert abs(u.mean()) < 0.02 and abs(u.std() - 1.0) < 0.02
    alarms = sum(spc.cusum_drift(rng.normal(0.0, 1.0, 30)).alarmed for _ in range(800))
    assert alarms / 800 < 0.08  # 28 scored points at ARL₀ ≈ 470: a few per cent


def test_a_table_zero_creeping_lot_by_lot_alarms_before_it_reaches_its_limit() -> None:
    limit = LIMITS["misalignment_deg"]
    creep = limit / 20  # the limit is reached at lot 21
    records = simulated_records(40 * 25, seed=9, lot_size=25,
                                table_zero_creep_deg_per_lot=creep,
                                table_zero_sd_deg=limit / 10, table_zero_lot_sd_deg=limit / 20)
    report = spc_from_records(records)
    (health,) = report.health
    tz = next(s for s in health.series if s.name == "table_zero_deg")
    assert tz.limit == limit
    first = tz.drift.first_alarm
    assert first is not None and tz.drift.direction == 1
    # the true table zero when the alarm sounds: well short of the limit (lot 21)
    assert creep * first < 0.75 * limit
    assert abs(tz.values[first]) < limit
    assert ("sim", tz) in report.drift_alarms
    # the same station without the creep stays quiet
    steady = spc_from_records(simulated_records(40 * 25, seed=9, lot_size=25,
                                                table_zero_sd_deg=limit / 10,
                                                table_zero_lot_sd_deg=limit / 20))
    tz0 = next(s for s in steady.health[0].series if s.name == "table_zero_deg")
    assert tz0.drift.first_alarm is None


# -- records, dashboard, command ----------------------------------------------------------------

@pytest.mark.parametrize(("change", "message"), [
    (lambda r: r.pop("unit"), "record 1: field 'unit' is missing"),
    (lambda r: r.update(attempt="2"), "record 1: field 'attempt' must be int"),
    (lambda r: r["axes"]["X"].update(bias_mps2="big"),
     "record 1: field 'axes.X.bias_mps2' must be a number or null"),
    (lambda r: r.update(axes=[]), "record 1: field 'axes' must be dict"),
])
def test_a_bad_record_is_refused_in_one_line(change: Any, message: str) -> None:
    records = simulated_records(3, seed=1)
    change(records[1])
    with pytest.raises(InputError) as err:
        spc_from_records(records)
    assert str(err.value).startswith(message) and "\n" not in str(err.value)


class _Balance(HTMLParser):
    VOID = frozenset({"meta", "br", "img", "input", "link", "hr", "path", "rect", "circle",
                      "use", "line", "polyline", "polygon", "ellipse", "stop"})

    def __init__(self) -> None:
        super().__init__()
        self.stack: list[str] = []
        self.svgs = 0
        self.hrefs: list[str] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        if tag == "svg":
            self.svgs += 1
        if tag == "a":
            self.hrefs += [v for k, v in attrs if k == "href" and v]
        if tag not in self.VOID:
            self.stack.append(tag)

    def handle_startendtag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        if tag == "svg":
            self.svgs += 1

    def handle_endtag(self, tag: str) -> None:
        assert self.stack and self.stack[-1] == tag, (tag, self.stack[-3:])
        self.stack.pop()


def test_the_dashboard_is_well_formed_with_every_chart_and_relative_links(
        tmp_path: Path) -> None:
    records = simulated_records(300, seed=3, lot_size=40, retest_fraction=0.05,
                                table_zero_creep_deg_per_lot=0.3)
    for r in records:  # passports as a station writes them: absolute paths
        r["passport_path"] = str(tmp_path / r["passport_path"])
    report = spc_from_records(records)
    out = tmp_path / "site" / "dashboard.html"
    write_dashboard(report, out)
    text = out.read_text(encoding="utf-8")
    parser = _Balance()
    parser.feed(text)
    parser.close()
    assert parser.stack == []
    # an I-MR and an X̄–S chart per parameter, the yield chart, a health chart per station
    assert parser.svgs == 2 * len(report.parameters) + 1 + len(report.health) == 20
    lots = {r["lot"] for r in records}
    for lot in lots:
        assert f"../reports/{lot}/index.html" in parser.hrefs
    assert any(h.endswith(".html") and "SN" in h for h in parser.hrefs)  # unit pages
    assert not any(h.startswith("/") for h in parser.hrefs)
    assert "drift alarm" in text and "Cpk" in text
    assert dashboard_html(report) != ""  # without a base the recorded paths stay as they are


def _command(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="harness")
    sub = parser.add_subparsers(dest="command", required=True)
    spc_cli.register(sub)
    args = parser.parse_args(argv)
    try:
        code: int = args.func(args)
    except HarnessError as exc:
        return exc.exit_code
    return code


def test_the_command_prints_the_json_contract_and_writes_the_dashboard(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "records.json"
    records = simulated_records(120, seed=6)
    path.write_text(json.dumps(records), encoding="utf-8")
    page = tmp_path / "d.html"
    assert _command(["spc", "--records", str(path), "--json", "-o", str(page),
                     "--product", "ADXL203-cube", "--station", "sim"]) == 0
    doc = json.loads(capsys.readouterr().out)
    for p in doc["parameters"]:
        assert {"n", "mean", "sd", "cp", "cpk", "cpk_ci95", "ppk", "alarms"} <= set(p)
    assert page.read_text(encoding="utf-8").startswith("<!DOCTYPE html>")
    assert _command(["spc", "--records", str(path), "--product", "other", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["parameters"] == []


def test_the_command_exits_1_on_a_drift_alarm_and_2_on_bad_input(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    drift = tmp_path / "drift.json"
    drift.write_text(json.dumps(simulated_records(1000, seed=9, lot_size=25,
                                                  table_zero_creep_deg_per_lot=0.2)))
    assert _command(["spc", "--records", str(drift)]) == 1
    assert "DRIFT station sim: table_zero_deg up" in capsys.readouterr().out
    bad = tmp_path / "bad.json"
    bad.write_text('{"unit": "SN1"}')
    assert _command(["spc", "--records", str(bad)]) == 2
    assert _command(["spc", "--records", str(tmp_path / "missing.json")]) == 2
    assert _command(["spc", "--records", str(drift), "--since", "soon"]) == 2
    with pytest.raises(InputError, match="expected a JSON list"):
        spc_cli.load_records(bad)
