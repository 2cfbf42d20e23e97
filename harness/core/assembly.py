"""The nominal geometry of an accelerometer assembly: which channel reads which axis, and where
each axis points in the cube frame.

A direction is a unit vector (x, y, z) of the cube frame of :mod:`harness.core.frames`, or the
paper's angles (α, θ) in degrees, u = (cos α·sin θ, cos θ, sin α·sin θ) (θ from Oy, α the
azimuth in Oxz from Ox). ``channel`` is the 0-based index of the ADC channel of the unit that
reads the axis (the slot's axes in order), so an assembly does not depend on bus addresses.

A TOML table reads (strict: unknown keys are errors, each error is one line naming the key)::

    [assembly]
    name = "my-cube"
    [[assembly.axis]]
    name = "X"
    channel = 0              # optional: default the axis's position in the list
    direction = [1, 0, 0]    # or alpha_deg = 66 and theta_deg = 86, not both
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from types import MappingProxyType

import numpy as np
import numpy.typing as npt

from harness.core.errors import InputError
from harness.core.layout import PAPER_OPTIMUM_DEG, axis_vector
from harness.core.tables import Table

FloatArray = npt.NDArray[np.float64]

#: A stored direction may differ from unit length by this much (it is normalised on input).
_UNIT_TOL = 1.0e-9


@dataclass(frozen=True)
class AxisNominal:
    """One sensitivity axis: its name, the channel reading it and its nominal unit direction
    in the cube frame (dimensionless). Build it with :func:`axis_nominal` to normalise."""

    name: str
    channel: int
    direction: tuple[float, float, float]

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise InputError(f"axis name: expected a non-empty string, got {self.name!r}")
        if isinstance(self.channel, bool) or not isinstance(self.channel, int) \
                or self.channel < 0:
            raise InputError(f"axis {self.name!r}: channel: expected an integer ≥ 0, "
                             f"got {self.channel!r}")
        d = self.direction
        if (not isinstance(d, tuple) or len(d) != 3
                or not all(isinstance(c, float) and math.isfinite(c) for c in d)):
            raise InputError(f"axis {self.name!r}: direction: expected 3 finite floats, got {d!r}")
        if abs(math.sqrt(sum(c * c for c in d)) - 1.0) > _UNIT_TOL:
            raise InputError(f"axis {self.name!r}: direction: expected a unit vector, got {d!r}")

    @property
    def vector(self) -> FloatArray:
        """The direction as a fresh (3,) array."""
        return np.array(self.direction, dtype=np.float64)


def axis_nominal(name: str, channel: int, *, direction: npt.ArrayLike | None = None,
                 angles_deg: tuple[float, float] | None = None) -> AxisNominal:
    """An axis from a direction vector (any nonzero length: it is normalised) or from the
    paper's (alpha_deg, theta_deg); exactly one of the two."""
    if (direction is None) == (angles_deg is None):
        raise InputError(f"axis {name!r}: give either direction or angles_deg, not "
                         f"{'both' if direction is not None else 'neither'}")
    if angles_deg is not None:
        if len(angles_deg) != 2 or not all(_is_number(a) for a in angles_deg):
            raise InputError(f"axis {name!r}: angles_deg: expected (alpha_deg, theta_deg), "
                             f"got {angles_deg!r}")
        vec = axis_vector(float(angles_deg[0]), float(angles_deg[1]))
    else:
        try:
            vec = np.asarray(direction, dtype=np.float64).ravel()
        except (TypeError, ValueError):
            raise InputError(f"axis {name!r}: direction: expected 3 numbers, got "
                             f"{direction!r}") from None
        norm = float(np.linalg.norm(vec)) if vec.size == 3 else 0.0
        if vec.size != 3 or not np.all(np.isfinite(vec)) or norm == 0.0:
            raise InputError(f"axis {name!r}: direction: expected 3 finite numbers, not all "
                             f"zero, got {direction!r}")
        vec = vec / norm
    return AxisNominal(name, channel, (float(vec[0]), float(vec[1]), float(vec[2])))


@dataclass(frozen=True)
class Assembly:
    """A named set of axes (unique names and channels, at least one axis)."""

    name: str
    axes: tuple[AxisNominal, ...]

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise InputError(f"assembly name: expected a non-empty string, got {self.name!r}")
        if not self.axes:
            raise InputError(f"assembly {self.name!r}: expected at least one axis")
        for what, values in (("name", [a.name for a in self.axes]),
                             ("channel", [a.channel for a in self.axes])):
            seen: set[object] = set()
            for v in values:
                if v in seen:
                    raise InputError(f"assembly {self.name!r}: axis {what} {v!r} is used twice")
                seen.add(v)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(a.name for a in self.axes)

    @property
    def matrix(self) -> FloatArray:
        """The nominal directions as rows (n×3)."""
        return np.array([a.direction for a in self.axes], dtype=np.float64)

    def axis(self, name: str) -> AxisNominal:
        for a in self.axes:
            if a.name == name:
                return a
        raise InputError(f"assembly {self.name!r}: no axis {name!r} (has {', '.join(self.names)})")


