"""A reusable single-axis motion model for stage simulators, in degrees and station seconds.

Usage (a simulator holds one :class:`StageMotion` per axis and asks it at command time)::

    motion = StageMotion(clock, speed_deg_s=30.0, accel_deg_s2=120.0, settle_s=0.05,
                         limits_deg=(-180.0, 180.0))
    world.attach_table(motion.position_at)         # the true angle, for the sensor models
    motion.move_to(90.0)                           # plan from the current state, now
    s = motion.state()                             # MotionState at clock.now()
    s.busy, s.moving, s.position_deg, s.ended_short   # -> report BUSY/IDLE, flags, position

Profiles: a trapezoid (accelerate at ``accel_deg_s2`` up to ``speed_deg_s``, cruise, decelerate)
or, with ``accel_deg_s2=None``, constant velocity with instant start and stop. A new move while
moving is re-planned from the current position *and velocity* (decelerating first if it has to
turn around), as a real controller does. After a motion ends normally the axis stays *busy* for
``settle_s`` (the controller's in-position window); a motion cut short by a stall, a limit or a
halt ends at once, without settling.

Motions can end short of their target: at a limit (``ended_short == "limit"``; the model stops
at the limit of the travel, like a limit switch), at an injected stall point
(``move_to(..., stall_at_deg=x)``, ``"stall"``), by :meth:`stop` (a decelerating stop,
``"stop"``) or by :meth:`halt` (instant, ``"halt"`` or the reason given). Protocol-level
decisions — rejecting an out-of-range move, which flag to raise — belong to the simulator.

Thread safety: the planned :class:`Trajectory` is immutable and replaced atomically, so
:meth:`position_at` may be called from any thread (the World's readers) while the simulator's
thread plans new moves.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from drivers.base import Clock

_EPS_DEG = 1e-12
_ARRIVE_DEG = 1e-9  # a stop computed to end this close to the target has arrived on it


@dataclass(frozen=True)
class Phase:
    """Constant acceleration from ``t0_s`` for ``duration_s``: p(τ) = p0 + v0·τ + a·τ²/2."""

    t0_s: float
    p0_deg: float
    v0_deg_s: float
    a_deg_s2: float
    duration_s: float

    def position(self, tau_s: float) -> float:
        return self.p0_deg + self.v0_deg_s * tau_s + 0.5 * self.a_deg_s2 * tau_s * tau_s

    def velocity(self, tau_s: float) -> float:
        return self.v0_deg_s + self.a_deg_s2 * tau_s

    @property
    def t1_s(self) -> float:
        return self.t0_s + self.duration_s


@dataclass(frozen=True)
class Trajectory:
    """One planned motion: ``phases`` from ``t_start_s`` until ``t_stop_s`` (motion ends at
    ``end_deg``), then busy settling until ``t_idle_s``. ``ended_short`` names why
    ``end_deg`` differs from ``target_deg`` (None when the target is reached)."""

    t_start_s: float
    start_deg: float
    target_deg: float
    end_deg: float
    phases: tuple[Phase, ...]
    t_stop_s: float
    t_idle_s: float
    ended_short: str | None = None

    def position_at(self, t_s: float) -> float:
        """True position at station time ``t_s``, degrees (times before ``t_start_s`` give
        ``start_deg``: a trajectory does not keep the history before it)."""
        if t_s >= self.t_stop_s:
            return self.end_deg
        if t_s <= self.t_start_s or not self.phases:
            return self.start_deg
        for ph in self.phases:
            if t_s < ph.t1_s:
                return ph.position(max(0.0, t_s - ph.t0_s))
        return self.end_deg

    def velocity_at(self, t_s: float) -> float:
        """Velocity at ``t_s``, degrees per second (0 outside the motion)."""
        if t_s >= self.t_stop_s or t_s < self.t_start_s:
            return 0.0
        for ph in self.phases:
            if t_s < ph.t1_s:
                return ph.velocity(max(0.0, t_s - ph.t0_s))
        return 0.0


@dataclass(frozen=True)
class MotionState:
    """The axis at one instant. ``moving``: the motor turns; ``busy``: moving or settling;
    ``ended_short``: the last motion has ended away from its target, and why (``"stall"``,
    ``"limit"``, ``"stop"``, ``"halt"``...); None while it moves or when it arrived."""

    t_s: float
    position_deg: float
    velocity_deg_s: float
    target_deg: float
    moving: bool
    busy: bool
    ended_short: str | None


def _stationary(t_s: float, p_deg: float, reason: str | None = None,
                target_deg: float | None = None) -> Trajectory:
    return Trajectory(t_start_s=t_s, start_deg=p_deg,
                      target_deg=p_deg if target_deg is None else target_deg, end_deg=p_deg,
                      phases=(), t_stop_s=t_s, t_idle_s=t_s, ended_short=reason)


class StageMotion:
    """Motion of one axis on ``clock`` (station time).

    :param speed_deg_s: cruise speed, deg/s (> 0).
    :param accel_deg_s2: acceleration and deceleration, deg/s² (> 0); None for constant
        velocity with instant starts and stops.
    :param settle_s: busy time after a motion ends normally, s (≥ 0).
    :param limits_deg: travel (min, max), degrees; motion never leaves it.
    :param position_deg: initial position, degrees.
    """

    def __init__(self, clock: Clock, *, speed_deg_s: float, accel_deg_s2: float | None = None,
                 settle_s: float = 0.0,
                 limits_deg: tuple[float, float] = (-math.inf, math.inf),
                 position_deg: float = 0.0) -> None:
        self._clock = clock
        self.speed_deg_s = speed_deg_s
        self.accel_deg_s2 = accel_deg_s2
        self.settle_s = settle_s
        self.limits_deg = limits_deg
        self._traj = _stationary(clock.now(), float(position_deg))

    # -- configuration (takes effect at the next planned motion) --------------------------

    @property
    def clock(self) -> Clock:
        return self._clock

    @property
    def speed_deg_s(self) -> float:
        return self._speed

    @speed_deg_s.setter
    def speed_deg_s(self, value: float) -> None:
        if not value > 0 or not math.isfinite(value):
            raise ValueError(f"speed {value!r} deg/s: expected a positive number")
        self._speed = float(value)

    @property
    def accel_deg_s2(self) -> float | None:
        return self._accel

    @accel_deg_s2.setter
    def accel_deg_s2(self, value: float | None) -> None:
        if value is not None and (not value > 0 or not math.isfinite(value)):
            raise ValueError(f"acceleration {value!r} deg/s²: expected a positive number")
        self._accel = None if value is None else float(value)

    @property
    def settle_s(self) -> float:
        return self._settle

    @settle_s.setter
    def settle_s(self, value: float) -> None:
        if not value >= 0 or not math.isfinite(value):
            raise ValueError(f"settle time {value!r} s: expected a non-negative number")
        self._settle = float(value)

    @property
    def limits_deg(self) -> tuple[float, float]:
        return self._limits

    @limits_deg.setter
    def limits_deg(self, value: tuple[float, float]) -> None:
        lo, hi = float(value[0]), float(value[1])
        if not lo <= hi:
            raise ValueError(f"limits {value!r}: expected min <= max")
        self._limits = (lo, hi)

    # -- reading ------------------------------------------------------------------------

    @property
    def trajectory(self) -> Trajectory:
        return self._traj

    def position_at(self, t_s: float) -> float:
        """True position at station time ``t_s``, degrees (the World's angle source)."""
        return self._traj.position_at(t_s)

    def position_deg(self) -> float:
        """True position now, degrees."""
        return self._traj.position_at(self._clock.now())

    def state(self, t_s: float | None = None) -> MotionState:
        """The axis at ``t_s`` (default: now)."""
        traj = self._traj
        t = self._clock.now() if t_s is None else t_s
        moving = traj.t_start_s <= t < traj.t_stop_s
        return MotionState(t_s=t, position_deg=traj.position_at(t),
                           velocity_deg_s=traj.velocity_at(t), target_deg=traj.target_deg,
                           moving=moving, busy=t < traj.t_idle_s,
                           ended_short=None if moving or t < traj.t_start_s
                           else traj.ended_short)

    # -- commanding ---------------------------------------------------------------------

    def place(self, position_deg: float) -> None:
        """Put the axis at ``position_deg`` at rest now (initial conditions, test setup)."""
        self._traj = _stationary(self._clock.now(), float(position_deg))

    def move_to(self, target_deg: float, *, stall_at_deg: float | None = None,
                stall_reason: str = "stall") -> Trajectory:
        """Plan a motion to ``target_deg`` from the current state, starting now.

        The motion ends short, stopping dead, at the first limit of the travel it would cross
        (``ended_short="limit"``) or where it first reaches ``stall_at_deg``
        (``ended_short=stall_reason``: an injected stall, or a limit switch tripping early).
        Returns the new trajectory.
        """
        t = self._clock.now()
        cur = self._traj
        p, v = cur.position_at(t), cur.velocity_at(t)
        target = float(target_deg)
        phases = self._plan(t, p, v, target)
        traj = self._finish(t, p, target, phases)
        lo, hi = self._limits
        cut: tuple[float, str] | None = None
        if target > hi or target < lo:
            cut = (hi if target > hi else lo, "limit")
        if stall_at_deg is not None:
            t_stall = _first_crossing(traj.phases, float(stall_at_deg))
            t_cut = (_first_crossing(traj.phases, cut[0]) if cut is not None else None)
            if t_stall is not None and (t_cut is None or t_stall <= t_cut):
                cut = (float(stall_at_deg), stall_reason)
        if cut is not None:
            traj = _truncate(traj, cut[0], cut[1])
        self._traj = traj
        return traj

    def stop(self, reason: str = "stop") -> Trajectory:
        """Decelerate to rest now (instantly with constant velocity); a stop while settling or
        at rest changes nothing."""
        t = self._clock.now()
        cur = self._traj
        if not cur.t_start_s <= t < cur.t_stop_s:
            return cur
        p, v = cur.position_at(t), cur.velocity_at(t)
        if self._accel is None or abs(v) <= 0.0:
            return self.halt(reason)
        a = -math.copysign(self._accel, v)
        dur = abs(v) / self._accel
        ph = Phase(t, p, v, a, dur)
        end = ph.position(dur)
        if abs(end - cur.target_deg) <= _ARRIVE_DEG:
            end = cur.target_deg  # stopped in the final ramp: it arrives anyway
        traj = Trajectory(t_start_s=t, start_deg=p, target_deg=cur.target_deg, end_deg=end,
                          phases=(ph,), t_stop_s=t + dur, t_idle_s=t + dur + self._settle,
                          ended_short=reason if end != cur.target_deg else None)
        lo, hi = self._limits
        if end > hi or end < lo:
            traj = _truncate(traj, hi if end > hi else lo, "limit")
        self._traj = traj
        return traj

    def halt(self, reason: str = "halt") -> Trajectory:
        """Stop dead now (emergency stop, fault): no deceleration, no settling."""
        t = self._clock.now()
        cur = self._traj
        if t >= cur.t_idle_s:
            return cur
        p = cur.position_at(t)
        if t >= cur.t_stop_s:  # settling only: the motion itself is over
            traj = _stationary(t, p, cur.ended_short, cur.target_deg)
        else:
            traj = _stationary(t, p, reason if abs(p - cur.target_deg) > _EPS_DEG else None,
                               cur.target_deg)
        self._traj = traj
        return traj

    # -- planning -----------------------------------------------------------------------

    def _finish(self, t: float, p: float, target: float,
                phases: list[Phase]) -> Trajectory:
        t_stop = phases[-1].t1_s if phases else t
        return Trajectory(t_start_s=t, start_deg=p, target_deg=target, end_deg=target,
                          phases=tuple(phases), t_stop_s=t_stop,
                          t_idle_s=t_stop + self._settle if phases else t)

    def _plan(self, t: float, p: float, v: float, target: float) -> list[Phase]:
        d = target - p
        if self._accel is None:
            if abs(d) <= _EPS_DEG:
                return []
            return [Phase(t, p, math.copysign(self._speed, d), 0.0, abs(d) / self._speed)]
        a = self._accel
        phases: list[Phase] = []
        # Moving away from the target, or too fast to stop before it: brake to rest first.
        if v != 0.0 and (math.copysign(1.0, v) != math.copysign(1.0, d) or abs(d) <= _EPS_DEG
                         or v * v / (2 * a) > abs(d) + _EPS_DEG):
            dur = abs(v) / a
            brake = Phase(t, p, v, -math.copysign(a, v), dur)
            phases.append(brake)
            t, p, v = brake.t1_s, brake.position(dur), 0.0
            d = target - p
        if abs(d) <= _EPS_DEG:
            return phases
        s = math.copysign(1.0, d)
        dist, v0, vmax = abs(d), abs(v), self._speed
        # Peak speed: the cruise speed, or less when the move is too short to reach it (a
        # triangle); never below v0, since the brake above made the target reachable.
        v_peak = min(vmax, math.sqrt((2 * a * dist + v0 * v0) / 2))
        d1 = abs(v_peak * v_peak - v0 * v0) / (2 * a)
        d3 = v_peak * v_peak / (2 * a)
        d2 = max(0.0, dist - d1 - d3)
        ramps = ((abs(v_peak - v0) / a, s * a if v_peak >= v0 else -s * a),
                 (d2 / v_peak if d2 > 0 else 0.0, 0.0),
                 (v_peak / a, -s * a))
        for dur, acc in ramps:
            if dur > 0:
                ph = Phase(t, p, v, acc, dur)
                phases.append(ph)
                t, p, v = ph.t1_s, ph.position(dur), ph.velocity(dur)
        return phases


def _first_crossing(phases: tuple[Phase, ...], x_deg: float) -> float | None:
    """Station time at which the path of ``phases`` first reaches ``x_deg`` (None if never)."""
    for ph in phases:
        c = ph.p0_deg - x_deg
        if abs(c) <= _EPS_DEG:
            return ph.t0_s
        a, b = 0.5 * ph.a_deg_s2, ph.v0_deg_s
        roots: list[float] = []
        if a == 0.0:
            if b != 0.0:
                roots.append(-c / b)
        else:
            disc = b * b - 4 * a * c
            if disc >= 0.0:
                sq = math.sqrt(disc)
                roots += [(-b - sq) / (2 * a), (-b + sq) / (2 * a)]
        hits = [r for r in roots if 0.0 <= r <= ph.duration_s]
        if hits:
            return ph.t0_s + min(hits)
        if abs(ph.position(ph.duration_s) - x_deg) <= 1e-9:  # the apex of a brake, rounded
            return ph.t1_s
    return None


def _truncate(traj: Trajectory, x_deg: float, reason: str) -> Trajectory:
    """``traj`` stopped dead where it first reaches ``x_deg`` (no settling)."""
    t_cut = _first_crossing(traj.phases, x_deg)
    if t_cut is None:
        return traj
    phases = tuple(Phase(ph.t0_s, ph.p0_deg, ph.v0_deg_s, ph.a_deg_s2,
                         min(ph.duration_s, t_cut - ph.t0_s))
                   for ph in traj.phases if ph.t0_s < t_cut)
    return Trajectory(t_start_s=traj.t_start_s, start_deg=traj.start_deg,
                      target_deg=traj.target_deg, end_deg=x_deg, phases=phases,
                      t_stop_s=t_cut, t_idle_s=t_cut,
                      ended_short=reason if abs(x_deg - traj.target_deg) > _EPS_DEG else None)
