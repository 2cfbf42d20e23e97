"""A simulated CiA 402 positioning drive: a ``canopen.LocalNode`` (SDO server) with the project's
EDS, whose read/write callbacks run the CiA 402 state machine, profile-position moves and homing
on the station :class:`~drivers.base.Clock`, and publish the true table angle to the
:class:`~drivers.sim.world.World`.

It sits on any python-can bus; in CI that is the in-process ``virtual`` interface, with the real
driver (:class:`drivers.cia402.Cia402Stage`) on a second canopen Network on the same channel::

    channel = unique_channel()
    sim = Cia402DriveSim.start(channel, clock=clock, world=world, node_id=5)
    stage = Cia402Stage.open(Cia402Config(node_id=5, counts_per_deg=1000.0), clock=clock,
                             interface="virtual", channel=channel)
    ...
    stage.close(); sim.close()

The state is evaluated lazily: every SDO access (and every World read) computes the drive at
``clock.now()``, so a move finishes in virtual time as the driver's polling loop sleeps.
canopen's notifier thread runs the callbacks; one lock guards the whole drive state.

Model, in encoder counts: ``x`` is the mechanical position (0 at the reference switch, which is
true table angle 0); position actual 0x6064 = x + encoder offset. At power-on the encoder reads 0
at ``power_on_angle_deg``; homing moves to the reference (methods 1..34) or takes the present
position (35, 37) and sets position actual = home offset 0x607C there. Moves are trapezoids
(profile velocity 0x6081, acceleration 0x6083, deceleration 0x6084; quick stop 0x6085). Leaving
OPERATION ENABLED or entering FAULT holds the table where it is (brake). Simplification: a
set-point is always taken at once (as if controlword bit 5, change immediately, were set).

Fault injection (:data:`FAULT_NAMES`, :meth:`Cia402DriveSim.inject`): ``silent`` (drop SDO
requests), ``slow`` (answer late, in real seconds), ``abort`` (abort access to one object),
``fault`` (enter FAULT with an error code, now or at a station time; persistent faults survive a
fault reset), ``stall`` (the next move, or every move, stops short and the following error
faults the drive with 0x8611), ``homing_error`` (statusword bit 13), ``no_ack`` (set-points are
ignored), ``mode_ignored`` (0x6061 does not follow 0x6060), ``limit`` (narrower software
position limits 0x607D; what happens at a limit is the constructor's ``limit_action``: ``clip``
the target and set bit 11, or ``fault`` with 0x8612).

CiA 301 communication:

- NMT: the node sends its boot-up message (0x700 + id, data 0x00) when it joins the bus and
  after every reset, and is then PRE-OPERATIONAL; start (1), stop (2), enter pre-operational
  (128), reset node (129: the drive restarts at power-on values where the table stands, homing
  lost) and reset communication (130: 0x1000-0x1FFF back to power-on values) act on it or on
  all nodes (id 0). SDO is served in PRE-OPERATIONAL and OPERATIONAL, PDOs only in OPERATIONAL,
  nothing but NMT in STOPPED.
- Heartbeat: produced every 0x1017 ms (EDS default 100 ms; 0 stops it) in *real* time, because
  a heartbeat consumer (a master's node guarding, canopen's ``wait_for_heartbeat``) measures
  wall-clock time whatever station clock the drive runs on; data = the NMT state.
- EMCY (0x80 + id): on entering FAULT the CiA 402 error code (0x603F) with the error register
  0x1001; "error reset" (0x0000) when a fault reset clears it; 0x8210 for an RPDO too short for
  its mapping. Not sent in STOPPED.
- PDOs, read from the communication and mapping objects 0x1400/0x1600 (RPDO) and 0x1800/0x1A00
  (TPDO) whenever they change: an RPDO of transmission type 254/255 acts on receipt (every
  mapped object written at once, the controlword last), one of type 0-240 at the next SYNC; a
  TPDO of type 1-240 is sent at every n-th SYNC (0x1005), type 0 at a SYNC when its data
  changed, type 254/255 when its data changed (checked after every write, at every SYNC and
  every ``event_tick_s`` of real time; inhibit time 0x1800:3, event timer 0x1800:5). Faults the
  drive has are in its TPDOs; ``silent`` and ``slow`` act on SYNC and RPDO frames as on SDO
  requests; ``abort`` is SDO only (a PDO cannot be aborted). RTR is not served.
  ``pdo=False`` powers the node on with every PDO invalid (COB-ID bit 31): a drive without a
  PDO mapping, which a master can only reach by SDO.
"""

from __future__ import annotations

import math
import os
import struct
import threading
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

import canopen
from canopen import SdoAbortedError
from canopen.sdo.server import SdoServer

from drivers.base import Clock
from drivers.cia402 import load_drive_od
from drivers.sim.world import World

# Statusword per state (hardware.md §3.4); voltage enabled and remote are added in every state.
_STATE_WORDS = {
    "SWITCH ON DISABLED": 0x40,
    "READY TO SWITCH ON": 0x21,
    "SWITCHED ON": 0x23,
    "OPERATION ENABLED": 0x27,
    "QUICK STOP ACTIVE": 0x07,
    "FAULT": 0x08,
}
_ALWAYS = 0x10 | 0x200  # voltage enabled, remote
_TARGET_REACHED = 0x400
_INTERNAL_LIMIT = 0x800
_ACK = 0x1000  # pp: set-point acknowledge; homing: homing attained
_ERROR = 0x2000  # pp: following error; homing: homing error

PP = 1
HOMING = 6
_MODE_BITS = {PP: 0x01, HOMING: 0x20}  # 0x6502 supported drive modes
_INSTANT_HOMING = (35, 37)  # "current position is home": no motion

ERROR_SENSOR = 0x7300
ERROR_FOLLOWING = 0x8611
ERROR_LIMIT = 0x8612

FAULT_NAMES = ("silent", "slow", "abort", "fault", "stall", "homing_error", "no_ack",
               "mode_ignored", "limit")
"""What :meth:`Cia402DriveSim.inject` accepts."""

_REQUEST_ABORTED = 0x80  # SDO client command specifier of an abort frame

# NMT states (the heartbeat's data byte) and commands (CiA 301).
NMT_INITIALISING = 0x00
NMT_STOPPED = 0x04
NMT_OPERATIONAL = 0x05
NMT_PRE_OPERATIONAL = 0x7F
NMT_STATE_NAMES = {NMT_INITIALISING: "INITIALISING", NMT_STOPPED: "STOPPED",
                   NMT_OPERATIONAL: "OPERATIONAL", NMT_PRE_OPERATIONAL: "PRE-OPERATIONAL"}