def _is_number(v: object) -> bool:
    return (not isinstance(v, bool) and isinstance(v, (int, float))
            and math.isfinite(float(v)))


def _two_axis() -> Assembly:
    # today's unit: one ADXL203 with X and Y in the tilt plane of mounting A (phases 0 and 90°)
    return Assembly("two-axis", (axis_nominal("X", 0, direction=(1.0, 0.0, 0.0)),
                                 axis_nominal("Y", 1, direction=(0.0, 1.0, 0.0))))


def _orthogonal_4() -> Assembly:
    # two dual-axis ADXL203 on the cube: the first reads Ox and Oy, the second Oz and Ox again
    dirs = (("Ox", (1.0, 0.0, 0.0)), ("Oy", (0.0, 1.0, 0.0)), ("Oz", (0.0, 0.0, 1.0)),
            ("Ox2", (1.0, 0.0, 0.0)))
    return Assembly("orthogonal-4", tuple(axis_nominal(n, i, direction=d)
                                          for i, (n, d) in enumerate(dirs)))


def _paper_optimum() -> Assembly:
    return Assembly("paper-optimum", tuple(axis_nominal(f"S{i + 1}", i, angles_deg=pair)
                                           for i, pair in enumerate(PAPER_OPTIMUM_DEG)))


BUILTIN_ASSEMBLIES: Mapping[str, Assembly] = MappingProxyType({
    a.name: a for a in (_two_axis(), _orthogonal_4(), _paper_optimum())
})
DEFAULT_ASSEMBLY = "two-axis"


def named_assembly(name: str = DEFAULT_ASSEMBLY) -> Assembly:
    """A built-in assembly: ``two-axis`` (default), ``orthogonal-4`` or ``paper-optimum``."""
    try:
        return BUILTIN_ASSEMBLIES[name]
    except (KeyError, TypeError):
        raise InputError(f"assembly {name!r}: expected one of "
                         f"{', '.join(BUILTIN_ASSEMBLIES)}") from None


# ---------------------------------------------------------------------------------------------
def parse_assembly(data: object, source: str, where: str = "assembly") -> Assembly:
    """An :class:`Assembly` from a TOML table (see the module's docstring for the keys);
    ``source`` names the file and ``where`` the table in every error message."""
    t = Table(source, where, data)
    name = t.string("name")
    raw_axes = t.raw("axis")
    if not isinstance(raw_axes, Sequence) or isinstance(raw_axes, str) or not raw_axes:
        raise t.fail("axis", "expected one or more tables ([[...axis]])")
    axes = [_parse_axis(Table(source, f"{where}.axis[{i}]", raw), i)
            for i, raw in enumerate(raw_axes)]
    t.done()
    try:
        return Assembly(name, tuple(axes))
    except InputError as exc:
        raise InputError(f"{source}: {where}: {exc}") from None


def _parse_axis(t: Table, index: int) -> AxisNominal:
    name = t.string("name")
    channel = t.raw("channel", index)
    if isinstance(channel, bool) or not isinstance(channel, int) or channel < 0:
        raise t.fail("channel", f"expected an integer ≥ 0, got {channel!r}")
    has_dir = "direction" in t.data
    has_angles = "alpha_deg" in t.data or "theta_deg" in t.data
    if has_dir and has_angles:
        raise t.fail("direction", "give direction or alpha_deg/theta_deg, not both")
    if has_dir:
        d = t.raw("direction")
        if (not isinstance(d, Sequence) or isinstance(d, str) or len(d) != 3
                or not all(_is_number(c) for c in d)):
            raise t.fail("direction", f"expected 3 finite numbers, got {d!r}")
        if math.sqrt(sum(float(c) ** 2 for c in d)) == 0.0:
            raise t.fail("direction", "expected a nonzero vector, got [0, 0, 0]")
        axis = axis_nominal(name, channel, direction=[float(c) for c in d])
    elif has_angles:
        axis = axis_nominal(name, channel, angles_deg=(t.number("alpha_deg"),
                                                       t.number("theta_deg")))
    else:
        raise t.fail("direction", "missing (or give alpha_deg and theta_deg)")
    t.done()
    return axis
