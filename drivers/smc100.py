"""Newport SMC100CC/PP rotary stage as a :class:`~drivers.base.Positioner` over pyserial.

The link is 57600 8N1, Xon/Xoff, CRLF (:meth:`Smc100Stage.open` sets that up through
:func:`drivers.transport.open_serial`). The protocol has no acknowledgement: set commands are
silent, so every set command is followed by ``TE`` (``@`` = executed); state comes from ``TS``,
which clears the positioner error bits when it reports them — the driver reads it once per
poll and keeps the reading (:attr:`Smc100Stage.last_ts`) and the faults it saw
(:attr:`Smc100Stage.faults`).

Timeouts: a single read waits at most the serial port's ``timeout``; anything that polls
(home, move) has a deadline in station seconds on the :class:`~drivers.base.Clock`.
Retries (counted in :attr:`Smc100Stage.retries`) only repeat queries that change nothing in
the controller (``TP``, ``SL?``, ``SR?``, ``ID?``, ``VE``); ``TS`` and ``TE`` clear what they
report, so a lost reply to them is an error, never a second ask.
"""

from __future__ import annotations

import contextlib
import math
from typing import Any

import serial

from drivers import smc100_codec as codec
from drivers.base import Clock, Identity, MonotonicClock, Positioner, StageStatus
from drivers.errors import DeviceError, DeviceFault, DeviceNotAnswering, ProtocolError
from drivers.smc100_codec import StateKind
from drivers.transport import open_serial

BAUDRATE = 57600

#: TE codes that mean the exchange itself went wrong (the controller did not understand what
#: this driver sent); every other code is the controller refusing or failing the command.
PROTOCOL_CODES = frozenset({"A", "B", "C", "S"})

#: TE codes that only say "not in this state"; :meth:`Smc100Stage.stop` ignores them.
_STATE_CODES = frozenset({"D", "H", "I", "J", "K", "L", "M"})

#: Longer than any SMC100 reply (the longest, VE, is about 50 bytes).
MAX_REPLY_BYTES = 256

_BUSY = frozenset({StateKind.MOVING, StateKind.HOMING, StateKind.JOGGING})
#: States reported in StageStatus.warnings: the stage cannot move on command in them (JOGGING:
#: someone is driving it from the SMC-RC keypad).
_NOTABLE = frozenset({StateKind.NOT_REFERENCED, StateKind.CONFIGURATION, StateKind.DISABLE,
                      StateKind.JOGGING})