_NMT_START, _NMT_STOP, _NMT_PRE_OP, _NMT_RESET_NODE, _NMT_RESET_COMM = 1, 2, 128, 129, 130

EMCY_RESET = 0x0000  # error reset / no error
EMCY_PDO_LENGTH = 0x8210  # PDO not processed due to length error

_COB_INVALID = 1 << 31  # PDO COB-ID bit 31: the PDO does not exist / is not valid
_PDO_COMM_RANGE = range(0x1400, 0x1C00)  # RPDO/TPDO communication and mapping objects
_MAX_PDOS = 4  # the predefined connection set; the EDS defines two of each


def unique_channel(prefix: str = "cia402") -> str:
    """A python-can ``virtual`` channel name no other test or station uses."""
    return f"{prefix}-{uuid.uuid4().hex[:12]}"


@dataclass(frozen=True)
class _Segment:
    """Constant acceleration from ``t0_s``: x(t) = x0 + v0·τ + a·τ²/2 (counts, counts/s,
    counts/s²) for τ in [0, duration_s]."""

    t0_s: float
    x0: float
    v0: float
    a: float
    duration_s: float

    def at(self, t_s: float) -> tuple[float, float]:
        tau = min(max(t_s - self.t0_s, 0.0), self.duration_s)
        return self.x0 + self.v0 * tau + 0.5 * self.a * tau * tau, self.v0 + self.a * tau


@dataclass(frozen=True)
class _Trajectory:
    """Piecewise constant-acceleration motion ending at rest at ``x_end`` (counts)."""

    x_end: float
    segments: tuple[_Segment, ...] = ()

    @property
    def end_s(self) -> float:
        if not self.segments:
            return -math.inf
        last = self.segments[-1]
        return last.t0_s + last.duration_s

    def at(self, t_s: float) -> tuple[float, float]:
        """(position counts, velocity counts/s) at station time ``t_s``."""
        if not self.segments or t_s >= self.end_s:
            return self.x_end, 0.0
        if t_s <= self.segments[0].t0_s:
            return self.segments[0].x0, self.segments[0].v0
        for seg in self.segments:
            if t_s < seg.t0_s + seg.duration_s:
                return seg.at(t_s)
        return self.x_end, 0.0

    @staticmethod
    def hold(x: float) -> _Trajectory:
        return _Trajectory(x_end=x)

    @staticmethod
    def stop(t_s: float, x: float, v: float, dec: float) -> _Trajectory:
        """Decelerate at ``dec`` from (x, v) to rest."""
        if v == 0:
            return _Trajectory.hold(x)
        duration = abs(v) / dec
        seg = _Segment(t_s, x, v, -math.copysign(dec, v), duration)
        return _Trajectory(x_end=seg.at(t_s + duration)[0], segments=(seg,))

    @staticmethod
    def plan(t_s: float, x: float, v: float, target: float, v_max: float, acc: float,
             dec: float) -> _Trajectory:
        """A move from (x, v) at ``t_s`` to rest at ``target``: brake first if moving away or
        too fast to stop in time, then a trapezoid (or triangle) towards the target."""
        segs: list[_Segment] = []
        t = t_s
        d = target - x
        if v != 0 and (v * d < 0 or v * v / (2 * dec) > abs(d)):
            braking = _Trajectory.stop(t, x, v, dec)
            segs.extend(braking.segments)
            t, x, v = braking.end_s, braking.x_end, 0.0
            d = target - x
        if abs(d) < 1e-9:
            return _Trajectory(x_end=target, segments=tuple(segs))
        s = math.copysign(1.0, d)
        dist, u = abs(d), abs(v)
        if u > v_max:  # brake down to the profile velocity first
            duration = (u - v_max) / dec
            seg = _Segment(t, x, s * u, -s * dec, duration)
            segs.append(seg)
            x, _ = seg.at(t + duration)
            t, u = t + duration, v_max
            dist = abs(target - x)
        peak = min(v_max, math.sqrt(max(u * u, (2 * acc * dist + u * u) * dec / (acc + dec))))
        t_acc, d_acc = (peak - u) / acc, (peak * peak - u * u) / (2 * acc)
        t_dec, d_dec = peak / dec, peak * peak / (2 * dec)
        t_cruise = max(0.0, dist - d_acc - d_dec) / peak
        for v0, a, duration in ((s * u, s * acc, t_acc), (s * peak, 0.0, t_cruise),
                                (s * peak, -s * dec, t_dec)):
            if duration > 0:
                seg = _Segment(t, x, v0, a, duration)
                segs.append(seg)
                x, _ = seg.at(t + duration)
                t += duration
        return _Trajectory(x_end=target, segments=tuple(segs))


@dataclass(frozen=True)
class _Motion:
    """A commanded trajectory, optionally blocked at ``stall_x`` (the table stops there while
    the demand runs on)."""

    trajectory: _Trajectory
    stall_x: float | None = None
    direction: float = 0.0

    def demand(self, t_s: float) -> float:
        return self.trajectory.at(t_s)[0]

    def actual(self, t_s: float) -> float:
        x = self.demand(t_s)
        if self.stall_x is None:
            return x
        return min(x, self.stall_x) if self.direction > 0 else max(x, self.stall_x)

    def velocity(self, t_s: float) -> float:
        if self.stall_x is not None and self.actual(t_s) == self.stall_x:
            return 0.0
        return self.trajectory.at(t_s)[1]


@dataclass(frozen=True)
class _PendingFault:
    at_s: float
    code: int
    persistent: bool


class _GatedSdoServer(SdoServer):  # type: ignore[misc]
    """canopen's SDO server behind a gate that may drop or delay requests (fault injection)."""

    def __init__(self, node: canopen.LocalNode, node_id: int,
                 gate: Callable[[bytes], float | None]) -> None:
        # canopen's SdoServer and LocalNode callbacks are unannotated: the ignores below are
        # for that, not for our types.
        super().__init__(0x600 + node_id, 0x580 + node_id, node)  # type: ignore[no-untyped-call]
        self._gate = gate
        self._serve_lock = threading.Lock()
        self._timers: list[threading.Timer] = []
        self._closed = False

    def on_request(self, can_id: int, data: bytearray, timestamp: float) -> None:
        delay_s = self._gate(bytes(data))
        if delay_s is None:
            return
        if delay_s <= 0:
            self._serve(can_id, bytes(data), timestamp)
            return
        timer = threading.Timer(delay_s, self._serve, args=(can_id, bytes(data), timestamp))
        timer.daemon = True
        self._timers = [t for t in self._timers if t.is_alive()] + [timer]
        timer.start()

    def _serve(self, can_id: int, data: bytes, timestamp: float) -> None:
        # Late answers come from timer threads: one request at a time through the server state.
        with self._serve_lock:
            if not self._closed:
                super().on_request(  # type: ignore[no-untyped-call]
                    can_id, bytearray(data), timestamp)

    def close(self) -> None:
        with self._serve_lock:
            self._closed = True
        for timer in self._timers:
            timer.cancel()
        self._timers.clear()


