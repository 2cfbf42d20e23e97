"""Headless Chromium for the browser tests (the HTML pages the harness writes, rendered as an
engineer's browser renders them).

The browser is the system's Chromium and its chromedriver (Debian: ``chromium`` and
``chromium-driver``), driven by Selenium through an explicit ``Service``, so Selenium Manager
never looks for or downloads a browser. Where they are missing a test skips — except in CI
(``CI`` set), whose setup installs them: there a missing browser fails the test.

- :data:`BROWSER_SKIP_REASON`: None when the browser can run, else why not;
- :func:`require_browser`: skip (locally) or fail (in CI) when it cannot;
- :func:`headless_chromium`: a context manager yielding a ``selenium.webdriver.Chrome``;
- :func:`full_page_screenshot`: the whole page as a PNG.
"""

from __future__ import annotations

import importlib.util
import os
import shutil
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING

import pytest

if TYPE_CHECKING:
    from selenium.webdriver import Chrome

#: Where Debian puts the browser and its driver when they are not on PATH.
CHROMIUM_FALLBACK = Path("/usr/bin/chromium")
CHROMEDRIVER_FALLBACK = Path("/usr/bin/chromedriver")
#: The tallest full-page screenshot taken, px (a runaway page must not eat the memory).
MAX_SCREENSHOT_HEIGHT_PX = 8000


def _executable(names: tuple[str, ...], fallback: Path) -> str | None:
    """The first of ``names`` on PATH, else ``fallback`` if it is an executable file."""
    for name in names:
        found = shutil.which(name)
        if found is not None:
            return found
    return str(fallback) if fallback.is_file() and os.access(fallback, os.X_OK) else None


def _skip_reason(chromium: str | None, chromedriver: str | None) -> str | None:
    missing = [what for what, path in (
        (f"chromium (not on PATH, nor {CHROMIUM_FALLBACK}; Debian: apt-get install chromium)",
         chromium),
        (f"chromedriver (not on PATH, nor {CHROMEDRIVER_FALLBACK}; Debian: apt-get install "
         "chromium-driver)", chromedriver)) if path is None]
    if importlib.util.find_spec("selenium") is None:
        missing.append("the Python package selenium (>= 4.20)")
    return None if not missing else "no headless browser: missing " + "; ".join(missing)


CHROMIUM = _executable(("chromium", "chromium-browser"), CHROMIUM_FALLBACK)
CHROMEDRIVER = _executable(("chromedriver",), CHROMEDRIVER_FALLBACK)
#: None when Chromium, chromedriver and selenium are all there, else a sentence saying which
#: is missing and how to install it.
BROWSER_SKIP_REASON: str | None = _skip_reason(CHROMIUM, CHROMEDRIVER)


def require_browser() -> None:
    """Skip the calling test when the browser cannot run — fail it in CI (``CI`` set), where
    the browser is part of the setup and its absence is a broken setup, not a reason to skip."""
    if BROWSER_SKIP_REASON is None:
        return
    if os.environ.get("CI"):
        pytest.fail(BROWSER_SKIP_REASON)
    pytest.skip(BROWSER_SKIP_REASON)


@contextmanager
def headless_chromium(tmp_path: Path, *, width: int = 1280,
                      height: int = 900) -> Iterator[Chrome]:
    """A headless Chromium of ``width`` × ``height`` px with a fresh profile under
    ``tmp_path``, no network services of its own (no sync, updates or background fetches) and
    the browser console log kept (``driver.get_log("browser")``); quit on exit, whatever
    happened. Skips or fails as :func:`require_browser` when there is no browser."""
    require_browser()
    assert CHROMIUM is not None and CHROMEDRIVER is not None
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    profile = tmp_path / "chromium-profile"
    n = 0
    while profile.exists():  # a second browser in the same test gets a profile of its own
        n += 1
        profile = tmp_path / f"chromium-profile-{n}"
    profile.mkdir(parents=True)
    options = webdriver.ChromeOptions()
    options.binary_location = CHROMIUM
    for arg in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
                "--disable-quic", "--no-first-run", "--disable-background-networking",
                "--disable-component-update", "--disable-sync", f"--user-data-dir={profile}",
                f"--window-size={width},{height}"):
        options.add_argument(arg)
    options.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    driver = webdriver.Chrome(service=Service(executable_path=CHROMEDRIVER), options=options)
    try:
        yield driver
    finally:
        driver.quit()


def full_page_screenshot(driver: Chrome, path: Path,
                         max_height_px: int = MAX_SCREENSHOT_HEIGHT_PX) -> int:
    """Save the whole page (its scroll height, at most ``max_height_px``) as a PNG at ``path``,
    at the window's current width; returns the height captured, px."""
    scroll = int(driver.execute_script(
        "return Math.max(document.documentElement.scrollHeight, document.body.scrollHeight);"))
    height = max(1, min(scroll, max_height_px))
    width = int(driver.get_window_size()["width"])
    driver.set_window_size(width, height)
    # the window is the viewport plus whatever the browser keeps for itself: grow it by that
    inner = int(driver.execute_script("return window.innerHeight;"))
    if inner < height:
        driver.set_window_size(width, height + (height - inner))
    if not driver.save_screenshot(str(path)):
        raise OSError(f"{path}: the browser saved no screenshot")
    return height
