"""The shared simulated world: the true table angle, the acquisition context that keys the
noise streams, and the clock. Stage simulators publish the angle; sensor models read it."""

from __future__ import annotations

import threading
from collections.abc import Callable

from drivers.base import Clock

AngleSource = Callable[[float], float]


class World:
    """Truth shared by every simulator of one station.

    ``table_angle_deg()`` asks the attached angle source (a stage simulator's motion model, or
    the simulated operator of a manual stage) for the true angle at the clock's current time;
    ``table_error_deg`` is added to it to model a table whose angle readout is off.
    ``context`` is the (run, position) the acquisition is at; noise streams are keyed by it.
    """

    def __init__(self, clock: Clock, seed: int = 0) -> None:
        self.clock = clock
        self.seed = int(seed)
        self.table_error_deg = 0.0
        self._source: AngleSource = lambda _t: 0.0
        self._context: tuple[int, ...] = (0, 0)
        self._lock = threading.Lock()

    def attach_table(self, source: AngleSource) -> None:
        """Make ``source(t_s) -> deg`` the true table angle."""
        with self._lock:
            self._source = source

    def table_angle_deg(self) -> float:
        with self._lock:
            source = self._source
        return float(source(self.clock.now())) + self.table_error_deg

    @property
    def context(self) -> tuple[int, ...]:
        with self._lock:
            return self._context

    def set_context(self, *key: int) -> None:
        """Mark the start of a new acquisition block (e.g. run, position)."""
        with self._lock:
            self._context = tuple(int(k) for k in key)
