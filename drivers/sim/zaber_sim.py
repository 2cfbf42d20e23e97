"""A Zaber ASCII rotary stage simulator (one device, one axis) with fault injection.

It implements :class:`drivers.sim.serial_transport.LineDevice`, so it runs behind a pty
(:class:`~drivers.sim.serial_transport.PtyServer`) or as ``simserial://NAME``
(``REGISTRY.add(name, sim)``), and the real :class:`drivers.zaber.ZaberAsciiStage` talks to it
unchanged. Motion follows :class:`drivers.sim.stage_motion.StageMotion` on the shared clock, and
the true angle is published to the :class:`~drivers.sim.world.World`.

Grammar (reference/hardware.md §1.2): device addressing (device 0 = every device; this one
answers with its own address), axis 0 = the device, axis 1 = the stage, any other axis →
``RJ ... BADAXIS``; message ids echoed as written (``/1 0 01 get pos`` → ``@01 0 01 ...``, the
zero-padded form Zaber's own library sends); a command's LRC verified (a bad one is dropped
silently, as the device does) and replies carrying an LRC when the command did, or always with
``comm.checksum 1`` [M]. Unknown commands and settings → ``RJ IDLE -- BADCOMMAND`` [R]; bad
values, or a target beyond the limits → ``BADDATA`` [M].

Commands: the empty status poll, ``home``, ``move abs|rel <int>``, ``move min|max``,
``move vel <int>`` (runs at that speed, in ``maxspeed`` units, towards the limit in its
direction and stops there; ``move vel 0`` is a stop), ``stop``, ``estop``,
``warnings [clear]``, ``get <setting>...`` (up to ``get.settings.max`` settings, one value
each, in the order asked, ``NA`` for one the axis lacks; FW 7.x) and
``set <setting> <value>``.

Settings (:data:`DEVICE_SETTINGS`, :data:`AXIS_SETTINGS`), the FW 7.x names a device reports
when Zaber's own library detects it and moves an axis in native units. Device settings are
read on axis 0 only (another axis → ``RJ ... DEVICEONLY`` [M]); axis settings read on axis 0
answer one value per axis (one here) and a ``set`` on axis 0 sets every axis [M]. Read-only
settings refuse ``set`` with ``BADCOMMAND`` [M]. Units are the device's native ones:
positions and limits in microsteps, ``maxspeed`` and ``move vel`` in microsteps/s × 1.6384,
``accel`` in microsteps/s² × 1.6384 / 10000 [M], ``system.current`` in A, ``system.voltage``
in V. ``encoder.pos`` exists only on a device built with an encoder (``has_encoder``). The
identity values (device id, serial numbers, build number, packet sizes) are illustrative,
not a real product's.

Before homing ``WR`` is active and the position counter counts from where the stage was at power
on (``power_on_deg``); homing runs to the home sensor at true 0° and zeroes the counter.
FIXME(open point, hardware.md §1.2/§7): this simulator rejects moves while ``WR`` is active
with ``RJ ... BADDATA``; confirm the FW7 behaviour on hardware.

Faults (:data:`FAULTS`, injected with :meth:`ZaberSimulator.inject` or ``--fault`` of
``harness simulate``): each applies to the next ``count`` replies (or moves, for ``stall`` and
``limit_switch``), or persistently with ``count=None``.
"""

from __future__ import annotations

import collections
import threading
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

from drivers.base import Clock
from drivers.errors import ProtocolError
from drivers.sim.serial_transport import Reply
from drivers.sim.stage_motion import StageMotion, Trajectory
from drivers.sim.world import World
from drivers.zaber_codec import (
    Alert,
    Command,
    Response,
    encode_line,
    format_warnings,
    highest_flag,
    parse_command,
)

#: Microstep size of the simulated stage, degrees [M]: an illustrative rotary-stage value
#: (1/4266.67°); the station configuration holds the real stage's.
DEFAULT_DEG_PER_STEP = 0.000234375
#: FW6/FW7 speed unit [M]: ``maxspeed`` data = microsteps per second × 1.6384.
SPEED_UNITS_PER_STEP_S = 1.6384