class _SimNode(canopen.LocalNode):  # type: ignore[misc]
    """canopen's local node, except that NMT commands go to ``on_nmt`` (the simulator's own NMT
    state machine, which also produces the heartbeat): canopen's ``NmtSlave`` neither boots up
    again after a reset nor follows 0x1017 in any station clock we choose."""

    def __init__(self, node_id: int, od: canopen.ObjectDictionary,
                 on_nmt: Callable[[int, bytearray, float], None]) -> None:
        super().__init__(node_id, od)
        self._write_callbacks.remove(self.nmt.on_write)
        self._on_nmt = on_nmt

    def associate_network(self, network: canopen.Network) -> None:
        super().associate_network(network)
        network.unsubscribe(0, self.nmt.on_command)
        network.subscribe(0, self._on_nmt)

    def remove_network(self) -> None:
        if self.has_network():
            self.network.unsubscribe(0, self._on_nmt)
            self.network.subscribe(0, self.nmt.on_command)  # what canopen unsubscribes next
        super().remove_network()


@dataclass(frozen=True)
class _PowerOn:
    """What the drive's objects hold at power-on beyond the EDS (see the constructor)."""

    serial_number: int
    limits_deg: tuple[float, float] | None
    pdo: bool
    heartbeat_ms: int | None


@dataclass(frozen=True)
class _Pdo:
    """One valid PDO: its COB-ID, transmission type and mapped (index, subindex, bits)."""

    number: int
    cob_id: int
    trans_type: int
    entries: tuple[tuple[int, int, int], ...]
    inhibit_s: float = 0.0
    event_timer_s: float = 0.0

    @property
    def size(self) -> int:
        """Bytes of data the mapping needs."""
        return (sum(bits for _, _, bits in self.entries) + 7) // 8

    @property
    def event_driven(self) -> bool:
        return self.trans_type >= 254


