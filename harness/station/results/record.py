"""The attempt record: a sealed passport's numbers under the names ``harness db query --json``
prints (docs/results.md). Pure: a parsed passport in, plain dicts out; no file, no database.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

#: The per-axis numbers of the record (the passport's number names; SI units in the names).
AXIS_NUMBERS: tuple[str, ...] = (
    "bias_mps2", "bias_mps2_u", "scale_error_ppm", "scale_error_ppm_u", "misalignment_deg",
    "misalignment_deg_u", "residual_rms_mps2", "table_zero_deg", "direction",
    "direction_error_deg", "direction_u_deg")
#: The attempt-level fields of the record, in order (``limits``, ``axes`` and ``checks``
#: follow them).
ATTEMPT_FIELDS: tuple[str, ...] = (
    "unit", "attempt", "resumed", "lot", "product", "spec_sha256", "station_id", "simulated",
    "key_id", "operator", "started_utc_ms", "finished_utc_ms", "verdict", "reason",
    "station_time_s", "retries", "passport_sha256", "passport_path")


def _obj(doc: Any, name: str) -> dict[str, Any]:
    value = doc.get(name) if isinstance(doc, Mapping) else None
    return dict(value) if isinstance(value, Mapping) else {}


def _num(value: Any) -> float | None:
    """A finite number as float; anything else (absent, None, text, NaN) as None."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    f = float(value)
    return f if math.isfinite(f) else None


def _int(value: Any) -> int | None:
    return value if type(value) is int else None


def _table_zero_deg(axis: Mapping[str, Any]) -> float | None:
    """The reversal fit's table-zero component in degrees (reversal plans only)."""
    for c in _obj(axis, "reversal").get("components") or []:
        if isinstance(c, Mapping) and (c.get("label") == "table_zero"
                                       or list(c.get("coefficients") or []) == [1, 0, 0]):
            return _num(c.get("value_deg"))
    return None


def axis_numbers(axis: Mapping[str, Any]) -> dict[str, Any]:
    """One axis of the record: ``pooled`` of a per-axis unit, ``fit3d.pooled`` of a 3-D
    assembly (misalignment := the direction's error and its u); absent numbers are None."""
    fit3d = _obj(axis, "fit3d")
    out: dict[str, Any] = dict.fromkeys(AXIS_NUMBERS)
    if fit3d:
        p = _obj(fit3d, "pooled")
        for name in ("bias_mps2", "bias_mps2_u", "scale_error_ppm", "scale_error_ppm_u",
                     "residual_rms_mps2", "direction_error_deg", "direction_u_deg"):
            out[name] = _num(p.get(name))
        d = p.get("direction")
        if isinstance(d, list) and len(d) == 3 and all(_num(v) is not None for v in d):
            out["direction"] = [float(v) for v in d]
        out["misalignment_deg"] = out["direction_error_deg"]
        out["misalignment_deg_u"] = out["direction_u_deg"]
    else:
        p = _obj(axis, "pooled")
        for name in ("bias_mps2", "bias_mps2_u", "scale_error_ppm", "scale_error_ppm_u",
                     "misalignment_deg", "misalignment_deg_u", "residual_rms_mps2"):
            out[name] = _num(p.get(name))
    out["table_zero_deg"] = _table_zero_deg(axis)
    return out


def _check(c: Mapping[str, Any], axis: str | None) -> dict[str, Any]:
    return {"axis": axis, "name": str(c.get("name", "")), "value": _num(c.get("value")),
            "limit": _num(c.get("limit")), "verdict": str(c.get("verdict", ""))}


def attempt_record(doc: Mapping[str, Any], passport_path: str,
                   station_time_s: float | None) -> dict[str, Any]:
    """The attempt record of a sealed passport ``doc`` found at ``passport_path``;
    ``station_time_s`` is its journal's end ``t_s`` (None when the journal is not at hand)."""
    station, trace, seal, spec = (_obj(doc, k) for k in ("station", "traceability", "seal",
                                                         "spec"))
    axes = _obj(doc, "axes")
    checks = [_check(c, str(name)) for name, ax in axes.items() if isinstance(ax, Mapping)
              for c in (ax.get("checks") or []) if isinstance(c, Mapping)]
    checks += [_check(c, None) for c in (_obj(doc, "assembly").get("checks") or [])
               if isinstance(c, Mapping)]
    limits = {str(k): _num(v.get("limit")) for k, v in _obj(spec, "limits").items()
              if isinstance(v, Mapping)}
    return {
        "unit": str(doc.get("unit", "")),
        "attempt": _int(doc.get("attempt")) or 1,
        "resumed": _int(doc.get("resumed")) or 0,
        "lot": str(doc.get("lot", "")),
        "product": str(doc.get("product") or spec.get("product") or ""),
        "spec_sha256": str(spec.get("sha256") or trace.get("product_spec_sha256") or ""),
        "station_id": str(station.get("id", "")),
        "simulated": bool(station.get("simulated", False)),
        "key_id": str(seal.get("key_id", "")),
        "operator": str(station.get("operator") or ""),
        "started_utc_ms": _int(trace.get("started_utc_ms")),
        "finished_utc_ms": _int(trace.get("finished_utc_ms")),
        "verdict": str(doc.get("verdict", "")),
        "reason": str(doc.get("verdict_reason") or ""),
        "station_time_s": station_time_s,
        "retries": _int(trace.get("retries")),
        "passport_sha256": str(seal.get("sha256", "")),
        "passport_path": passport_path,
        "limits": limits,
        "axes": {str(name): axis_numbers(ax) for name, ax in axes.items()
                 if isinstance(ax, Mapping)},
        "checks": checks,
    }
