"""HTML reports on the passports of one simulated lot with a faulty unit: what the unit and lot
pages must show (summary with anchors to failing checks, links both ways, per-axis verdicts,
date/station/operator, who signed the seal, rounding to the uncertainty, one unit spelling),
every attempt of a unit on the lot page with the current one marked, the rounding helper's
properties, ``harness report`` on an altered passport, and the verify/replay messages."""

from __future__ import annotations

import copy
import json
import math
import re
from html.parser import HTMLParser
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given
from hypothesis import strategies as st

from harness.cli import main
from harness.core.rounding import round_to_u
from harness.station.report import anchor, axis_verdict, lot_page, unit_page
from harness.station.seal import seal


class Page(HTMLParser):
    """The parts of a page the tests look at: element ids, link targets, table rows as cell
    texts (svg text skipped), and the visible text outside the plots."""

    def __init__(self, text: str) -> None:
        super().__init__()
        self.ids: list[str] = []
        self.hrefs: list[str] = []
        self.rows: list[list[str]] = []
        self.row_by_id: dict[str, list[str]] = {}
        self.text: list[str] = []
        self._cell: list[str] | None = None
        self._svg = 0
        self.feed(text)

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        a = dict(attrs)
        if tag == "svg":
            self._svg += 1
        if self._svg:
            return
        if a.get("id"):
            self.ids.append(str(a["id"]))
        if tag == "a" and a.get("href"):
            self.hrefs.append(str(a["href"]))
        if tag == "tr":
            self.rows.append([])
            if a.get("id"):
                self.row_by_id[str(a["id"])] = self.rows[-1]
        if tag in ("td", "th"):
            self._cell = []

    def handle_endtag(self, tag: str) -> None:
        if tag == "svg":
            self._svg -= 1
        elif tag in ("td", "th") and self._cell is not None and not self._svg:
            self.rows[-1].append(" ".join("".join(self._cell).split()))
            self._cell = None

    def handle_data(self, data: str) -> None:
        if self._svg:
            return
        self.text.append(data)
        if self._cell is not None:
            self._cell.append(data)

    def visible(self) -> str:
        return " ".join(" ".join(self.text).split())

    def row(self, first: str) -> list[str]:
        return next(r for r in self.rows if r and r[0].startswith(first))


