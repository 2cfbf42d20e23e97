"""``harness station init``: the templates load with the strict loader and the registry's
stage check for every stage, every key is explained, and an existing file is never
overwritten; plan files are shaped like the station file's tables and the older form loads."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

import pytest

from drivers.registry import check_stage
from harness.cli import main as harness_main
from harness.cli.station import station_text
from harness.core.errors import InputError
from harness.station.config import STAGE_DRIVERS, load_plan_file, load_station, plan_file_text


@pytest.mark.parametrize("stage", STAGE_DRIVERS)
def test_every_template_loads_strictly_and_plans(stage: str, tmp_path: Path,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "station.toml"
    assert harness_main(["station", "init", "--stage", stage, "-o", str(path)]) == 0
    cfg = load_station(path)
    check_stage(cfg.stage, str(path))
    assert cfg.stage["driver"] == stage and cfg.table is not None
    assert cfg.product_spec.is_file() and not cfg.simulated_i2c
    assert [a.address for a in cfg.slots[0].axes] == [0x48, 0x49]
    capsys.readouterr()
    assert harness_main(["plan", "--station", str(path), "--no-simulate", "--json"]) == 0


@pytest.mark.parametrize("stage", STAGE_DRIVERS)
def test_every_key_is_explained_by_a_comment(stage: str) -> None:
    """Each key's first appearance in its table stands in a paragraph with a comment."""
    seen: set[tuple[str, str]] = set()
    table = ""
    paragraph_commented = False
    for line in station_text(stage).splitlines():
        stripped = line.strip()
        if not stripped:
            paragraph_commented = False
            continue
        if stripped.startswith("["):
            table = stripped.strip("[]")
            paragraph_commented = False
            continue
        if stripped.startswith("#"):
            paragraph_commented = True
            continue
        key = re.match(r"([a-z0-9_]+)\s*=", stripped)
        assert key, line
        if (table, key.group(1)) not in seen:
            assert paragraph_commented, f"[{table}] {key.group(1)} has no comment"
            seen.add((table, key.group(1)))
    assert ("stage", "driver") in seen and ("slot.axis", "address") in seen


def test_init_prints_to_stdout_and_refuses_to_overwrite(tmp_path: Path,
                                                        capsys: pytest.CaptureFixture[str]
                                                        ) -> None:
    assert harness_main(["station", "init", "--stage", "smc100"]) == 0
    out = capsys.readouterr().out
    assert tomllib.loads(out)["stage"]["driver"] == "smc100"
    path = tmp_path / "line1.toml"
    path.write_text("mine\n", encoding="utf-8")
    assert harness_main(["station", "init", "--stage", "smc100", "-o", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.strip().count("\n") == 0 and str(path) in err and "exists" in err
    assert path.read_text("utf-8") == "mine\n"


def test_the_plan_file_pastes_into_a_station_file(tmp_path: Path) -> None:
    plan = {"kind": "list", "angles_deg": [0.0, 45.0, 90.0], "samples": 5, "settle_s": 1.0,
            "adc_mode": "single-shot"}
    text = plan_file_text(plan, 16, "a comment")
    data = tomllib.loads(text)
    assert set(data) == {"plan", "axis"} and data["axis"] == {"data_rate_sps": 16}
    path = tmp_path / "plan.toml"
    path.write_text(text, encoding="utf-8")
    loaded = load_plan_file(path)
    assert loaded.plan == plan and loaded.data_rate_sps == 16
    # the [plan] table replaces a station's own and the file still loads
    station = station_text("zaber-ascii")
    start = station.index("\n[plan]\n")
    end = station.index("\n[i2c]\n")
    text_plan = text[text.index("\n[plan]\n") + 1:text.index("\n[axis]\n") + 1]
    merged = tmp_path / "station.toml"
    merged.write_text(station[:start] + "\n" + text_plan + station[end:], encoding="utf-8")
    assert load_station(merged).plan.angles_deg == (0.0, 45.0, 90.0)


def test_an_older_plan_file_still_loads_and_both_forms_at_once_are_refused(tmp_path: Path
                                                                           ) -> None:
    old = tmp_path / "old.toml"
    old.write_text("data_rate_sps = 32\n[plan]\nkind = 'sweep'\n", encoding="utf-8")
    assert load_plan_file(old).data_rate_sps == 32
    both = tmp_path / "both.toml"
    both.write_text("data_rate_sps = 32\n[plan]\n[axis]\ndata_rate_sps = 8\n", encoding="utf-8")
    with pytest.raises(InputError, match=r"both.toml: data_rate_sps: give it in \[axis\]"):
        load_plan_file(both)
    bad = tmp_path / "bad.toml"
    bad.write_text("[plan]\n[axis]\ndata_rate_sps = 10\n", encoding="utf-8")
    with pytest.raises(InputError, match=r"bad\.toml: axis\.data_rate_sps: expected one of"):
        load_plan_file(bad)


def test_a_station_without_a_table_is_told_where_to_get_one(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    text = station_text("smc100")
    start = text.index("\n[table]\n")
    end = text.index("\n[plan]\n")
    path = tmp_path / "station.toml"
    path.write_text(text[:start] + text[end:], encoding="utf-8")
    assert harness_main(["plan", "--station", str(path), "--no-simulate"]) == 2
    err = capsys.readouterr().err
    assert "table: missing" in err and "harness station init" in err
    assert err.strip().count("\n") == 0