#: Fault names and what each does to the next ``count`` replies (or moves).
FAULTS: dict[str, str] = {
    "drop": "the reply is lost (the command is executed)",
    "lost_command": "the command is lost: neither executed nor answered",
    "corrupt": "one byte of the reply is flipped (the LRC no longer matches)",
    "bad_checksum": "the reply carries a wrong LRC",
    "truncate": "the reply stops halfway, without its CRLF",
    "slow": "the reply comes delay_s (wall-clock) late",
    "flag": "warning flag `flag` is active (an F* flag halts motion and blocks moves)",
    "stall": "the move stalls at `fraction` of its way and stops (flag FS, or WS)",
    "limit_switch": "the move trips a limit switch at `fraction` of its way (flag FE, or WL)",
}
_REPLY_FAULTS = ("lost_command", "drop", "corrupt", "bad_checksum", "truncate", "slow")
_MOVE_FAULTS = ("stall", "limit_switch")
_DEFAULT_FLAG = {"stall": "FS", "limit_switch": "FE"}
#: Flags that a movement command or ``warnings clear`` resets [M].
_MOTION_FLAGS = frozenset({"FS", "FE", "WS", "WL", "WM", "NI"})
#: FW6/FW7 acceleration unit [M]: ``accel`` data = microsteps per second² × 1.6384 / 10000.
ACCEL_UNITS_PER_STEP_S2 = 1.6384 / 10000

#: Device-scope settings (axis 0): name → writable. Values: ``ZaberSimulator`` docstring.
DEVICE_SETTINGS: dict[str, bool] = {
    "deviceid": False, "system.serial": False, "version": False, "version.build": False,
    "device.hw.modified": False, "system.axiscount": False, "comm.address": False,
    "comm.packet.size.max": False, "comm.command.packets.max": False,
    "comm.word.size.max": False, "get.settings.max": False, "system.current": False,
    "system.voltage": False, "system.temperature": False, "comm.alert": True,
    "comm.checksum": True, "system.access": True,
}
#: Axis-scope settings: name → writable (``encoder.pos`` only with ``has_encoder``).
AXIS_SETTINGS: dict[str, bool] = {
    "pos": True, "encoder.pos": False, "maxspeed": True, "accel": True, "limit.min": True,
    "limit.max": True, "limit.home.pos": False, "resolution": False, "peripheralid": False,
    "peripheral.serial": False, "peripheral.hw.modified": False,
}
#: Packet limits a FW 7.x device reports, and this one keeps [M]: the longest command line,
#: packets per command, longest word, settings per ``get``.
PACKET_SIZE_MAX = 80
COMMAND_PACKETS_MAX = 10
WORD_SIZE_MAX = 32
GET_SETTINGS_MAX = 16
#: Illustrative electrical readings [M]: supply voltage, V; current drawn at rest and while
#: the motor turns, A.
_SUPPLY_V = 24.0
_CURRENT_IDLE_A = 0.25
_CURRENT_MOVING_A = 0.62
_TEMPERATURE_C = 36.5


@dataclass(frozen=True)
class FaultSpec:
    """One injected fault: ``name`` from :data:`FAULTS`; ``count`` replies (moves for
    ``stall``/``limit_switch``) it applies to, None = persistent; ``flag`` for ``flag``,
    ``stall`` (FS or WS) and ``limit_switch`` (FE or WL); ``delay_s`` for ``slow``
    (wall-clock seconds); ``fraction`` of the move's way at which a stall or limit stops it."""

    name: str
    count: int | None = 1
    flag: str = ""
    delay_s: float = 0.5
    fraction: float = 0.5

    def __post_init__(self) -> None:
        if self.name not in FAULTS:
            raise ValueError(f"fault {self.name!r}: expected one of {', '.join(FAULTS)}")
        if self.count is not None and self.count < 1:
            raise ValueError(f"fault count {self.count}: expected >= 1 or None (persistent)")
        if self.name == "flag" and (len(self.flag) != 2 or not self.flag.isupper()):
            raise ValueError(f"fault 'flag' needs flag=<two capitals>, got {self.flag!r}")
        if self.name in _DEFAULT_FLAG:
            allowed = {"stall": ("FS", "WS"), "limit_switch": ("FE", "WL")}[self.name]
            if self.flag and self.flag not in allowed:
                raise ValueError(f"fault {self.name!r}: flag must be one of {allowed}")
        if not 0.0 <= self.fraction < 1.0:
            raise ValueError(f"fraction {self.fraction}: expected 0 <= fraction < 1")
        if not self.delay_s >= 0:
            raise ValueError(f"delay_s {self.delay_s}: expected >= 0")

    @property
    def effective_flag(self) -> str:
        return self.flag or _DEFAULT_FLAG.get(self.name, "")


