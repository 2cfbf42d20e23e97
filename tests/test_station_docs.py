"""docs/station.md's key reference names exactly the keys the station loader and the stage
drivers accept: the loader's own lookups are recorded while it parses station files that
between them take every branch (each stage, both gravity forms, a list plan)."""

from __future__ import annotations

import dataclasses
import re
import tomllib
from collections import defaultdict
from pathlib import Path
from typing import Any

import pytest

from drivers import registry
from drivers.manual import ManualStageConfig
from harness.cli.station import station_text
from harness.core.errors import InputError
from harness.station import config
from harness.station.config import STAGE_DRIVERS, parse_station

DOC = Path(__file__).resolve().parent.parent / "docs" / "station.md"
#: keys that hold tables of their own; the reference lists the tables' keys instead
SUBTABLES = {"top level": {"gravity", "stage", "table", "plan", "i2c", "slot"},
             "slot": {"axis"}}


def documented() -> dict[str, set[str]]:
    text = DOC.read_text("utf-8")
    section = text[text.index("## Key reference"):]
    rows = re.findall(r"^\| ([^|]+?) \| ([a-z0-9_]+) \|", section, flags=re.M)
    out: dict[str, set[str]] = defaultdict(set)
    for table, key in rows:
        if table != "table" or key != "key":  # the header row
            out[table].add(key)
    return dict(out)


def _variants() -> list[dict[str, Any]]:
    out = []
    for stage in STAGE_DRIVERS:
        data = tomllib.loads(station_text(stage))
        data["slot"][0]["unit"] = "SN0001"
        data["key_file"] = "station.key"
        out.append(data)
    g = tomllib.loads(station_text("zaber-ascii"))
    g["gravity"] = {"g_mps2": 9.81}
    g["plan"] = {"kind": "list", "angles_deg": [0.0, 45.0, 90.0]}
    out.append(g)
    return out


def accepted(monkeypatch: pytest.MonkeyPatch) -> dict[str, set[str]]:
    seen: dict[str, set[str]] = defaultdict(set)
    table_raw = config._Table.raw
    params_get = registry._Params.get

    def raw(self: Any, key: str, default: Any = ...) -> Any:
        where = re.sub(r"\[\d+\]", "", self.where) or "top level"
        if where != "slot.axis.phase_deg":  # its keys are mounting names, not settings
            seen[where].add(key)
        return table_raw(self, key, default)

    current: dict[str, str] = {}

    def get(self: Any, key: str, kind: type, default: Any = ...) -> Any:
        seen[f"stage: {current['driver']}"].add(key)
        return params_get(self, key, kind, default)

    monkeypatch.setattr(config._Table, "raw", raw)
    monkeypatch.setattr(registry._Params, "get", get)
    for data in _variants():
        parse_station(data, "st.toml", "0" * 64, Path.cwd())
        current["driver"] = data["stage"]["driver"]
        registry.check_stage(data["stage"], "st.toml")
    seen["stage: manual"] |= {f.name for f in dataclasses.fields(ManualStageConfig)}
    # keys every driver reads are the [stage] table's own
    common = set.intersection(*(seen[f"stage: {d}"] for d in STAGE_DRIVERS if d != "manual"))
    common &= seen["stage: manual"]
    seen["stage"] = common | {"driver"}
    for d in STAGE_DRIVERS:
        seen[f"stage: {d}"] -= common
    return {t: keys - SUBTABLES.get(t, set()) for t, keys in seen.items()}


def test_the_key_reference_matches_the_loader(monkeypatch: pytest.MonkeyPatch) -> None:
    docs = documented()
    actual = accepted(monkeypatch)
    assert set(docs) == set(actual)
    for table in actual:
        assert docs[table] == actual[table], table


def test_a_key_the_doc_invents_would_be_caught(monkeypatch: pytest.MonkeyPatch) -> None:
    """The comparison is not vacuous: a documented key the loader does not read shows up."""
    docs = documented()
    docs["plan"].add("dwell_s")
    assert docs["plan"] != accepted(monkeypatch)["plan"]
    with pytest.raises(InputError, match=r"plan\.dwell_s: unknown key"):
        data = tomllib.loads(station_text("smc100"))
        data["plan"]["dwell_s"] = 2.0
        parse_station(data, "st.toml", "0" * 64, Path.cwd())
