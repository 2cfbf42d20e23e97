"""A Newport SMC100 controller with a rotary stage, faithful to the manual's grammar (see
:mod:`drivers.smc100_codec`), with motion on the shared :class:`~drivers.base.Clock` and fault
injection for tests.

Serve it on a pty (:class:`drivers.sim.serial_transport.PtyServer`) or as ``simserial://NAME``
(:func:`registered`); the driver :class:`drivers.smc100.Smc100Stage` runs unchanged on either.

What is modelled (manual, hardware.md §1.3):

- grammar: address prefix, case-insensitive, blanks ignored, one command per line, trailing
  characters after a parsed query ignored; query replies ``nnAAvalue\\r\\n``; set commands
  silent, their error memorized for ``TE`` (which clears it); ``TS`` returns the positioner
  error bits and the state, and clears the latched bits; an unknown command is error A;
- states: NOT REFERENCED (0A after power-on or ``RS``) → ``OR`` → HOMING (1E) → READY (32) →
  ``PA``/``PR`` → MOVING (28) → READY (33); ``ST`` decelerates (READY 33, or NOT REFERENCED 0B
  while homing); ``MM0``/``MM1`` READY (3C) ⇄ DISABLE (34); ``PW1``/``PW0`` CONFIGURATION;
- checks: ``PA`` outside ``SL..SR`` is error G, in NOT REFERENCED error H (and the other
  state errors I–M); a move's target is rounded to the encoder step;
- motion: trapezoidal profile (velocity ``VA``, acceleration ``AC``) and a settle time during
  which the state stays MOVING; the true angle is published to the :class:`World`.

Choices not confirmed in the manual [M]: a following error (stall) ends in DISABLE from MOVING
(3D); an end-of-run hit ends in NOT REFERENCED from MOVING (0F); a queried command without an
address gets no reply (on RS-485 every controller would answer at once); ``OR``/``MM1`` with a
persistent hardware error is error D.
"""

from __future__ import annotations

import contextlib
import enum
import math
import threading
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, replace

from drivers import smc100_codec as codec
from drivers.base import Clock
from drivers.sim.serial_transport import REGISTRY, Reply
from drivers.sim.world import World
from drivers.smc100_codec import PositionerError, StateKind

DEFAULT_VERSION = "SMC_CC - Controller-driver version  3. 1. 2"
DEFAULT_STAGE_ID = "URS100BCC"


# --- motion model ------------------------------------------------------------------------------


@dataclass(frozen=True)
class Segment:
    """Constant acceleration ``a`` (units/s²) from (``t0_s``, ``p0``, ``v0`` units/s) until
    ``t1_s``."""

    t0_s: float
    t1_s: float
    p0: float
    v0: float
    a: float

    def _dt(self, t_s: float) -> float:
        return min(max(t_s - self.t0_s, 0.0), self.t1_s - self.t0_s)

    def position(self, t_s: float) -> float:
        dt = self._dt(t_s)
        return self.p0 + self.v0 * dt + 0.5 * self.a * dt * dt

    def velocity(self, t_s: float) -> float:
        return self.v0 + self.a * self._dt(t_s)


