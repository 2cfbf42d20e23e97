"""The assembly passport end to end: simulated 3-D assemblies through the real drivers, remount
prompts, the passport's compensation against the simulated truth, reversal plans that separate
table zero, face and sensor, and the plans that cannot identify what they would report."""

from __future__ import annotations

import json
import math
import subprocess
from pathlib import Path

import numpy as np
import pytest

from drivers.operators import ScriptedOperator
from drivers.registry import build_sim_station
from drivers.sim.station import WorldFollowingOperator
from harness.cli import main
from harness.core.assembly import named_assembly
from harness.core.compensation import compensation
from harness.core.errors import InputError
from harness.core.frames import uniform_directions
from harness.station.accept import run_plate
from harness.station.build import build_station
from harness.station.canonical import canonical_bytes, sha256_hex
from harness.station.config import load_product_spec, parse_station
from harness.station.preflight import SIM_SPEC
from harness.station.schema import validate_passport
from tests.assembly_station import run_assembly_plate, truth_codes, z_scores
from tests.journal_helpers import new_signer
from tests.test_export import build_program

#: the tests that share the module's simulated plate run in one worker (tests/conftest.py)
SHARED_PLATE = pytest.mark.xdist_group("assembly_station_plate")


@pytest.mark.parametrize(("assembly", "stage"), [("orthogonal-4", "zaber-ascii"),
                                                 ("paper-optimum", "manual")])