def parse_fault(text: str, *, default_count: int | None = None) -> FaultSpec:
    """``'stall'``, ``'flag,flag=FQ'``, ``'slow,delay_s=0.3,count=2'``, ``'drop,count=inf'``:
    a FaultSpec from its command-line form (``count`` defaults to ``default_count``;
    ``inf``/``persistent`` = None)."""
    name, *pairs = [p.strip() for p in text.split(",")]
    kwargs: dict[str, object] = {"count": default_count}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep:
            raise ValueError(f"fault option {pair!r}: expected key=value")
        if key == "count":
            kwargs["count"] = None if value in ("inf", "persistent") else int(value)
        elif key == "flag":
            kwargs["flag"] = value.upper()
        elif key in ("delay_s", "fraction"):
            kwargs[key] = float(value)
        else:
            raise ValueError(f"fault option {key!r}: expected count, flag, delay_s or fraction")
    return FaultSpec(name, **kwargs)  # type: ignore[arg-type]


@dataclass
class _Active:
    spec: FaultSpec
    left: int | None = field(default=None)

    def use(self) -> None:
        if self.left is not None:
            self.left -= 1

    @property
    def spent(self) -> bool:
        return self.left is not None and self.left <= 0


class _Reject(Exception):
    """Internal: answer the command with ``RJ <reason>``."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


class ZaberSimulator:
    """One simulated Zaber device with one rotary axis.

    :param clock: station clock, shared with the driver (VirtualClock in tests).
    :param world: the shared World; the true table angle is attached to it.
    :param device: device address, 1..99.
    :param deg_per_step: microstep size, degrees (the true angle = true microsteps × this).
    :param limit_min_deg, limit_max_deg: travel limits, degrees (rounded to microsteps).
    :param speed_deg_s: initial ``maxspeed``, deg/s (also the homing speed).
    :param accel_deg_s2: acceleration, deg/s²; None for constant velocity.
    :param settle_s: busy time after a move ends (in-position window), station seconds.
    :param homed: start referenced (no ``WR``; the counter reads true microsteps).
    :param power_on_deg: true angle at power on, degrees (an unhomed counter reads 0 there).
    :param alerts: send ``!`` alerts when a motion ends (``comm.alert 1``); they go out in
        front of the next reply, since this simulator speaks only when spoken to.
    :param device_id, serial_number, firmware, build: what ``get deviceid`` /
        ``system.serial`` / ``version`` / ``version.build`` return (illustrative values).
    :param resolution: microsteps per full step (``get resolution``).
    :param has_encoder: the axis has an encoder, so ``get encoder.pos`` answers (the
        simulated encoder reads the true position, in microsteps, from the same zero as
        ``pos``).
    :param peripheral_id, peripheral_serial: ``get peripheralid`` / ``peripheral.serial``
        of the axis (0: an integrated device, whose stage is built in [M]).
    """

    def __init__(self, clock: Clock, world: World | None = None, *, device: int = 1,
                 deg_per_step: float = DEFAULT_DEG_PER_STEP, limit_min_deg: float = -180.0,
                 limit_max_deg: float = 180.0, speed_deg_s: float = 30.0,
                 accel_deg_s2: float | None = 120.0, settle_s: float = 0.05,
                 homed: bool = False, power_on_deg: float = 0.0, alerts: bool = False,
                 device_id: int = 50081, serial_number: int = 12345,
                 firmware: str = "7.38", build: int = 18193, resolution: int = 64,
                 has_encoder: bool = True, peripheral_id: int = 0,
                 peripheral_serial: int = 0) -> None:
        if not 1 <= device <= 99:
            raise ValueError(f"device {device}: expected 1..99")
        if not deg_per_step > 0:
            raise ValueError(f"deg_per_step {deg_per_step}: expected > 0")
        self._clock = clock
        self.device = device
        self.deg_per_step = float(deg_per_step)
        self._limit_min = round(limit_min_deg / deg_per_step)
        self._limit_max = round(limit_max_deg / deg_per_step)
        if self._limit_min > self._limit_max:
            raise ValueError("limit_min_deg > limit_max_deg")
        self._motion = StageMotion(clock, speed_deg_s=speed_deg_s, accel_deg_s2=accel_deg_s2,
                                   settle_s=settle_s, limits_deg=self._limits_deg(),
                                   position_deg=power_on_deg)
        self._homed = homed
        # counter = true microsteps − offset; the power-on position reads 0 until homing.
        self._offset = 0 if homed else round(power_on_deg / deg_per_step)
        if not 1 <= resolution <= 256:
            raise ValueError(f"resolution {resolution}: expected 1..256 microsteps per step")
        self._alerts = alerts
        self._checksum_always = False
        self._has_encoder = has_encoder
        self._fixed: dict[str, str] = {
            "deviceid": str(device_id), "system.serial": str(serial_number),
            "version": firmware, "version.build": str(build), "device.hw.modified": "0",
            "system.axiscount": "1", "comm.address": str(device),
            "comm.packet.size.max": str(PACKET_SIZE_MAX),
            "comm.command.packets.max": str(COMMAND_PACKETS_MAX),
            "comm.word.size.max": str(WORD_SIZE_MAX),
            "get.settings.max": str(GET_SETTINGS_MAX), "system.access": "1",
            "system.voltage": f"{_SUPPLY_V:.1f}", "system.temperature": f"{_TEMPERATURE_C:.1f}",
            "limit.home.pos": "0", "resolution": str(resolution),
            "peripheralid": str(peripheral_id), "peripheral.serial": str(peripheral_serial),
            "peripheral.hw.modified": "0",
        }
        self._latched: set[str] = set()
        self._faults: list[_Active] = []
        self._seen_traj: Trajectory | None = self._motion.trajectory
        self._homing_traj: Trajectory | None = None
        self._move_flag: dict[str, str] = {}
        self._pending_alerts: list[bytes] = []
        self._lock = threading.RLock()
        #: The last commands the device received (LRC-valid, addressed to it, not lost), for
        #: tests: bounded, so a long-running simulator process does not grow.
        self.received: collections.deque[Command] = collections.deque(maxlen=1000)
        if world is not None:
            world.attach_table(self._motion.position_at)

    # -- inspection (tests, the CLI) ----------------------------------------------------

    @property
    def motion(self) -> StageMotion:
        return self._motion

    @property
    def homed(self) -> bool:
        with self._lock:
            self._update(self._clock.now())
            return self._homed

    def true_deg(self) -> float:
        """The true table angle now, degrees."""
        return self._motion.position_deg()

    def counter_steps(self) -> int:
        """What ``get pos`` would return now, microsteps."""
        with self._lock:
            return self._counter(self._clock.now())

    def flags(self) -> frozenset[str]:
        """Active warning flags now."""
        with self._lock:
            self._update(self._clock.now())
            return frozenset(self._flags())

    # -- fault injection ----------------------------------------------------------------

    def inject(self, fault: FaultSpec | str, **params: object) -> FaultSpec:
        """Arm a fault: a FaultSpec, or its name and FaultSpec fields
        (``sim.inject("stall", flag="WS", count=2)``). Returns the spec."""
        spec = fault if isinstance(fault, FaultSpec) else FaultSpec(fault, **params)  # type: ignore[arg-type]
        with self._lock:
            self._update(self._clock.now())
            self._faults.append(_Active(spec, spec.count))
            if spec.name == "flag" and spec.flag.startswith("F"):
                self._motion.halt("fault")  # a fault stops the motor where it is
        return spec

    def clear_faults(self) -> None:
        """Disarm every injected fault (latched motion flags stay until ``warnings clear``
        or the next move)."""
        with self._lock:
            self._faults.clear()

    # -- LineDevice ---------------------------------------------------------------------

    def handle_line(self, line: bytes) -> Sequence[Reply]:
        try:
            cmd = parse_command(line)
        except ProtocolError:
            return []  # not a command, or a bad LRC: the device drops it silently
        if cmd.device not in (0, self.device):
            return []
        with self._lock:
            if self._take("lost_command") is not None:
                return []
            self.received.append(cmd)
            now = self._clock.now()
            self._update(now)
            alerts = self._pending_alerts
            self._pending_alerts = []
            response = self._execute(cmd, now)
            if cmd.id_text is not None:
                response = replace(response, id_text=cmd.id_text)  # echoed as written
            self._tick_flag_faults()
            replies = [Reply(a) for a in alerts]
            return replies + self._deliver(encode_line(response))

    # -- internals ----------------------------------------------------------------------

    def _limits_deg(self) -> tuple[float, float]:
        return (self._limit_min * self.deg_per_step, self._limit_max * self.deg_per_step)

    def _counter(self, t: float) -> int:
        return round(self._motion.position_at(t) / self.deg_per_step) - self._offset

    def _flags(self) -> set[str]:
        flags = set(self._latched)
        if not self._homed:
            flags.add("WR")
        flags.update(a.spec.flag for a in self._faults if a.spec.name == "flag")
        return flags

    def _blocking_fault(self) -> str | None:
        """An injected F* flag that keeps the motor from moving."""
        for a in self._faults:
            if a.spec.name == "flag" and a.spec.flag.startswith("F"):
                return a.spec.flag
        return None

    def _take(self, name: str) -> _Active | None:
        """Use one count of the first armed fault ``name``."""
        for a in self._faults:
            if a.spec.name == name:
                a.use()
                if a.spent:
                    self._faults.remove(a)
                return a
        return None

    def _tick_flag_faults(self) -> None:
        for a in [a for a in self._faults if a.spec.name == "flag"]:
            a.use()
            if a.spent:
                self._faults.remove(a)

    def _update(self, now: float) -> None:
        """Latch what happened since the last command: the end of a motion (its stall or
        limit flag, an alert), the end of homing."""
        traj = self._motion.trajectory
        if traj is self._seen_traj or now < traj.t_stop_s:
            return
        self._seen_traj = traj
        if traj.ended_short in self._move_flag:
            self._latched.add(self._move_flag[traj.ended_short])
        if traj is self._homing_traj:
            self._homing_traj = None
            if traj.ended_short is None:
                self._homed = True
                self._offset = 0
        if self._alerts and traj.phases:
            flag = highest_flag(self._flags())
            self._pending_alerts.append(encode_line(
                Alert(self.device, 1, busy=False, warning=flag)))

    def _execute(self, cmd: Command, now: float) -> Response:
        flag_before: str | None = None
        try:
            if cmd.axis not in (0, 1):
                raise _Reject("BADAXIS")
            words = cmd.data.lower().split()
            data = "0"
            if not words:
                pass
            elif words[0] == "get" and len(words) >= 2:
                if len(words) - 1 > GET_SETTINGS_MAX:
                    raise _Reject("BADDATA")  # more than get.settings.max [M]
                data = self._get_many(words[1:], cmd.axis, now)
            elif words[0] == "set" and len(words) == 3:
                self._set(words[1], words[2], cmd.axis, now)
            elif words == ["home"]:
                self._home(now)
            elif words[0] == "move" and len(words) in (2, 3):
                self._move(words[1:], now)
            elif words == ["stop"]:
                self._stop(now, estop=False)
            elif words == ["estop"]:
                self._stop(now, estop=True)
            elif words == ["warnings"]:
                data = format_warnings(self._flags())
            elif words == ["warnings", "clear"]:
                flags = self._flags()
                data = format_warnings(flags)
                flag_before = highest_flag(flags) or "--"
                self._latched -= _MOTION_FLAGS
                self._faults = [a for a in self._faults
                                if not (a.spec.name == "flag" and a.left is not None)]
            else:
                raise _Reject("BADCOMMAND")
            rejected = False
        except _Reject as rj:
            rejected, data = True, rj.reason
        self._update(now)
        busy = self._motion.state(now).busy
        if flag_before is not None:
            warning = None if flag_before == "--" else flag_before
        else:
            warning = highest_flag(self._flags())
        return Response(device=self.device, axis=cmd.axis, message_id=cmd.message_id,
                        rejected=rejected, busy=busy, warning=warning, data=data,
                        checksummed=cmd.checksum is not None or self._checksum_always)

    def _get(self, name: str, axis: int, now: float) -> str:
        """One setting's value as the device writes it."""
        if name in DEVICE_SETTINGS:
            if axis != 0:
                raise _Reject("DEVICEONLY")
            if name == "system.current":
                moving = self._motion.state(now).moving
                return f"{_CURRENT_MOVING_A if moving else _CURRENT_IDLE_A:.2f}"
            if name == "comm.alert":
                return "1" if self._alerts else "0"
            if name == "comm.checksum":
                return "1" if self._checksum_always else "0"
            return self._fixed[name]
        # An axis setting asked of axis 0 answers one value per axis: one axis here.
        if name == "pos" or (name == "encoder.pos" and self._has_encoder):
            return str(self._counter(now))
        if name == "maxspeed":
            steps_s = self._motion.speed_deg_s / self.deg_per_step
            return str(round(steps_s * SPEED_UNITS_PER_STEP_S))
        if name == "accel":
            accel = self._motion.accel_deg_s2
            # FW7 has no "infinite" acceleration; 0 stands for the constant-velocity model [M].
            if accel is None:
                return "0"
            return str(max(1, round(accel / self.deg_per_step * ACCEL_UNITS_PER_STEP_S2)))
        if name == "limit.min":
            return str(self._limit_min)
        if name == "limit.max":
            return str(self._limit_max)
        if name in AXIS_SETTINGS and name != "encoder.pos":
            return self._fixed[name]
        raise _Reject("BADCOMMAND")

    def _get_many(self, words: list[str], axis: int, now: float) -> str:
        """``get a b c``: one value per setting, in order. Sent to axis 0, a number among the
        words selects the axis whose settings follow (``/1 0 get 1 maxspeed pos``: the form
        Zaber's own library sends for a multi-setting read; not in the project's protocol
        notes). A setting the axis lacks reads ``NA`` in its place when several are asked
        (what that library documents, and the zproto reply example ``... 0.123 1.234 NA``
        shows); asked alone it is rejected as usual."""
        if len(words) == 1:
            return self._get(words[0], axis, now)
        values: list[str] = []
        scope = axis
        for word in words:
            if word.isdigit():
                if axis != 0:
                    raise _Reject("BADDATA")  # an axis selector sent to an axis [M]
                scope = int(word)
                continue
            try:
                if scope not in (0, 1):
                    raise _Reject("BADAXIS")
                values.append(self._get(word, scope, now))
            except _Reject:
                values.append("NA")
        if not values:
            raise _Reject("BADCOMMAND")  # axis numbers, and no setting
        return " ".join(values)

    def _set(self, name: str, text: str, axis: int, now: float) -> None:
        """Set one setting (on axis 0, an axis setting is set on every axis: one here)."""
        if name in DEVICE_SETTINGS:
            if axis != 0:
                raise _Reject("DEVICEONLY")
            if not DEVICE_SETTINGS[name]:
                raise _Reject("BADCOMMAND")  # read-only [M]
            value = _int(text)
            allowed = (1, 2) if name == "system.access" else (0, 1)
            if value not in allowed:
                raise _Reject("BADDATA")
            if name == "comm.alert":
                self._alerts = bool(value)
            elif name == "comm.checksum":
                self._checksum_always = bool(value)
            else:
                self._fixed[name] = str(value)
            return
        if not AXIS_SETTINGS.get(name, False):
            raise _Reject("BADCOMMAND")  # unknown, or read-only [M]
        value = _int(text)
        if name == "pos":
            if self._motion.state(now).busy:
                raise _Reject("STATUSBUSY")
            self._offset = round(self._motion.position_at(now) / self.deg_per_step) - value
        elif name == "maxspeed":
            if value <= 0:
                raise _Reject("BADDATA")
            self._motion.speed_deg_s = value / SPEED_UNITS_PER_STEP_S * self.deg_per_step
        elif name == "accel":
            if value < 0:
                raise _Reject("BADDATA")
            self._motion.accel_deg_s2 = (None if value == 0 else
                                         value / ACCEL_UNITS_PER_STEP_S2 * self.deg_per_step)
        else:
            lo, hi = ((value, self._limit_max) if name == "limit.min"
                      else (self._limit_min, value))
            if lo > hi:
                raise _Reject("BADDATA")
            self._limit_min, self._limit_max = lo, hi
            self._motion.limits_deg = self._limits_deg()

    def _home(self, now: float) -> None:
        if self._blocking_fault() is not None:
            return  # accepted, but the motor cannot turn; the F* flag tells why [M]
        self._latched -= _MOTION_FLAGS
        self._homed = False  # homing drops the old reference until the sensor is found [M]
        self._homing_traj = self._plan(0.0, now)
        self._seen_traj = None  # re-arm _update for this motion
        self._update(now)

    def _move(self, args: list[str], now: float) -> None:
        if not self._homed:
            # FIXME(open point, hardware.md §1.2): does FW7 reject moves while WR is active,
            # and with which reason? Modelled as BADDATA until confirmed on hardware.
            raise _Reject("BADDATA")
        if len(args) == 2 and args[0] == "vel":
            self._move_velocity(_int(args[1]), now)
            return
        current = self._counter(now)
        if args == ["min"]:
            target = self._limit_min
        elif args == ["max"]:
            target = self._limit_max
        elif len(args) == 2 and args[0] in ("abs", "rel"):
            value = _int(args[1])
            target = value if args[0] == "abs" else current + value
        else:
            raise _Reject("BADCOMMAND")
        if not self._limit_min <= target <= self._limit_max:
            raise _Reject("BADDATA")
        if self._blocking_fault() is not None:
            return  # accepted, but the motor cannot turn; the F* flag tells why [M]
        self._latched -= _MOTION_FLAGS
        self._plan((target + self._offset) * self.deg_per_step, now)
        self._seen_traj = None
        self._update(now)

    def _move_velocity(self, value: int, now: float) -> None:
        """``move vel``: run at ``value`` (``maxspeed`` units, the sign is the direction)
        towards the limit ahead, stopping there with the normal deceleration, no flag [M]."""
        if abs(value) > int(self._fixed["resolution"]) * 16384:
            raise _Reject("BADDATA")  # beyond the driver's top speed [M]
        if value == 0:
            # A movement command like any other (it clears the motion flags), ending in a
            # decelerating stop that interrupts nothing, so no NI [M].
            self._latched -= _MOTION_FLAGS
            self._homing_traj = None
            self._motion.stop("stop")
            self._seen_traj = None
            self._update(now)
            return
        speed_deg_s = abs(value) / SPEED_UNITS_PER_STEP_S * self.deg_per_step
        if self._blocking_fault() is not None:
            return  # accepted, but the motor cannot turn; the F* flag tells why [M]
        self._latched -= _MOTION_FLAGS
        end = self._limit_max if value > 0 else self._limit_min
        cruise = self._motion.speed_deg_s
        # The motion model plans with its cruise speed: lend it this speed for the one plan,
        # so that ``maxspeed`` keeps its own value (as on the device).
        self._motion.speed_deg_s = speed_deg_s
        try:
            self._plan((end + self._offset) * self.deg_per_step, now)
        finally:
            self._motion.speed_deg_s = cruise
        self._seen_traj = None
        self._update(now)

    def _plan(self, target_deg: float, now: float) -> Trajectory:
        self._move_flag = {}
        stall_at: float | None = None
        reason = "stall"
        for name in _MOVE_FAULTS:
            armed = self._take(name)
            if armed is not None:
                start = self._motion.position_at(now)
                stall_at = start + armed.spec.fraction * (target_deg - start)
                reason = name
                self._move_flag = {name: armed.spec.effective_flag}
                break
        return self._motion.move_to(target_deg, stall_at_deg=stall_at, stall_reason=reason)

    def _stop(self, now: float, *, estop: bool) -> None:
        state = self._motion.state(now)
        if state.moving:
            self._latched.add("NI")
            if self._homing_traj is not None:
                self._homing_traj = None  # an interrupted homing leaves the stage unhomed
        if estop:
            self._motion.halt("estop")
        else:
            self._motion.stop("stop")
        self._seen_traj = None
        self._update(now)

    def _deliver(self, raw: bytes) -> list[Reply]:
        """Apply the armed reply faults to one reply line."""
        if self._take("drop") is not None:
            return []
        data = raw
        if self._take("bad_checksum") is not None:
            data = _bad_checksum(data)
        if self._take("corrupt") is not None:
            data = _flip_middle_byte(data)
        if self._take("truncate") is not None:
            data = data[: max(1, (len(data) - 2) // 2)]
        slow = self._take("slow")
        return [Reply(data, slow.spec.delay_s if slow is not None else 0.0)]


def _int(text: str) -> int:
    try:
        value = int(text, 10)
    except ValueError:
        raise _Reject("BADDATA") from None
    if not -(2**31) <= value < 2**31:
        raise _Reject("BADDATA")
    return value


def _bad_checksum(raw: bytes) -> bytes:
    body = raw.rstrip(b"\r\n")
    if len(body) > 3 and body[-3:-2] == b":":
        wrong = (int(body[-2:], 16) + 1) & 0xFF
        return body[:-2] + f"{wrong:02X}".encode("ascii") + b"\r\n"
    return body + b":00\r\n"  # no LRC to spoil: add a wrong one


def _flip_middle_byte(raw: bytes) -> bytes:
    """Flip the lowest bit of the middle byte of the line (never the CRLF)."""
    body = raw.rstrip(b"\r\n")
    i = len(body) // 2
    return body[:i] + bytes([body[i] ^ 0x01]) + body[i + 1:] + raw[len(body):]
