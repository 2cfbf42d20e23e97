"""The operator station in a real browser: Debian's Chromium, headless, driven through
Selenium and Debian's ChromeDriver against ``harness serve --sim`` with a manual stage.

One journey, as an operator makes it: sign in, two serials, a lot whose every prompt is
answered in the page, PASS and FAIL tiles, the passports equal to ``harness accept``'s; the
browser killed mid-lot and a second one carrying on; an abort and its resume; the Russian
texts. ``HARNESS_UPDATE_SCREENSHOTS=1`` writes each screen into ``docs/screenshots/``."""

from __future__ import annotations

import os
import re
import shutil
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from harness.cli import main as harness_main
from tests import browser
from tests import webstation as ws

pytestmark = pytest.mark.xdist_group("web-station")

DOCS_SHOTS = Path(__file__).resolve().parents[1] / "docs" / "screenshots"
WAIT_S = 60.0


def _until(what: str, cond: Callable[[], Any], timeout_s: float = WAIT_S) -> Any:
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            got = cond()
        except Exception:  # the element is being re-rendered: look again
            got = None
        if got:
            return got
        if time.monotonic() > deadline:
            raise AssertionError(f"not reached in {timeout_s} s: {what}")
        time.sleep(0.03)


def _by(driver: Any, testid: str) -> Any:
    from selenium.webdriver.common.by import By

    return driver.find_element(By.CSS_SELECTOR, f'[data-testid="{testid}"]')


def _visible(driver: Any, testid: str) -> Any:
    from selenium.webdriver.common.by import By

    found = driver.find_elements(By.CSS_SELECTOR, f'[data-testid="{testid}"]')
    return next((e for e in found if e.is_displayed()), None)


def _shot(driver: Any, tmp_path: Path, name: str) -> None:
    path = tmp_path / f"{name}.png"
    browser.full_page_screenshot(driver, path, max_height_px=1400)
    assert path.stat().st_size > 10_000
    if os.environ.get("HARNESS_UPDATE_SCREENSHOTS") == "1":
        DOCS_SHOTS.mkdir(exist_ok=True)
        shutil.copyfile(path, DOCS_SHOTS / f"{name}.png")


def _answer_in_page(driver: Any, *, stop_after: int | None = None,
                    shot: Callable[[], None] | None = None) -> int:
    """Answer the prompts in the page until the lot is done (or ``stop_after`` answers, the
    next prompt showing); the number answered."""
    answered, last_n = 0, None
    while True:
        def ready(last_n: str | None = last_n) -> Any:
            p = _visible(driver, "prompt")
            if p is not None and p.get_attribute("data-n") != last_n:
                return p
            state = _visible(driver, "lot-verdicts")
            return state
        el = _until("a new prompt or the verdicts", ready)
        if el.get_attribute("data-testid") == "lot-verdicts":
            return answered
        if stop_after is not None and answered >= stop_after:
            return answered
        if shot is not None and answered == 3:
            shot()
        last_n = el.get_attribute("data-n")
        field = _visible(driver, "prompt-answer")
        if field is not None:  # the read-back: the simulated fixture is at the target exactly
            field.clear()
            field.send_keys(repr(_prompt_deg(driver)))
        _by(driver, "prompt-confirm").click()
        answered += 1


def _prompt_deg(driver: Any) -> float:
    """The target the dialog shows ("45.000°"; the reference position is 0)."""
    found = re.search(r"[-+]?\d+[.,]\d+", _by(driver, "prompt-target").text)
    assert found is not None, "the dialog shows no target angle"
    return float(found.group(0).replace(",", "."))


def _tiles(driver: Any, serials: list[str]) -> dict[str, str]:
    return {s: _by(driver, f"unit-tile-{s}").get_attribute("data-state") for s in serials}


