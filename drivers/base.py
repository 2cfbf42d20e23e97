"""The small interfaces every driver implements and every procedure talks to.

- :class:`Clock` — time for everything that waits: :class:`MonotonicClock` (real),
  :class:`VirtualClock` (sleep advances time at once; optionally paced against real time).
- :class:`Positioner` — a tilt table in degrees.
- :class:`Channel` — one ADC input in codes.
- :class:`Operator` — structured prompts to a person (or a script, or the simulated world).
"""

from __future__ import annotations

import abc
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable


@runtime_checkable
class Clock(Protocol):
    """Station time in seconds."""

    def now(self) -> float: ...

    def sleep(self, seconds: float) -> None: ...


class MonotonicClock:
    """Real time: ``time.monotonic`` and ``time.sleep``."""

    def now(self) -> float:
        return time.monotonic()

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            time.sleep(seconds)


class VirtualClock:
    """Simulated station time, shared by drivers and simulators (thread-safe).

    ``sleep`` advances the time at once. With ``time_scale`` X (station seconds per wall-clock
    second) it also waits seconds/X of real time, so a simulated run can be paced for a demo or
    a kill test; None (default) runs as fast as the code does.
    """

    def __init__(self, start_s: float = 0.0, time_scale: float | None = None) -> None:
        if time_scale is not None and not time_scale > 0:
            raise ValueError(f"time_scale {time_scale!r}: expected a positive number")
        self._t = float(start_s)
        self._scale = time_scale
        self._lock = threading.Lock()

    @property
    def time_scale(self) -> float | None:
        return self._scale

    def now(self) -> float:
        with self._lock:
            return self._t

    def sleep(self, seconds: float) -> None:
        if seconds <= 0:
            return
        if self._scale is not None:
            time.sleep(seconds / self._scale)
        with self._lock:
            self._t += seconds

    def advance(self, seconds: float) -> None:
        """Move time forward without waiting (for simulators and tests)."""
        with self._lock:
            self._t += max(0.0, seconds)


class ScaledClock:
    """Real time scaled by ``time_scale`` station seconds per wall second (for simulator
    processes paced against a real client)."""

    def __init__(self, time_scale: float = 1.0) -> None:
        if not time_scale > 0:
            raise ValueError(f"time_scale {time_scale!r}: expected a positive number")
        self._scale = time_scale
        self._t0 = time.monotonic()

    def now(self) -> float:
        return (time.monotonic() - self._t0) * self._scale

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            time.sleep(seconds / self._scale)


@dataclass(frozen=True)
class Identity:
    """What the passport records about an instrument; fields the device does not report are
    empty."""

    kind: str
    model: str = ""
    serial: str = ""
    firmware: str = ""
    address: str = ""

    def to_dict(self) -> dict[str, str]:
        return {"kind": self.kind, "model": self.model, "serial": self.serial,
                "firmware": self.firmware, "address": self.address}


@dataclass(frozen=True)
class StageStatus:
    """A stage's state as last read from the device."""

    busy: bool
    homed: bool
    fault: str | None = None
    warnings: frozenset[str] = frozenset()


class Positioner(abc.ABC):
    """A tilt table, in degrees. Every call that waits has a timeout in station seconds and
    raises a :mod:`drivers.errors` error instead of returning a wrong position."""

    @abc.abstractmethod
    def home(self, timeout_s: float = 60.0) -> None:
        """Find the reference; returns when homed and idle."""

    @abc.abstractmethod
    def move_to(self, deg: float, timeout_s: float = 60.0) -> None:
        """Move to ``deg``; returns only when settled on target (within the stage's tolerance)."""

    @abc.abstractmethod
    def position(self) -> float:
        """Position read back from the device, degrees."""

    @abc.abstractmethod
    def status(self) -> StageStatus: ...

    @abc.abstractmethod
    def limits(self) -> tuple[float, float]:
        """Travel limits (min, max), degrees."""

    @abc.abstractmethod
    def stop(self) -> None:
        """Stop any motion now (best effort; never raises for a stage already idle)."""

    @abc.abstractmethod
    def identity(self) -> Identity: ...

    @abc.abstractmethod
    def close(self) -> None: ...

    def __enter__(self) -> Positioner:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@dataclass(frozen=True)
class Samples:
    """Codes read from one channel, with station times of the first and last conversion."""

    codes: tuple[int, ...]
    saturated: int
    t_first_s: float
    t_last_s: float


class Channel(abc.ABC):
    """One ADC input."""

    @abc.abstractmethod
    def configure(self, *, data_rate_sps: int, pga: int, single_shot: bool = False) -> None: ...

    @abc.abstractmethod
    def read_code(self) -> int:
        """One fresh conversion result, in codes."""

    @abc.abstractmethod
    def read_codes(self, n: int) -> Samples:
        """``n`` fresh conversions paced at the data rate (never the same conversion twice)."""

    @property
    @abc.abstractmethod
    def data_rate_sps(self) -> int: ...

    @property
    @abc.abstractmethod
    def pga(self) -> int: ...

    @abc.abstractmethod
    def identity(self) -> Identity: ...

    def close(self) -> None:  # noqa: B027 - most channels hold nothing of their own
        """Release the channel (the bus belongs to its owner)."""


#: The prompt asking the operator to remount the units (params: ``mounting``, the built-in
#: mounting name of :mod:`harness.core.frames`, and the 0-based ``run``); answered "ok".
PROMPT_REMOUNT = "remount"


@dataclass(frozen=True)
class Prompt:
    """A structured question: ``id`` and ``params`` are for scripts and simulators, ``text`` for
    people. ``expect`` names the answer's kind: ``"confirm"``, ``"float"`` or ``"text"``."""

    id: str
    text: str
    params: Mapping[str, Any] = field(default_factory=dict)
    expect: str = "confirm"

    def key(self) -> str:
        """Stable lookup key: id plus sorted params, e.g. ``set_angle deg=45.0``."""
        if not self.params:
            return self.id
        args = " ".join(f"{k}={self.params[k]}" for k in sorted(self.params))
        return f"{self.id} {args}"


class Operator(abc.ABC):
    """Asks a person (or a stand-in) and returns the answer as text; raises
    :class:`drivers.errors.OperatorAbort` on abort or end of input, never a default answer."""

    @abc.abstractmethod
    def ask(self, prompt: Prompt) -> str: ...

    def tell(self, text: str) -> None:  # noqa: B027 - informational messages are optional
        """Show a message that needs no answer."""