@dataclass(frozen=True)
class Profile:
    """A motion as segments in time order; after the last one the stage rests at
    ``end_position`` (kept exact, so a completed move ends on its target to the last bit)."""

    segments: tuple[Segment, ...]
    end_position: float

    @property
    def start_s(self) -> float:
        return self.segments[0].t0_s

    @property
    def end_s(self) -> float:
        return self.segments[-1].t1_s

    def position(self, t_s: float) -> float:
        if t_s >= self.end_s:
            return self.end_position
        for seg in self.segments:
            if t_s < seg.t1_s:
                return seg.position(t_s)
        return self.end_position

    def velocity(self, t_s: float) -> float:
        if t_s >= self.end_s:
            return 0.0
        for seg in self.segments:
            if t_s < seg.t1_s:
                return seg.velocity(t_s)
        return 0.0

    def truncated(self, t_s: float) -> Profile:
        """The same motion stopped dead at ``t_s`` (a stall or a hard stop)."""
        kept = tuple(replace(s, t1_s=min(s.t1_s, t_s)) for s in self.segments if s.t0_s < t_s)
        if not kept:
            kept = (replace(self.segments[0], t1_s=self.segments[0].t0_s),)
        return Profile(kept, self.position(t_s))

    def time_at(self, position: float) -> float:
        """First time the (monotonic) motion reaches ``position``; bisection, because the
        profile is monotonic and this is only used to place injected faults."""
        lo, hi = self.start_s, self.end_s
        p_start = self.position(lo)
        direction = math.copysign(1.0, self.end_position - p_start)
        for _ in range(80):
            mid = 0.5 * (lo + hi)
            if (self.position(mid) - position) * direction < 0:
                lo = mid
            else:
                hi = mid
        return hi


def rest(t_s: float, position: float) -> Profile:
    """No motion: the stage stays at ``position``."""
    return Profile((Segment(t_s, t_s, position, 0.0, 0.0),), position)


def trapezoid(t_s: float, start: float, end: float, v_max: float, a_max: float) -> Profile:
    """A move from rest to rest: accelerate at ``a_max`` (units/s²), cruise at ``v_max``
    (units/s), decelerate; triangular when the distance is too short to reach ``v_max``."""
    distance = abs(end - start)
    if distance == 0.0:
        return rest(t_s, end)
    sign = math.copysign(1.0, end - start)
    t_acc = v_max / a_max
    if a_max * t_acc * t_acc >= distance:  # the two ramps alone cover the distance
        t_acc = math.sqrt(distance / a_max)
        t_cruise = 0.0
    else:
        t_cruise = (distance - a_max * t_acc * t_acc) / v_max
    v_peak = a_max * t_acc
    p1 = start + sign * 0.5 * a_max * t_acc * t_acc
    p2 = p1 + sign * v_peak * t_cruise
    t1, t2 = t_s + t_acc, t_s + t_acc + t_cruise
    return Profile((Segment(t_s, t1, start, 0.0, sign * a_max),
                    Segment(t1, t2, p1, sign * v_peak, 0.0),
                    Segment(t2, t2 + t_acc, p2, sign * v_peak, -sign * a_max)), end)


def decelerate(t_s: float, position: float, velocity: float, a_max: float) -> Profile:
    """Brake from ``velocity`` (units/s) to rest at ``a_max`` (what ``ST`` does)."""
    if velocity == 0.0:
        return rest(t_s, position)
    duration = abs(velocity) / a_max
    a = -math.copysign(a_max, velocity)
    seg = Segment(t_s, t_s + duration, position, velocity, a)
    return Profile((seg,), seg.position(t_s + duration))


# --- fault injection ---------------------------------------------------------------------------


class FaultKind(enum.Enum):
    """What an injected fault does. Reply faults act on query replies (set commands have none);
    motion faults on ``PA``/``PR`` moves."""

    DROP = "drop"  # the reply is never sent
    CORRUPT = "corrupt"  # a non-ASCII byte inside the reply
    WRONG_ECHO = "wrong_echo"  # the reply carries another controller's address
    PARTIAL = "partial"  # the reply is cut before its CRLF
    SLOW = "slow"  # the reply comes after ``delay_s`` of wall time
    LOST_COMMAND = "lost_command"  # the command line never reaches the controller
    STAGE_FAULT = "stage_fault"  # positioner error ``bits`` now; the motor is disabled
    STALL = "stall"  # the move stops at ``fraction`` of the way: following error, DISABLE
    LIMIT_HIT = "limit_hit"  # the move runs into an end of run at ``fraction``: EoR bit, NOT REF


REPLY_FAULTS = frozenset({FaultKind.DROP, FaultKind.CORRUPT, FaultKind.WRONG_ECHO,
                          FaultKind.PARTIAL, FaultKind.SLOW})