class Cia402DriveSim:
    """A CiA 402 drive (node ``node_id``) on ``network``, moving on ``clock``.

    - ``counts_per_deg``: encoder counts per degree (only the World and ``limits_deg`` use it;
      the drive itself speaks counts);
    - ``limits_deg``: software position limits 0x607D in degrees of position actual (None keeps
      the EDS defaults); ``limit_action``: what a set-point beyond them does (``clip`` + status
      bit 11, or ``fault`` 0x8612);
    - ``power_on_angle_deg``: true table angle where the encoder reads 0 before homing;
    - ``supported_modes``: modes 0x6060 accepts (others abort 0x06090030); 0x6502 follows;
    - ``serial_number``: 0x1018:4;
    - ``pdo``: power on with the EDS's PDO mapping valid (False: every PDO invalid, SDO only);
    - ``heartbeat_ms``: producer heartbeat time 0x1017 at power-on (None: the EDS's 100 ms);
    - ``event_tick_s``: real seconds between checks of event-driven TPDOs for a change that
      only the passing of time makes (a move's position, target reached).

    ``world`` (optional) gets the true table angle via ``World.attach_table``. The boot-up
    message goes out when the node joins ``network`` (a client must be on the bus by then to
    see it).
    """

    def __init__(self, network: canopen.Network, *, clock: Clock, node_id: int = 5,
                 counts_per_deg: float = 1000.0, world: World | None = None,
                 limits_deg: tuple[float, float] | None = (-180.0, 180.0),
                 limit_action: Literal["clip", "fault"] = "clip",
                 power_on_angle_deg: float = 0.0,
                 supported_modes: tuple[int, ...] = (PP, HOMING), serial_number: int = 1,
                 eds_path: str | os.PathLike[str] | None = None,
                 owns_network: bool = False, pdo: bool = False,
                 heartbeat_ms: int | None = None, event_tick_s: float = 0.005) -> None:
        if not (math.isfinite(counts_per_deg) and counts_per_deg != 0):
            raise ValueError(f"counts_per_deg {counts_per_deg!r}: expected a non-zero number")
        if limit_action not in ("clip", "fault"):
            raise ValueError(f"limit_action {limit_action!r}: expected 'clip' or 'fault'")
        if heartbeat_ms is not None and not 0 <= heartbeat_ms <= 0xFFFF:
            raise ValueError(f"heartbeat_ms {heartbeat_ms!r}: expected 0..65535")
        if not (math.isfinite(event_tick_s) and event_tick_s > 0):
            raise ValueError(f"event_tick_s {event_tick_s!r}: expected a positive number")
        self._clock = clock
        self._network = network
        self._owns_network = owns_network
        self.counts_per_deg = float(counts_per_deg)
        self.limit_action = limit_action
        self._supported = tuple(supported_modes)
        self._lock = threading.RLock()
        self._node = _SimNode(node_id, load_drive_od(node_id, eds_path), self._on_nmt)
        # Swap in the gated server before the node joins the network (that is when canopen
        # subscribes the server to 0x600 + id).
        self._node_id = node_id
        self._server = _GatedSdoServer(self._node, node_id, self._gate)
        self._node.sdo = self._server
        self._node.add_read_callback(self._on_read)  # type: ignore[no-untyped-call]
        self._node.add_write_callback(self._on_write)  # type: ignore[no-untyped-call]
        self._power_on = _PowerOn(serial_number, limits_deg, pdo, heartbeat_ms)

        # Drive state (guarded by _lock).
        self._reset_drive(power_on_angle_deg * self.counts_per_deg)
        self._encoder_offset = -power_on_angle_deg * self.counts_per_deg
        # Injections (guarded by _lock).
        self._pending_fault: _PendingFault | None = None
        self._persistent_fault: int | None = None
        self._silent: int | None = 0  # requests still to drop; None = until cleared
        self._slow_s = 0.0
        self._slow_left: int | None = 0
        self._aborts: dict[int, tuple[int, int | None]] = {}
        self._stall_deg: float | None = None
        self._stall_persistent = False
        self._homing_error_armed = False
        self._homing_error_persistent = False
        self._no_ack = False
        self._mode_ignored = False
        self.requests_dropped = 0
        """SDO requests, SYNC and RPDO frames the ``silent`` injection swallowed."""
        self.sdo_requests = 0
        """SDO request frames received (abort frames from the client not counted)."""
        self.emcy_sent: list[int] = []
        """Error codes of the EMCY messages sent, in order."""
        # Communication state (guarded by _lock).
        self._nmt = NMT_INITIALISING
        self._heartbeat: Any = None  # canopen PeriodicMessageTask while producing
        self._sync_cob_id = 0x80
        self._rpdos: dict[int, _Pdo] = {}  # by COB-ID
        self._tpdos: list[_Pdo] = []
        self._pdo_dirty = True
        self._rpdo_pending: dict[int, bytes] = {}  # synchronous RPDOs waiting for a SYNC
        self._sync_counts: dict[int, int] = {}  # TPDO number -> SYNCs since it was sent
        self._tpdo_last: dict[int, tuple[bytes, float]] = {}  # number -> (data, real time sent)
        self._event_tick_s = float(event_tick_s)
        self._ticker: threading.Thread | None = None
        self._closing = threading.Event()
        self._closed = False

        self._power_on_store(application=True)
        if 0x1005 in self._node.object_dictionary:
            self._sync_cob_id = self._param(0x1005) & 0x7FF
        network.add_node(self._node)
        network.subscribe(self._sync_cob_id, self._on_sync)
        if world is not None:
            world.attach_table(self.true_angle_deg)
        with self._lock:
            self._boot()

    @classmethod
    def start(cls, channel: str, *, clock: Clock, interface: str = "virtual",
              notifier_cycle_s: float = 0.05, **kwargs: Any) -> Cia402DriveSim:
        """A drive on its own Network on ``interface``/``channel`` (closed by :meth:`close`);
        ``kwargs`` go to the constructor. ``notifier_cycle_s`` (real seconds) bounds how long
        ``close()`` waits for python-can's receive thread."""
        network = canopen.Network()
        network.NOTIFIER_CYCLE = notifier_cycle_s
        network.connect(interface=interface, channel=channel)
        try:
            return cls(network, clock=clock, owns_network=True, **kwargs)
        except BaseException:
            network.disconnect()
            raise

    def close(self) -> None:
        """Stop answering and leave the bus (disconnect the network if the sim opened it)."""
        if self._closed:
            return
        self._closed = True
        self._closing.set()
        with self._lock:
            self._stop_heartbeat()
            self._subscribe_rpdos({})
        self._server.close()
        if self._ticker is not None:
            self._ticker.join(timeout=1.0)
        self._network.unsubscribe(self._sync_cob_id, self._on_sync)
        if self._owns_network:
            self._network.disconnect()
        elif self._network.get(self._node_id) is self._node:
            del self._network[self._node_id]

    # --- observation (for tests and the simulated station) -------------------------------------

    @property
    def node_id(self) -> int:
        return self._node_id

    @property
    def nmt_state(self) -> str:
        """The NMT state: ``PRE-OPERATIONAL``, ``OPERATIONAL``, ``STOPPED``."""
        with self._lock:
            return NMT_STATE_NAMES[self._nmt]

    @property
    def state(self) -> str:
        """CiA 402 state at the clock's present time."""
        with self._lock:
            self._update(self._clock.now())
            return self._state

    @property
    def error_code(self) -> int:
        with self._lock:
            self._update(self._clock.now())
            return self._error_code

    def true_angle_deg(self, t_s: float | None = None) -> float:
        """True table angle in degrees at station time ``t_s`` (default now): the World's
        angle source."""
        with self._lock:
            t = self._clock.now() if t_s is None else t_s
            return self._actual_x(t) / self.counts_per_deg

    def position_actual_counts(self) -> int:
        """What 0x6064 reads now."""
        with self._lock:
            now = self._clock.now()
            self._update(now)
            return self._position_actual(now)

    # --- fault injection -----------------------------------------------------------------------

    def inject(self, name: str, **params: Any) -> None:
        """Inject the fault ``name`` (one of :data:`FAULT_NAMES`) with the keyword parameters of
        the matching ``inject_<name>`` method (``limit`` → :meth:`set_limits_deg`)."""
        methods: dict[str, Callable[..., None]] = {
            "silent": self.inject_silent, "slow": self.inject_slow, "abort": self.inject_abort,
            "fault": self.inject_fault, "stall": self.inject_stall,
            "homing_error": self.inject_homing_error, "no_ack": self.inject_no_ack,
            "mode_ignored": self.inject_mode_ignored, "limit": self.set_limits_deg,
        }
        if name not in methods:
            raise ValueError(f"unknown drive fault {name!r}; known: {', '.join(FAULT_NAMES)}")
        methods[name](**params)

    def inject_silent(self, requests: int | None = None) -> None:
        """Drop the next ``requests`` SDO requests (None: all, until :meth:`clear_injections`).
        Abort frames from the client are dropped too but not counted: they need no answer."""
        with self._lock:
            self._silent = requests

    def inject_slow(self, delay_s: float, requests: int | None = None) -> None:
        """Answer the next ``requests`` SDO requests (None: all) ``delay_s`` *real* seconds late
        (the bus is real I/O; a delay beyond the client's timeout looks like silence, and the late
        answer is stale)."""
        with self._lock:
            self._slow_s = float(delay_s)
            self._slow_left = requests

    def inject_abort(self, index: int, code: int = 0x06060000, requests: int | None = None) -> None:
        """Abort the next ``requests`` SDO accesses to ``index`` (None: all) with ``code``
        (default 0x06060000, access failed due to a hardware error)."""
        with self._lock:
            self._aborts[index] = (code, requests)

    def inject_fault(self, error_code: int = ERROR_SENSOR, *, at_s: float | None = None,
                     persistent: bool = False) -> None:
        """Enter FAULT with 0x603F = ``error_code`` now, or at station time ``at_s`` (e.g. in the
        middle of a move). A ``persistent`` fault stays through fault resets until
        :meth:`clear_injections`; a transient one is cleared by the first reset."""
        with self._lock:
            now = self._clock.now()
            pending = _PendingFault(now if at_s is None else at_s, error_code, persistent)
            self._pending_fault = pending
            self._update(now)

    def inject_stall(self, after_deg: float = 1.0, *, persistent: bool = False) -> None:
        """The next move (every move if ``persistent``) is blocked ``after_deg`` degrees from its
        start; once the following error exceeds the window 0x6065 the drive faults with 0x8611."""
        with self._lock:
            self._stall_deg = abs(float(after_deg))
            self._stall_persistent = persistent

    def inject_homing_error(self, *, persistent: bool = False) -> None:
        """The next homing (every homing if ``persistent``) stops half-way with statusword bit 13
        (homing error) instead of attaining home."""
        with self._lock:
            self._homing_error_armed = True
            self._homing_error_persistent = persistent

    def inject_no_ack(self) -> None:
        """Ignore new set-points: no acknowledge, no motion (until :meth:`clear_injections`)."""
        with self._lock:
            self._no_ack = True

    def inject_mode_ignored(self) -> None:
        """Take writes to 0x6060 without an abort but keep the mode (0x6061 does not follow),
        until :meth:`clear_injections`."""
        with self._lock:
            self._mode_ignored = True

    def set_limits_deg(self, min_deg: float, max_deg: float) -> None:
        """Software position limits 0x607D, in degrees of position actual."""
        with self._lock:
            self._store_limits(min_deg, max_deg)

    def clear_injections(self) -> None:
        """Back to a healthy drive (a FAULT already entered stays until a fault reset)."""
        with self._lock:
            self._pending_fault = None
            self._persistent_fault = None
            self._silent = 0
            self._slow_s, self._slow_left = 0.0, 0
            self._aborts.clear()
            self._stall_deg = None
            self._stall_persistent = False
            self._homing_error_armed = False
            self._homing_error_persistent = False
            self._no_ack = False
            self._mode_ignored = False

    # --- SDO plumbing --------------------------------------------------------------------------

    def _gate(self, request: bytes, *, sdo: bool = True) -> float | None:
        """None drops the request (an SDO request, or a SYNC or RPDO frame with ``sdo``
        False), otherwise the delay (real seconds) before serving it."""
        with self._lock:
            counted = not sdo or (bool(request) and request[0] & 0xE0 != _REQUEST_ABORTED)
            if sdo and counted:
                self.sdo_requests += 1
            if sdo and self._nmt == NMT_STOPPED:
                return None  # CiA 301: no SDO in STOPPED (not a fault injection: not counted)
            if self._silent is None or self._silent > 0:
                if counted and self._silent is not None:
                    self._silent -= 1
                self.requests_dropped += 1
                return None
            if self._slow_s > 0 and (self._slow_left is None or self._slow_left > 0):
                if counted and self._slow_left is not None:
                    self._slow_left -= 1
                return self._slow_s
            return 0.0

    def _check_abort(self, index: int) -> None:
        entry = self._aborts.get(index)
        if entry is None:
            return
        code, left = entry
        if left is not None:
            if left <= 1:
                del self._aborts[index]
            else:
                self._aborts[index] = (code, left - 1)
        raise SdoAbortedError(code)

    def _on_read(self, index: int, subindex: int, od: Any) -> int | None:
        with self._lock:
            self._check_abort(index)
            now = self._clock.now()
            self._update(now)
            return self._model_value(index, now)

    def _model_value(self, index: int, now: float) -> int | None:
        """The value of an object the drive model computes (None: the stored one applies)."""
        if index == 0x6041:
            return self._statusword(now)
        if index == 0x6040:
            return self._cw
        if index == 0x6061:
            return self._mode
        if index == 0x6064:
            return self._position_actual(now)
        if index == 0x6062:
            return round(self._motion.demand(now) + self._encoder_offset)
        if index == 0x60F4:
            return round(self._motion.demand(now) - self._actual_x(now))
        if index == 0x603F:
            return self._error_code
        if index == 0x1001:
            return self._error_register()
        return None

    def _on_write(self, index: int, subindex: int, od: Any, data: bytes) -> None:
        value = od.decode_raw(data)
        with self._lock:
            self._check_abort(index)
            now = self._clock.now()
            self._update(now)
            self._write_model(index, subindex, value, now)
            if index == 0x1017:
                self._start_heartbeat(int(value))
            elif index in _PDO_COMM_RANGE or index == 0x1005:
                self._pdo_dirty = True  # the new value is stored after this callback
            else:
                self._send_changed_tpdos()

    def _write_model(self, index: int, subindex: int, value: Any, now: float) -> None:
        """What a write of ``value`` does to the drive (SDO and RPDO alike)."""
        if index == 0x6040:
            self._on_controlword(int(value), now)
        elif index == 0x6060:
            if int(value) not in self._supported:
                raise SdoAbortedError(0x06090030)  # value range of parameter exceeded
            if not self._mode_ignored:
                self._mode = int(value)
        elif index == 0x6098 and int(value) not in (*range(1, 35), *_INSTANT_HOMING):
            raise SdoAbortedError(0x06090030)

    # --- NMT, heartbeat, EMCY ------------------------------------------------------------------

    def _power_on_store(self, *, application: bool) -> None:
        """The object values that differ from the EDS at power-on: all of them (``application``)
        or the communication objects 0x1000-0x1FFF only (reset communication)."""
        store = self._node.data_store
        for index in [i for i in store if application or 0x1000 <= i <= 0x1FFF]:
            del store[index]
        settings = self._power_on
        store.setdefault(0x1018, {})[4] = struct.pack("<I", settings.serial_number & 0xFFFFFFFF)
        if settings.heartbeat_ms is not None:
            store.setdefault(0x1017, {})[0] = struct.pack("<H", settings.heartbeat_ms)
        if not settings.pdo:
            od = self._node.object_dictionary
            for base in (0x1400, 0x1800):
                for index in range(base, base + _MAX_PDOS):
                    if index in od:
                        cob = self._param(index, 1)
                        store.setdefault(index, {})[1] = struct.pack("<I", cob | _COB_INVALID)
        if application:
            modes = sum(_MODE_BITS.get(m, 0) for m in self._supported)
            store.setdefault(0x6502, {})[0] = struct.pack("<I", modes)
            if settings.limits_deg is not None:
                self._store_limits(*settings.limits_deg)
        self._pdo_dirty = True

    def _reset_drive(self, x: float) -> None:
        """The drive model at power-on, the table at ``x`` counts (the encoder reads 0 there)."""
        self._state = "SWITCH ON DISABLED"
        self._cw = 0
        self._mode = 0
        self._error_code = 0
        self._encoder_offset = -x
        self._motion = _Motion(_Trajectory.hold(x))
        self._target_x = x
        self._ack = False
        self._halted = False
        self._internal_limit = False
        self._homing_active = False
        self._homing_attained = False
        self._homing_error = False

    def _boot(self) -> None:
        """Boot-up message, then PRE-OPERATIONAL with the heartbeat of 0x1017."""
        self._nmt = NMT_INITIALISING
        self._tpdo_last.clear()
        self._sync_counts.clear()
        self._rpdo_pending.clear()
        self._refresh_pdos()
        self._network.send_message(0x700 + self._node_id, bytes([NMT_INITIALISING]))
        self._nmt = NMT_PRE_OPERATIONAL
        self._start_heartbeat(self._param(0x1017))

    def _on_nmt(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if len(data) < 2 or data[1] not in (0, self._node_id):
            return
        command = data[0]
        with self._lock:
            if self._closed:
                return
            if command == _NMT_START:
                self._set_nmt(NMT_OPERATIONAL)
            elif command == _NMT_STOP:
                self._set_nmt(NMT_STOPPED)
            elif command == _NMT_PRE_OP:
                self._set_nmt(NMT_PRE_OPERATIONAL)
            elif command in (_NMT_RESET_NODE, _NMT_RESET_COMM):
                self._stop_heartbeat()
                if command == _NMT_RESET_NODE:
                    self._reset_drive(self._motion.actual(self._clock.now()))
                    self._pending_fault = None
                self._power_on_store(application=command == _NMT_RESET_NODE)
                self._boot()

    def _set_nmt(self, state: int) -> None:
        previous, self._nmt = self._nmt, state
        if self._heartbeat is not None:
            self._heartbeat.update(bytes([state]))
        if state == NMT_OPERATIONAL and previous != NMT_OPERATIONAL:
            self._tpdo_last.clear()  # event-driven TPDOs go out once on entering OPERATIONAL
            self._sync_counts.clear()
            self._refresh_pdos()
            self._update(self._clock.now())
            self._send_changed_tpdos()

    def _start_heartbeat(self, period_ms: int) -> None:
        self._stop_heartbeat()
        if period_ms > 0 and not self._closed:
            self._heartbeat = self._network.send_periodic(
                0x700 + self._node_id, bytes([self._nmt]), period_ms / 1000.0)

    def _stop_heartbeat(self) -> None:
        if self._heartbeat is not None:
            self._heartbeat.stop()
            self._heartbeat = None

    def _error_register(self) -> int:
        """0x1001 (CiA 301): generic, plus the class of the error code."""
        if self._state != "FAULT":
            return 0x00
        code = self._error_code
        classes = {0x2: 0x02, 0x3: 0x04, 0x4: 0x08, 0x8: 0x20, 0xF: 0x80}
        return 0x01 | classes.get(code >> 12, 0)

    def _emcy(self, code: int) -> None:
        if self._nmt == NMT_STOPPED or self._closed:
            return
        self.emcy_sent.append(code)
        self._network.send_message(0x80 + self._node_id,
                                   struct.pack("<HB5x", code, self._error_register()))

    # --- PDOs ----------------------------------------------------------------------------------

    def _refresh_pdos(self) -> None:
        """Re-read the PDO communication and mapping objects if any was written."""
        if not self._pdo_dirty:
            return
        self._pdo_dirty = False
        od = self._node.object_dictionary
        rpdos: dict[int, _Pdo] = {}
        tpdos: list[_Pdo] = []
        for base, found in ((0x1400, "r"), (0x1800, "t")):
            for n in range(_MAX_PDOS):
                index = base + n
                if index not in od or base + 0x200 + n not in od:
                    continue
                cob = self._param(index, 1)
                if cob & _COB_INVALID:
                    continue
                entries = []
                for sub in range(1, self._param(base + 0x200 + n, 0) + 1):
                    entry = self._param(base + 0x200 + n, sub)
                    if entry >> 16 and entry & 0xFF:
                        entries.append((entry >> 16, (entry >> 8) & 0xFF, entry & 0xFF))
                has = od.get_variable
                inhibit = self._param(index, 3) / 10000.0 if has(index, 3) else 0.0
                timer = self._param(index, 5) / 1000.0 if has(index, 5) else 0.0
                pdo = _Pdo(n + 1, cob & 0x7FF, self._param(index, 2), tuple(entries),
                           inhibit, timer)
                if found == "r":
                    rpdos[pdo.cob_id] = pdo
                else:
                    tpdos.append(pdo)
        self._subscribe_rpdos(rpdos)
        self._tpdos = tpdos
        if any(p.event_driven for p in tpdos) and self._ticker is None and not self._closed:
            self._ticker = threading.Thread(target=self._tick, name=f"cia402-sim-{self._node_id}",
                                            daemon=True)
            self._ticker.start()

    def _subscribe_rpdos(self, rpdos: dict[int, _Pdo]) -> None:
        for cob_id in self._rpdos:
            if cob_id not in rpdos:
                self._network.unsubscribe(cob_id, self._on_rpdo)
        for cob_id in rpdos:
            if cob_id not in self._rpdos:
                self._network.subscribe(cob_id, self._on_rpdo)
        self._rpdos = rpdos

    def _on_rpdo(self, can_id: int, data: bytearray, timestamp: float) -> None:
        self._gated(self._rpdo, can_id, bytes(data))

    def _on_sync(self, can_id: int, data: bytearray, timestamp: float) -> None:
        self._gated(self._sync, can_id, bytes(data))

    def _gated(self, handler: Callable[[int, bytes], None], can_id: int, data: bytes) -> None:
        """Run ``handler`` now, later (``slow``) or never (``silent``), as an SDO request."""
        delay_s = self._gate(data, sdo=False)
        if delay_s is None:
            return
        if delay_s <= 0:
            handler(can_id, data)
            return
        timer = threading.Timer(delay_s, handler, args=(can_id, data))
        timer.daemon = True
        timer.start()

    def _rpdo(self, can_id: int, data: bytes) -> None:
        with self._lock:
            if self._closed:
                return
            self._refresh_pdos()
            pdo = self._rpdos.get(can_id)
            if pdo is None or self._nmt != NMT_OPERATIONAL:
                return
            if len(data) < pdo.size:
                self._emcy(EMCY_PDO_LENGTH)
                return
            if pdo.trans_type <= 240:
                self._rpdo_pending[can_id] = data  # acts at the next SYNC
                return
            self._apply_rpdo(pdo, data)
            self._send_changed_tpdos()

    def _apply_rpdo(self, pdo: _Pdo, data: bytes) -> None:
        """Write every mapped object, the controlword last: a set-point's target and mode must
        be in place when its controlword edge is seen, as on a drive that takes the frame
        whole."""
        now = self._clock.now()
        self._update(now)
        items: list[tuple[int, int, bytes]] = []
        offset = 0
        for index, subindex, bits in pdo.entries:
            items.append((index, subindex, data[offset // 8:(offset + bits) // 8]))
            offset += bits
        items.sort(key=lambda item: item[0] == 0x6040)
        od = self._node.object_dictionary
        for index, subindex, raw in items:
            var = od.get_variable(index, subindex)
            if var is None:
                continue
            try:
                self._write_model(index, subindex, var.decode_raw(raw), now)
            except SdoAbortedError:
                continue  # a PDO has no answer: the value is not taken (0x6061 shows it)
            self._node.data_store.setdefault(index, {})[subindex] = bytes(raw)

    def _sync(self, can_id: int, data: bytes) -> None:
        with self._lock:
            if self._closed:
                return
            self._refresh_pdos()
            if self._nmt != NMT_OPERATIONAL:
                return
            for cob_id, frame in list(self._rpdo_pending.items()):
                pdo = self._rpdos.get(cob_id)
                if pdo is not None:
                    self._apply_rpdo(pdo, frame)
            self._rpdo_pending.clear()
            now = self._clock.now()
            self._update(now)
            for pdo in self._tpdos:
                if pdo.event_driven:
                    continue
                frame = self._tpdo_data(pdo, now)
                if pdo.trans_type == 0:
                    if self._tpdo_last.get(pdo.number, (b"", 0.0))[0] != frame:
                        self._send_tpdo(pdo, frame)
                    continue
                count = self._sync_counts.get(pdo.number, 0) + 1
                if count >= pdo.trans_type:
                    count = 0
                    self._send_tpdo(pdo, frame)
                self._sync_counts[pdo.number] = count
            self._send_changed_tpdos()

    def _tpdo_data(self, pdo: _Pdo, now: float) -> bytes:
        od = self._node.object_dictionary
        data = b""
        for index, subindex, bits in pdo.entries:
            var = od.get_variable(index, subindex)
            if var is None:
                data += bytes(bits // 8)
                continue
            value = self._model_value(index, now)
            raw = (var.encode_raw(value) if value is not None
                   else self._node.data_store.get(index, {}).get(subindex))
            if raw is None:
                fallback = var.value if var.value is not None else var.default
                raw = var.encode_raw(fallback) if fallback is not None else bytes(bits // 8)
            data += bytes(raw)[:bits // 8]
        return data

    def _send_tpdo(self, pdo: _Pdo, data: bytes) -> None:
        self._tpdo_last[pdo.number] = (data, time.monotonic())
        self._network.send_message(pdo.cob_id, data)

    def _send_changed_tpdos(self) -> None:
        """Event-driven TPDOs whose data changed (inhibit time permitting), or whose event
        timer ran out."""
        if self._nmt != NMT_OPERATIONAL or self._closed:
            return
        now = self._clock.now()
        wall = time.monotonic()
        for pdo in self._tpdos:
            if not pdo.event_driven:
                continue
            data = self._tpdo_data(pdo, now)
            last = self._tpdo_last.get(pdo.number)
            if last is None:
                self._send_tpdo(pdo, data)
                continue
            since = wall - last[1]
            if (data != last[0] and since >= pdo.inhibit_s) or (
                    pdo.event_timer_s > 0 and since >= pdo.event_timer_s):
                self._send_tpdo(pdo, data)

    def _tick(self) -> None:
        """Time changes an event-driven TPDO's data too (a move's position): look every tick."""
        while not self._closing.wait(self._event_tick_s):
            with self._lock:
                if self._nmt == NMT_OPERATIONAL and not self._closed:
                    self._update(self._clock.now())
                    self._send_changed_tpdos()

    # --- the drive -----------------------------------------------------------------------------

    def _param(self, index: int, subindex: int = 0) -> int:
        raw = self._node.data_store.get(index, {}).get(subindex)
        var = self._node.object_dictionary.get_variable(index, subindex)
        assert var is not None  # the EDS defines every object the model reads
        value = var.decode_raw(raw) if raw is not None else (
            var.value if var.value is not None else var.default)
        if not isinstance(value, int):
            raise TypeError(f"0x{index:04X}:{subindex:02X} = {value!r}: not an integer")
        return value

    def _store_limits(self, min_deg: float, max_deg: float) -> None:
        cpd = self.counts_per_deg
        lo, hi = sorted((round(min_deg * cpd), round(max_deg * cpd)))
        store = self._node.data_store.setdefault(0x607D, {})
        store[1] = struct.pack("<i", lo)
        store[2] = struct.pack("<i", hi)

    def _actual_x(self, t_s: float) -> float:
        pending = self._pending_fault
        if pending is not None and pending.at_s < t_s:
            t_s = pending.at_s  # the fault has happened by then, even if nobody looked yet
        return self._motion.actual(t_s)

    def _position_actual(self, t_s: float) -> int:
        return round(self._actual_x(t_s) + self._encoder_offset)

    def _accel(self) -> tuple[float, float, float]:
        v_max = float(self._param(0x6081))
        acc = float(max(1, self._param(0x6083)))
        dec = float(max(1, self._param(0x6084)))
        return v_max, acc, dec

    def _update(self, now: float) -> None:
        """Bring the drive up to ``now``: due faults, following-error faults, homing done."""
        pending = self._pending_fault
        if pending is not None and pending.at_s <= now:
            self._pending_fault = None
            if pending.persistent:
                self._persistent_fault = pending.code
            self._enter_fault(pending.code, pending.at_s)
        if self._state == "OPERATION ENABLED" and self._motion.stall_x is not None:
            following = abs(self._motion.demand(now) - self._motion.actual(now))
            if following > self._param(0x6065):
                self._enter_fault(ERROR_FOLLOWING, now)
        if self._homing_active and now >= self._motion.trajectory.end_s:
            self._homing_active = False
            if self._homing_error_armed:
                self._homing_error = True
                self._homing_error_armed = self._homing_error_persistent
            else:
                self._homing_attained = True
                # The reference is x = 0: position actual reads the home offset there.
                self._encoder_offset = self._param(0x607C) - 0.0

    def _enter_fault(self, code: int, t_s: float) -> None:
        self._motion = _Motion(_Trajectory.hold(self._motion.actual(t_s)))
        self._state = "FAULT"
        self._error_code = code
        self._ack = False
        self._homing_active = False
        self._emcy(code)

    def _freeze(self, now: float) -> None:
        """Power stage off: the brake holds the table where it is."""
        self._motion = _Motion(_Trajectory.hold(self._motion.actual(now)))
        self._target_x = self._motion.trajectory.x_end
        self._homing_active = False

    def _brake(self, now: float, dec: float) -> None:
        """Decelerate to rest (halt, quick stop, interrupted homing); the stop point becomes the
        target, so target reached means "at rest" afterwards."""
        x, v = self._motion.actual(now), self._motion.velocity(now)
        self._motion = _Motion(_Trajectory.stop(now, x, v, dec))
        self._target_x = self._motion.trajectory.x_end
        self._homing_active = False

    def _statusword(self, now: float) -> int:
        sw = _STATE_WORDS[self._state] | _ALWAYS
        at_rest = self._motion.velocity(now) == 0.0 and now >= self._motion.trajectory.end_s
        if self._mode == HOMING:
            if not self._homing_active and at_rest:
                sw |= _TARGET_REACHED
            if self._homing_attained:
                sw |= _ACK
            if self._homing_error:
                sw |= _ERROR
            return sw
        if self._mode != PP:
            return sw  # no mode, or one this drive does not model: no mode-specific bits
        actual = self._motion.actual(now)
        if at_rest and abs(actual - self._target_x) <= self._param(0x6067):
            sw |= _TARGET_REACHED
        if self._ack:
            sw |= _ACK
        if self._internal_limit:
            sw |= _INTERNAL_LIMIT
        if abs(self._motion.demand(now) - actual) > self._param(0x6065):
            sw |= _ERROR
        return sw

    def _on_controlword(self, cw: int, now: float) -> None:
        previous, self._cw = self._cw, cw
        rising = cw & ~previous
        falling = previous & ~cw
        state = self._state
        if state == "FAULT":
            if rising & 0x80:  # fault reset
                if self._persistent_fault is not None:
                    self._error_code = self._persistent_fault  # the cause is still there
                else:
                    self._state = "SWITCH ON DISABLED"
                    self._error_code = 0
                    self._emcy(EMCY_RESET)
            return
        if cw & 0x82 == 0:  # disable voltage
            if state != "SWITCH ON DISABLED":
                self._freeze(now)
            self._state = "SWITCH ON DISABLED"
        elif cw & 0x86 == 0x02:  # quick stop
            if state == "OPERATION ENABLED":
                self._brake(now, float(max(1, self._param(0x6085))))
                self._state = "QUICK STOP ACTIVE"
            elif state in ("READY TO SWITCH ON", "SWITCHED ON"):
                self._state = "SWITCH ON DISABLED"
        elif cw & 0x87 == 0x06:  # shutdown
            if state in ("SWITCH ON DISABLED", "SWITCHED ON", "OPERATION ENABLED"):
                if state == "OPERATION ENABLED":
                    self._freeze(now)
                self._state = "READY TO SWITCH ON"
        elif cw & 0x8F == 0x07:  # switch on (from OPERATION ENABLED: disable operation)
            if state == "READY TO SWITCH ON":
                self._state = "SWITCHED ON"
            elif state == "OPERATION ENABLED":
                self._freeze(now)
                self._state = "SWITCHED ON"
        elif cw & 0x8F == 0x0F:  # enable operation
            if state in ("SWITCHED ON", "QUICK STOP ACTIVE"):
                # Enabling never moves the table: the target becomes where it stands.
                self._target_x = self._motion.trajectory.x_end
                self._halted = bool(cw & 0x100)
                self._state = "OPERATION ENABLED"
            elif state == "OPERATION ENABLED":
                self._operate(cw, rising, falling, now)

    def _operate(self, cw: int, rising: int, falling: int, now: float) -> None:
        """Mode-specific controlword bits while OPERATION ENABLED."""
        if rising & 0x100:  # halt
            self._halted = True
            self._brake(now, self._accel()[2])
        elif falling & 0x100:
            self._halted = False
        if self._mode == PP:
            if falling & 0x10:
                self._ack = False
            if rising & 0x10 and not self._halted and not self._no_ack:
                self._new_setpoint(now)
        elif self._mode == HOMING:
            if rising & 0x10 and not self._halted:
                self._start_homing(now)
            elif falling & 0x10 and self._homing_active:  # 1 -> 0 interrupts homing
                self._brake(now, self._accel()[2])

    def _new_setpoint(self, now: float) -> None:
        target_actual = self._param(0x607A)
        lo, hi = self._param(0x607D, 1), self._param(0x607D, 2)
        self._internal_limit = False
        if lo < hi and not lo <= target_actual <= hi:
            if self.limit_action == "fault":
                self._enter_fault(ERROR_LIMIT, now)
                return
            target_actual = min(max(target_actual, lo), hi)
            self._internal_limit = True
        self._ack = True
        x = self._motion.actual(now)
        v = self._motion.velocity(now)
        target_x = target_actual - self._encoder_offset
        v_max, acc, dec = self._accel()
        if v_max <= 0:  # no profile velocity: the set-point is taken but nothing moves
            trajectory = _Trajectory.hold(x)
        else:
            trajectory = _Trajectory.plan(now, x, v, target_x, v_max, acc, dec)
        direction = math.copysign(1.0, target_x - x) if target_x != x else 0.0
        stall_x = None
        if self._stall_deg is not None and direction != 0:
            stall_x = x + direction * self._stall_deg * abs(self.counts_per_deg)
            if not self._stall_persistent:
                self._stall_deg = None
        self._target_x = target_x
        self._motion = _Motion(trajectory, stall_x, direction)

    def _start_homing(self, now: float) -> None:
        self._homing_attained = False
        self._homing_error = False
        method = self._param(0x6098)
        x = self._motion.actual(now)
        if method in _INSTANT_HOMING:
            self._motion = _Motion(_Trajectory.hold(x))
            self._target_x = x
            if self._homing_error_armed:
                self._homing_error = True
                self._homing_error_armed = self._homing_error_persistent
            else:
                self._homing_attained = True
                self._encoder_offset = self._param(0x607C) - x
            return
        speed = float(max(1, self._param(0x6099, 1)))
        acc = float(max(1, self._param(0x609A)))
        goal = x / 2 if self._homing_error_armed else 0.0  # a failing search gives up half-way
        self._motion = _Motion(_Trajectory.plan(now, x, self._motion.velocity(now), goal, speed,
                                                acc, acc))
        self._target_x = goal
        self._homing_active = True