@pytest.fixture(scope="module")
def lot(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """A simulated lot of two units, SIM-0002 faulty (scale error outside its limit)."""
    reports = tmp_path_factory.mktemp("reports")
    code = main(["accept", "--sim", "--sim-units", "2", "--sim-faulty-unit", "SIM-0002",
                 "--reports-dir", str(reports), "--lot", "R1"])
    assert code == 1
    folder = reports / "R1"
    docs = {u: json.loads((folder / f"{u}.passport.json").read_bytes())
            for u in ("SIM-0001", "SIM-0002")}
    return {"folder": folder, "docs": docs, "pub": reports / ".sim-station-key" / "sim.pub.json"}


# --- the rounding helper -------------------------------------------------------------------

def _decimals(text: str) -> int:
    return len(text.split(".")[1]) if "." in text else 0


def _significant(text: str, decimals: int) -> int:
    digits = text.replace("-", "").replace(".", "").lstrip("0")
    # for a last kept digit left of the point, the zeros after it only hold the place
    return len(digits) - max(-decimals, 0) if digits else 0


values = st.floats(min_value=-1e9, max_value=1e9, allow_nan=False)
uncertainties = st.floats(min_value=1e-9, max_value=1e6, allow_nan=False)


@given(values, uncertainties)
def test_the_uncertainty_keeps_two_significant_digits(value: float, u: float) -> None:
    r = round_to_u(value, u)
    assert _significant(r.u, r.decimals) == 2, (r, u)
    assert abs(float(r.u) - u) <= 0.5 * 10.0 ** -r.decimals * (1 + 1e-9)
    assert abs(float(r.u) - u) <= 0.05 * u * (1 + 1e-9)  # two digits: within 5 % of u


@given(values, uncertainties)
def test_the_value_is_rounded_to_the_decimal_place_of_its_uncertainty(value: float,
                                                                      u: float) -> None:
    r = round_to_u(value, u)
    assert _decimals(r.value) == _decimals(r.u) == max(r.decimals, 0)
    step = 10.0 ** -r.decimals
    assert abs(float(r.value) - value) <= 0.5 * step + 1e-9 * abs(value)
    if r.decimals < 0:  # tens, hundreds…: the places below are zeros
        assert float(r.value) % step == 0
    assert not r.value.startswith("-") or float(r.value) != 0.0


@pytest.mark.parametrize(("value", "u", "text"), [
    (-5560.0123, 53.2, "-5560 ± 53"),
    (0.559751, 0.00312, "0.5598 ± 0.0031"),
    (-29834.15, 29.94, "-29834 ± 30"),
    (1.23456, 0.0996, "1.23 ± 0.10"),     # u rounds up into the next decade
    (12345.6, 99.7, "12350 ± 100"),
    (-0.0001, 0.02, "0.000 ± 0.020"),     # no sign on a value that rounds to zero
])
def test_rounding_examples(value: float, u: float, text: str) -> None:
    assert str(round_to_u(value, u)) == text


@pytest.mark.parametrize(("value", "u"), [(1.0, 0.0), (1.0, -1.0), (math.nan, 1.0),
                                          (1.0, math.inf)])
def test_rounding_refuses_what_has_no_uncertainty(value: float, u: float) -> None:
    with pytest.raises(ValueError, match="expected finite numbers"):
        round_to_u(value, u)


# --- the unit page --------------------------------------------------------------------------

def test_a_fail_page_leads_with_its_verdict_and_links_each_failing_check(
        lot: dict[str, Any]) -> None:
    html = (lot["folder"] / "SIM-0002.html").read_text(encoding="utf-8")  # the plugin's page
    page = Page(html)
    target = anchor("Y", "scale_error_ppm")
    assert f"#{target}" in page.hrefs and target in page.ids
    # the summary, with its link, comes before the first axis section
    assert html.index(f"href='#{target}'") < html.index("id='axis-X'")
    summary = html[html.index("id='summary'"):html.index("</div></div>")]
    assert "FAIL" in summary and "Scale error within limit" in summary
    assert "axis X</a> <span class='PASS'>PASS" in summary
    assert "axis Y</a> <span class='FAIL'>FAIL" in summary
    row = page.row_by_id[target]
    assert row[0] == "Scale error within limit scale_error_ppm" and row[-1] == "FAIL"
    assert page.row_by_id[anchor("X", "scale_error_ppm")][-1] == "pass"


def test_a_unit_page_names_date_station_operator_software_and_links_its_lot(
        lot: dict[str, Any]) -> None:
    doc = lot["docs"]["SIM-0001"]
    page = Page(unit_page(doc))
    assert "index.html" in page.hrefs
    started = page.row("started")[1]
    assert re.fullmatch(r"\d{4}-\d\d-\d\d \d\d:\d\d:\d\d UTC", started)
    assert page.row("station")[1] == f"{doc['station']['id']} (simulated station)"
    assert page.row("operator")[1] == doc["station"]["operator"]
    assert doc["traceability"]["software_version"] in page.row("software")[1]
    assert "Failing checks" not in page.visible()
    assert page.rows and "SIM-0001" in page.visible()


def test_a_unit_page_names_the_key_that_signed_and_the_digest(lot: dict[str, Any]) -> None:
    doc = lot["docs"]["SIM-0001"]
    s = doc["seal"]
    assert Page(unit_page(doc)).row("seal")[1] == \
        f"Ed25519 signature by key {s['key_id']}; sha256 {s['sha256']}"
    plugin_page = Page((lot["folder"] / "SIM-0001.html").read_text(encoding="utf-8"))
    assert plugin_page.row("seal")[1].startswith(f"Ed25519 signature by key {s['key_id']}")
    unsigned = seal(doc, None)
    assert Page(unit_page(unsigned)).row("seal")[1] == f"not signed; sha256 {s['sha256']}"
    assert "HMAC" not in unit_page(doc)


def test_numbers_are_rounded_to_their_uncertainty_and_units_spelled_once(
        lot: dict[str, Any]) -> None:
    doc = lot["docs"]["SIM-0002"]
    page = Page(unit_page(doc))
    pooled = doc["axes"]["Y"]["pooled"]
    expected = str(round_to_u(pooled["scale_error_ppm"], pooled["scale_error_ppm_u"]))
    pooled_rows = [r for r in page.rows if r and r[0] == "pooled"]
    assert expected in pooled_rows[1]  # axis Y's parameters table
    text = page.visible()
    assert "m/s^2" not in text and "m/s²" in text
    assert not re.search(r"\d deg\b", text) and "°" in text
    assert "<=" not in text
    check = page.row("Bias within limit")
    value, u = check[1], check[2]
    bias, bias_u = round_to_u(doc["axes"]["X"]["pooled"]["bias_mps2"],
                              doc["axes"]["X"]["pooled"]["bias_mps2_u"]).value, None
    assert value == f"{bias} m/s²" and u.endswith(" m/s²") and bias_u is None


def test_checks_without_an_uncertainty_show_a_dash(lot: dict[str, Any]) -> None:
    page = Page(unit_page(lot["docs"]["SIM-0001"]))
    for name in ("Runs completed", "Positions missing", "Bias runs consistent"):
        assert page.row(name)[2] == "—", name
    assert page.row("Misalignment within limit")[2].endswith("°")


def test_a_unit_page_has_the_plots_of_codes_convergence_and_runs(lot: dict[str, Any]) -> None:
    html = unit_page(lot["docs"]["SIM-0001"])
    assert html.count("<svg") == 3 * len(lot["docs"]["SIM-0001"]["axes"])
    for words in ("ADC code against table angle", "convergence of the estimates",
                  "each run against the pooled value"):
        assert words in html
    for label in ("mean ADC code", "residual, mm/s²", "scale error, ppm", "misalignment, °",
                  "table angle (read back), °"):
        assert label in html, label  # svg text is kept as text
    assert html.count("<figcaption>") == html.count("<svg")


def test_events_and_retries_are_listed(lot: dict[str, Any]) -> None:
    doc = copy.deepcopy(lot["docs"]["SIM-0001"])
    doc["events"] = [{"type": "event", "kind": "retry", "device": "station", "t_s": 12.5,
                      "message": "2 bounded retries recovered", "run": 1, "index": 9}]
    doc["traceability"]["retries"] = 2
    page = Page(unit_page(doc))
    assert "events" in page.ids
    assert page.row("retry") == ["retry", "station", "2", "10", "12.5",
                                 "2 bounded retries recovered"]
    assert "recovered by the drivers: 2 in total; positions with retries: 1" in page.visible()
    quiet = Page(unit_page(lot["docs"]["SIM-0001"]))
    assert "Events: 0" in quiet.visible()


# --- the lot page ---------------------------------------------------------------------------

def test_the_lot_page_judges_each_axis_by_its_own_checks(lot: dict[str, Any]) -> None:
    html = (lot["folder"] / "index.html").read_text(encoding="utf-8")  # the plugin's page
    page = Page(html)
    assert {"SIM-0001.html", "SIM-0002.html"} <= set(page.hrefs)
    assert f"SIM-0002.html#{anchor('Y', 'scale_error_ppm')}" in page.hrefs
    faulty = page.row("SIM-0002")
    # the unit fails, its X axis passes; its only attempt is the current one
    assert faulty[1:5] == ["1 (current)", "FAIL", "X", "PASS"]
    y_row = next(r for r in page.rows if r and r[0] == "Y" and "Scale error" in r[-1])
    assert y_row[1] == "FAIL"
    assert page.row("SIM-0001")[1:5] == ["1 (current)", "PASS", "X", "PASS"]
    assert "FAIL 1, PASS 1 of 2 units" in page.visible() and "attempts" not in \
        html[html.index("<div class='summary'>"):html.index("</div>")]
    doc = lot["docs"]["SIM-0002"]
    pooled = doc["axes"]["X"]["pooled"]
    assert str(round_to_u(pooled["bias_mps2"], pooled["bias_mps2_u"])) in faulty
    assert page.row("limit")[1:4] == ["±0.6", "±15000", "±3.5"]
    assert page.row("station")[1] == "sim"
    assert re.search(r"\d{4}-\d\d-\d\d \d\d:\d\d:\d\d UTC to ", page.row("measured")[1])


def test_axis_verdict_follows_the_axis_checks_only() -> None:
    passing = {"checks": [{"verdict": "pass"}], "pooled": {}}
    failing = {"checks": [{"verdict": "pass"}, {"verdict": "fail"}], "pooled": {}}
    unit = {"verdict": "FAIL"}
    assert axis_verdict(unit, passing) == "PASS"
    assert axis_verdict(unit, failing) == "FAIL"
    assert axis_verdict({"verdict": "ERROR"}, {"checks": [{"verdict": "pass"}]}) == "ERROR"


def test_a_lot_page_with_an_altered_unit_carries_the_banner(lot: dict[str, Any]) -> None:
    docs = list(lot["docs"].values())
    page = Page(lot_page(docs, "Lot R1", {"SIM-0002": "sha256 does not match the content"}))
    assert "seal-banner" in page.ids
    assert "SEAL DOES NOT HOLD: SIM-0002: sha256 does not match" in page.visible()
    assert "seal-banner" not in Page(lot_page(docs, "Lot R1")).ids


def attempt_doc(doc: dict[str, Any], unit: str, attempt: int) -> dict[str, Any]:
    """A copy of a passport as attempt ``attempt`` of ``unit``."""
    out = copy.deepcopy(doc)
    out["unit"], out["attempt"] = unit, attempt
    return out


def unit_rows(page: Page, unit: str) -> list[list[str]]:
    """The first row of each attempt of ``unit`` in the lot table (the one with its cells)."""
    return [r for r in page.rows if r and r[0].split(" ")[0] == unit and len(r) > 4]


def test_the_lot_page_lists_every_attempt_and_marks_the_current_one(
        lot: dict[str, Any]) -> None:
    """SIM-0002 failed and was retested; its second attempt passed. In the plugin's order
    (sorted file names: the attempt-2 file before the first attempt's), the page lists both
    attempts in order, links each to its own page, and counts the unit by its current one."""
    good, bad = lot["docs"]["SIM-0001"], lot["docs"]["SIM-0002"]
    retest = attempt_doc(good, "SIM-0002", 2)
    html = lot_page([good, retest, bad], "Lot R1")
    page = Page(html)
    first, second = unit_rows(page, "SIM-0002")
    assert first[1:3] == ["1 (retested: attempt 2)", "FAIL"]
    assert second[1:3] == ["2 (current)", "PASS"]
    assert html.index("SIM-0002.html") < html.index("SIM-0002.attempt-2.html")
    assert {"SIM-0002.html", "SIM-0002.attempt-2.html", "SIM-0001.html"} <= set(page.hrefs)
    # the failing check of the first attempt links into the first attempt's page
    assert f"SIM-0002.html#{anchor('Y', 'scale_error_ppm')}" in page.hrefs
    assert not any(h.startswith("SIM-0002.attempt-2.html#") for h in page.hrefs)
    assert unit_rows(page, "SIM-0001")[0][1:3] == ["1 (current)", "PASS"]
    summary = html[html.index("<div class='summary'>"):]
    assert Page(summary[:summary.index("</div>")]).visible() == "PASS 2 of 2 units (3 passports)"
    # the earlier attempt's rows are marked as such, the current ones are not
    assert html.count("<tr class='earlier'>") == len(bad["axes"])


def test_the_current_attempt_is_the_highest_present(lot: dict[str, Any]) -> None:
    good, bad = lot["docs"]["SIM-0001"], lot["docs"]["SIM-0002"]
    docs = [attempt_doc(bad, "SIM-0002", 3), attempt_doc(good, "SIM-0002", 1),
            attempt_doc(good, "SIM-0002", 2)]
    page = Page(lot_page(docs, "Lot R1"))
    rows = unit_rows(page, "SIM-0002")
    assert [r[1:3] for r in rows] == [["1 (retested: attempt 3)", "PASS"],
                                      ["2 (retested: attempt 3)", "PASS"],
                                      ["3 (current)", "FAIL"]]  # a retest that failed counts
    assert "FAIL 1 of 1 units (3 passports)" in page.visible()
    # attempt 1 gone from the folder: the page lists what is there
    only = Page(lot_page([attempt_doc(good, "SIM-0002", 2)], "Lot R1"))
    assert [r[1:3] for r in unit_rows(only, "SIM-0002")] == [["2 (current)", "PASS"]]
    assert "SIM-0002.attempt-2.html" in only.hrefs and "SIM-0002.html" not in only.hrefs


def test_a_broken_seal_marks_its_attempt_or_every_attempt_of_its_unit(
        lot: dict[str, Any]) -> None:
    good, bad = lot["docs"]["SIM-0001"], lot["docs"]["SIM-0002"]
    docs = [bad, attempt_doc(good, "SIM-0002", 2)]
    mark = "seal does not hold"
    by_file = Page(lot_page(docs, "Lot R1", {"SIM-0002.attempt-2.passport.json": "altered"}))
    first, second = unit_rows(by_file, "SIM-0002")
    assert mark not in first[0] and mark in second[0]
    assert "SEAL DOES NOT HOLD: SIM-0002.attempt-2.passport.json: altered" in by_file.visible()
    by_unit = Page(lot_page(docs, "Lot R1", {"SIM-0002": "altered"}))
    assert all(mark in r[0] for r in unit_rows(by_unit, "SIM-0002"))


# --- harness report, verify, replay ---------------------------------------------------------

def test_report_on_an_altered_passport_renders_under_a_banner_and_exits_1(
        lot: dict[str, Any], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    source = lot["folder"] / "SIM-0002.passport.json"
    good = tmp_path / "good.html"
    assert main(["report", str(source), "-o", str(good)]) == 0
    assert "seal-banner" not in Page(good.read_text(encoding="utf-8")).ids
    altered = tmp_path / "SIM-0002.passport.json"
    altered.write_bytes(source.read_bytes().replace(b'"verdict":"FAIL"', b'"verdict":"PASS"', 1))
    out = tmp_path / "altered.html"
    capsys.readouterr()
    assert main(["report", str(altered), "-o", str(out)]) == 1
    html = out.read_text(encoding="utf-8")
    assert html.index("id='seal-banner'") < html.index("<h1>")
    assert "SEAL DOES NOT HOLD" in html and "sha256 does not match the content" in html
    err = capsys.readouterr().err
    assert err.startswith("harness report: does not verify: SIM-0002.passport.json: form: "
                          "sha256 does not match the content"), err
    lot_out = tmp_path / "lot.html"
    assert main(["report", str(lot["folder"] / "SIM-0001.passport.json"), str(altered),
                 "-o", str(lot_out)]) == 1
    assert "seal-banner" in Page(lot_out.read_text(encoding="utf-8")).ids


def test_report_on_a_journal_names_the_journal_command(
        lot: dict[str, Any], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    journal = lot["folder"] / "SIM-0001.journal.jsonl"
    assert main(["report", str(journal), "-o", str(tmp_path / "x.html")]) == 2
    assert "`harness replay JOURNAL`" in capsys.readouterr().err
    assert not (tmp_path / "x.html").exists()


def test_verify_names_the_signing_key_and_needs_it_trusted(
        lot: dict[str, Any], tmp_path: Path, capsys: pytest.CaptureFixture[str],
        monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("HARNESS_TRUSTED_KEYS", raising=False)
    passport = lot["folder"] / "SIM-0001.passport.json"
    key_id = lot["docs"]["SIM-0001"]["seal"]["key_id"]
    capsys.readouterr()
    assert main(["verify", str(passport)]) == 0  # the reports root trusts its simulated key
    assert capsys.readouterr().out == (
        f"{passport}: ok: PASS, signed by {key_id} (simulated station sim); unit, lot, "
        "verdict and spec hash hold\n")
    # replayed and signed elsewhere (the simulated key is found beside the lot): outside its
    # reports root it verifies only with the key trusted explicitly
    replayed = tmp_path / "R1" / "SIM-0001.passport.json"
    replayed.parent.mkdir()
    assert main(["replay", str(lot["folder"] / "SIM-0001.journal.jsonl"), "-o",
                 str(replayed)]) == 0
    assert capsys.readouterr().out == f"{replayed}: PASS\n"
    assert main(["verify", str(replayed)]) == 1
    assert capsys.readouterr().out == (
        f"{replayed}: FAILED: signature: untrusted key id {key_id} (not in the trust store)\n")
    assert main(["verify", "--trusted-keys", str(lot["pub"]), str(replayed)]) == 0
    assert f"{replayed}: ok: PASS, signed by {key_id}" in capsys.readouterr().out
    monkeypatch.setenv("HARNESS_TRUSTED_KEYS", str(lot["pub"].parent))
    assert main(["verify", str(replayed)]) == 0
    capsys.readouterr()


def test_verify_on_a_journal_checks_the_journal(
        lot: dict[str, Any], capsys: pytest.CaptureFixture[str]) -> None:
    journal = lot["folder"] / "SIM-0001.journal.jsonl"
    key_id = lot["docs"]["SIM-0001"]["seal"]["key_id"]
    records = lot["docs"]["SIM-0001"]["traceability"]["journal_records"]
    capsys.readouterr()
    assert main(["verify", str(journal)]) == 0
    assert capsys.readouterr().out == (
        f"{journal}: ok: journal ended complete, {records} records, every one signed by "
        f"{key_id} (simulated station sim); chain, means and spec hash hold\n")


def test_a_one_record_journal_is_not_taken_for_a_passport(
        lot: dict[str, Any], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    first = (lot["folder"] / "SIM-0001.journal.jsonl").read_bytes().split(b"\n", 1)[0]
    one = tmp_path / "one.json"  # one JSON object, in a file named like neither
    one.write_bytes(first + b"\n")
    capsys.readouterr()
    assert main(["verify", str(one)]) == 1  # read as a journal: no signature, wrong names
    out = capsys.readouterr().out
    assert out.startswith(f"{one}: FAILED: signature: ") and "passport" not in out
    assert main(["report", str(one), "-o", str(tmp_path / "one.html")]) == 2
    assert "a journal, not a passport" in capsys.readouterr().err
    assert not (tmp_path / "one.html").exists()


def test_replay_on_a_passport_says_it_is_a_passport(
        lot: dict[str, Any], capsys: pytest.CaptureFixture[str]) -> None:
    passport = lot["folder"] / "SIM-0001.passport.json"
    assert main(["replay", str(passport)]) == 2
    err = capsys.readouterr().err
    assert err == (f"harness replay: journal does not verify: {passport}: line 1: a passport, "
                   "not a journal: `harness verify` checks its seal, `harness report` renders it\n")