MOTION_FAULTS = frozenset({FaultKind.STALL, FaultKind.LIMIT_HIT})


@dataclass(frozen=True)
class Fault:
    """An injected fault. ``count``: how many replies (reply faults), command lines
    (LOST_COMMAND) or moves (motion faults) it hits; None = persistent. For STAGE_FAULT, a
    count latches ``bits`` once, None keeps them asserted until :meth:`clear_faults`.
    ``command`` restricts reply and lost-command faults to one command (e.g. ``"TP"``)."""

    kind: FaultKind
    count: int | None = 1
    command: str | None = None
    delay_s: float = 0.5
    fraction: float = 0.5
    bits: PositionerError = PositionerError.FOLLOWING_ERROR

    def __post_init__(self) -> None:
        if self.count is not None and self.count < 1:
            raise ValueError(f"fault count {self.count!r}: expected >= 1 or None")
        if not 0.0 < self.fraction < 1.0:
            raise ValueError(f"fault fraction {self.fraction!r}: expected 0 < f < 1")
        if self.command is not None and len(self.command) != 2:
            raise ValueError(f"fault command {self.command!r}: expected two letters")
        if not self.delay_s >= 0:
            raise ValueError(f"delay_s {self.delay_s!r}: expected >= 0")


@dataclass(frozen=True)
class FiredFault:
    """A fault that took effect: kind, the command it hit (``""`` for stage faults), station
    time in seconds."""

    kind: FaultKind
    command: str
    t_s: float


#: What each fault does, for ``--help`` and error messages.
FAULTS: dict[FaultKind, str] = {
    FaultKind.DROP: "the reply is lost (the command is executed)",
    FaultKind.CORRUPT: "a non-ASCII byte appears inside the reply",
    FaultKind.WRONG_ECHO: "the reply carries another controller's address",
    FaultKind.PARTIAL: "the reply stops halfway, without its CRLF",
    FaultKind.SLOW: "the reply comes delay_s (wall-clock) late",
    FaultKind.LOST_COMMAND: "the command is lost: neither executed nor answered",
    FaultKind.STAGE_FAULT: "positioner error `bits` now (TS), the motor is disabled; "
                           "persistent: the error stays until repaired",
    FaultKind.STALL: "the move stops at `fraction` of its way: following error, DISABLE",
    FaultKind.LIMIT_HIT: "the move hits an end of run at `fraction` of its way: EoR bit",
}
#: Names the Zaber simulator uses for the same faults, so one fault option fits both.
_ALIASES = {"truncate": FaultKind.PARTIAL, "limit_switch": FaultKind.LIMIT_HIT}


def _bits(text: str) -> PositionerError:
    bits = PositionerError(0)
    for name in text.replace("+", "|").split("|"):
        try:
            bits |= PositionerError[name.strip().upper()]
        except KeyError:
            raise ValueError(f"positioner error {name!r}: expected one of "
                             f"{', '.join(str(b.name).lower() for b in PositionerError)}") from None
    return bits


def parse_fault(text: str, *, default_count: int | None = None) -> Fault:
    """A :class:`Fault` from its command-line form: ``'stall,fraction=0.25'``,
    ``'drop,command=TP,count=2'``, ``'stage_fault,bits=following_error|rms_current_limit'``,
    ``'slow,delay_s=0.3,count=inf'`` (``count`` defaults to ``default_count``; ``inf`` or
    ``persistent`` = None)."""
    name, *pairs = [p.strip() for p in text.split(",")]
    kind = _ALIASES.get(name)
    if kind is None:
        try:
            kind = FaultKind(name)
        except ValueError:
            raise ValueError(f"fault {name!r}: expected one of "
                             f"{', '.join(k.value for k in FaultKind)}") from None
    count, command, delay_s, fraction = default_count, None, 0.5, 0.5
    bits = PositionerError.FOLLOWING_ERROR
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep:
            raise ValueError(f"fault option {pair!r}: expected key=value")
        if key == "count":
            count = None if value in ("inf", "persistent") else int(value)
        elif key == "command":
            command = value.upper()
        elif key == "delay_s":
            delay_s = float(value)
        elif key == "fraction":
            fraction = float(value)
        elif key == "bits":
            bits = _bits(value)
        else:
            raise ValueError(f"fault option {key!r}: expected count, command, delay_s, "
                             "fraction or bits")
    return Fault(kind, count=count, command=command, delay_s=delay_s, fraction=fraction,
                 bits=bits)


