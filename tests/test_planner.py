"""The sweep planner: its statistics (Birge inflation, convergence risk) against Monte Carlo,
its search against its constraints, its predictions against a simulated acceptance through the
real drivers, and the ``harness plan`` command."""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from benchmarks.nofsync import no_fsync
from harness.cli import main as harness_main
from harness.cli.plan import sim_station_config
from harness.core.errors import InputError
from harness.core.fit import fit, make_sweep
from harness.core.model import nominal_scale_mps2_per_code, predict_codes
from harness.core.planner import (
    NUMBERS,
    Targets,
    _chains,
    birge_mean,
    birge_quantile,
    clustered_angles,
    convergence_false_reject,
    plan,
    uniform_angles,
)
from harness.core.stats import convergence
from harness.station.config import StationConfig, load_product_spec
from harness.station.plansim import simulate
from harness.station.preflight import SIM_SPEC

SPEC = load_product_spec(SIM_SPEC)


@pytest.fixture(autouse=True)
def _no_fsync() -> Iterator[None]:
    """The simulated acceptances here need not wait for the disk."""
    with no_fsync():
        yield


def sim_config(units: int = 2) -> StationConfig:
    """The built-in simulated station, as ``harness plan --sim`` plans for it."""
    return sim_station_config(units)


CFG = sim_config()


def test_birge_inflation_against_monte_carlo() -> None:
    rng = np.random.default_rng(1)
    for runs in (2, 4, 8):
        b = np.maximum(1.0, np.sqrt(rng.chisquare(runs - 1, 400_000) / (runs - 1)))
        assert birge_mean(runs) == pytest.approx(float(np.mean(b)), rel=0.005)
        for q in (0.5, 0.9, 0.99):
            assert birge_quantile(runs, q) == pytest.approx(float(np.quantile(b, q)), rel=0.01)
    assert birge_quantile(1, 0.99) == 1.0 and birge_mean(1) == 1.0


def test_clustered_angles_are_three_monotonic_clusters_inside_the_travel() -> None:
    a = clustered_angles(0.0, 90.0, 36)
    assert a is not None and len(a) == 36 and len(set(a)) == 36
    assert a[0] == 0.0 and a[-1] == 90.0 and list(a) == sorted(a)
    assert a[12] - a[11] > 20.0 and a[24] - a[23] > 20.0
    assert clustered_angles(0.0, 90.0, 35) is None  # not a multiple of 3
    assert clustered_angles(0.0, 20.0, 60) is None  # the clusters would overlap
    assert uniform_angles(0.0, 90.0, 91) == tuple(float(i) for i in range(91))


@pytest.mark.parametrize("n", [30, 45])
def test_convergence_risk_matches_a_monte_carlo_of_the_check(n: int) -> None:
    """The predicted chance that the convergence check rejects an in-spec run against the
    check itself (harness.core.stats.convergence) on noisy sweeps of a short uniform design."""
    cfg = sim_config()
    angles = uniform_angles(0.0, 90.0, n)
    one = convergence_false_reject(angles, _chains(cfg)[:1], SPEC, runs=1, axes_per_unit=1)
    k0 = nominal_scale_mps2_per_code(vdd_v=5.0, sensitivity_v_per_g=1.0, data_rate_sps=8,
                                     pga=1)
    a = np.asarray(angles)
    clean = predict_codes(a, bias_mps2=0.1, scale_mps2_per_code=k0, misalignment_deg=0.5)
    rng = np.random.default_rng(7)
    limit = SPEC.convergence_limit(n)
    trials, rejects = 1500, 0
    for _ in range(trials):
        codes = clean + rng.normal(0.0, 0.4, n)
        sweep = make_sweep(a, codes)
        r = fit(a, codes, k0_mps2_per_code=k0)
        c = convergence(sweep, r, tolerance_u=SPEC.convergence_tolerance_u)
        rejects += c.converged_at is None or c.converged_at > limit
    observed = rejects / trials
    sd = math.sqrt(one * (1 - one) / trials)
    # the union bound errs high; the data may not be far below it either
    assert observed <= one + 4 * sd
    assert observed >= 0.5 * one - 4 * sd


