"""A station file's assembly, 3-D mountings and held-out orientations: what loads, and one line
naming the key for everything that does not."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from harness.cli import main
from harness.core.errors import InputError
from harness.station.config import parse_product_spec, parse_station

SLOT_4 = {"unit": "SN0001", "bus": 1, "axis": [
    {"name": n, "address": 0x48 + i} for i, n in enumerate(("Ox", "Oy", "Oz", "Ox2"))]}


def station(**changes: Any) -> dict[str, Any]:
    table: dict[str, Any] = {
        "station_id": "line1", "stage": {"driver": "manual"}, "runs": 4,
        "assembly": "orthogonal-4", "mountings": ["tilt-y", "B", "tilt-y", "B"],
        "holdout": [{"mounting": "A", "angles_deg": [10.0, 40.0]}],
        "slot": [SLOT_4], "product_spec": "spec.toml"}
    table.update(changes)
    return {k: v for k, v in table.items() if v is not None}


def parse(table: dict[str, Any], base: Path = Path(".")) -> Any:
    return parse_station(table, "line1.toml", "0" * 64, base)


def test_an_assembly_station_loads() -> None:
    cfg = parse(station())
    assert cfg.assembly is not None and cfg.assembly.name == "orthogonal-4"
    assert cfg.total_runs == 5 and cfg.mounting_of_run(4) == "A"
    assert cfg.angles_of_run(4) == (10.0, 40.0) and len(cfg.angles_of_run(0)) == 91


def test_an_assembly_from_a_file_and_inline(tmp_path: Path) -> None:
    (tmp_path / "cube.toml").write_text(
        '[assembly]\nname = "tri"\n'
        '[[assembly.axis]]\nname = "P"\ndirection = [1, 0, 0]\n'
        '[[assembly.axis]]\nname = "Q"\nalpha_deg = 0\ntheta_deg = 0\n'
        '[[assembly.axis]]\nname = "R"\ndirection = [0, 0, 2]\n', encoding="utf-8")
    slot = {"unit": "SN0001", "axis": [{"name": n, "address": 0x48 + i}
                                       for i, n in enumerate("PQR")]}
    cfg = parse(station(assembly="cube.toml", slot=[slot]), tmp_path)
    assert cfg.assembly is not None and cfg.assembly.names == ("P", "Q", "R")
    assert cfg.assembly.axis("R").direction == (0.0, 0.0, 1.0)
    inline = {"name": "tri", "axis": [{"name": "P", "direction": [1, 0, 0]},
                                      {"name": "Q", "direction": [0, 1, 0]},
                                      {"name": "R", "direction": [0, 0, 1]}]}
    assert parse(station(assembly=inline, slot=[slot])).assembly.names == ("P", "Q", "R")


@pytest.mark.parametrize(("changes", "needle"), [
    ({"assembly": "cube-9"}, "assembly: assembly 'cube-9': expected one of"),
    ({"assembly": 3}, "assembly: expected a built-in name"),
    ({"assembly": "missing.toml"}, "assembly file"),
    ({"mountings": ["A", "tilt-q", "A", "B"]}, "mountings: expected a list of mounting names"),
    ({"mountings": ["A", "B", "C", "D"]}, "never show gravity along (0, 0, 1)"),
    ({"holdout": [{"mounting": "up", "angles_deg": [1.0]}]}, "holdout[0].mounting"),
    ({"holdout": [{"mounting": "A", "angles_deg": []}]}, "holdout[0].angles_deg"),
    ({"holdout": [{"mounting": "A", "angles_deg": [1.0], "samples": 3}]},
     "holdout[0].samples: unknown key"),
    ({"slot": [{**SLOT_4, "axis": SLOT_4["axis"][:3]}]}, "in channel order (Ox, Oy, Oz, Ox2)"),
    ({"table": {"min_deg": 0.0, "max_deg": 30.0, "max_speed_deg_s": 10.0},
      "plan": {"kind": "list", "angles_deg": [0.0, 10.0, 20.0, 30.0]}},
     "the plan goes to 40°, outside the table's travel"),
])
def test_a_bad_assembly_station_is_one_line_naming_the_key(changes: dict[str, Any],
                                                           needle: str) -> None:
    with pytest.raises(InputError) as exc:
        parse(station(**changes))
    text = str(exc.value)
    assert ("\n" not in text and text.startswith("line1.toml")) or "assembly file" in text
    assert needle in text, text


def test_held_out_orientations_need_an_assembly() -> None:
    with pytest.raises(InputError, match=r"holdout.*need an assembly"):
        parse(station(assembly=None, mountings=["A"], slot=[{"unit": "SN0001", "axis": [
            {"name": "X", "address": 0x48}]}]))


def test_the_spec_assembly_table_is_strict() -> None:
    base = {"product": "p", "limits": {k: 1.0 for k in (
        "bias_mps2", "scale_error_ppm", "misalignment_deg", "residual_rms_mps2",
        "repeatability_bias_mps2", "repeatability_scale_error_ppm",
        "repeatability_misalignment_deg")}, "compensation": {"rms_mps2": 0.01}}
    spec = parse_product_spec({**base, "assembly": {"vector_error_mps2": 0.02,
                                                    "k2_limit_per_g": 0.01}}, "s.toml", "0")
    assert spec.vector_error_mps2 == 0.02 and spec.k2_limit_per_g == 0.01
    assert spec.vector_error_factor == 10.0
    with pytest.raises(InputError, match=r"assembly\.vector_error: unknown key"):
        parse_product_spec({**base, "assembly": {"vector_error": 0.02}}, "s.toml", "0")


@pytest.mark.parametrize(("argv", "needle"), [
    (["--sim-assembly", "cube-9"], "--sim-assembly: assembly 'cube-9': expected one of"),
    (["--sim-assembly", "nope.toml"], "assembly file"),
    (["--sim-truth", "t.json"], "--sim-truth: only with --sim"),
])
def test_accept_refuses_bad_assembly_options_in_one_line(
        argv: list[str], needle: str, tmp_path: Path, capsys: pytest.CaptureFixture[str],
        monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    source = ["--station", str(tmp_path / "none.toml")] if "--sim-truth" in argv else ["--sim"]
    code = main(["accept", *source, "--reports-dir", str(tmp_path), *argv])
    err = capsys.readouterr().err
    assert code == 2 and needle in err and err.strip().count("\n") == 0, err
    assert list(tmp_path.iterdir()) == []  # nothing written