def _journey(srv: ws.Served, tmp_path: Path, serials: list[str]) -> str:
    """The operator's journey (module docstring); the first lot's name."""
    with browser.headless_chromium(tmp_path, width=1280, height=900) as driver:
        driver.get(srv.url + "/")
        _until("the sign-in field", lambda: _visible(driver, "operator-name"))
        _shot(driver, tmp_path, "station-sign-in")
        _by(driver, "operator-name").send_keys("A. Ivanova")
        _by(driver, "sign-in").click()
        _until("the plate", lambda: _visible(driver, "slot-serial-1"))
        for n, serial in enumerate(serials, 1):
            _by(driver, f"slot-serial-{n}").send_keys(serial)
        _shot(driver, tmp_path, "station-plate")
        _by(driver, "start-lot").click()
        _until("the tiles", lambda: _visible(driver, "unit-tile-U1"))

        # the browser dies mid-lot: the run goes on, a second browser shows the same prompt
        answered = _answer_in_page(driver, stop_after=5)
        asked = _visible(driver, "prompt").get_attribute("data-n")
    with browser.headless_chromium(tmp_path, width=1280, height=900) as driver:
        # (a fresh profile: nothing of the first browser carries over)
        with srv.client() as c:
            state = c.get("/api/state").json()
        assert state["lot"]["state"] == "running" and str(state["prompt"]["n"]) == asked
        driver.get(srv.url + "/")
        _until("the same prompt", lambda: _visible(driver, "prompt")
               and _visible(driver, "prompt").get_attribute("data-n") == asked)
        assert set(_tiles(driver, serials).values()) == {"running"}
        assert float(_by(driver, "progress").get_attribute("data-fraction")) > 0
        answered += _answer_in_page(driver, shot=lambda: _shot(driver, tmp_path,
                                                                "station-prompt"))
        assert answered == 1 + ws.RUNS * len(ws.ANGLES_DEG)  # home, then every angle
        _until("the verdicts", lambda: _tiles(driver, serials) == {"U1": "PASS",
                                                                   "U2": "FAIL"})
        verdicts = _by(driver, "lot-verdicts").text
        assert "PASS" in verdicts and "FAIL" in verdicts
        _shot(driver, tmp_path, "station-done")
        _by(driver, "lang-ru").click()
        _until("the Russian texts", lambda: "НЕ ГОДЕН" in _by(driver, "unit-tile-U2").text)
        assert driver.find_element("tag name", "html").get_attribute("lang") == "ru"
        _shot(driver, tmp_path, "station-done-ru")
        _by(driver, "lang-en").click()
        severe = [e for e in driver.get_log("browser") if e.get("level") == "SEVERE"]
        assert not severe, severe
    return str(state["lot"]["name"])


def test_an_operator_runs_a_lot_in_the_browser(tmp_path: Path) -> None:
    browser.require_browser()
    plan = ws.write_plan(tmp_path)
    reports = tmp_path / "served"
    reports.mkdir()
    serials = ["U1", "U2"]
    with ws.serving(reports, plan, "--sim-faulty-unit", "U2") as srv:
        lot = _journey(srv, tmp_path, serials)
    srv_passports = ws.passports(reports / lot, serials)
    cli_reports = tmp_path / "cli"
    cli_reports.mkdir()
    assert harness_main([
        "accept", "--sim", "--sim-stage", "manual", "--sim-plan", str(plan), "--runs",
        str(ws.RUNS), "--sim-seed", "7", "--unit", "U1", "--unit", "U2", "--sim-faulty-unit",
        "U2", "--operator", "A. Ivanova", "--operator-script", str(ws.write_script(tmp_path)),
        "--lot", "CLI", "--no-html", "--reports-dir", str(cli_reports)]) == 1
    cli_passports = ws.passports(cli_reports / "CLI", serials)
    for s in serials:
        assert ws.numbers(srv_passports[s]) == ws.numbers(cli_passports[s])


def test_the_lots_abort_button_stops_a_motorised_lot_and_the_page_resumes_it(
        tmp_path: Path) -> None:
    browser.require_browser()
    plan = ws.write_plan(tmp_path)
    with ws.serving(tmp_path, plan, "--sim-time-scale", "40", stage="zaber-ascii") as srv, \
            browser.headless_chromium(tmp_path) as driver:
        driver.get(srv.url + "/")
        _until("the sign-in field", lambda: _visible(driver, "operator-name"))
        _by(driver, "operator-name").send_keys("C. Sidorov\n")  # a badge scanner's Enter
        _until("the plate", lambda: _visible(driver, "slot-serial-1"))
        _by(driver, "slot-serial-1").send_keys("M1\n")  # Enter moves on, never starts
        assert driver.switch_to.active_element.get_attribute("data-testid") == "slot-serial-2"
        _by(driver, "slot-serial-2").send_keys("M2\n")
        assert _visible(driver, "start-lot") is not None  # still the plate
        _by(driver, "start-lot").click()
        _until("the table moving", lambda: float(
            _by(driver, "progress").get_attribute("data-fraction") or 0) > 0.05)
        _by(driver, "abort-lot").click()
        _until("the confirmation", lambda: _visible(driver, "abort-confirm")).click()
        _until("INCOMPLETE tiles", lambda: _tiles(driver, ["M1", "M2"])
               == {"M1": "INCOMPLETE", "M2": "INCOMPLETE"})
        _until("the lot done", lambda: _visible(driver, "new-lot")).click()
        resume = _until("resume", lambda: _visible(driver, "resume-lot"))
        assert resume.get_attribute("data-lot").startswith("SIM-")
        resume.click()
        _until("the resumed verdicts", lambda: _tiles(driver, ["M1", "M2"])
               == {"M1": "PASS", "M2": "PASS"})
        severe = [e for e in driver.get_log("browser") if e.get("level") == "SEVERE"]
        assert not severe, severe
