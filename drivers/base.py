"""The small interfaces every driver implements and every procedure talks to.

- :class:`Clock` — time for everything that waits: :class:`MonotonicClock` (real),
  :class:`VirtualClock` (sleep advances time at once; optionally paced against real time);
  :func:`run_overlapped` runs work on independent hardware (one I2C bus each) on threads of
  its own, overlapping in station time on either kind of clock.
- :class:`Positioner` — a tilt table in degrees.
- :class:`Channel` — one ADC input in codes.
- :class:`Operator` — structured prompts to a person (or a script, or the simulated world).
"""

from __future__ import annotations

import abc
import contextlib
import threading
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Generic, Protocol, TypeVar, runtime_checkable

T = TypeVar("T")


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


class _Timeline:
    """A thread's own station time inside :meth:`VirtualClock.timeline` (seconds)."""

    __slots__ = ("t_s",)

    def __init__(self, t_s: float) -> None:
        self.t_s = t_s


class VirtualClock:
    """Simulated station time, shared by drivers and simulators (thread-safe).

    ``sleep`` advances the time at once. With ``time_scale`` X (station seconds per wall-clock
    second) it also waits seconds/X of real time, so a simulated run can be paced for a demo or
    a kill test; None (default) runs as fast as the code does.

    Inside :meth:`timeline` a thread has a time of its own: work on independent hardware (two
    I2C buses) overlaps in station time instead of adding up, and each thread's times depend
    only on what that thread does, never on how the threads are scheduled.
    """

    def __init__(self, start_s: float = 0.0, time_scale: float | None = None) -> None:
        if time_scale is not None and not time_scale > 0:
            raise ValueError(f"time_scale {time_scale!r}: expected a positive number")
        self._t = float(start_s)
        self._scale = time_scale
        self._lock = threading.Lock()
        self._local = threading.local()

    @property
    def time_scale(self) -> float | None:
        return self._scale

    def _timeline(self) -> _Timeline | None:
        line: _Timeline | None = getattr(self._local, "line", None)
        return line

    def now(self) -> float:
        line = self._timeline()
        if line is not None:
            return line.t_s
        with self._lock:
            return self._t

    def sleep(self, seconds: float) -> None:
        if seconds <= 0:
            return
        if self._scale is not None:
            time.sleep(seconds / self._scale)
        self._add(seconds)

    def advance(self, seconds: float) -> None:
        """Move time forward without waiting (for simulators and tests)."""
        self._add(max(0.0, seconds))

    def _add(self, seconds: float) -> None:
        line = self._timeline()
        if line is not None:
            line.t_s += seconds
            return
        with self._lock:
            self._t += seconds

    @contextlib.contextmanager
    def timeline(self, start_s: float) -> Iterator[None]:
        """In the calling thread, until the block ends, ``now``, ``sleep`` and ``advance`` run
        on a time of the thread's own that starts at ``start_s`` (station seconds) and that no
        other thread sees or moves. The clock's shared time is left as it is: whoever forked
        the threads accounts for their time (:func:`run_overlapped`)."""
        previous = self._timeline()
        self._local.line = _Timeline(float(start_s))
        try:
            yield
        finally:
            self._local.line = previous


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
class Overlapped(Generic[T]):
    """What one task of :func:`run_overlapped` did: its ``value``, or the ``error`` it raised,
    and ``end_s``, the station time it ended at (on its own timeline on a VirtualClock)."""

    value: T | None
    error: BaseException | None
    end_s: float


def run_overlapped(clock: Clock, tasks: Sequence[Callable[[threading.Event], T]]
                   ) -> list[Overlapped[T]]:
    """Run ``tasks`` at the same time, each on a thread of its own (one task: in the calling
    thread), and return what each did, in the order given. Every task is called with a
    ``stop`` event it should check between its transfers and return early when set.

    For hardware that works in parallel (the ADCs of separate I2C buses): on a real clock the
    threads overlap in real time; on a :class:`VirtualClock` each task runs on a timeline of its
    own from the present time (:meth:`VirtualClock.timeline`) and the caller's time then moves on
    by the longest task's, as one sleep of that length would. ``stop`` is set when the caller is
    interrupted (KeyboardInterrupt, SystemExit: the tasks are stopped and joined before it
    propagates) and, on a real clock only, as soon as a task fails; on a VirtualClock a failing
    task stops no other, so every task does the same work however the threads are scheduled and
    a simulated run replays bit-identically.
    """
    if not tasks:
        return []
    stop = threading.Event()
    start_s = clock.now()
    if len(tasks) == 1:
        try:
            value = tasks[0](stop)
        except Exception as exc:  # reported to the caller like a thread's error
            return [Overlapped(None, exc, clock.now())]
        return [Overlapped(value, None, clock.now())]
    virtual = clock if isinstance(clock, VirtualClock) else None
    outcomes: list[Overlapped[T] | None] = [None] * len(tasks)
    # an Event per task, not Thread.join: a join interrupted by Ctrl-C can leave the thread
    # marked as ended while it still runs (CPython 3.11), and a second join would not wait
    ended = [threading.Event() for _ in tasks]

    def work(i: int) -> None:
        try:
            with contextlib.ExitStack() as stack:
                if virtual is not None:
                    stack.enter_context(virtual.timeline(start_s))
                try:
                    outcomes[i] = Overlapped(tasks[i](stop), None, clock.now())
                except BaseException as exc:  # handed to the caller, never lost in a thread
                    outcomes[i] = Overlapped(None, exc, clock.now())
                    if virtual is None:
                        stop.set()
        finally:
            ended[i].set()

    for i in range(len(tasks)):
        threading.Thread(target=work, args=(i,), daemon=True, name=f"overlapped-{i}").start()
    try:
        for e in ended:
            e.wait()
    except BaseException:
        # interrupted while waiting: stop the tasks so that nothing touches the hardware after
        # the caller has moved on (to stopping the stage, closing the buses)
        stop.set()
        for e in ended:
            e.wait()
        raise
    done = [o for o in outcomes if o is not None]
    assert len(done) == len(tasks)
    if virtual is not None:
        virtual._add(max(0.0, max(o.end_s for o in done) - start_s))
    return done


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