class Smc100Stage(Positioner):
    """One SMC100 controller at ``address`` (1..31) on ``link`` (an open pyserial port).

    Angles are degrees; ``units_per_deg`` is the controller's native units per degree (1 for a
    rotary stage set up in degrees). A move is done when TS says READY and TP is within
    ``tolerance_deg`` of the target; READY off target for longer than ``settle_timeout_s``
    (station seconds) is a fault. ``poll_interval_s`` is the station time between polls,
    ``max_retries`` the extra attempts an idempotent query gets.
    """

    def __init__(self, link: serial.SerialBase, address: int = 1, *,
                 clock: Clock | None = None, units_per_deg: float = 1.0,
                 tolerance_deg: float = 0.01, poll_interval_s: float = 0.02,
                 settle_timeout_s: float = 0.5, max_retries: int = 2,
                 name: str | None = None) -> None:
        if not codec.MIN_ADDRESS <= address <= codec.MAX_ADDRESS:
            raise ValueError(f"address {address!r}: expected 1..31")
        if not (math.isfinite(units_per_deg) and units_per_deg != 0.0):
            raise ValueError(f"units_per_deg {units_per_deg!r}: expected a non-zero number")
        if not tolerance_deg > 0 or not poll_interval_s > 0 or max_retries < 0:
            raise ValueError("tolerance_deg and poll_interval_s must be > 0, max_retries >= 0")
        self._link = link
        self.address = address
        self.clock: Clock = clock if clock is not None else MonotonicClock()
        self.units_per_deg = float(units_per_deg)
        self.tolerance_deg = float(tolerance_deg)
        self.poll_interval_s = float(poll_interval_s)
        self.settle_timeout_s = float(settle_timeout_s)
        self.max_retries = int(max_retries)
        port = name if name is not None else str(link.port)
        self.device = f"smc100 {port} {address}"
        #: Extra attempts spent on idempotent queries since the stage was opened (journals).
        self.retries = 0
        #: The last TS reading (its error bits are gone from the controller once read).
        self.last_ts: codec.TsReply | None = None
        #: Every stage fault seen, in order (journals); :attr:`fault` is the unresolved one.
        self.faults: list[str] = []
        self._fault: str | None = None
        self._target: float | None = None  # native units, of a move started without waiting
        self._identity: Identity | None = None
        self._primed = False
        self._dirty = False  # an exchange failed: a late reply may still arrive

    @classmethod
    def open(cls, url: str, address: int = 1, *, timeout_s: float = 0.2,
             **kwargs: Any) -> Smc100Stage:
        """Open ``url`` (a tty path, ``socket://``, ``simserial://NAME``...) at 57600 8N1
        Xon/Xoff with ``timeout_s`` (wall seconds) per read, and wrap it."""
        link = open_serial(url, baudrate=BAUDRATE, timeout_s=timeout_s, xonxoff=True,
                           device=f"smc100 {url} {address}")
        kwargs.setdefault("name", url)
        return cls(link, address, **kwargs)

    # --- exchange ---

    def _send(self, command: str, argument: str | float = "") -> None:
        line = codec.encode_command(self.address, command, argument)
        if self._dirty:
            self._resync()
        try:
            # A reply that came after its read timed out must not answer this command.
            self._link.reset_input_buffer()
            self._link.write(line)
            self._link.flush()
        except (serial.SerialException, OSError) as exc:
            raise DeviceNotAnswering(self.device, f"cannot send {command}: {exc}") from None

    def _read_line(self, command: str) -> bytes:
        try:
            raw = bytes(self._link.read_until(codec.TERMINATOR))
            # read_until's timeout covers the whole line: a host busy elsewhere can hit it with
            # the rest of the reply already buffered. Bytes that are waiting arrived in time.
            while raw and not raw.endswith(codec.TERMINATOR) and self._link.in_waiting:
                if len(raw) > MAX_REPLY_BYTES:
                    raise ProtocolError(self.device, f"overlong reply {raw[:40]!r}... to "
                                                     f"{command}")
                raw += self._link.read_until(codec.TERMINATOR)
        except (serial.SerialException, OSError) as exc:
            raise DeviceNotAnswering(self.device, f"reading the reply to {command}: {exc}") \
                from None
        if not raw:
            raise DeviceNotAnswering(self.device, f"no reply to {command} within "
                                                  f"{self._link.timeout} s")
        if not raw.endswith(codec.TERMINATOR):  # read_until gives up silently on timeout
            raise DeviceNotAnswering(self.device, f"partial reply {raw!r} to {command}")
        return raw

    def _resync(self) -> None:
        """After a failed exchange: wait up to one read timeout for a late reply still on its
        way and drop it with anything else pending, so it cannot answer the next command (the
        protocol has no message ids). A reply later than that is not caught; the echo check
        still rejects it unless it answers the same command."""
        self._dirty = False
        with contextlib.suppress(serial.SerialException, OSError):
            self._link.read_until(codec.TERMINATOR)
            self._link.reset_input_buffer()

    def _query(self, command: str, argument: str = "", *, idempotent: bool) -> str:
        attempts = 1 + (self.max_retries if idempotent else 0)
        failure: DeviceError | None = None
        for attempt in range(attempts):
            if attempt:
                self.retries += 1
            self._send(command, argument)
            try:
                raw = self._read_line(command)
                return codec.parse_reply(raw, self.address, command, device=self.device)
            except (DeviceNotAnswering, ProtocolError) as exc:
                failure = exc
                self._dirty = True
        assert failure is not None
        if attempts > 1:
            raise type(failure)(self.device, f"{failure.what} (after {attempts} attempts)")
        raise failure

    def _command_error(self) -> codec.CommandError:
        value = self._query("TE", idempotent=False)  # TE clears the code: never ask twice
        return codec.parse_te(value, device=self.device)

    def _set(self, command: str, argument: str | float = "", *,
             ignore: frozenset[str] = frozenset()) -> None:
        """A set command, then TE; a refusal (other than the codes in ``ignore``) raises with
        the manual's meaning."""
        if not self._primed:
            self._command_error()  # drop an error left by an earlier session
            self._primed = True
        self._send(command, argument)
        error = self._command_error()
        if error.ok or error.code in ignore:
            return
        arg = argument if isinstance(argument, str) else codec.format_float(argument)
        what = f"{command}{arg}: controller error {error.code} ({error.meaning})"
        if error.code in PROTOCOL_CODES:
            raise ProtocolError(self.device, what)
        raise DeviceFault(self.device, what)

    def _read_ts(self) -> codec.TsReply:
        ts = codec.parse_ts(self._query("TS", idempotent=False), device=self.device)
        self.last_ts = ts
        if ts.errors:
            self._note_fault(f"positioner error: {codec.describe_errors(ts.errors)} "
                             f"({ts.state.description})")
        return ts

    def _note_fault(self, text: str) -> None:
        self.faults.append(text)
        self._fault = text

    def _raise_fault(self, text: str) -> DeviceFault:
        self._note_fault(text)
        return DeviceFault(self.device, text)

    def _tp_units(self) -> float:
        return codec.parse_float(self._query("TP", idempotent=True), device=self.device,
                                 what="TP")

    # --- waiting ---

    def _wait(self, target: float | None, deadline_s: float, busy: StateKind,
              what: str, *, idle_ok: bool = False) -> None:
        """Poll TS (and TP in READY) until done; ``target`` None waits for READY only, or
        with ``idle_ok`` for any state that is not busy."""
        tol = self.tolerance_deg * abs(self.units_per_deg)
        off_since: float | None = None
        while True:
            ts = self._read_ts()
            if ts.errors:
                raise DeviceFault(self.device, f"{what}: {self._fault}")
            kind = ts.state.kind
            if idle_ok:
                if kind not in _BUSY:
                    return
            elif kind is StateKind.READY:
                if target is None:
                    return
                position = self._tp_units()
                if abs(position - target) <= tol:
                    return
                now = self.clock.now()
                if off_since is None:
                    off_since = now
                elif now - off_since >= self.settle_timeout_s:
                    raise self._raise_fault(
                        f"{what}: READY at {position / self.units_per_deg:.6g} deg, "
                        f"{abs(position - target) / abs(self.units_per_deg):.3g} deg off target")
            elif kind is not busy:
                raise self._raise_fault(f"{what}: controller went to {ts.state.description}")
            if self.clock.now() >= deadline_s:
                with contextlib.suppress(DeviceError):  # do not leave the table moving
                    self._set("ST", ignore=_STATE_CODES)
                raise self._raise_fault(f"{what}: not done by the deadline "
                                        f"({ts.state.description})")
            self.clock.sleep(self.poll_interval_s)

    # --- Positioner ---

    def home(self, timeout_s: float = 60.0) -> None:
        """Reference the stage (``OR``) and return when READY. A controller that is not in
        NOT REFERENCED (already homed, disabled after a fault, in CONFIGURATION) is reset
        with ``RS`` first, because ``OR`` is accepted only there; so home() is also the way
        back from a fault (faults it finds stay in :attr:`faults`). ``RS`` reverts parameters
        changed without ``PW0`` to the stored ones. Raises :class:`DeviceFault` if homing
        fails."""
        deadline = self.clock.now() + timeout_s
        self._target = None
        ts = self._read_ts()
        if ts.state.kind is not StateKind.NOT_REFERENCED:
            self._send("RS")
            ts = self._wait_reset(deadline)
            self._primed = False
        self._set("OR")
        self._wait(None, deadline, StateKind.HOMING, "homing")
        self._fault = None

    def _wait_reset(self, deadline_s: float) -> codec.TsReply:
        """After RS the controller reboots and may not answer for a while."""
        seen = "no answer"
        while True:
            try:
                ts = self._read_ts()
            except DeviceNotAnswering:
                if self.clock.now() >= deadline_s:
                    raise
            else:
                if ts.state.kind is StateKind.NOT_REFERENCED:
                    return ts
                seen = ts.state.description
            if self.clock.now() >= deadline_s:
                raise self._raise_fault(f"reset: still {seen} at the deadline")
            self.clock.sleep(self.poll_interval_s)

    def move_to(self, deg: float, timeout_s: float = 60.0, *, wait: bool = True) -> None:
        """Move to ``deg`` (``PA``); with ``wait`` return only when READY within tolerance of
        the target, else return at once (then :meth:`wait_settled`). A target outside the
        soft limits is controller error G (:class:`DeviceFault`)."""
        if not math.isfinite(deg):
            raise ValueError(f"target {deg!r} deg: expected a finite angle")
        if self._fault is not None:
            raise DeviceFault(self.device, f"unresolved fault ({self._fault}); home() first")
        deadline = self.clock.now() + timeout_s
        target = deg * self.units_per_deg
        self._target = None
        self._set("PA", target)
        self._target = target
        if wait:
            self._wait_target(deadline, f"move to {deg:g} deg")

    def wait_settled(self, timeout_s: float = 60.0) -> None:
        """Wait for the move started by ``move_to(..., wait=False)`` to settle on its target
        (or, with no move pending — e.g. after :meth:`stop` — until the stage is not busy)."""
        deadline = self.clock.now() + timeout_s
        if self._target is None:
            self._wait(None, deadline, StateKind.MOVING, "settling", idle_ok=True)
        else:
            self._wait_target(deadline, f"move to {self._target / self.units_per_deg:g} deg")

    def _wait_target(self, deadline_s: float, what: str) -> None:
        try:
            self._wait(self._target, deadline_s, StateKind.MOVING, what)
        finally:
            self._target = None

    def position(self) -> float:
        """TP (the encoder), degrees."""
        return self._tp_units() / self.units_per_deg

    def status(self) -> StageStatus:
        """One TS reading; ``fault`` is the unresolved fault (error bits, a failed move)."""
        ts = self._read_ts()
        kind = ts.state.kind
        warnings = frozenset({kind.value}) if kind in _NOTABLE else frozenset()
        return StageStatus(busy=kind in _BUSY, homed=ts.state.referenced, fault=self._fault,
                           warnings=warnings)

    @property
    def fault(self) -> str | None:
        """The fault seen and not yet resolved by :meth:`home` or :meth:`enable`."""
        return self._fault

    def limits(self) -> tuple[float, float]:
        """Soft limits ``SL``/``SR``, degrees (min, max)."""
        lo = codec.parse_float(self._query("SL", "?", idempotent=True), device=self.device,
                               what="SL")
        hi = codec.parse_float(self._query("SR", "?", idempotent=True), device=self.device,
                               what="SR")
        a, b = lo / self.units_per_deg, hi / self.units_per_deg
        return (a, b) if a <= b else (b, a)

    def stop(self) -> None:
        """``ST``: decelerate to a stop. A stage that is not moving is not an error."""
        self._target = None
        self._set("ST", ignore=_STATE_CODES)

    def enable(self, on: bool = True) -> None:
        """``MM1`` (DISABLE → READY) or ``MM0`` (READY → DISABLE). Enabling accepts the
        position the encoder kept, so it also resolves a recorded fault."""
        self._set("MM", "1" if on else "0")
        if on:
            self._fault = None

    def identity(self) -> Identity:
        """``VE`` (controller model, firmware) and ``ID?`` (stage), read once."""
        if self._identity is None:
            controller, firmware = codec.parse_version(self._query("VE", idempotent=True))
            stage = self._query("ID", "?", idempotent=True)
            model = f"{controller} {stage}".strip()
            self._identity = Identity(kind="smc100", model=model, firmware=firmware,
                                      address=str(self.address))
        return self._identity

    def close(self) -> None:
        with contextlib.suppress(serial.SerialException, OSError):
            self._link.close()