def test_paper_plan_risk_is_the_measured_order_and_short_uniform_plans_are_risky() -> None:
    cfg = sim_config()
    chains = _chains(cfg)
    paper = convergence_false_reject(tuple(float(i) for i in range(91)), chains, SPEC, 4, 2)
    assert 0.0005 < paper < 0.004  # 0/200 false rejects measured on the paper's plan
    assert convergence_false_reject(uniform_angles(0, 90, 30), chains, SPEC, 4, 2) > 0.1
    clustered = clustered_angles(0, 90, 36)
    assert clustered is not None
    assert convergence_false_reject(clustered, chains, SPEC, 4, 2) < 0.002


def test_default_targets_are_the_paper_plans_and_the_proposal_beats_it() -> None:
    cfg = sim_config()
    r = plan(cfg, SPEC)
    assert r.targets_from == "the paper's plan"
    for name in NUMBERS:
        assert r.proposal.u[name] <= getattr(r.targets, name) * (1 + 1e-9)
    assert r.proposal.station_time.total_s < r.paper.station_time.total_s
    assert r.speedup_vs_paper > 1.3
    d = r.proposal.design
    assert d.positions >= SPEC.convergence_min_positions
    assert cfg.table is not None
    assert all(cfg.table.min_deg <= a <= cfg.table.max_deg for a in d.angles_deg)
    assert r.proposal.runs == cfg.runs and r.proposal.mountings == cfg.mountings
    # nothing considered is faster and feasible: every data rate's best is slower or equal
    for best in r.best_per_rate.values():
        if best is not None:
            assert best.station_time.total_s >= r.proposal.station_time.total_s


def test_tighter_targets_cost_more_time_and_impossible_ones_are_refused() -> None:
    cfg = sim_config()
    loose = plan(cfg, SPEC, Targets(bias_mps2=2e-3))
    tight = plan(cfg, SPEC, Targets(bias_mps2=2e-4))
    assert tight.proposal.station_time.total_s > loose.proposal.station_time.total_s
    assert tight.proposal.u["bias_mps2"] <= 2e-4 < loose.proposal.u["bias_mps2"]
    with pytest.raises(InputError, match=r"no plan .* meets the targets"):
        plan(cfg, SPEC, Targets(bias_mps2=1e-7))
    with pytest.raises(InputError, match="target bias_mps2_u"):
        Targets(bias_mps2=-1.0)
    with pytest.raises(InputError, match="confidence"):
        plan(cfg, SPEC, confidence=1.0)


def test_a_station_without_a_table_is_refused_naming_it() -> None:
    cfg = sim_config()
    with pytest.raises(InputError, match="table: missing"):
        plan(dataclasses.replace(cfg, table=None), SPEC)


def test_predictions_match_a_simulated_acceptance_through_the_real_drivers() -> None:
    """Station time within 1 % of the prediction, and the passports' internal (un-inflated)
    uncertainties against the noise model × CRB / √runs: on the paper's plan (4 × 88 degrees
    of freedom, so an estimated uncertainty scatters by ≈ 3.8 %) the mean over the axes within
    8 %, each axis within 15 %."""
    cfg = sim_config(units=1)
    r = plan(cfg, SPEC, Targets(bias_mps2=1.5e-3), rates=(8, 32))
    for proposal in (r.proposal, r.paper):
        sim = simulate(cfg, SPEC, proposal, seed=4)
        assert sim.station_s == pytest.approx(proposal.station_time.total_s, rel=0.01)
        assert sim.station_s >= sim.minimum_s
        assert set(sim.verdicts.values()) == {"PASS"}
        assert sim.meets(dict(r.targets.items()))
    expected = {n: v / birge_mean(cfg.runs) for n, v in r.paper.u_mean.items()}
    assert len(sim.u_internal_per_axis) == 2
    for name in NUMBERS:
        ratios = [u[name] / expected[name] for u in sim.u_internal_per_axis.values()]
        assert float(np.mean(ratios)) == pytest.approx(1.0, abs=0.08), name
        assert all(abs(x - 1.0) < 0.15 for x in ratios), name


def test_plan_command_predicts_simulates_and_prints_side_by_side(
        capsys: pytest.CaptureFixture[str]) -> None:
    code = harness_main(["plan", "--sim", "--sim-units", "1", "--target-bias-u", "0.0015",
                         "--data-rates", "8", "--json"])
    out = json.loads(capsys.readouterr().out)
    assert code == 0
    sim = out["simulated"]
    assert sim["confirmed"] and sim["proposal_meets_targets"]
    assert sim["proposal"]["u"]["bias_mps2"] <= 0.0015
    assert sim["speedup_vs_paper"] > 1.5
    assert sim["speedup_vs_paper"] == pytest.approx(out["predicted_speedup_vs_paper"], rel=0.02)
    assert out["proposal"]["plan"]["kind"] == "list"
    code = harness_main(["plan", "--sim", "--sim-units", "1", "--target-bias-u", "0.0015",
                         "--data-rates", "8", "--no-simulate"])
    text = capsys.readouterr().out
    assert code == 0 and "speedup vs the paper's plan" in text and "[plan]" in text


