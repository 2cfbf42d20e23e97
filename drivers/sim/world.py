"""The shared simulated world: the true table angle, the acquisition context that keys the
noise streams, and the clock. Stage simulators publish the angle; sensor models read it.

The angle a stage simulator publishes is the one its own position sensor (encoder, motor steps,
inclinometer) reports; the *true* angle the units see is that plus the table's angle error
``e(α)`` (:meth:`World.table_error_at`): a constant ``table_error_deg`` (a table zero error),
plus an optional function of the angle, ``table_error_fn`` — for example a
:class:`TableAngleError` with an eccentricity term ``e1·sin(α)``, a gear-ratio (angle scale)
error ``s·α`` and a periodic encoder error ``A·sin(2π·α/P + ψ)``.

The world also knows how the units sit on the table: the *mounting*
(:mod:`harness.core.frames`: which unit axis lies along the tilt axis and which is up at 0°),
changed only by the (simulated or real) person who remounts the plate, and the *seat error* of
the cube face the units sit on: a small rotation about the tilt axis that adds to the angle the
units see. The built-in reversals share one cube face, whose non-parallelism
``face_error_deg`` (e1 of calibration notes §4) enters with the sign
:data:`harness.core.frames.SEAT_SIGNS` gives (the yaw flip turns the cube over); any other
mounting sits on a face of its own, ``seat_errors_deg[name]`` (default 0). The gravity a unit
senses is then ``g·u(mounting, α_true + seat)`` in the unit's frame.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable
from dataclasses import dataclass

from drivers.base import Clock
from harness.core.frames import SEAT_SIGNS, Mounting3D, resolve_mounting3d

AngleSource = Callable[[float], float]
#: Angle-dependent table error: reported angle (deg) → error of the true angle (deg).
AngleError = Callable[[float], float]


@dataclass(frozen=True)
class TableAngleError:
    """A table whose true angle differs from the reported one by a function of the angle::

        e(α) = offset + e1·sin(α) + slope·α + A·sin(2π·α/P + ψ)      (degrees)

    ``offset_deg`` a zero error (the same as :attr:`World.table_error_deg`); ``sin_deg`` e1, an
    eccentric or wobbling axis; ``slope`` s, a relative angle-scale (gear ratio) error, in
    degrees per degree; ``periodic_deg`` A with ``period_deg`` P and ``phase_deg`` ψ, a
    periodic encoder or worm-gear error.
    """

    offset_deg: float = 0.0
    sin_deg: float = 0.0
    slope: float = 0.0
    periodic_deg: float = 0.0
    period_deg: float = 360.0
    phase_deg: float = 0.0

    def __post_init__(self) -> None:
        for name in ("offset_deg", "sin_deg", "slope", "periodic_deg", "period_deg",
                     "phase_deg"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"{name}: expected a finite number")
        if not self.period_deg > 0:
            raise ValueError(f"period_deg {self.period_deg!r}: expected > 0")

    def __call__(self, angle_deg: float) -> float:
        a = float(angle_deg)
        e = self.offset_deg + self.slope * a
        if self.sin_deg:
            e += self.sin_deg * math.sin(math.radians(a))
        if self.periodic_deg:
            e += self.periodic_deg * math.sin(2.0 * math.pi * a / self.period_deg
                                              + math.radians(self.phase_deg))
        return e


class World:
    """Truth shared by every simulator of one station.

    ``table_angle_deg()`` asks the attached angle source (a stage simulator's motion model, or
    the simulated operator of a manual stage) for the reported angle at the clock's current
    time and adds the table's angle error :meth:`table_error_at` to it: ``table_error_deg``
    (constant) plus ``table_error_fn(angle)`` if set, modelling a table whose angle readout is
    off. ``context`` is the (run, position) the acquisition is at; noise streams are keyed by it.
    """

    def __init__(self, clock: Clock, seed: int = 0) -> None:
        self.clock = clock
        self.seed = int(seed)
        self.table_error_deg = 0.0
        self.table_error_fn: AngleError | None = None
        self._source: AngleSource = lambda _t: 0.0
        self._context: tuple[int, ...] = (0, 0)
        self._lock = threading.Lock()
        self.face_error_deg = 0.0
        self.seat_errors_deg: dict[str, float] = {}
        self._mounting = resolve_mounting3d("A")

    @property
    def mounting(self) -> Mounting3D:
        """How the units sit on the table now (the baseline A until someone remounts them)."""
        with self._lock:
            return self._mounting

    def set_mounting(self, mounting: Mounting3D | str) -> None:
        """The person has remounted the units in ``mounting`` (a built-in name or a
        :class:`~harness.core.frames.Mounting3D`)."""
        m = resolve_mounting3d(mounting)
        with self._lock:
            self._mounting = m

    def seat_error_deg(self, mounting: Mounting3D | None = None) -> float:
        """Rotation about the tilt axis (deg) of the face the units sit on in ``mounting``
        (default: the present one): ±``face_error_deg`` for the built-in reversals A–D,
        ``seat_errors_deg`` for any other."""
        m = self.mounting if mounting is None else mounting
        sign = SEAT_SIGNS.get(m.name)
        if sign is not None:
            return sign * self.face_error_deg + self.seat_errors_deg.get(m.name, 0.0)
        return self.seat_errors_deg.get(m.name, 0.0)

    def orientation(self) -> tuple[Mounting3D, float]:
        """The present mounting and the angle (deg) the units are turned by about the tilt axis
        from its 0: the true table angle plus the seat error."""
        m = self.mounting
        return m, self.table_angle_deg() + self.seat_error_deg(m)

    def attach_table(self, source: AngleSource) -> None:
        """Make ``source(t_s) -> deg`` the reported table angle."""
        with self._lock:
            self._source = source

    def table_error_at(self, angle_deg: float) -> float:
        """Error of the true angle at reported angle ``angle_deg``, degrees."""
        fn = self.table_error_fn
        return self.table_error_deg + (float(fn(angle_deg)) if fn is not None else 0.0)

    def table_angle_deg(self) -> float:
        """The true table angle now: the reported one plus :meth:`table_error_at`."""
        with self._lock:
            source = self._source
        reported = float(source(self.clock.now()))
        return reported + self.table_error_at(reported)

    @property
    def context(self) -> tuple[int, ...]:
        with self._lock:
            return self._context

    def set_context(self, *key: int) -> None:
        """Mark the start of a new acquisition block (e.g. run, position)."""
        with self._lock:
            self._context = tuple(int(k) for k in key)
