"""Tests of harness.core.mountplan: the fewest mountings with which a plan identifies every axis
of an assembly in 3-D and meets its targets, and the paper's one-axis-at-a-time procedure."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from harness.core import fit3d as F3
from harness.core.assembly import Assembly, axis_nominal, named_assembly
from harness.core.configtypes import TableConfig
from harness.core.errors import InputError
from harness.core.frames import Mounting3D, identified_span, plan_up_vectors
from harness.core.mountplan import (
    MountingTargets,
    choose_mountings,
    one_axis_at_a_time,
    remount_count,
)
from harness.core.stationtime import REMOUNT_S, physical_minimum

G = 9.80665
K0 = G * 5.0 / 32768.0
NOISE = 0.365  # codes per position mean: 16 samples at 8 SPS
PAPER = np.arange(0.0, 91.0, 1.0)
A_DOWN = Mounting3D("A-down", tilt="+z", up="-y")
TILT_X_DOWN = Mounting3D("tilt-x-down", tilt="+x", up="-z")


def choose(name: str, **kwargs: object):  # type: ignore[no-untyped-def]
    return choose_mountings(named_assembly(name), PAPER, noise_code_std=NOISE,
                            k0_mps2_per_code=K0, g_mps2=G, **kwargs)  # type: ignore[arg-type]


@pytest.mark.parametrize("name", ["orthogonal-4", "paper-optimum", "two-axis"])
def test_two_mountings_identify_every_assembly_and_one_never_does(name: str) -> None:
    p = choose(name)
    # of the pairs that identify every direction (as few mountings and remounts), the one with
    # the smallest bounds: tilt-y + B, whose yaw flip reverses x
    assert p.mountings == ("tilt-y", "B")
    assert p.runs == ("tilt-y", "B", "tilt-y", "B") and p.runs_per_mounting == 2
    assert identified_span(p.mountings, PAPER).rank == 3
    # every single candidate is refused for its one tilt plane, naming the unseen direction
    singles = [r for r in p.reasons if " + " not in r.split(":")[0]]
    assert [r.split(":")[0] for r in singles] == ["A", "tilt-x", "tilt-y", "B"]
    assert all("spans 2 dimension(s)" in r for r in singles)
    assert any(r.startswith("A + tilt-x: as few mountings and remounts, larger bounds")
               for r in p.reasons)
    assert any(r.startswith("tilt-y + B + A: not needed") for r in p.reasons)
    # at the same cost the first pair in the candidates' order had 4.4 × the bias bound
    first = choose(name, candidates=("A", "tilt-x"))
    assert first.mountings == ("A", "tilt-x")
    for axis in p.crb:
        assert p.crb[axis].bias_mps2 < first.crb[axis].bias_mps2
        assert p.crb[axis].scale_error_ppm < first.crb[axis].scale_error_ppm
    # the two-axis unit has only in-plane axes, yet its fit in 3-D needs the turned mounting
    # too: one plane leaves each axis's component along the tilt axis unmeasured
    assert set(p.crb) == set(named_assembly(name).names)


def test_remounts_are_counted_as_the_station_time_counts_them() -> None:
    p = choose("orthogonal-4", runs_per_mounting=3)
    assert p.runs == ("tilt-y", "B") * 3
    table = TableConfig(0.0, 90.0, 30.0, 120.0, 0.05)
    t = physical_minimum(list(PAPER), runs=len(p.runs), samples=16, data_rate_sps=8,
                         settle_s=1.0, table=table, mountings=p.runs)
    assert p.remounts == 6 == round(t.remount_s / REMOUNT_S)
    assert remount_count(("A", "A", "A")) == 0
    assert remount_count(("A", "A", "tilt-x", "tilt-x")) == 2


def test_predicted_bound_is_the_design_bound_of_all_runs() -> None:
    asm = named_assembly("paper-optimum")
    p2, p4 = choose("paper-optimum"), choose("paper-optimum", runs_per_mounting=4)
    f = G * plan_up_vectors((m, PAPER) for m in p2.runs)
    for axis in asm.axes:
        _, crb = F3.design_crb_3d(f, w=axis.vector / K0, c=0.0, noise_code_std=NOISE,
                                  k0_mps2_per_code=K0)
        assert p2.crb[axis.name] == crb
        # twice the runs: the bound falls by √2
        assert p4.crb[axis.name].direction_deg == pytest.approx(crb.direction_deg / math.sqrt(2),
                                                                rel=1e-9)
        assert p4.crb[axis.name].bias_mps2 == pytest.approx(crb.bias_mps2 / math.sqrt(2),
                                                            rel=1e-9)


def test_targets_pick_the_first_set_that_meets_them() -> None:
    pair = ("A", "tilt-x", "tilt-y")
    base = choose("orthogonal-4", candidates=pair)
    worst_bias = max(u.bias_mps2 for u in base.crb.values())
    # met by the pairs: the one with the smallest bounds
    assert choose("orthogonal-4", candidates=pair,
                  targets=MountingTargets(bias_mps2=worst_bias * 1.01)).mountings == base.mountings
    # a bias u below every pair's of these three: the first triple
    p = choose("orthogonal-4", candidates=pair,
               targets=MountingTargets(bias_mps2=worst_bias * 0.85))
    assert p.mountings == ("A", "tilt-x", "tilt-y")
    assert all(u.bias_mps2 <= worst_bias * 0.85 for u in p.crb.values())
    assert any(r.startswith("A + tilt-x: axis Ox: bias u") for r in p.reasons)
    # tighter than all four candidates reach together: one line naming the axis and target
    for targets, needle in ((MountingTargets(direction_deg=1e-4), "direction u"),
                            (MountingTargets(scale_error_ppm=1.0), "scale error u"),
                            (MountingTargets(bias_mps2=1e-6), "bias u")):
        with pytest.raises(InputError) as exc:
            choose("orthogonal-4", targets=targets)
        text = str(exc.value)
        assert "\n" not in text and "axis Ox" in text and needle in text and "> target" in text


def test_need_negative_asks_every_axis_to_point_down() -> None:
    # on a 0…90° table only B points an axis down (x): Oy never sees a negative force
    with pytest.raises(InputError, match=r"axis Oy: s·f reaches only \+0\.000 g, not −0\.2 g"):
        choose("orthogonal-4", need_negative=True)
    cands = ("A", "tilt-x", "tilt-y", "B", A_DOWN, TILT_X_DOWN)
    for name in ("orthogonal-4", "paper-optimum"):
        p = choose(name, need_negative=True, candidates=cands)
        assert len(p.mountings) == 2
        assert all(v <= -0.2 for v in p.lowest_g.values())
        # and K2 can then be fitted for every axis of the plan
        assert [m.name for m in p.orientations] == list(p.mountings)
        f = G * plan_up_vectors((m, PAPER) for m in p.orientations * p.runs_per_mounting)
        for axis in named_assembly(name).axes:
            w, c = F3.linear_parameters(axis.vector, K0, 0.1)
            r = F3.fit_axis_3d(f, F3.predict_codes_3d(w, c, f, 0.003 / G),
                               k0_mps2_per_code=K0, k2=True)
            assert r.k2_per_mps2 == pytest.approx(0.003 / G, rel=1e-9)
    assert choose("orthogonal-4", need_negative=False).lowest_g["Oy"] == 0.0


def test_one_axis_at_a_time_is_the_papers_procedure() -> None:
    o = one_axis_at_a_time(named_assembly("orthogonal-4"))
    assert o.mountings == ("A", "A", "tilt-x", "A") and o.out_of_plane == (0.0,) * 4
    assert o.runs == ("A",) * 8 + ("tilt-x",) * 4 + ("A",) * 4
    assert o.remounts == 3 and o.runs_per_axis == 4
    two = one_axis_at_a_time(named_assembly("two-axis"))
    assert two.mountings == ("A", "A") and two.remounts == 0 and len(two.runs) == 8
    paper = one_axis_at_a_time(named_assembly("paper-optimum"))
    # axes 1, 2, 4 lie 4° off the Oxz plane (θ = 86°): tilt-y's plane, 0.0698 = cos 86° out
    assert paper.mountings == ("tilt-y", "tilt-y", "A", "tilt-y")
    assert paper.out_of_plane[0] == pytest.approx(math.cos(math.radians(86.0)), abs=1e-12)
    assert len(paper.runs) == 16 and paper.remounts == 3


@settings(max_examples=25, deadline=None)
@given(st.lists(st.tuples(st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1)).filter(
    lambda v: math.sqrt(v[0] ** 2 + v[1] ** 2 + v[2] ** 2) > 0.1), min_size=1, max_size=5))
def test_any_assembly_gets_a_set_that_identifies_it(dirs: list[tuple[float, float, float]]
                                                    ) -> None:
    asm = Assembly("drawn", tuple(axis_nominal(f"a{i}", i, direction=d)
                                  for i, d in enumerate(dirs)))
    p = choose_mountings(asm, PAPER, noise_code_std=NOISE, k0_mps2_per_code=K0, g_mps2=G)
    assert len(p.mountings) == 2 and identified_span(p.mountings, PAPER).rank == 3
    o = one_axis_at_a_time(asm)
    # the paper's choice for each axis is the candidate plane it is least out of
    for axis, off in zip(asm.axes, o.out_of_plane, strict=True):
        best = min(abs(float(axis.vector @ e)) for e in np.eye(3))
        assert off == pytest.approx(best, abs=1e-12)


@pytest.mark.parametrize(("kwargs", "needle"), [
    ({"runs_per_mounting": 0}, "runs_per_mounting 0: expected an integer ≥ 1"),
    ({"noise_code_std": -1.0}, "noise_code_std -1.0: expected a positive"),
    ({"k0_mps2_per_code": [K0, K0]}, "k0_mps2_per_code: expected one value or 4"),
    ({"candidates": ("A", "Z")}, "mounting 'Z': expected one of"),
    ({"candidates": ("A", "A")}, "mounting 'A' is given twice"),
    ({"candidates": ("A", "B")}, "with all of them, A + B: spans 2 dimension(s)"),
    ({"angles_deg": [0.0, 90.0]}, "angles_deg: expected at least 3"),
])
def test_bad_inputs_are_one_line_errors(kwargs: dict[str, object], needle: str) -> None:
    args: dict[str, object] = {"angles_deg": PAPER, "noise_code_std": NOISE,
                               "k0_mps2_per_code": K0, "g_mps2": G}
    args.update(kwargs)
    with pytest.raises(InputError) as exc:
        choose_mountings(named_assembly("orthogonal-4"), **args)  # type: ignore[arg-type]
    assert needle in str(exc.value) and "\n" not in str(exc.value)
    with pytest.raises(InputError, match="target bias_mps2_u -1"):
        MountingTargets(bias_mps2=-1.0)
