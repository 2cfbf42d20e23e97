"""The pytest plugin registers the station options and skips suites without a station."""

from __future__ import annotations

import pytest

pytest_plugins = ["pytester"]


def test_suite_tests_skip_without_station(pytester: pytest.Pytester) -> None:
    pytester.makepyfile(test_x="import pytest\n@pytest.mark.station\ndef test_a():\n    pass\n")
    result = pytester.runpytest("-rs")
    result.assert_outcomes(skipped=1)
    result.stdout.fnmatch_lines(["*no station: pass --sim or --station FILE*"])


def test_suite_tests_run_with_sim(pytester: pytest.Pytester) -> None:
    pytester.makepyfile(test_x="import pytest\n@pytest.mark.station\ndef test_a():\n    pass\n")
    result = pytester.runpytest("--sim")
    result.assert_outcomes(passed=1)
