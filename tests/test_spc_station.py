"""Station health end to end: a table zero creeping lot by lot in the simulated world, measured
by each lot's reversal plan (A, B) through the real drivers and the passport's reversal fit,
raises the SPC drift alarm before it reaches its limit; a steady one does not."""

from __future__ import annotations

from pathlib import Path

import pytest

from drivers.registry import build_sim_station
from harness.station.accept import run_plate
from harness.station.build import build_station
from harness.station.canonical import canonical_bytes, sha256_hex
from harness.station.config import load_product_spec, parse_station
from harness.station.preflight import SIM_SPEC
from harness.station.results.record import attempt_record
from harness.station.spc import spc_from_records
from tests.journal_helpers import new_signer

LOTS = 14
#: a short plan: the drift is in the table zero, which one A + B pair measures to ~0.01°
PLAN = {"kind": "sweep", "start_deg": 0.0, "stop_deg": 90.0, "step_deg": 3.0, "samples": 4,
        "settle_s": 0.2}
HOUR_MS = 3_600_000


def _records(tmp_path: Path, table_zero_deg: list[float]) -> list[dict[str, object]]:
    """One single-unit lot per table zero, in that order; each passport's attempt record."""
    records = []
    for lot, zero in enumerate(table_zero_deg):
        sim = build_sim_station(n_units=1, seed=lot, use_pty=False)
        sim.world.table_error_deg = zero
        table = sim.station_table(product_spec=str(SIM_SPEC), reports_dir=str(tmp_path),
                                  runs=2, mountings=["A", "B"], plan=dict(PLAN))
        cfg = parse_station(table, "simulated station", sha256_hex(canonical_bytes(table)),
                            tmp_path)
        station = build_station(cfg, ["SIM-0001"], operator=sim.operator, sim=sim)
        try:
            (outcome,) = run_plate(station, load_product_spec(cfg.product_spec), ["SIM-0001"],
                                   f"LOT{lot:02d}", tmp_path, signer=new_signer(simulated=True))
        finally:
            station.close()
        doc = dict(outcome.passport)  # unsealed: the record of what the station measured
        doc["unit"] = f"U{lot:02d}"
        doc["seal"] = {"sha256": f"{lot:064x}"}
        doc["traceability"] = {**doc["traceability"],
                               "started_utc_ms": 1_766_000_000_000 + lot * HOUR_MS}
        records.append(attempt_record(doc, str(outcome.paths.passport), 100.0))
    return records


@pytest.mark.parametrize(("creep_deg", "alarm"), [(0.25, True), (0.0, False)])
def test_a_creeping_table_zero_raises_the_drift_alarm_before_its_limit(
        tmp_path: Path, creep_deg: float, alarm: bool) -> None:
    zeros = [0.3 + creep_deg * lot for lot in range(LOTS)]
    records = _records(tmp_path, zeros)
    measured = [r["axes"]["X"]["table_zero_deg"] for r in records]  # type: ignore[index]
    # the reversal fit measures what the world's table does
    assert all(abs(m - z) < 0.02 for m, z in zip(measured, zeros, strict=True)), measured
    report = spc_from_records(records)
    drifts = [s for _, s in report.drift_alarms if s.name == "table_zero_deg"]
    if not alarm:
        assert drifts == []
        return
    (series,) = drifts
    first = series.drift.first_alarm
    limit = float(records[0]["limits"]["misalignment_deg"])  # type: ignore[index]
    assert first is not None and series.drift.direction > 0
    assert zeros[first] < limit, (first, zeros[first], limit)  # before the limit is reached
