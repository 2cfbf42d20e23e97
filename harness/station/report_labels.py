"""What a report calls things: a human name for each check beside its code name, one spelling
per unit, and number formats that follow the uncertainty."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from harness.core.rounding import round_to_u

DASH = "—"

#: Check code name → what an engineer reads.
CHECK_LABELS: dict[str, str] = {
    "runs_complete": "Runs completed",
    "positions_missing": "Positions missing",
    "samples_saturated": "Samples at ADC full scale",
    "positions_off_target": "Positions off target",
    "convergence_positions": "Measurements per run (enough to judge convergence)",
    "convergence": "Converged within tolerance from measurement",
    "repeatability_spread_bias_mps2": "Bias spread over runs",
    "repeatability_chi2_bias_mps2": "Bias runs consistent (χ² p-value)",
    "repeatability_spread_scale_error_ppm": "Scale error spread over runs",
    "repeatability_chi2_scale_error_ppm": "Scale error runs consistent (χ² p-value)",
    "repeatability_spread_misalignment_deg": "Misalignment spread over runs",
    "repeatability_chi2_misalignment_deg": "Misalignment runs consistent (χ² p-value)",
    "bias_mps2": "Bias within limit",
    "scale_error_ppm": "Scale error within limit",
    "misalignment_deg": "Misalignment within limit",
    "residual_rms_mps2": "Fit residual RMS",
    "compensation_rms_mps2": "Compensated error RMS, held-out run",
    "compensation_factor": "Error reduction by compensation, held-out run",
    "compensation_held_out_runs": "Runs available to hold out",
}

#: Unit as stored in passports and specs → its one spelling on a page.
UNIT_SPELLING: dict[str, str] = {"m/s^2": "m/s²", "m/s2": "m/s²", "deg": "°", "p-value": "",
                                 "ratio": ""}

#: The three fitted parameters: passport name, label, unit on the page.
PARAMETERS: tuple[tuple[str, str, str], ...] = (
    ("bias_mps2", "bias", "m/s²"),
    ("scale_error_ppm", "scale error", "ppm"),
    ("misalignment_deg", "misalignment", "°"),
)


def check_label(name: str) -> str:
    return CHECK_LABELS.get(name, name.replace("_", " ").capitalize())


def unit_text(unit: str) -> str:
    return UNIT_SPELLING.get(unit, unit)


def spelled(text: str) -> str:
    """Free text (a check's rule) with the page's unit and comparison spellings."""
    for old, new in (("m/s^2", "m/s²"), ("<=", "≤"), (">=", "≥")):
        text = text.replace(old, new)
    return text


def with_unit(number: str, unit: str) -> str:
    """``number`` followed by ``unit`` (°, no space before it; nothing for a dimensionless one)."""
    spelled = unit_text(unit)
    if not spelled or number == DASH:
        return number
    return f"{number}{spelled}" if spelled == "°" else f"{number} {spelled}"


def plain(x: Any) -> str:
    """A number without an uncertainty: counts as integers, others to four significant
    digits; None or non-finite as a dash."""
    if x is None or isinstance(x, bool) or not isinstance(x, int | float):
        return DASH
    if not math.isfinite(x):
        return DASH
    if float(x).is_integer() and abs(x) < 1e9:
        return str(int(x))
    return f"{x:.4g}"


def measured(value: Any, u: Any) -> str:
    """``value ± u`` rounded to the uncertainty; the value alone when it has none."""
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        return DASH
    if isinstance(u, int | float) and math.isfinite(u) and u > 0:
        return str(round_to_u(float(value), float(u)))
    return plain(value)


def has_u(check: Mapping[str, Any]) -> bool:
    """A check has an uncertainty when it carries a positive u; counts, p-values and ratios
    do not (their u is stored as 0)."""
    u = check.get("u")
    return isinstance(u, int | float) and not isinstance(u, bool) and math.isfinite(u) and u > 0


def check_columns(check: Mapping[str, Any]) -> tuple[str, str]:
    """A check's value and uncertainty columns with its unit, rounded to the uncertainty; a
    dash for the uncertainty of a check that has none."""
    value, unit = check.get("value"), str(check.get("unit", ""))
    u = float(check["u"])
    if not has_u(check):
        return with_unit(plain(value), unit), DASH
    if not isinstance(value, int | float) or not math.isfinite(value):
        return DASH, with_unit(plain(u), unit)
    r = round_to_u(float(value), float(u))  # has_u: u is a positive number
    return with_unit(r.value, unit), with_unit(r.u, unit)


#: The page style the unit, lot and dashboard pages share (each adds its own rules).
BASE_STYLE = """
body{font-family:system-ui,sans-serif;margin:1.5em auto;max-width:960px;padding:0 1em;
 color:#222;font-size:15px;line-height:1.4}
h1{font-size:1.6em;margin:0.3em 0} h2{margin-top:1.6em;border-bottom:1px solid #ccc}
table{border-collapse:collapse;margin:0.5em 0 1.2em}
td,th{border:1px solid #bbb;padding:0.25em 0.6em;text-align:right;vertical-align:top;
 white-space:nowrap}
th{background:#eee} td.l,th.l{text-align:left;white-space:normal}
"""