def test_assemblies_pass_through_harness_accept_with_remount_prompts(
        assembly: str, stage: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    truth_file = tmp_path / "truth.json"
    reports = tmp_path / "reports"
    reports.mkdir()
    code = main(["accept", "--sim", "--sim-assembly", assembly, "--sim-stage", stage,
                 "--sim-truth", str(truth_file), "--reports-dir", str(reports), "--lot", "L"])
    out = capsys.readouterr().out
    assert code == 0, out
    truth = json.loads(truth_file.read_text())
    for unit in ("SIM-0001", "SIM-0002"):
        doc = json.loads((reports / "L" / f"{unit}.passport.json").read_text())
        assert validate_passport(doc) is None
        assert doc["verdict"] == "PASS"
        block = doc["assembly"]
        assert block["name"] == assembly and block["mountings"] == ["tilt-y", "B"]
        assert set(truth[unit]) == set(block["axes_order"])
        for name in block["axes_order"]:
            a, t = block["axes"][name], truth[unit][name]
            assert abs(a["bias_mps2"] - t["bias_mps2"]) <= 5 * a["bias_mps2_u"]
            angle = math.degrees(math.acos(min(1.0, float(np.dot(a["direction"],
                                                                 t["direction"])))))
            assert angle <= 5 * a["direction_u_deg"]
        assert block["holdout"]["rms_after_mps2"] * 10 <= block["holdout"]["rms_before_mps2"]
    journal = (reports / "L" / "SIM-0001.journal.jsonl").read_text().splitlines()
    starts = [json.loads(line) for line in journal if '"run_start"' in line]
    assert [s["mounting"] for s in starts] == ["tilt-y", "B", "tilt-y", "B", "A", "tilt-x"]
    assert [bool(s.get("holdout")) for s in starts] == [False] * 4 + [True] * 2
    assert main(["verify", str(reports / "L")]) == 0
    capsys.readouterr()
    # the pages show the assembly and its axes' numbers, every axis PASS
    page = (reports / "L" / "SIM-0001.html").read_text()
    assert f"Assembly {assembly}" in page and "held-out orientations" in page
    lot = (reports / "L" / "index.html").read_text()
    assert "<td class='PASS'>PASS</td>" in lot and "class='FAIL'" not in lot
    passport = reports / "L" / "SIM-0001.passport.json"
    # the paper's figure for the measured layout: layout evaluate --passport gives the
    # passport's own
    assert main(["layout", "evaluate", "--passport", str(passport), "--json"]) == 0
    figure = json.loads(capsys.readouterr().out)
    block = json.loads(passport.read_text())["assembly"]
    assert figure["figure_mps2"] == pytest.approx(block["vector_error"]["paper_figure_mps2"],
                                                  rel=1e-12)
    # the firmware's header, compiled, gives what harness compensate gives for this passport
    assert main(["export", str(passport), "--format", "c-header"]) == 0
    exe = build_program(tmp_path, capsys.readouterr().out)
    order = block["axes_order"]
    codes = np.random.default_rng(3).integers(-32768, 32768, size=(500, len(order)))
    done = subprocess.run([str(exe)], input="\n".join(" ".join(map(str, r)) for r in codes),
                          capture_output=True, text=True, timeout=60, check=True)
    csv_path = tmp_path / "codes.csv"
    csv_path.write_text(",".join(order) + "\n" + "\n".join(",".join(map(str, r))
                                                         for r in codes) + "\n")
    assert main(["compensate", str(passport), str(csv_path), "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    a_py = np.array([[r["ax_mps2"], r["ay_mps2"], r["az_mps2"]] for r in rows])
    np.testing.assert_allclose(np.loadtxt(done.stdout.splitlines()), a_py, rtol=0,
                               atol=1e-4)


def test_remounts_are_asked_of_the_operator_and_a_refusal_stops_the_lot(tmp_path: Path) -> None:
    sim = build_sim_station(n_units=1, seed=2, use_pty=False,
                            assembly=named_assembly("orthogonal-4"))
    table = sim.station_table(product_spec=str(SIM_SPEC.with_name("sim_assembly_spec.toml")),
                              reports_dir=str(tmp_path), runs=2)
    cfg = parse_station(table, "simulated station", sha256_hex(canonical_bytes(table)),
                        tmp_path)
    # the scripted person confirms the first remount and then refuses: the world only turns
    # when the person does, and the refusal ends the lot INCOMPLETE
    scripted = ScriptedOperator({"remount mounting=tilt-y run=0": "ok",
                                 "remount mounting=B run=1": "no"})
    station = build_station(cfg, ["SIM-0001"], operator=WorldFollowingOperator(scripted,
                                                                               sim.world),
                            sim=sim)
    try:
        outcomes = run_plate(station, load_product_spec(cfg.product_spec), ["SIM-0001"], "R",
                             tmp_path, signer=new_signer(simulated=True))
    finally:
        station.close()
    assert outcomes[0].passport["verdict"] == "INCOMPLETE"
    assert "remount to B not confirmed" in outcomes[0].passport["verdict_reason"]
    assert sim.world.mounting.name == "B"


@pytest.fixture(scope="module")
def plate(tmp_path_factory: pytest.TempPathFactory) -> object:
    return run_assembly_plate(tmp_path_factory.mktemp("plate"), n_units=8, seed=11)


@SHARED_PLATE
def test_reported_uncertainties_cover_the_truth(plate: object) -> None:
    # 8 assemblies × 4 axes × (bias, scale error, two direction tilts): 128 numbers; the
    # benchmark (benchmarks/bench_assembly.py) runs 200 assemblies for the 95 % ± 2 % figure
    z = np.array(z_scores(plate))  # type: ignore[arg-type]
    assert z.size == 128
    inside = float(np.mean(np.abs(z) <= 2.0))
    assert 0.88 <= inside <= 0.995, inside
    assert 0.75 <= float(np.std(z)) <= 1.3
    assert abs(float(np.mean(z))) <= 3.0 / math.sqrt(z.size) * 1.5


@SHARED_PLATE
def test_the_passports_compensation_beats_the_nominal_and_matches_its_prediction(
        plate: object) -> None:
    realized2, predicted2 = [], []
    for unit, outcome in zip(plate.sim.units, plate.outcomes, strict=True):  # type: ignore[attr-defined]
        block = outcome.passport["assembly"]
        order = block["axes_order"]
        k0 = {n: block["axes"][n]["k0_mps2_per_code"] for n in order}
        f = uniform_directions(100, seed=5) * block["g_mps2"]
        codes = truth_codes(unit.axes, order, k0, f)
        m = np.array(block["compensation"]["matrix"])
        o = np.array(block["compensation"]["offset_mps2"])
        after = np.sqrt(np.mean(np.sum((codes @ m.T + o - f) ** 2, axis=1)))
        nominal = np.array([block["axes"][n]["nominal_direction"] for n in order]) / \
            np.array([k0[n] for n in order])[:, None]
        mn = np.linalg.pinv(nominal)
        before = np.sqrt(np.mean(np.sum((codes @ mn.T - f) ** 2, axis=1)))
        assert after * 10 <= before, (unit.serial, after, before)
        realized2.append(after**2)
        predicted2.append(block["vector_error"]["predicted_rms_mps2"] ** 2)
    # over 8 units the realised RMS scatters by ~15 % about the prediction (a unit's error is a
    # quadratic form of its ~16 parameter errors); benchmarks/bench_assembly.py holds the 25 %
    # over 200 assemblies
    ratio = math.sqrt(np.mean(realized2) / np.mean(predicted2))
    assert 0.6 <= ratio <= 1.6, ratio


@SHARED_PLATE
def test_the_block_rebuilds_its_own_compensation(plate: object) -> None:
    block = plate.outcomes[0].passport["assembly"]  # type: ignore[attr-defined]
    order = block["axes_order"]
    axes = [block["axes"][n] for n in order]
    comp = compensation([a["w_code_per_mps2"] for a in axes], [a["c_code"] for a in axes],
                        [a["noise_code_std"] for a in axes], axes=order,
                        parameter_covariances=[a["parameter_covariance"] for a in axes])
    np.testing.assert_allclose(comp.matrix_mps2_per_code, block["compensation"]["matrix"],
                               rtol=1e-12)


def test_a_reversal_plan_separates_table_zero_face_and_sensor(tmp_path: Path) -> None:
    e0, e1, e2 = 0.30, -0.20, 0.45  # table zero, cube face, the X axis's own misalignment

    def setup(sim: object) -> None:
        world = sim.world  # type: ignore[attr-defined]
        world.table_error_deg = e0
        world.face_error_deg = e1
        import dataclasses

        for rig in sim.rigs:  # type: ignore[attr-defined]
            sensor = rig.channel("X").sensor
            sensor.errors = dataclasses.replace(sensor.errors, misalignment_deg=e2,
                                                cross_axis=0.0)

    sim = build_sim_station(n_units=2, seed=4, use_pty=False)
    setup(sim)
    table = sim.station_table(product_spec=str(SIM_SPEC), reports_dir=str(tmp_path), runs=4,
                              mountings=["A", "B", "C", "D"])
    cfg = parse_station(table, "simulated station", sha256_hex(canonical_bytes(table)),
                        tmp_path)
    station = build_station(cfg, ["SIM-0001", "SIM-0002"], operator=sim.operator, sim=sim)
    try:
        outcomes = run_plate(station, load_product_spec(cfg.product_spec),
                             ["SIM-0001", "SIM-0002"], "REV", tmp_path,
                             signer=new_signer(simulated=True))
    finally:
        station.close()
    for outcome in outcomes:
        reversal = outcome.passport["axes"]["X"]["reversal"]
        parts = {c["label"]: c for c in reversal["components"]}
        for name, want in (("table_zero", e0), ("face", e1), ("sensor", e2)):
            got = parts[name]
            assert abs(got["value_deg"] - want) <= 3 * got["u_deg"], (name, got, want)
            assert got["u_deg"] < 0.01


def test_a_plan_that_cannot_identify_a_direction_is_refused_in_one_line(tmp_path: Path) -> None:
    sim = build_sim_station(n_units=1, seed=1, use_pty=False,
                            assembly=named_assembly("orthogonal-4"))
    try:
        table = sim.station_table(product_spec=str(SIM_SPEC), reports_dir=str(tmp_path),
                                  runs=4, mountings=["A", "B", "A", "B"])
        with pytest.raises(InputError) as exc:
            parse_station(table, "simulated station", "0" * 64, tmp_path)
    finally:
        sim.close()
    text = str(exc.value)
    assert "\n" not in text and "mountings" in text and "(0, 0, 1)" in text


K2_PER_MPS2 = 0.005 / 9.80665  # 0.005/g: robustness finding 1's nonlinearity


def _with_k2(sim: object) -> None:
    """Every axis of every unit gets K2 = 0.005/g, in the sensors and in the units' truth."""
    import dataclasses

    for rig in sim.rigs:  # type: ignore[attr-defined]
        for c in rig.channels:
            c.sensor.errors = dataclasses.replace(c.sensor.errors, k2_per_mps2=K2_PER_MPS2)
    sim.units[:] = [dataclasses.replace(u, assembly_axes=tuple(  # type: ignore[attr-defined]
        (n, dataclasses.replace(e, k2_per_mps2=K2_PER_MPS2)) for n, e in u.assembly_axes))
        for u in sim.units]  # type: ignore[attr-defined]


def test_k2_is_fitted_where_the_mountings_reach_negative_accelerations(tmp_path: Path) -> None:
    (tmp_path / "a").mkdir()
    biased = run_assembly_plate(tmp_path / "a", n_units=2, seed=7, setup=_with_k2)
    z = np.array(z_scores(biased)).reshape(-1, 4)  # bias, scale error, two tilts per axis
    assert not biased.outcomes[0].passport["assembly"]["k2_fitted"]
    assert np.max(np.abs(z[:, 1])) > 10  # the linear fit's scale error is off by many u
    (tmp_path / "b").mkdir()
    fitted = run_assembly_plate(tmp_path / "b", n_units=2, seed=7, setup=_with_k2,
                                mountings=["A", "tilt-x", "A-down", "tilt-x-down"])
    z = np.array(z_scores(fitted)).reshape(-1, 4)
    assert np.max(np.abs(z)) <= 3.5
    for outcome in fitted.outcomes:
        block = outcome.passport["assembly"]
        assert block["k2_fitted"]
        for name in block["axes_order"]:
            a = block["axes"][name]
            assert abs(a["k2_per_mps2"] - K2_PER_MPS2) <= 3 * a["k2_per_mps2_u"]
        checks = {(c["axis"], c["name"]): c for a in outcome.passport["axes"].values()
                  for c in a["checks"]}
        assert all(checks[(n, "k2_per_g")]["verdict"] == "pass" for n in block["axes_order"])
