"""Zaber ASCII stage driver: a :class:`drivers.base.Positioner` over any pyserial port.

Layers (reference/hardware.md §1.4): the pyserial object (a tty, ``socket://``, or
``simserial://NAME`` in simulation) under the pure codec :mod:`drivers.zaber_codec`, under this
state machine, which owns timeouts, retries and the microstep ↔ degree conversion.

Every command carries a message id (0..99, rolling) and an LRC; every reply must carry the same
id, device and axis and a valid LRC (``require_reply_lrc``: set ``comm.checksum 1`` on the
controller, or pass False when the controller only mirrors the command's checksum [M]).

Timeouts: a single reply must arrive within the port's read timeout (wall clock: it is a
property of the link); waits for motion are in station time on the :class:`~drivers.base.Clock`
(``timeout_s`` arguments), so a simulated station with a virtual clock runs them at once.

Reply matching (the documented choice for late replies): a line whose id, device or axis
differs from the command's — typically the late reply to an earlier command that timed out — is
*discarded*, and reading goes on until the reply deadline (the port timeout, counted from the
send); then :class:`~drivers.errors.DeviceNotAnswering`. An id whose reply did not come is
kept out of use for ``late_reply_horizon_s`` (wall clock), so a late reply is never taken as
the answer to a newer command, even after the 100 ids have wrapped around (a reply later than
the horizon — at least 2 s, by default 20 port timeouts — could in principle still collide).
A line without its terminator within the port timeout (and no more bytes waiting) is a partial
reply: DeviceNotAnswering. A bad LRC or a garbled line: ProtocolError.

Retries (bounded by ``max_retries``, counted in :attr:`ZaberAsciiStage.retries`): idempotent
queries (status poll, ``get``, ``warnings``, ``stop``) are resent with a new id after a lost,
partial or garbled reply. A movement command (``move abs``, ``home``) is never resent blindly:
the driver first asks the device for its state; if it is busy, or idle on the target, the
command was executed; only if it is idle elsewhere without a fault is the command sent again.

Flags: any ``F*`` flag → DeviceFault naming it; ``WR``/``WH`` (no reference) are accepted until
the stage is known to be referenced (after :meth:`~ZaberAsciiStage.home`, or a status showing
no ``WR``/``WH``), and are a fault after that; other warnings and notices (e.g. ``NI`` after a
stop) are reported by :meth:`~ZaberAsciiStage.status`. A motion that ends idle anywhere but on
target is a DeviceFault, so a move never returns short of its target.
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Callable
from typing import Any

import serial

from drivers.base import Clock, Identity, MonotonicClock, Positioner, StageStatus
from drivers.errors import DeviceError, DeviceFault, DeviceNotAnswering, ProtocolError
from drivers.transport import open_serial
from drivers.zaber_codec import (
    MAX_MESSAGE_ID,
    Alert,
    Info,
    Response,
    describe_flag,
    encode_command,
    flag_priority,
    is_fault,
    parse_line,
    parse_warnings,
)

DEFAULT_BAUDRATE = 115200
#: Reject reasons that mean the driver and the firmware disagree about the protocol (not a
#: state of the stage): a ProtocolError. Every other reason is the device refusing in its
#: present state (a target beyond the limits, busy, parked...): a DeviceFault.
_PROTOCOL_REJECTS = frozenset({"BADCOMMAND", "BADAXIS", "DEVICEONLY", "BADMESSAGEID"})
_NO_REFERENCE = frozenset({"WR", "WH"})
_WR_RANK = flag_priority("WR")
_MAX_LINE = 4096  # bytes; far beyond any reply of this driver's commands

Traffic = Callable[[str, bytes], None]


class ZaberAsciiStage(Positioner):
    """A Zaber rotary stage (or tilt table) on a Zaber ASCII controller.

    :param link: an open pyserial port with a read timeout (a None timeout is refused: every
        read must end); the driver owns it from now on and closes it in :meth:`close`.
    :param device: device address on the chain, 1..99.
    :param axis: axis number, 1..9.
    :param deg_per_step: microstep size of the stage, degrees per microstep (> 0).
    :param clock: station clock for polling waits (default: real monotonic time).
    :param poll_interval_s: station seconds between status polls while waiting for motion.
    :param max_retries: resends of an idempotent query after a lost/garbled reply, and
        state re-queries after a lost movement acknowledgement.
    :param tolerance_steps: how far from the target (microsteps) counts as on target.
    :param require_reply_lrc: a reply without an LRC is a ProtocolError.
    :param stop_timeout_s: station seconds :meth:`stop` waits for the stage to come to rest.
    :param on_traffic: called with ``("tx", line)`` / ``("rx", line)`` for every line sent
        and received (raw bytes), e.g. for a journal or a spy log.
    """

    kind = "zaber-ascii"

    def __init__(self, link: Any, device: int, axis: int, deg_per_step: float, *,
                 clock: Clock | None = None, poll_interval_s: float = 0.02,
                 max_retries: int = 2, tolerance_steps: int = 0,
                 require_reply_lrc: bool = True, stop_timeout_s: float = 10.0,
                 on_traffic: Traffic | None = None) -> None:
        if not 1 <= device <= 99:
            raise ValueError(f"device {device}: expected 1..99 (0 would make every device "
                             "on the chain answer)")
        if not 1 <= axis <= 9:
            raise ValueError(f"axis {axis}: expected 1..9")
        if not (deg_per_step > 0 and math.isfinite(deg_per_step)):
            raise ValueError(f"deg_per_step {deg_per_step!r}: expected a positive number")
        if link.timeout is None:
            raise ValueError("the serial link needs a read timeout (timeout=None blocks)")
        if max_retries < 0 or tolerance_steps < 0 or not poll_interval_s > 0:
            raise ValueError("max_retries and tolerance_steps must be >= 0, "
                             "poll_interval_s > 0")
        self._link = link
        self._rx = bytearray()  # received bytes not yet returned as a line
        self.device = device
        self.axis = axis
        self.deg_per_step = float(deg_per_step)
        self._clock: Clock = clock if clock is not None else MonotonicClock()
        self.poll_interval_s = float(poll_interval_s)
        self.max_retries = int(max_retries)
        self.tolerance_steps = int(tolerance_steps)
        self.require_reply_lrc = require_reply_lrc
        self.stop_timeout_s = float(stop_timeout_s)
        self._on_traffic = on_traffic
        self.name = f"{self.kind} {getattr(link, 'port', None) or '?'} {device}/{axis}"
        self._next_id = 0
        # Ids whose reply did not come (wall time of the timeout): a late reply may still
        # arrive, so they are not reused for late_reply_horizon_s; a late reply can then
        # never match a newer command, even after the 0..99 ids have wrapped around.
        self._outstanding: dict[int, float] = {}
        #: Wall seconds an unanswered id stays out of use.
        self.late_reply_horizon_s = max(2.0, 20.0 * float(link.timeout))
        self._referenced = False
        self._target_steps: int | None = None
        #: Resends and re-queries after a lost, partial or garbled reply (for the journal).
        self.retries = 0
        #: Lines discarded because they answered another command (late replies) or another
        #: device/axis.
        self.discarded_lines = 0
        #: ``#`` info lines that came with the last reply.
        self.last_info: tuple[str, ...] = ()

    @classmethod
    def open(cls, url: str, device: int = 1, axis: int = 1, *, deg_per_step: float,
             baudrate: int = DEFAULT_BAUDRATE, timeout_s: float = 0.2,
             **kwargs: Any) -> ZaberAsciiStage:
        """Open ``url`` (a device path or any pyserial URL) and build the driver on it;
        ``timeout_s`` is the per-reply read timeout, wall-clock seconds."""
        link = open_serial(url, baudrate=baudrate, timeout_s=timeout_s,
                           device=f"{cls.kind} {url}")
        return cls(link, device, axis, deg_per_step, **kwargs)

    # -- Positioner -----------------------------------------------------------------------

    def home(self, timeout_s: float = 60.0) -> None:
        """Run the homing routine; returns when idle with a reference (station timeout)."""
        deadline = self._clock.now() + timeout_s
        self._target_steps = None
        self._referenced = False  # homing drops the reference until it finds the sensor
        self._send_motion("home", None, "home")
        self._wait_idle(deadline, None, "home", timeout_s)
        flags = self._warnings("home")
        lost = flags & _NO_REFERENCE
        if lost:
            raise DeviceFault(self.name, "home: idle but still without a reference ("
                              + ", ".join(describe_flag(f) for f in sorted(lost)) + ")")
        self._referenced = True

    def move_to(self, deg: float, timeout_s: float = 60.0) -> None:
        """Move to ``deg`` (rounded to a microstep); returns when idle on target."""
        deadline = self._clock.now() + timeout_s
        target = self.start_move(deg)
        self._wait_idle(deadline, target, f"move to {deg}°", timeout_s)

    def start_move(self, deg: float) -> int:
        """Send ``move abs`` to ``deg`` and return at once (the target in microsteps);
        :meth:`wait_settled` waits for it."""
        if not math.isfinite(deg):
            raise ValueError(f"target {deg!r}°: expected a finite angle")
        steps = self.steps(deg)
        self._target_steps = None  # until acknowledged, there is no target to settle on
        self._send_motion(f"move abs {steps}", steps, f"move to {deg}°")
        self._target_steps = steps
        return steps

    def wait_settled(self, timeout_s: float = 60.0) -> None:
        """Wait (station time) until idle, and on the last target if a move was started."""
        deadline = self._clock.now() + timeout_s
        self._wait_idle(deadline, self._target_steps, "wait settled", timeout_s)

    def position(self) -> float:
        """The device's position counter (``get pos``), degrees."""
        return self.position_steps() * self.deg_per_step

    def position_steps(self) -> int:
        """The device's position counter, microsteps."""
        return self._get_int("pos", "position")

    def status(self) -> StageStatus:
        """Busy, homed, the fault (a described ``F*`` flag, or a lost reference) and every
        active flag (from ``warnings``); flags are reported here, not raised."""
        poll = self._transact("", idempotent=True)
        if poll.rejected:
            raise self._reject_error(poll, "status")
        flags = set(self._warnings("status"))
        if poll.warning is not None:
            flags.add(poll.warning)
        homed = not (flags & _NO_REFERENCE)
        if homed:
            self._referenced = True
        faults = sorted((f for f in flags if is_fault(f)), key=flag_priority)
        fault: str | None = describe_flag(faults[0]) if faults else None
        if fault is None and not homed and self._referenced:
            lost = sorted(flags & _NO_REFERENCE)
            fault = describe_flag(lost[0]) + " after homing: the stage lost its reference"
        return StageStatus(busy=poll.busy, homed=homed, fault=fault,
                           warnings=frozenset(flags))

    def limits(self) -> tuple[float, float]:
        """Travel limits (``limit.min``, ``limit.max``), degrees."""
        lo = self._get_int("limit.min", "limits") * self.deg_per_step
        hi = self._get_int("limit.max", "limits") * self.deg_per_step
        return (lo, hi)

    def stop(self) -> None:
        """Send ``stop`` (decelerating) and wait for rest. Fault flags do not make it raise
        (stopping is what one does about them); a link that does not answer does."""
        self._target_steps = None
        reply = self._transact("stop", idempotent=True)  # stopping twice is stopping once
        if reply.rejected:
            raise self._reject_error(reply, "stop")
        deadline = self._clock.now() + self.stop_timeout_s
        while reply.busy:
            if self._clock.now() >= deadline:
                raise DeviceFault(self.name, f"stop: still busy after {self.stop_timeout_s} s")
            self._clock.sleep(self.poll_interval_s)
            reply = self._transact("", idempotent=True)

    def identity(self) -> Identity:
        """Device id, serial number and firmware version (device-scope settings, axis 0)."""
        model = self._get_text("deviceid", "identity", axis=0)
        serial_number = self._get_text("system.serial", "identity", axis=0)
        firmware = self._get_text("version", "identity", axis=0)
        return Identity(kind=self.kind, model=model, serial=serial_number, firmware=firmware,
                        address=f"{getattr(self._link, 'port', '')} {self.device}/{self.axis}")

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self._link.close()

    # -- extras ---------------------------------------------------------------------------

    def steps(self, deg: float) -> int:
        """``deg`` in microsteps (rounded to the nearest)."""
        return round(deg / self.deg_per_step)

    def clear_warnings(self) -> frozenset[str]:
        """``warnings clear``: returns the flags active before clearing (after a lost reply
        and a resend, those still active then)."""
        reply = self._transact("warnings clear", idempotent=True)
        if reply.rejected:
            raise self._reject_error(reply, "warnings clear")
        return parse_warnings(reply.data, device_name=self.name)

    def query(self, data: str, *, axis: int | None = None) -> Response:
        """Send an idempotent command (a ``get``, the empty status poll...) with retries and
        return the checked reply (flags checked, RJ raised)."""
        return self._check(self._transact(data, axis=axis, idempotent=True), data)

    def query_info(self, data: str, *, axis: int | None = None) -> tuple[Response, tuple[str, ...]]:
        """Send ``data`` and collect the ``#`` info lines that follow its reply: an empty
        status poll is sent after it, and every info line before that poll's reply belongs to
        ``data`` (the device answers in order). Not retried."""
        ax = self.axis if axis is None else axis
        first = self._send(data, ax)
        try:
            reply = self._receive(first, ax, data)
        except (DeviceNotAnswering, ProtocolError):
            self._unanswered(first)
            raise
        self._check(reply, data)
        infos = list(self.last_info)
        sync = self._send("", ax)
        try:
            self._receive(sync, ax, "", also_info_of=first, collect=infos)
        except (DeviceNotAnswering, ProtocolError):
            self._unanswered(sync)
            raise
        self.last_info = tuple(infos)
        return reply, self.last_info

    # -- transactions ---------------------------------------------------------------------

    def _trace(self, direction: str, raw: bytes) -> None:
        if self._on_traffic is not None:
            self._on_traffic(direction, raw)

    def _timeout_s(self) -> float:
        return float(self._link.timeout)

    def _send(self, data: str, axis: int) -> int:
        message_id = self._new_id()
        raw = encode_command(self.device, axis, data, message_id=message_id, checksum=True)
        self._trace("tx", raw)
        try:
            self._link.write(raw)
        except serial.SerialTimeoutException:
            raise DeviceNotAnswering(self.name, f"writing {data!r} timed out") from None
        except (serial.SerialException, OSError) as exc:
            raise DeviceNotAnswering(self.name, f"writing {data!r} failed: {exc}") from None
        return message_id

    def _new_id(self) -> int:
        now = time.monotonic()
        for mid, t in list(self._outstanding.items()):
            if now - t > self.late_reply_horizon_s:
                del self._outstanding[mid]
        for _ in range(MAX_MESSAGE_ID + 1):
            mid = self._next_id
            self._next_id = (mid + 1) % (MAX_MESSAGE_ID + 1)
            if mid not in self._outstanding:
                return mid
        oldest = min(self._outstanding, key=lambda k: self._outstanding[k])
        del self._outstanding[oldest]  # every id is out: reuse the one waited for longest
        return oldest

    def _unanswered(self, message_id: int) -> None:
        self._outstanding[message_id] = time.monotonic()
        self._discard_input()

    def _readline(self, what: str) -> bytes:
        """One reply line. Bytes are taken as they are waiting (pyserial's read_until reads
        one byte per call); what follows the line stays buffered for the next call."""
        deadline = time.monotonic() + self._timeout_s()
        try:
            while b"\n" not in self._rx and len(self._rx) < _MAX_LINE:
                waiting = self._pending()
                # read(1) waits up to the port timeout for the first byte of a reply
                chunk = self._link.read(min(waiting, _MAX_LINE) if waiting > 0 else 1)
                if chunk:
                    self._rx += chunk
                elif time.monotonic() >= deadline:
                    break
        except (serial.SerialException, OSError) as exc:
            raise DeviceNotAnswering(self.name, f"reading the reply to {what!r} failed: "
                                     f"{exc}") from None
        end = self._rx.find(b"\n")
        if end >= 0:
            raw = bytes(self._rx[:end + 1])
            del self._rx[:end + 1]
        else:
            raw = bytes(self._rx)
            self._rx.clear()
        if raw:
            self._trace("rx", raw)
        if not raw.endswith(b"\n"):
            if len(raw) >= _MAX_LINE:
                raise ProtocolError(self.name, f"reply to {what!r} longer than {_MAX_LINE} "
                                    "bytes without a terminator")
            if raw:
                raise DeviceNotAnswering(self.name, f"partial reply {raw!r} to {what!r}: no "
                                         f"terminator within {self._timeout_s()} s")
            raise DeviceNotAnswering(self.name,
                                     f"no reply to {what!r} within {self._timeout_s()} s")
        return raw

    def _pending(self) -> int:
        """Bytes waiting in the input buffer (0 where the port cannot tell)."""
        try:
            return int(self._link.in_waiting)
        except (serial.SerialException, OSError, AttributeError):
            return 0

    def _receive(self, message_id: int, axis: int, what: str, *,
                 also_info_of: int | None = None, collect: list[str] | None = None) -> Response:
        """Read lines until the reply to ``message_id`` (discarding others) or the deadline."""
        deadline = time.monotonic() + self._timeout_s()
        infos: list[str] = [] if collect is None else collect
        while True:
            msg = parse_line(self._readline(what), device_name=self.name)
            if not isinstance(msg, Alert):  # alerts are unsolicited: ignored
                ours = msg.device == self.device and msg.axis == axis
                if isinstance(msg, Info):
                    if ours and msg.message_id in (message_id, also_info_of):
                        self._require_lrc(msg.checksummed, what)
                        infos.append(msg.data)
                    else:
                        self.discarded_lines += 1
                elif ours and msg.message_id == message_id:
                    self._require_lrc(msg.checksummed, what)
                    if msg.continued:
                        raise ProtocolError(self.name, f"reply to {what!r} continues on more "
                                            "lines; not expected for this command")
                    if collect is None:
                        self.last_info = tuple(infos)
                    return msg
                else:
                    self.discarded_lines += 1  # a late reply to an earlier command
                    if ours and msg.message_id is not None:
                        self._outstanding.pop(msg.message_id, None)  # it came: id free again
            if time.monotonic() > deadline:
                raise DeviceNotAnswering(self.name, f"no reply with id {message_id} to {what!r}"
                                         f" within {self._timeout_s()} s")

    def _require_lrc(self, checksummed: bool, what: str) -> None:
        if self.require_reply_lrc and not checksummed:
            raise ProtocolError(self.name, f"reply to {what!r} without the required checksum")

    def _discard_input(self) -> None:
        # A partial or garbled line may be followed by the rest of it; start the next
        # exchange on a clean line. Replies still in flight are discarded later by their id.
        self._rx.clear()
        with contextlib.suppress(Exception):
            self._link.reset_input_buffer()

    def _transact(self, data: str, *, axis: int | None = None, idempotent: bool) -> Response:
        """One command and its reply; idempotent ones are resent after a lost, partial or
        garbled reply, up to ``max_retries`` times."""
        ax = self.axis if axis is None else axis
        attempts = 1 + (self.max_retries if idempotent else 0)
        for attempt in range(attempts):
            message_id = self._send(data, ax)
            try:
                return self._receive(message_id, ax, data)
            except (DeviceNotAnswering, ProtocolError):
                self._unanswered(message_id)
                if attempt + 1 >= attempts:
                    raise
                self.retries += 1
        raise AssertionError("unreachable")  # pragma: no cover

    def _send_motion(self, data: str, target: int | None, what: str) -> None:
        """Send a movement command once; after a lost acknowledgement, re-query the state
        and resend only if the stage is provably idle, not on target and not faulted."""
        message_id = self._send(data, self.axis)
        try:
            reply = self._receive(message_id, self.axis, data)
        except (DeviceNotAnswering, ProtocolError) as exc:
            self._unanswered(message_id)
            error: DeviceError = exc
            for _ in range(self.max_retries):
                self.retries += 1
                state = self._check(self._transact("", idempotent=True), what)
                if state.busy:
                    return  # accepted: it is moving
                if target is not None and self._get_int("pos", what) == target:
                    return  # accepted, and already there
                message_id = self._send(data, self.axis)  # provably not executed: send again
                try:
                    reply = self._receive(message_id, self.axis, data)
                    break
                except (DeviceNotAnswering, ProtocolError) as again:
                    self._unanswered(message_id)
                    error = again
            else:
                raise error from None
        self._check(reply, what)

    def _wait_idle(self, deadline_s: float, target: int | None, what: str,
                   timeout_s: float) -> Response:
        while True:
            reply = self._check(self._transact("", idempotent=True), what)
            if not reply.busy:
                if target is not None:
                    pos = self._get_int("pos", what)
                    if abs(pos - target) > self.tolerance_steps:
                        flag = f"; flag {describe_flag(reply.warning)}" if reply.warning else ""
                        raise DeviceFault(self.name, f"{what}: idle at {pos} µsteps "
                                          f"({pos * self.deg_per_step:.6f}°), not on target "
                                          f"{target} ({target * self.deg_per_step:.6f}°){flag}")
                return reply
            if self._clock.now() >= deadline_s:
                with contextlib.suppress(DeviceError):
                    self.stop()
                raise DeviceFault(self.name, f"{what}: still busy after {timeout_s} s "
                                  "(station time); stopped")
            self._clock.sleep(self.poll_interval_s)

    # -- reply checks ---------------------------------------------------------------------

    def _check(self, reply: Response, what: str) -> Response:
        """Raise for a fault flag, a lost reference, or a rejection; else return ``reply``."""
        flag = reply.warning
        if is_fault(flag):
            assert flag is not None
            raise DeviceFault(self.name, f"{what}: fault {describe_flag(flag)}")
        if self._referenced and flag is not None and (
                flag in _NO_REFERENCE or (flag.startswith("W") and flag_priority(flag) < _WR_RANK)):
            # The WARN field shows only the highest flag: a warning that outranks WR/WH could
            # hide a lost reference, so the full list is asked for.
            lost = _NO_REFERENCE & ({flag} | self._warnings(what))
            if lost:
                raise DeviceFault(self.name, f"{what}: {describe_flag(min(lost))} after homing: "
                                  "the stage lost its reference")
        if reply.rejected:
            raise self._reject_error(reply, what)
        return reply

    def _reject_error(self, reply: Response, what: str) -> DeviceError:
        reason = reply.data or "?"
        note = f" (active flag {describe_flag(reply.warning)})" if reply.warning else ""
        text = f"{what}: rejected, {reason}{note}"
        if reason in _PROTOCOL_REJECTS:
            return ProtocolError(self.name, text)
        return DeviceFault(self.name, text)

    def _get_text(self, setting: str, what: str, *, axis: int | None = None) -> str:
        return self._check(self._transact(f"get {setting}", axis=axis, idempotent=True),
                           what).data

    def _get_int(self, setting: str, what: str) -> int:
        data = self._check(self._transact(f"get {setting}", idempotent=True), what).data
        try:
            return int(data)
        except ValueError:
            raise ProtocolError(self.name, f"get {setting}: expected an integer, got "
                                f"{data!r}") from None

    def _warnings(self, what: str) -> frozenset[str]:
        reply = self._transact("warnings", idempotent=True)
        if reply.rejected:
            raise self._reject_error(reply, what)
        return parse_warnings(reply.data, device_name=self.name)
