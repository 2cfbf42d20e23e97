"""Shared test configuration: Hypothesis profiles, and how pytest-xdist shares the work.

- ``default`` / ``ci``: 60 derandomized examples per property, no deadline (stable in CI);
- ``robustness``: 5000 examples for fuzzing the estimator (``HYPOTHESIS_PROFILE=robustness`` or
  ``--hypothesis-profile robustness``; Hypothesis's own pytest plugin handles the option).
"""

from __future__ import annotations

import os

import pytest
from hypothesis import settings

settings.register_profile("default", deadline=None, max_examples=60, derandomize=True)
settings.register_profile("ci", deadline=None, max_examples=60, derandomize=True)
settings.register_profile("robustness", deadline=None, max_examples=5000)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "default"))


@pytest.fixture(autouse=True)
def _private_station_locks(tmp_path_factory: pytest.TempPathFactory,
                           monkeypatch: pytest.MonkeyPatch) -> None:
    """Every test takes station locks in a folder of its own (the harness and its subprocesses
    read ``HARNESS_LOCK_DIR``): tests run in parallel, and two that use the same station id
    must not see each other's lock, nor a lock of a station really running on this machine."""
    monkeypatch.setenv("HARNESS_LOCK_DIR", str(tmp_path_factory.mktemp("locks")))


def _shares_a_fixture(item: pytest.Item) -> bool:
    """Whether the test uses a module-, class- or session-scoped fixture of the project's own
    (the fault campaign, the statistical population, a lot acquired for a module...)."""
    info = getattr(item, "_fixtureinfo", None)
    if info is None:
        return False
    for defs in info.name2fixturedefs.values():
        for fixturedef in defs:
            module = getattr(fixturedef.func, "__module__", "") or ""
            if fixturedef.scope != "function" and module.split(".")[0] in (
                    "tests", "fixtures", "suites"):
                return True
    return False


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Under ``--dist loadgroup`` a test file whose tests share a fixture wider than a function
    stays in one worker (the fixture is built once); every other test is dealt out alone, so
    the long tests of a file spread over the workers and none waits at the end for one file."""
    for item in items:
        if item.get_closest_marker("xdist_group") is None and _shares_a_fixture(item):
            item.add_marker(pytest.mark.xdist_group(item.nodeid.split("::", 1)[0]))
