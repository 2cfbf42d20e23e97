"""Acceptance suite: per unit (parametrized by the plugin), assert the passport's checks.

The numbers and checks are computed once per session from the unit's journal
(:mod:`harness.station.passport`); each test here asserts one group of them, so the unit's
verdict is PASS only when every group passed, and a failure names the check, its value and its
limit.
"""

from __future__ import annotations

from typing import Any

import pytest

from fixtures.plugin import UnitOutcome


def _assert_checks(outcome: UnitOutcome, prefixes: tuple[str, ...]) -> None:
    doc = outcome.passport
    if outcome.error is not None:
        pytest.fail(f"{outcome.unit}: {outcome.error}", pytrace=False)
    chosen: list[dict[str, Any]] = []
    for axis, entry in doc["axes"].items():
        found = [c for c in entry["checks"] if c["name"].startswith(prefixes)]
        if not found:
            pytest.fail(f"{outcome.unit} axis {axis}: no {'/'.join(prefixes)} check "
                        f"({doc['verdict_reason']})", pytrace=False)
        chosen += found
    failed = [c for c in chosen if c["verdict"] != "pass"]
    if failed:
        text = "; ".join(f"{c['axis']}:{c['name']} = {c['value']} {c['unit']} "
                         f"(u {c['u']}, limit {c['limit']}, rule {c['rule']})" for c in failed)
        pytest.fail(f"{outcome.unit}: {text}", pytrace=False)


def test_runs_complete(unit_outcome: UnitOutcome) -> None:
    """Every planned run and position was measured, on target, without saturation."""
    _assert_checks(unit_outcome, ("runs_complete", "positions_missing", "samples_saturated",
                                  "positions_off_target"))


def _assembly(outcome: UnitOutcome) -> bool:
    """Whether the unit is a 3-D assembly (its passport fits every mounting at once)."""
    return "assembly" in outcome.passport or "fit3d" in next(
        iter(outcome.passport["axes"].values()), {})


def test_convergence(unit_outcome: UnitOutcome) -> None:
    """The LS passport converged within the spec's number of measurements and stayed."""
    if _assembly(unit_outcome):
        pytest.skip("a 3-D assembly's fit pools every mounting: the convergence of one run's "
                    "sweep is a per-axis, one-plane check")
    _assert_checks(unit_outcome, ("convergence",))


def test_repeatability(unit_outcome: UnitOutcome) -> None:
    """Runs agree: spread within the spec and chi-square consistent with their uncertainties."""
    _assert_checks(unit_outcome, ("repeatability_",))


def test_parameters_within_limits(unit_outcome: UnitOutcome) -> None:
    """Bias, scale error and misalignment within their limits under the guard band."""
    _assert_checks(unit_outcome, ("bias_mps2", "scale_error_ppm",
                                  "direction_error_deg" if _assembly(unit_outcome)
                                  else "misalignment_deg"))


def test_fit_quality(unit_outcome: UnitOutcome) -> None:
    """The model explains every run: residual RMS within the spec."""
    _assert_checks(unit_outcome, ("residual_rms_mps2",))


def test_compensation(unit_outcome: UnitOutcome) -> None:
    """Parameters pooled from the other runs compensate the held-out run; for a 3-D assembly,
    the passport's compensation gives the vector on the held-out orientations."""
    if not _assembly(unit_outcome):
        _assert_checks(unit_outcome, ("compensation_",))
        return
    outcome = unit_outcome
    if outcome.error is not None:
        pytest.fail(f"{outcome.unit}: {outcome.error}", pytrace=False)
    block = outcome.passport.get("assembly")
    if block is None:
        pytest.fail(f"{outcome.unit}: no assembly block ({outcome.passport['verdict_reason']})",
                    pytrace=False)
    checks = [c for c in block["checks"] if c["name"].startswith(("vector_error", "holdout"))]
    if not checks:
        pytest.fail(f"{outcome.unit}: no vector-error check on held-out orientations",
                    pytrace=False)
    failed = [c for c in checks if c["verdict"] != "pass"]
    if failed:
        pytest.fail(f"{outcome.unit}: " + "; ".join(
            f"{c['name']} = {c['value']} {c['unit']} (limit {c['limit']}, rule {c['rule']})"
            for c in failed), pytrace=False)
