"""Numbers rounded to their uncertainty, the way a measurement is written: two significant
digits of the standard uncertainty u, the value to the same decimal place (GUM 7.2.6)."""

from __future__ import annotations

import math
from dataclasses import dataclass

#: Significant digits of the uncertainty.
U_DIGITS = 2


@dataclass(frozen=True)
class Rounded:
    """A value and its uncertainty as text with the same number of decimals; ``decimals`` is
    negative when the last kept digit is left of the decimal point (tens, hundreds…)."""

    value: str
    u: str
    decimals: int

    def __str__(self) -> str:
        return f"{self.value} ± {self.u}"


def _text(x: float, decimals: int) -> str:
    if decimals > 0:
        return f"{x:.{decimals}f}"
    # round() to tens/hundreds first: the f-format would print the digits below them
    text = f"{round(x, decimals):.0f}"
    return "0" if text == "-0" else text


def round_to_u(value: float, u: float) -> Rounded:
    """``value`` and ``u`` (same unit, u > 0 and both finite) rounded to two significant digits
    of u; u that rounds up to the next decade (0.0996 → 0.10) keeps two digits there."""
    if not (math.isfinite(value) and math.isfinite(u) and u > 0):
        raise ValueError(f"round_to_u: value {value!r}, u {u!r}: expected finite numbers, u > 0")
    decimals = U_DIGITS - 1 - math.floor(math.log10(u))
    if abs(round(u, decimals)) >= 10.0 ** (U_DIGITS - decimals):
        decimals -= 1
    value_text = _text(value, decimals)
    if value_text.strip("-0.") == "":  # −0.00 reads like a sign that means something
        value_text = value_text.lstrip("-")
    return Rounded(value_text, _text(u, decimals), decimals)
