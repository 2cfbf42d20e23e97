"""The SPC dashboard as headless Chromium renders it: written by ``harness spc -o`` from five
generated lots, opened as a file, every chart drawn at a real size, the capability table, a
link to a unit page, no script errors, and a full-page screenshot.

With ``HARNESS_UPDATE_SCREENSHOTS=1`` the test also writes the screenshot the docs show,
``docs/screenshots/spc-dashboard.png`` (the page's top, :data:`DOCS_HEIGHT_PX` high)."""

from __future__ import annotations

import json
import os
import shutil
import struct
from pathlib import Path
from typing import Any

import pytest

from benchmarks.bench_spc import simulated_records
from harness.cli import main
from harness.station.spc import spc_from_records
from tests import browser
from tests.browser import full_page_screenshot, headless_chromium

ROOT = Path(__file__).resolve().parent.parent
DOCS_SCREENSHOT = ROOT / "docs" / "screenshots" / "spc-dashboard.png"
#: Height of the docs' screenshot, px: the summary, yield, station health, the first I-MR and
#: X̄–S charts.
DOCS_HEIGHT_PX = 3300
WIDTH_PX = 1280
#: The unit whose bias is made an outlier (a Western Electric hit that links to its page).
OUTLIER = "SN000020"


def _records(reports: Path) -> list[dict[str, Any]]:
    """Five lots of eight two-axis units (as the simulated station's ADXL203 cube), a table
    zero creeping lot by lot, one unit's X bias far off; passports under ``reports``."""
    records = simulated_records(40, seed=2, lot_size=8, retest_fraction=0.05, axes=("X", "Y"),
                                table_zero_creep_deg_per_lot=0.05)
    for r in records:
        r["passport_path"] = str(reports / r["passport_path"].removeprefix("reports/"))
        if r["unit"] == OUTLIER:
            r["axes"]["X"]["bias_mps2"] = 0.45
    return records


def _png_size(path: Path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and data[12:16] == b"IHDR", path
    width, height = struct.unpack(">II", data[16:24])
    return int(width), int(height)


def _distinct_colours(path: Path) -> int:
    from PIL import Image

    with Image.open(path) as img:
        colours = img.convert("RGB").getcolors(maxcolors=1 << 20)
    return 1 << 20 if colours is None else len(colours)


def test_the_dashboard_renders_in_headless_chromium(tmp_path: Path) -> None:
    reports = tmp_path / "reports"
    reports.mkdir()
    records = _records(reports)
    source = tmp_path / "records.json"
    source.write_text(json.dumps(records), encoding="utf-8")
    page = reports / "spc.html"
    assert main(["spc", "--records", str(source), "-o", str(page)]) in (0, 1)
    report = spc_from_records(records)
    n_charts = sum(1 for p in report.parameters for fig in (p.imr, p.xbar_s) if fig) \
        + 1 + len(report.health)
    shot = tmp_path / "spc.png"

    from selenium.webdriver.common.by import By

    with headless_chromium(tmp_path, width=WIDTH_PX) as driver:
        driver.get(page.resolve().as_uri())
        assert driver.title == "SPC dashboard"
        svgs = driver.find_elements(By.CSS_SELECTOR, "svg")
        assert len(svgs) == n_charts == 2 * 6 + 1 + 1
        for svg in svgs:  # drawn at the text's width, not collapsed
            size = svg.size
            assert size["width"] > 600 and size["height"] > 100, size
        rows = driver.find_elements(By.CSS_SELECTOR, "table.cap tr")[1:]
        cells = [[td.text for td in row.find_elements(By.TAG_NAME, "td")] for row in rows]
        assert sorted((c[2], c[3]) for c in cells) == sorted(
            (axis, name) for axis in ("X", "Y") for name in
            ("bias (m/s²)", "scale error (ppm)", "misalignment (°)"))
        assert {c[0] for c in cells} == {"ADXL203-cube"} and {c[1] for c in cells} == {"sim"}
        unit_links = [a.get_attribute("href") for a in driver.find_elements(By.LINK_TEXT,
                                                                            OUTLIER)]
        assert unit_links and unit_links[0] == (reports / "L0003" / f"{OUTLIER}.html").as_uri()
        # the page is static: no script, and nothing went wrong in the console
        assert driver.find_elements(By.TAG_NAME, "script") == []
        log = driver.get_log("browser")  # type: ignore[no-untyped-call]
        severe = [e for e in log if e.get("level") == "SEVERE"]
        assert severe == [], severe
        broken = tmp_path / "broken.html"  # and the console check does see a script's error
        broken.write_text("<!DOCTYPE html><title>x</title><script>no_such_name()</script>")
        driver.get(broken.as_uri())
        log = driver.get_log("browser")  # type: ignore[no-untyped-call]
        assert any(e.get("level") == "SEVERE" and "no_such_name" in e.get("message", "")
                   for e in log), log
        driver.get(page.resolve().as_uri())
        height = full_page_screenshot(driver, shot)
        if os.environ.get("HARNESS_UPDATE_SCREENSHOTS") == "1":
            docs = tmp_path / "docs.png"
            full_page_screenshot(driver, docs, max_height_px=DOCS_HEIGHT_PX)
            shutil.copyfile(docs, DOCS_SCREENSHOT)

    width_px, height_px = _png_size(shot)
    assert width_px == WIDTH_PX and height_px == height > 4000  # every chart, one below another
    assert shot.stat().st_size > 100_000
    assert _distinct_colours(shot) > 100  # charts drawn, not a blank page


def test_a_missing_browser_skips_locally_and_fails_in_ci(monkeypatch: pytest.MonkeyPatch) -> None:
    reason = browser._skip_reason(None, "/usr/bin/chromedriver")
    assert reason is not None and "chromium" in reason and "chromedriver" not in reason
    assert browser._skip_reason("/usr/bin/chromium", "/usr/bin/chromedriver") is None
    monkeypatch.setattr(browser, "BROWSER_SKIP_REASON", reason)
    monkeypatch.delenv("CI", raising=False)
    with pytest.raises(pytest.skip.Exception, match="no headless browser"):
        browser.require_browser()
    monkeypatch.setenv("CI", "true")
    with pytest.raises(pytest.fail.Exception, match="no headless browser"):
        browser.require_browser()
