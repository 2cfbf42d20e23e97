"""Mountings in three dimensions: where gravity points in the cube frame at each table angle.

The cube frame Oxyz is the frame the sensitivity directions are given in (the paper's: an axis
(α, θ) points along (cos α·sin θ, cos θ, sin α·sin θ)). A mounting names the cube's orientation
on the tilt table by two signed cube axes: ``tilt``, the one along the table's tilt axis, and
``up``, the one pointing up (against gravity) at table angle 0.

Sign convention. A positive table angle α turns the cube by +α (right-handed) about the tilt
axis. Seen from the cube, the lab's "up" then turns by −α about that axis:

    u(α) = cos α · e_up + sin α · e_side,   e_side = e_up × e_tilt,

and the specific force an accelerometer at rest senses is f = g·u (m/s²). With the built-in
``A`` (tilt +z, up +y, so e_side = +x), an axis in the tilt plane at phase φ, direction
cos φ·x̂ + sin φ·ŷ, reads g·sin(α + φ): phase 0 is the two-axis unit's X axis (+x), phase 90°
its Y axis (+y), exactly the in-plane model of :mod:`harness.core.model`.

The reversals of :data:`harness.core.fit.STANDARD_MOUNTINGS` (calibration notes §4) are given
as the orientation of the *unit's* frame, the frame its passport's directions are in:

- ``B`` yaw flip, the cube turned 180° about the plate normal (up at α = 0): tilt −z, up +y;
- ``C`` sensor flip, the unit remounted 180° about its mounting-face normal (the cube face it
  sits on points up at α = 0) on the same cube: in the unit's frame the same turn as B,
  tilt −z, up +y; what differs is the cube, which has not moved;
- ``D`` both flips: the two half turns cancel in the unit's frame, tilt +z, up +y, while the
  cube stands yaw-flipped.

An axis at phase φ in the tilt plane then reads g·sin(α + φ) in A and D and −g·sin(α − φ) in B
and C: today's per-axis reversal model with phase −φ in B and C. Which cube face carries the
unit (the cube's own seat error, whose sign the yaw flip reverses) is not a direction of the
unit: :data:`SEAT_SIGNS` records it for the mountings that flip the cube, and the table-zero /
face / sensor split of Δα stays the per-axis reversal fit's (:mod:`harness.core.fit`). In 3-D
those errors are absorbed into each axis's estimated direction.

One tilt plane shows gravity only in the span of e_up and e_side, so an axis's component along
the tilt axis is not identified; ``tilt-x`` and ``tilt-y`` turn the cube (cyclic permutations of
A: they put the tilt axis along x or y), so a plan with A and either of them spans all of space.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from types import MappingProxyType

import numpy as np
import numpy.typing as npt

from harness.core.errors import InputError

FloatArray = npt.NDArray[np.float64]

#: The signed cube axes a mounting may name, as unit vectors of the cube frame.
SIGNED_AXES: Mapping[str, tuple[float, float, float]] = MappingProxyType({
    "+x": (1.0, 0.0, 0.0), "-x": (-1.0, 0.0, 0.0),
    "+y": (0.0, 1.0, 0.0), "-y": (0.0, -1.0, 0.0),
    "+z": (0.0, 0.0, 1.0), "-z": (0.0, 0.0, -1.0),
})
#: Singular values below this fraction of the largest count as zero in a span's rank: the up
#: vectors of a plan are exact unit vectors, so a plane stays a plane to ~1e-16.
SPAN_RTOL = 1.0e-9


def _signed_axis(name: str, field: str, value: object) -> FloatArray:
    if not isinstance(value, str) or value not in SIGNED_AXES:
        raise InputError(f"mounting {name!r}: {field}: expected a signed cube axis "
                         f"({', '.join(SIGNED_AXES)}), got {value!r}")
    return np.array(SIGNED_AXES[value], dtype=np.float64)


@dataclass(frozen=True)
class Mounting3D:
    """The cube's orientation on the table: ``tilt`` (signed cube axis along the tilt axis) and
    ``up`` (signed cube axis pointing up at table angle 0), e.g. ``tilt="+z", up="+y"``."""

    name: str
    tilt: str
    up: str

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise InputError(f"mounting name: expected a non-empty string, got {self.name!r}")
        tilt = _signed_axis(self.name, "tilt", self.tilt)
        up = _signed_axis(self.name, "up", self.up)
        if float(tilt @ up) != 0.0:
            raise InputError(f"mounting {self.name!r}: up: {self.up!r} is not orthogonal to "
                             f"tilt {self.tilt!r}")

    @property
    def e_tilt(self) -> FloatArray:
        """Unit vector of the tilt axis in the cube frame."""
        return np.array(SIGNED_AXES[self.tilt], dtype=np.float64)

    @property
    def e_up(self) -> FloatArray:
        """Cube-frame direction that is up at table angle 0."""
        return np.array(SIGNED_AXES[self.up], dtype=np.float64)

    @property
    def e_side(self) -> FloatArray:
        """e_up × e_tilt: the cube-frame direction that is up at table angle +90°."""
        return np.asarray(np.cross(self.e_up, self.e_tilt), dtype=np.float64)


def up_vector(mounting: Mounting3D | str, angle_deg: npt.ArrayLike) -> FloatArray:
    """Unit "up" vector u(α) = cos α·e_up + sin α·e_side in the cube frame (dimensionless).

    A scalar angle (degrees) gives shape (3,), an array of n angles gives (n, 3).
    """
    m = resolve_mounting3d(mounting)
    a = np.radians(np.asarray(angle_deg, dtype=np.float64))
    if not np.all(np.isfinite(a)):
        raise InputError("angle_deg: expected finite table angles in degrees")
    u = np.cos(a)[..., None] * m.e_up + np.sin(a)[..., None] * m.e_side
    return np.asarray(u, dtype=np.float64)


def specific_force(mounting: Mounting3D | str, angle_deg: npt.ArrayLike,
                   g_mps2: float) -> FloatArray:
    """f = g·u(α) in m/s², the cube-frame specific force at rest (shape as :func:`up_vector`)."""
    if not (math.isfinite(g_mps2) and g_mps2 > 0):
        raise InputError(f"g {g_mps2!r}: expected a positive local gravity in m/s²")
    return g_mps2 * up_vector(mounting, angle_deg)


def plan_up_vectors(plan: Iterable[tuple[Mounting3D | str, npt.ArrayLike]]) -> FloatArray:
    """The up vectors of a plan, (n, 3): every (mounting, table angles in degrees) in order."""
    parts = [np.atleast_2d(up_vector(m, angles)) for m, angles in plan]
    if not parts:
        raise InputError("plan: expected at least one mounting")
    return np.concatenate(parts, axis=0)


#: The built-in mountings, by the names the station files use (A–D) and the cube turns.
MOUNTINGS_3D: Mapping[str, Mounting3D] = MappingProxyType({
    m.name: m
    for m in (
        Mounting3D("A", tilt="+z", up="+y"),  # baseline: the two-axis unit's X, Y in the plane
        Mounting3D("B", tilt="-z", up="+y"),  # yaw flip: 180° about up
        Mounting3D("C", tilt="-z", up="+y"),  # sensor flip: the unit turned 180° about up
        Mounting3D("D", tilt="+z", up="+y"),  # both flips: the unit's two half turns cancel
        Mounting3D("tilt-x", tilt="+x", up="+z"),  # tilt plane y-z: brings z into a plane
        Mounting3D("tilt-y", tilt="+y", up="+x"),  # tilt plane z-x
        # the cube upside down in each tilt plane: the axis that is up at 0° points down, so
        # every axis can see negative accelerations on a 0…90° table (what a K2 fit needs)
        Mounting3D("A-down", tilt="+z", up="-y"),
        Mounting3D("tilt-x-down", tilt="+x", up="-z"),
        Mounting3D("tilt-y-down", tilt="+y", up="-x"),
    )
})
#: The sign with which the cube's seat error (a rotation about the tilt axis, the face
#: non-parallelism e1 of calibration notes §4) enters each built-in reversal: the yaw flip
#: (B, and D with it) turns the cube over on the plate, the sensor flip (C) leaves it.
SEAT_SIGNS: Mapping[str, int] = MappingProxyType({"A": 1, "B": -1, "C": 1, "D": -1})
#: Other names of the built-ins (those of :data:`harness.core.fit.MOUNTING_ALIASES`, and
#: ``tilt-z`` for A).
MOUNTING_3D_ALIASES: Mapping[str, str] = MappingProxyType({
    "baseline": "A", "yaw_flip": "B", "sensor_flip": "C", "both_flip": "D", "tilt-z": "A",
})


def resolve_mounting3d(mounting: Mounting3D | str) -> Mounting3D:
    """A mounting itself, or the built-in called ``mounting`` (A–D, tilt-x, tilt-y, aliases)."""
    if isinstance(mounting, Mounting3D):
        return mounting
    if isinstance(mounting, str):
        key = MOUNTING_3D_ALIASES.get(mounting, mounting)
        if key in MOUNTINGS_3D:
            return MOUNTINGS_3D[key]
    known = ", ".join([*MOUNTINGS_3D, *MOUNTING_3D_ALIASES])
    raise InputError(f"mounting {mounting!r}: expected one of {known}")


@dataclass(frozen=True)
class DirectionSpan:
    """Which cube-frame directions a set of up vectors can identify.

    ``identified`` is an orthonormal basis (rows) of the span of all u; ``unidentified`` an
    orthonormal basis of its complement: an axis's sensitivity component along those is not
    seen by gravity in this plan. ``singular_values`` are those of the stacked unit vectors.
    """

    rank: int
    identified: tuple[tuple[float, float, float], ...]
    unidentified: tuple[tuple[float, float, float], ...]
    singular_values: tuple[float, ...]

    @property
    def complete(self) -> bool:
        """Whether the plan identifies every direction (rank 3)."""
        return self.rank == 3


def span_of(vectors: npt.ArrayLike) -> DirectionSpan:
    """The span of the row vectors (n, 3) of any length (only their directions matter)."""
    v = np.atleast_2d(np.asarray(vectors, dtype=np.float64))
    if v.ndim != 2 or v.shape[1] != 3 or v.shape[0] == 0:
        raise InputError(f"vectors: expected rows of 3 components, got shape {v.shape}")
    if not np.all(np.isfinite(v)):
        raise InputError("vectors: expected finite numbers")
    norms = np.linalg.norm(v, axis=1)
    v = v[norms > 0] / norms[norms > 0, None]
    if v.shape[0] == 0:
        return DirectionSpan(0, (), tuple(_rows(np.eye(3))), (0.0, 0.0, 0.0))
    # R of a QR has v's singular values and right singular vectors, at 3×3 cost whatever the
    # number of rows (a full SVD of v would build an n×n U); zero rows pad a short v to 3
    if v.shape[0] < 3:
        v = np.vstack([v, np.zeros((3 - v.shape[0], 3))])
    _, sv3, vt = np.linalg.svd(np.linalg.qr(v, mode="r"))
    rank = int(np.sum(sv3 > SPAN_RTOL * sv3[0]))
    return DirectionSpan(rank, tuple(_rows(vt[:rank])), tuple(_rows(vt[rank:])),
                         tuple(float(s) for s in sv3))


def _rows(m: FloatArray) -> list[tuple[float, float, float]]:
    def clean(x: float) -> float:
        r = round(float(x), 12)
        return 0.0 if r == 0.0 else r
    out = []
    for r in m:
        # a direction's sign is arbitrary in a basis: make the largest component positive so a
        # message reads "(0, 0, 1)", not "(-0, -0, -1)"
        r = r if r[int(np.argmax(np.abs(r)))] > 0 else -r
        out.append((clean(r[0]), clean(r[1]), clean(r[2])))
    return out


def identified_span(mountings: Sequence[Mounting3D | str],
                    angles_deg: npt.ArrayLike) -> DirectionSpan:
    """The directions a plan identifies: every mounting swept over the same table angles (deg).

    Rank 2 for one tilt plane (A alone, or A with its reversals B–D, which share the plane);
    rank 3 once a mounting turns the cube (A with tilt-x or tilt-y).
    """
    angles = np.atleast_1d(np.asarray(angles_deg, dtype=np.float64))
    return span_of(plan_up_vectors((m, angles) for m in mountings))


def uniform_directions(n: int, seed: int) -> FloatArray:
    """n unit vectors (n, 3) uniform on the sphere, reproducible from ``seed``."""
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise InputError(f"n {n!r}: expected a positive integer")
    v = np.random.default_rng(seed).standard_normal((n, 3))
    return np.asarray(v / np.linalg.norm(v, axis=1)[:, None], dtype=np.float64)