def describe_faults() -> str:
    """One clause per fault name, for ``--help``."""
    return "; ".join(f"{k.value}: {v}" for k, v in FAULTS.items())


class _Active:
    """An injected fault with its remaining count (None = persistent)."""

    def __init__(self, fault: Fault) -> None:
        self.fault = fault
        self.remaining = fault.count

    def matches(self, kinds: frozenset[FaultKind], command: str) -> bool:
        return self.fault.kind in kinds and self.fault.command in (None, command)


@dataclass(frozen=True)
class _Motion:
    """A motion under way: the profile, when it is over (profile end + settle), the state and
    error bits it ends in, and whether it sets the reference (homing)."""

    profile: Profile
    done_s: float
    end_state: int
    end_errors: PositionerError
    homing: bool
    fault: FaultKind | None = None


class _Refused(Exception):
    """A command the controller does not execute; ``code`` goes to TE."""

    def __init__(self, code: str) -> None:
        super().__init__(code)
        self.code = code


@dataclass(frozen=True)
class _Params:
    """Parameters in native units that ``RS`` restores from memory and ``PW0`` saves."""

    sl: float
    sr: float
    va: float
    ac: float
    oh: float
    stage_id: str


# --- the controller ----------------------------------------------------------------------------


class Smc100Simulator:
    """One SMC100 controller at ``address`` driving a rotary stage (a :class:`LineDevice`).

    Angles in degrees; ``units_per_deg`` converts to the controller's native unit (1 for a
    rotary stage configured in degrees). ``start_deg`` is the true angle at power-on (the
    encoder reads 0 there until homing finds the reference at 0°). ``reply_delay_s`` is
    wall-clock latency added to every reply (serial line time on a real link).
    ``record=True`` keeps a :attr:`transcript` of (command line, reply bytes).
    """

    def __init__(self, clock: Clock, world: World | None = None, address: int = 1, *,
                 limits_deg: tuple[float, float] = (-360.0, 360.0),
                 velocity_deg_s: float = 20.0, acceleration_deg_s2: float = 80.0,
                 home_velocity_deg_s: float = 10.0, settle_s: float = 0.05,
                 encoder_step_deg: float = 1e-4, units_per_deg: float = 1.0,
                 start_deg: float = 0.0, reply_delay_s: float = 0.0,
                 stage_id: str = DEFAULT_STAGE_ID, version: str = DEFAULT_VERSION,
                 record: bool = False) -> None:
        if not codec.MIN_ADDRESS <= address <= codec.MAX_ADDRESS:
            raise ValueError(f"address {address!r}: expected 1..31")
        if not units_per_deg > 0:
            raise ValueError(f"units_per_deg {units_per_deg!r}: expected > 0")
        lo, hi = limits_deg
        if not lo <= 0.0 <= hi:
            raise ValueError(f"limits {limits_deg!r}: the manual wants SL <= 0 <= SR")
        for name, value in (("velocity_deg_s", velocity_deg_s),
                            ("acceleration_deg_s2", acceleration_deg_s2),
                            ("home_velocity_deg_s", home_velocity_deg_s),
                            ("encoder_step_deg", encoder_step_deg)):
            if not value > 0:
                raise ValueError(f"{name} {value!r}: expected > 0")
        self.clock = clock
        self.address = address
        self.units_per_deg = float(units_per_deg)
        self.settle_s = float(settle_s)
        self.reply_delay_s = float(reply_delay_s)
        self.version = version
        self.record = record
        u = self.units_per_deg
        self._step = encoder_step_deg * u
        self._saved = _Params(lo * u, hi * u, velocity_deg_s * u, acceleration_deg_s2 * u,
                              home_velocity_deg_s * u, stage_id)
        self._params = self._saved
        self._lock = threading.RLock()
        self._active: list[_Active] = []
        self._persistent = PositionerError(0)
        self.fired: list[FiredFault] = []
        self.transcript: list[tuple[bytes, bytes]] = []
        self._handlers: dict[str, Callable[[codec.ParsedCommand, float], str | None]] = {
            "AC": self._cmd_ac, "ID": self._cmd_id, "MM": self._cmd_mm, "OH": self._cmd_oh,
            "OR": self._cmd_or, "PA": self._cmd_pa, "PR": self._cmd_pr, "PW": self._cmd_pw,
            "RS": self._cmd_rs, "SL": self._cmd_sl, "SR": self._cmd_sr, "ST": self._cmd_st,
            "TE": self._cmd_te, "TH": self._cmd_th, "TP": self._cmd_tp, "TS": self._cmd_ts,
            "VA": self._cmd_va, "VE": self._cmd_ve,
        }
        self._power_on(clock.now(), start_deg * u)
        if world is not None:
            world.attach_table(self.true_angle_at)

    def _power_on(self, now: float, position: float) -> None:
        self._params = self._saved
        self._pos = position  # true position, native units
        self._offset = position  # the encoder counts from here until homing
        self._state = codec.NOT_REFERENCED_FROM_RESET
        self._motion: _Motion | None = None
        self._latched = PositionerError(0)
        self._error = codec.NO_ERROR
        self._target = 0.0

    # --- introspection for tests and the world ---

    def true_angle_at(self, t_s: float) -> float:
        """The stage's true angle at station time ``t_s``, degrees (the World's table source)."""
        with self._lock:
            motion = self._motion
            position = motion.profile.position(t_s) if motion is not None else self._pos
        return position / self.units_per_deg

    def true_angle_deg(self) -> float:
        """The true angle now, degrees."""
        return self.true_angle_at(self.clock.now())

    def encoder_deg(self) -> float:
        """What TP would report now, degrees (without touching faults or the transcript)."""
        with self._lock:
            now = self.clock.now()
            self._advance(now)
            return self._encoder(now) / self.units_per_deg

    @property
    def state(self) -> codec.ControllerState:
        """The controller state now (what TS would say, without clearing anything)."""
        with self._lock:
            self._advance(self.clock.now())
            return codec.STATES[self._state]

    @property
    def limits_deg(self) -> tuple[float, float]:
        with self._lock:
            return self._params.sl / self.units_per_deg, self._params.sr / self.units_per_deg

    # --- fault injection ---

    def inject(self, fault: Fault) -> None:
        """Arm ``fault``; a STAGE_FAULT acts at once, the others on the commands or moves that
        follow."""
        with self._lock:
            now = self.clock.now()
            self._advance(now)
            if fault.kind is FaultKind.STAGE_FAULT:
                if fault.count is None:
                    self._persistent |= fault.bits
                self._latched |= fault.bits
                self._stop_for_fault(now)
                self.fired.append(FiredFault(fault.kind, "", now))
            else:
                self._active.append(_Active(fault))

    def clear_faults(self) -> None:
        """Disarm every injected fault and end persistent hardware errors (the stage is fixed;
        its state stays whatever the faults left)."""
        with self._lock:
            self._active.clear()
            self._persistent = PositionerError(0)

    def _take(self, kinds: frozenset[FaultKind], command: str) -> Fault | None:
        for active in self._active:
            if active.matches(kinds, command):
                if active.remaining is not None:
                    active.remaining -= 1
                    if active.remaining == 0:
                        self._active.remove(active)
                return active.fault
        return None

    def _stop_for_fault(self, now: float) -> None:
        """A hardware error cuts the motor: motion ends where it is."""
        kind = codec.STATES[self._state].kind
        if self._motion is not None:
            self._pos = self._motion.profile.position(now)
            homing = self._motion.homing
            self._motion = None
            self._state = (codec.NOT_REFERENCED_FROM_HOMING if homing
                           else codec.DISABLE_FROM_MOVING)
        elif kind is StateKind.READY:
            self._state = codec.DISABLE_FROM_READY

    # --- the line device ---

    def handle_line(self, line: bytes) -> Sequence[Reply]:
        """Execute one command line (terminator removed); returns the reply, if any."""
        with self._lock:
            now = self.clock.now()
            self._advance(now)
            replies = self._handle(line, now)
            if self.record:
                self.transcript.append((line, b"".join(r.data for r in replies)))
            return replies

    def _handle(self, line: bytes, now: float) -> list[Reply]:
        parsed = codec.parse_command(line)
        if parsed.address is not None and parsed.address != self.address \
                and parsed.error == codec.NO_ERROR:
            return []  # addressed to another controller on the chain
        if self._take(frozenset({FaultKind.LOST_COMMAND}), parsed.command) is not None:
            self.fired.append(FiredFault(FaultKind.LOST_COMMAND, parsed.command, now))
            return []
        if parsed.error != codec.NO_ERROR:
            self._error = parsed.error
            return []
        handler = self._handlers.get(parsed.command)
        if handler is None:
            self._error = "A"
            return []
        try:
            value = handler(parsed, now)
        except _Refused as refused:
            self._error = refused.code
            return []
        if value is None or parsed.address is None:
            return []
        return self._reply(parsed.command, value, now)

    def _reply(self, command: str, value: str, now: float) -> list[Reply]:
        data = codec.format_reply(self.address, command, value)
        delay = self.reply_delay_s
        fault = self._take(REPLY_FAULTS, command)
        if fault is not None:
            self.fired.append(FiredFault(fault.kind, command, now))
            echo = len(f"{self.address}{command}")
            if fault.kind is FaultKind.DROP:
                return []
            if fault.kind is FaultKind.CORRUPT:
                data = data[:echo] + b"\xff" + data[echo:]
            elif fault.kind is FaultKind.WRONG_ECHO:
                other = self.address % codec.MAX_ADDRESS + 1
                data = codec.format_reply(other, command, value)
            elif fault.kind is FaultKind.PARTIAL:
                data = data[: max(1, (len(data) - len(codec.TERMINATOR)) // 2)]
            elif fault.kind is FaultKind.SLOW:
                delay += fault.delay_s
        return [Reply(data, delay)]

    # --- state and motion ---

    def _kind(self) -> StateKind:
        return codec.STATES[self._state].kind

    def _advance(self, now: float) -> None:
        """Finish a motion whose time is over (states change lazily, at the next look)."""
        motion = self._motion
        if motion is None or now < motion.done_s:
            return
        self._pos = motion.profile.end_position
        self._state = motion.end_state
        self._latched |= motion.end_errors
        if motion.homing and motion.end_state == codec.READY_FROM_HOMING:
            self._offset = 0.0
        if motion.fault is not None:
            self.fired.append(FiredFault(motion.fault, "PA", motion.done_s))
        self._motion = None

    def _encoder(self, now: float) -> float:
        """TP: the encoder reading, rounded to the encoder step."""
        motion = self._motion
        true = motion.profile.position(now) if motion is not None else self._pos
        counts = round((true - self._offset) / self._step)
        return counts * self._step

    def _setpoint(self, now: float) -> float:
        """TH: where the profiler is (the motion's own position; no following lag modelled)."""
        motion = self._motion
        true = motion.profile.position(now) if motion is not None else self._pos
        return true - self._offset

    def _require(self, *kinds: StateKind) -> None:
        kind = self._kind()
        if kind not in kinds:
            raise _Refused(codec.NOT_ALLOWED_IN[kind])

    def _number(self, cmd: codec.ParsedCommand) -> float:
        value = codec.parse_argument(cmd.argument)
        if value is None:
            raise _Refused("C")
        return value

    def _start_move(self, target: float, now: float) -> None:
        self._require(StateKind.READY)
        sl, sr = self._params.sl, self._params.sr
        if not sl <= target <= sr:
            raise _Refused("G")
        target = min(max(round(target / self._step) * self._step, sl), sr)  # to the encoder
        self._target = target
        profile = trapezoid(now, self._pos, target, self._params.va, self._params.ac)
        fault = self._take(MOTION_FAULTS, "PA") if target != self._pos else None
        if fault is None:
            self._motion = _Motion(profile, profile.end_s + self.settle_s,
                                   codec.READY_FROM_MOVING, PositionerError(0), homing=False)
        else:
            hit = self._pos + fault.fraction * (target - self._pos)
            t_hit = profile.time_at(hit)
            if fault.kind is FaultKind.STALL:
                end_state, bits = codec.DISABLE_FROM_MOVING, PositionerError.FOLLOWING_ERROR
            else:
                end_state = codec.NOT_REFERENCED_FROM_MOVING
                bits = (PositionerError.POS_END_OF_RUN if target > self._pos
                        else PositionerError.NEG_END_OF_RUN)
            self._motion = _Motion(profile.truncated(t_hit), t_hit, end_state, bits,
                                   homing=False, fault=fault.kind)
        self._state = codec.MOVING

    # --- commands: each returns a query's value, or None for a set command ---

    def _cmd_tp(self, cmd: codec.ParsedCommand, now: float) -> str:
        return codec.format_float(self._encoder(now))

    def _cmd_th(self, cmd: codec.ParsedCommand, now: float) -> str:
        return codec.format_float(self._setpoint(now))

    def _cmd_ts(self, cmd: codec.ParsedCommand, now: float) -> str:
        value = codec.format_ts(self._latched | self._persistent, self._state)
        self._latched = PositionerError(0)  # TS clears the error buffer on read
        return value

    def _cmd_te(self, cmd: codec.ParsedCommand, now: float) -> str:
        code, self._error = self._error, codec.NO_ERROR
        return code

    def _cmd_ve(self, cmd: codec.ParsedCommand, now: float) -> str:
        return " " + self.version

    def _cmd_id(self, cmd: codec.ParsedCommand, now: float) -> str | None:
        if cmd.query:
            return self._params.stage_id
        self._require(StateKind.CONFIGURATION)
        if not cmd.argument:
            raise _Refused("C")
        self._params = replace(self._params, stage_id=cmd.argument)
        return None

    def _limit(self, cmd: codec.ParsedCommand, name: str) -> str | None:
        if cmd.query:
            return codec.format_float(getattr(self._params, name))
        self._require(StateKind.CONFIGURATION, StateKind.READY, StateKind.NOT_REFERENCED,
                      StateKind.DISABLE)
        value = self._number(cmd)
        # Manual ranges: SL in -1e12..0, SR in 0..1e12.
        if (name == "sl" and value > 0.0) or (name == "sr" and value < 0.0):
            raise _Refused("C")
        self._set_param(name, value)
        return None

    def _set_param(self, name: str, value: float) -> None:
        p = self._params
        self._params = _Params(
            sl=value if name == "sl" else p.sl, sr=value if name == "sr" else p.sr,
            va=value if name == "va" else p.va, ac=value if name == "ac" else p.ac,
            oh=value if name == "oh" else p.oh, stage_id=p.stage_id)

    def _cmd_sl(self, cmd: codec.ParsedCommand, now: float) -> str | None:
        return self._limit(cmd, "sl")

    def _cmd_sr(self, cmd: codec.ParsedCommand, now: float) -> str | None:
        return self._limit(cmd, "sr")

    def _rate(self, cmd: codec.ParsedCommand, name: str) -> str | None:
        if cmd.query:
            return codec.format_float(getattr(self._params, name))
        self._require(StateKind.CONFIGURATION, StateKind.READY, StateKind.NOT_REFERENCED,
                      StateKind.DISABLE)
        value = self._number(cmd)
        if not value > 0.0:
            raise _Refused("C")
        self._set_param(name, value)
        return None

    def _cmd_va(self, cmd: codec.ParsedCommand, now: float) -> str | None:
        return self._rate(cmd, "va")

    def _cmd_ac(self, cmd: codec.ParsedCommand, now: float) -> str | None:
        return self._rate(cmd, "ac")

    def _cmd_oh(self, cmd: codec.ParsedCommand, now: float) -> str | None:
        return self._rate(cmd, "oh")

    def _cmd_pa(self, cmd: codec.ParsedCommand, now: float) -> str | None:
        if cmd.query:
            return codec.format_float(self._target)
        value = self._number(cmd)
        self._start_move(value, now)
        return None

    def _cmd_pr(self, cmd: codec.ParsedCommand, now: float) -> None:
        value = self._number(cmd)
        self._require(StateKind.READY)
        self._start_move(self._pos + value, now)

    def _cmd_or(self, cmd: codec.ParsedCommand, now: float) -> None:
        kind = self._kind()
        if kind is StateKind.HOMING:
            raise _Refused("E")
        self._require(StateKind.NOT_REFERENCED)
        eor = PositionerError.NEG_END_OF_RUN | PositionerError.POS_END_OF_RUN
        if self._persistent & ~eor:
            raise _Refused("D")  # only with no present hardware error, except end of run
        profile = trapezoid(now, self._pos, 0.0, self._params.oh, self._params.ac)
        self._motion = _Motion(profile, profile.end_s + self.settle_s, codec.READY_FROM_HOMING,
                               PositionerError(0), homing=True)
        self._target = 0.0
        self._state = codec.HOMING_RS232

    def _cmd_st(self, cmd: codec.ParsedCommand, now: float) -> None:
        motion = self._motion
        if motion is None:
            return  # nothing moves: ST is harmless
        p, v = motion.profile.position(now), motion.profile.velocity(now)
        profile = decelerate(now, p, v, self._params.ac)
        end_state = (codec.NOT_REFERENCED_FROM_HOMING if motion.homing
                     else codec.READY_FROM_MOVING)
        self._motion = _Motion(profile, profile.end_s, end_state, PositionerError(0),
                               homing=motion.homing)

    def _cmd_mm(self, cmd: codec.ParsedCommand, now: float) -> None:
        value = self._number(cmd)
        kind = self._kind()
        if value == 0.0:
            self._require(StateKind.READY, StateKind.DISABLE)
            if kind is StateKind.READY:
                self._state = codec.DISABLE_FROM_READY
        elif value == 1.0:
            self._require(StateKind.READY, StateKind.DISABLE)
            if kind is StateKind.DISABLE:
                if self._persistent:
                    raise _Refused("D")
                self._state = codec.READY_FROM_DISABLE
        else:
            raise _Refused("C")

    def _cmd_pw(self, cmd: codec.ParsedCommand, now: float) -> str | None:
        if cmd.query:
            return "1" if self._kind() is StateKind.CONFIGURATION else "0"
        value = self._number(cmd)
        if value == 1.0:
            self._require(StateKind.NOT_REFERENCED)
            self._state = codec.CONFIGURATION
        elif value == 0.0:
            self._require(StateKind.CONFIGURATION)
            self._saved = self._params
            self._state = codec.NOT_REFERENCED_FROM_CONFIGURATION
        else:
            raise _Refused("C")
        return None

    def _cmd_rs(self, cmd: codec.ParsedCommand, now: float) -> None:
        motion = self._motion
        position = motion.profile.position(now) if motion is not None else self._pos
        self._power_on(now, position)


@contextlib.contextmanager
def registered(device: Smc100Simulator, name: str) -> Iterator[str]:
    """Serve ``device`` as ``simserial://NAME`` for the duration of the block; yields the URL."""
    url = REGISTRY.add(name, device)
    try:
        yield url
    finally:
        REGISTRY.remove(name)
