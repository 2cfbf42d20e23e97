"""Tests of harness.core.frames (3-D mountings) and harness.core.assembly (nominal geometry)."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from harness.core import assembly as AS
from harness.core import frames as F
from harness.core.errors import InputError
from harness.core.fit import STANDARD_MOUNTINGS
from harness.core.layout import PAPER_OPTIMUM_DEG, axis_vector
from harness.core.model import predict_codes

G = 9.80665
ANGLES = np.arange(0.0, 91.0)


# --- mountings ---------------------------------------------------------------------------------


def test_up_vector_is_unit_and_follows_the_stated_convention() -> None:
    for m in F.MOUNTINGS_3D.values():
        u = F.up_vector(m, ANGLES)
        assert u.shape == (ANGLES.size, 3)
        np.testing.assert_allclose(np.linalg.norm(u, axis=1), 1.0, atol=1e-15)
        np.testing.assert_allclose(F.up_vector(m, 0.0), m.e_up, atol=1e-15)
        np.testing.assert_allclose(F.up_vector(m, 90.0), m.e_side, atol=1e-15)
        np.testing.assert_allclose(m.e_side, np.cross(m.e_up, m.e_tilt))
        # the tilt axis never sees gravity: it is the rotation axis
        np.testing.assert_allclose(u @ m.e_tilt, 0.0, atol=1e-15)


def test_positive_angle_turns_the_cube_right_handed_about_the_tilt_axis() -> None:
    # lab up expressed in the cube frame after the cube turned +α about e_tilt: R(α)ᵀ·e_up
    m = F.MOUNTINGS_3D["A"]
    a = math.radians(30.0)
    k = m.e_tilt
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    rot = np.eye(3) + math.sin(a) * kx + (1 - math.cos(a)) * kx @ kx  # Rodrigues
    np.testing.assert_allclose(F.up_vector(m, 30.0), rot.T @ m.e_up, atol=1e-15)


@pytest.mark.parametrize("phase", [0.0, 90.0, 33.0, -120.0])
def test_mounting_a_reproduces_the_in_plane_model(phase: float) -> None:
    # an axis at phase φ in A's tilt plane reads g·sin(α + φ): model.py with unit scale
    s = np.array([math.cos(math.radians(phase)), math.sin(math.radians(phase)), 0.0])
    reading = F.specific_force("A", ANGLES, G) @ s
    expected = predict_codes(ANGLES, bias_mps2=0.0, scale_mps2_per_code=1.0,
                             misalignment_deg=0.0, g_mps2=G, phase_deg=phase)
    np.testing.assert_allclose(reading, expected, atol=1e-12)


def test_two_axis_unit_phase_0_is_x_and_90_is_y() -> None:
    unit = AS.named_assembly()
    assert unit.name == "two-axis"
    f = F.specific_force("A", ANGLES, G)
    x, y = unit.axis("X").vector, unit.axis("Y").vector
    np.testing.assert_allclose(f @ x, G * np.sin(np.radians(ANGLES)), atol=1e-12)
    np.testing.assert_allclose(f @ y, G * np.sin(np.radians(ANGLES + 90.0)), atol=1e-12)


@pytest.mark.parametrize("name", ["A", "B", "C", "D"])
def test_reversals_give_todays_gravity_signs_for_the_x_axis(name: str) -> None:
    sign = STANDARD_MOUNTINGS[name].gravity_sign
    x = np.array([1.0, 0.0, 0.0])
    np.testing.assert_allclose(F.specific_force(name, ANGLES, G) @ x,
                               sign * G * np.sin(np.radians(ANGLES)), atol=1e-12)


def test_reversal_geometry() -> None:
    a, b, c, d = (F.MOUNTINGS_3D[n] for n in "ABCD")
    # yaw flip: same up, tilt axis reversed; the sensor flip is the same half turn about up
    # in the unit's frame, and both flips cancel
    assert (b.up, b.tilt) == (a.up, "-z")
    assert (c.tilt, c.up) == (b.tilt, b.up)
    assert (d.tilt, d.up) == (a.tilt, a.up)
    assert [F.SEAT_SIGNS[n] for n in "ABCD"] == [1, -1, 1, -1]
    # every built-in is a proper rotation of the cube (right-handed frame side, up, tilt)
    for m in F.MOUNTINGS_3D.values():
        assert np.linalg.det(np.array([m.e_side, m.e_up, m.e_tilt])) == pytest.approx(1.0)


@pytest.mark.parametrize("name", ["A", "B", "C", "D"])
@pytest.mark.parametrize("phase_deg", [0.0, 90.0, 37.0])
def test_reversals_are_todays_per_axis_model(name: str, phase_deg: float) -> None:
    # the per-axis model: gravity_sign·g·sin(α + φ_m) with φ_m = φ in A, D and −φ in B, C
    m = STANDARD_MOUNTINGS[name]
    phi = math.radians(phase_deg)
    s = np.array([math.cos(phi), math.sin(phi), 0.0])
    phase_m = phase_deg if name in "AD" else -phase_deg
    np.testing.assert_allclose(F.specific_force(name, ANGLES, G) @ s,
                               m.gravity_sign * G * np.sin(np.radians(ANGLES + phase_m)),
                               atol=1e-12)


def test_aliases_resolve() -> None:
    assert F.resolve_mounting3d("tilt-z") is F.MOUNTINGS_3D["A"]
    assert F.resolve_mounting3d("yaw_flip") is F.MOUNTINGS_3D["B"]
    m = F.Mounting3D("mine", tilt="-x", up="+y")
    assert F.resolve_mounting3d(m) is m


@pytest.mark.parametrize(("kwargs", "words"), [
    ({"tilt": "x", "up": "+y"}, "tilt: expected a signed cube axis"),
    ({"tilt": "+z", "up": "+w"}, "up: expected a signed cube axis"),
    ({"tilt": "+z", "up": "-z"}, "up: '-z' is not orthogonal to tilt '+z'"),
    ({"tilt": 3, "up": "+y"}, "tilt: expected"),
])
def test_bad_mountings_are_one_line_errors(kwargs: dict[str, object], words: str) -> None:
    with pytest.raises(InputError, match=re.escape(words)) as exc:
        F.Mounting3D("Q", **kwargs)  # type: ignore[arg-type]
    assert "\n" not in str(exc.value) and "'Q'" in str(exc.value)


def test_unknown_mounting_name() -> None:
    with pytest.raises(InputError, match="mounting 'E': expected one of A, B"):
        F.up_vector("E", 0.0)


def test_angles_must_be_finite() -> None:
    with pytest.raises(InputError, match="angle_deg"):
        F.up_vector("A", [0.0, math.nan])


# --- spans -------------------------------------------------------------------------------------


def test_one_tilt_plane_has_rank_2_and_names_the_tilt_axis() -> None:
    for plan in (["A"], ["A", "B", "C", "D"]):
        span = F.identified_span(plan, ANGLES)
        assert span.rank == 2 and not span.complete
        assert span.unidentified == ((0.0, 0.0, 1.0),)


@pytest.mark.parametrize("turn", ["tilt-x", "tilt-y"])
def test_a_mounting_that_turns_the_cube_completes_the_span(turn: str) -> None:
    span = F.identified_span(["A", turn], ANGLES)
    assert span.rank == 3 and span.complete and span.unidentified == ()
    # and the turned mounting alone sees the plane that contains z
    alone = F.identified_span([turn], ANGLES)
    assert alone.rank == 2
    assert abs(np.array(alone.unidentified[0]) @ np.array([0.0, 0.0, 1.0])) < 1e-12


def test_single_angle_has_rank_1() -> None:
    assert F.identified_span(["A"], [30.0]).rank == 1
    assert F.span_of(np.zeros((2, 3))).rank == 0


def test_uniform_directions_are_reproducible_units() -> None:
    a, b = F.uniform_directions(50, 3), F.uniform_directions(50, 3)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_allclose(np.linalg.norm(a, axis=1), 1.0)


# --- assemblies --------------------------------------------------------------------------------


def test_builtin_assemblies() -> None:
    assert set(AS.BUILTIN_ASSEMBLIES) == {"two-axis", "orthogonal-4", "paper-optimum"}
    o4 = AS.named_assembly("orthogonal-4")
    np.testing.assert_array_equal(o4.matrix, [[1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 0, 0]])
    assert [a.channel for a in o4.axes] == [0, 1, 2, 3]
    paper = AS.named_assembly("paper-optimum")
    for ax, (alpha, theta) in zip(paper.axes, PAPER_OPTIMUM_DEG, strict=True):
        np.testing.assert_allclose(ax.vector, axis_vector(alpha, theta), atol=1e-15)
    # the paper's convention: (alpha, theta) = (0, 90) is Ox, theta = 0 is Oy
    np.testing.assert_allclose(AS.axis_nominal("a", 0, angles_deg=(0.0, 90.0)).vector,
                               [1, 0, 0], atol=1e-15)
    np.testing.assert_allclose(AS.axis_nominal("a", 0, angles_deg=(0.0, 0.0)).vector, [0, 1, 0])
    with pytest.raises(InputError, match="assembly 'nope': expected one of two-axis"):
        AS.named_assembly("nope")


def test_axis_nominal_normalises_and_checks() -> None:
    a = AS.axis_nominal("X", 0, direction=[2.0, 0.0, 0.0])
    assert a.direction == (1.0, 0.0, 0.0)
    with pytest.raises(InputError, match="not both"):
        AS.axis_nominal("X", 0, direction=[1, 0, 0], angles_deg=(0.0, 90.0))
    with pytest.raises(InputError, match="not neither"):
        AS.axis_nominal("X", 0)
    with pytest.raises(InputError, match="direction: expected 3 finite numbers"):
        AS.axis_nominal("X", 0, direction=[0, 0, 0])
    with pytest.raises(InputError, match="unit vector"):
        AS.AxisNominal("X", 0, (2.0, 0.0, 0.0))
    with pytest.raises(InputError, match="channel"):
        AS.AxisNominal("X", -1, (1.0, 0.0, 0.0))
    with pytest.raises(InputError, match="axis name 'X' is used twice"):
        AS.Assembly("u", (a, AS.axis_nominal("X", 1, direction=[0, 1, 0])))
    with pytest.raises(InputError, match="axis channel 0 is used twice"):
        AS.Assembly("u", (a, AS.axis_nominal("Y", 0, direction=[0, 1, 0])))


def test_parse_assembly_reads_vectors_and_angles() -> None:
    data = {"name": "cube", "axis": [
        {"name": "X", "direction": [1, 0, 0]},
        {"name": "P", "channel": 5, "alpha_deg": 66, "theta_deg": 86.0},
    ]}
    asm = AS.parse_assembly(data, "unit.toml")
    assert asm.names == ("X", "P") and [a.channel for a in asm.axes] == [0, 5]
    np.testing.assert_allclose(asm.axes[1].vector, axis_vector(66.0, 86.0))


@pytest.mark.parametrize(("data", "message"), [
    ({"axis": [{"name": "X", "direction": [1, 0, 0]}]}, "f.toml: assembly.name: missing"),
    ({"name": "u", "axis": []}, "assembly.axis: expected one or more tables"),
    ({"name": "u", "axis": [{"name": "X", "direction": [1, 0, 0]}], "colour": 1},
     "assembly.colour: unknown key"),
    ({"name": "u", "axis": [{"name": "X", "direction": [1, 0, 0], "gain": 2}]},
     "assembly.axis[0].gain: unknown key"),
    ({"name": "u", "axis": [{"name": "X", "direction": [1, 0]}]},
     "assembly.axis[0].direction: expected 3 finite numbers"),
    ({"name": "u", "axis": [{"name": "X", "direction": [0, 0, 0]}]},
     "assembly.axis[0].direction: expected a nonzero vector"),
    ({"name": "u", "axis": [{"name": "X", "direction": [1, 0, 0], "alpha_deg": 3}]},
     "assembly.axis[0].direction: give direction or alpha_deg/theta_deg, not both"),
    ({"name": "u", "axis": [{"name": "X", "alpha_deg": 3}]},
     "assembly.axis[0].theta_deg: missing"),
    ({"name": "u", "axis": [{"name": "X", "alpha_deg": True, "theta_deg": 1}]},
     "assembly.axis[0].alpha_deg: expected a finite number"),
    ({"name": "u", "axis": [{"name": "X"}]}, "assembly.axis[0].direction: missing"),
    ({"name": "u", "axis": [{"name": "X", "channel": "a", "direction": [1, 0, 0]}]},
     "assembly.axis[0].channel: expected an integer"),
    ({"name": "u", "axis": [{"name": "X", "direction": [1, 0, 0]},
                            {"name": "X", "direction": [0, 1, 0]}]},
     "f.toml: assembly: assembly 'u': axis name 'X' is used twice"),
    ("two-axis", "f.toml: assembly: expected a table"),
])
def test_parse_assembly_errors_are_one_line_naming_the_key(data: object, message: str) -> None:
    with pytest.raises(InputError) as exc:
        AS.parse_assembly(data, "f.toml")
    assert message in str(exc.value)
    assert "\n" not in str(exc.value)