def test_plan_command_errors_are_one_line(capsys: pytest.CaptureFixture[str],
                                          tmp_path: Path) -> None:
    station = Path(__file__).parent / "data" / "station_example.toml"
    assert harness_main(["plan", "--station", str(station), "--no-simulate"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "table: missing" in err
    with pytest.raises(SystemExit) as exc:
        harness_main(["plan", "--sim", "--target-scale-u", "-3"])
    assert exc.value.code == 2
    assert "expected a positive number" in capsys.readouterr().err


def test_written_plan_runs_in_the_simulated_acceptance(tmp_path: Path,
                                                       capsys: pytest.CaptureFixture[str]
                                                       ) -> None:
    plan_path = tmp_path / "plan.toml"
    assert harness_main(["plan", "--sim", "--target-bias-u", "0.0015", "--data-rates", "8",
                         "--no-simulate", "--write-plan", str(plan_path), "--json"]) == 0
    proposal = json.loads(capsys.readouterr().out)["proposal"]
    reports = tmp_path / "r"
    reports.mkdir()
    code = harness_main(["accept", "--sim", "--sim-units", "1", "--sim-plan", str(plan_path),
                         "--reports-dir", str(reports), "--lot", "PLAN"])
    assert code == 0, capsys.readouterr().out
    doc = json.loads((reports / "PLAN" / "SIM-0001.passport.json").read_text("utf-8"))
    assert doc["plan"]["angles_deg"] == proposal["angles_deg"]
    assert doc["axes"]["X"]["pooled"]["n"] == 4 * proposal["positions"]


@pytest.mark.parametrize(("text", "names"), [
    ("data_rate_sps = 10\n[plan]\nkind = 'sweep'\n", "data_rate_sps"),
    ("[plan]\nkind = 'list'\nangles_deg = [0, 1]\n", "plan.angles_deg"),
    ("[plan]\nadc_mode = 'fast'\n", "plan.adc_mode"),
    ("speed = 1\n[plan]\n", "speed"),
])
def test_a_bad_plan_file_is_one_line_naming_the_key(tmp_path: Path, text: str, names: str,
                                                    capsys: pytest.CaptureFixture[str]
                                                    ) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(text, encoding="utf-8")
    reports = tmp_path / "r"
    reports.mkdir()
    code = harness_main(["accept", "--sim", "--sim-units", "1", "--sim-plan", str(path),
                         "--reports-dir", str(reports)])
    out = capsys.readouterr()
    assert code == 2
    assert f"{path}: {names}" in out.err and out.err.strip().count("\n") == 0


def test_a_reversal_station_keeps_its_mountings_and_pays_for_remounting() -> None:
    cfg = dataclasses.replace(sim_config(), mountings=("A", "B", "A", "B"))
    r = plan(cfg, SPEC, Targets(bias_mps2=1.5e-3), rates=(8,))
    assert r.proposal.mountings == ("A", "B", "A", "B")
    assert r.proposal.station_time.remount_s == 4 * 60.0
    assert r.paper.station_time.remount_s == 4 * 60.0
    # the simulated station models every reversal (the simulated person remounts, 60 s each)
    sim = simulate(cfg, SPEC, r.proposal, units=1)
    assert set(sim.verdicts.values()) == {"PASS"}, sim.failed_checks
    assert sim.station_s >= sim.minimum_s >= 4 * 60.0


@settings(max_examples=6, deadline=None)
@given(bias=st.floats(2e-4, 5e-3), scale=st.one_of(st.none(), st.floats(15.0, 500.0)),
       misalignment=st.one_of(st.none(), st.floats(1e-3, 0.05)))
def test_the_proposal_meets_its_targets_and_is_never_slower_than_the_papers_sweep(
        bias: float, scale: float | None, misalignment: float | None) -> None:
    """Over random targets: the proposal meets them (predicted), keeps the constraints, and
    takes no longer than the paper's own sweep given just the samples the targets need (a
    candidate the search contains)."""
    targets = Targets(bias_mps2=bias, scale_error_ppm=scale, misalignment_deg=misalignment)
    r = plan(CFG, SPEC, targets, rates=(8, 128))
    assert r.proposal.meets(targets)
    assert r.proposal.design.positions >= SPEC.convergence_min_positions
    if r.paper_fitted is not None:
        assert r.paper_fitted.meets(targets)
        assert (r.proposal.station_time.total_s
                <= r.paper_fitted.station_time.total_s * (1 + 1e-9))


def test_loose_targets_still_keep_the_noise_dependent_checks_within_their_limits() -> None:
    """A twentieth of the limits is met by a handful of 12-bit samples, but then the residual,
    compensation and spread checks would reject in-spec units: the plan keeps them inside."""
    cfg = sim_config(units=1)
    limits = {n: SPEC.limits[n].limit / 20.0 for n in NUMBERS}
    r = plan(cfg, SPEC, Targets(**limits))
    c = r.proposal.checks
    assert c["residual_rms_mps2"] <= SPEC.limits["residual_rms_mps2"].limit
    assert c["compensation_rms_mps2"] <= SPEC.compensation_rms_mps2
    for name in NUMBERS:
        assert c[f"repeatability_{name}"] <= SPEC.limits[f"repeatability_{name}"].limit
    sim = simulate(cfg, SPEC, r.proposal, seed=2)
    assert set(sim.verdicts.values()) == {"PASS"} and sim.failed_checks == []


def test_range_and_rms_quantiles_against_monte_carlo() -> None:
    from harness.core.planner import _range_quantile, _rms_quantile

    rng = np.random.default_rng(3)
    x = rng.standard_normal((400_000, 4))
    assert _range_quantile(4, 0.01) == pytest.approx(
        float(np.quantile(x.max(1) - x.min(1), 0.99)), rel=0.01)
    r = np.sqrt(rng.chisquare(33, 400_000) / 36)
    assert _rms_quantile(36, 33, 0.01) == pytest.approx(float(np.quantile(r, 0.99)), rel=0.01)


def test_plan_for_a_station_file_with_its_table(tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    """A production station file (Zaber stage on /dev/ttyUSB0, up-and-down plan) with a
    [table]: the planner works from the file alone, and the proposal's angles stay inside the
    table's travel."""
    example = (Path(__file__).parent / "data" / "station_example.toml").read_text("utf-8")
    product = Path(__file__).parent / "data" / "product_example.toml"
    text = example.replace('product_spec = "product_example.toml"',
                           f'product_spec = "{product.as_posix()}"')
    text += ("\n[table]\nmin_deg = 0.0\nmax_deg = 90.0\nmax_speed_deg_s = 20.0\n"
             "accel_deg_s2 = 50.0\nin_position_s = 0.1\n")
    station = tmp_path / "station.toml"
    station.write_text(text, encoding="utf-8")
    assert harness_main(["plan", "--station", str(station), "--target-bias-u", "0.002",
                         "--no-simulate", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["station"] == "line3-table1"
    p = out["proposal"]
    assert all(0.0 <= a <= 90.0 for a in p["angles_deg"]) and p["runs"] == 4
    assert p["predicted_u"]["bias_mps2"] <= 0.002
    assert out["constraints"]["table"]["max_speed_deg_s"] == 20.0
    assert out["constraints"]["channels"] == 4  # two dual-axis slots


def test_an_up_and_down_station_gets_up_and_down_proposals() -> None:
    """A line that sweeps 0→90→0 against drift aliasing keeps doing so: each angle is visited
    going up and coming down, which cancels a linear drift's scale and misalignment bias."""
    base = sim_config()
    up_down = dataclasses.replace(base, plan=dataclasses.replace(base.plan, kind="up-down"))
    r = plan(up_down, SPEC, Targets(bias_mps2=1e-3), rates=(8,))
    a = r.proposal.design.angles_deg
    assert r.proposal.design.family.endswith("-up-down")
    assert len(a) % 2 == 1 and a == a[::-1] and a[len(a) // 2] == max(a)
    assert len(a) >= SPEC.convergence_min_positions
    mono = plan(base, SPEC, Targets(bias_mps2=1e-3), rates=(8,))
    assert not mono.proposal.design.family.endswith("-up-down")
    sim = simulate(up_down, SPEC, r.proposal, seed=3)
    assert set(sim.verdicts.values()) == {"PASS"} and sim.meets({"bias_mps2": 1e-3})
