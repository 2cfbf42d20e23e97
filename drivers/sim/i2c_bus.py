"""A simulated I2C bus that accepts real ``smbus2.i2c_msg`` objects, and a kernel-ABI adapter.

:class:`SimI2cBus` stands where ``smbus2.SMBus`` stands: ``i2c_rdwr(*msgs)`` reads each
message's ``addr``/``flags``/``len`` like the kernel does, fills read buffers with
``ctypes.memmove`` and hands written bytes to the device model at that address. Linux behaviour
it reproduces (hardware.md §4.3):

- an address nobody acknowledges fails the transfer with ``OSError(121, "Remote I/O error")``
  (EREMOTEIO, the usual Linux NACK errno); messages before it have already happened;
- a device may acknowledge fewer written bytes than sent (the ADS1100 takes only the first):
  the transfer then fails with errno 121 as well;
- address 0x00 is the general call: data 0x06 resets, 0x04 latches, every device that honours
  it acknowledges; nobody acknowledging is a NACK;
- more than 42 messages (I2C_RDWR_IOCTL_MAX_MSGS) or a message over 8192 bytes is EINVAL.

Timing: given a Clock, every message occupies the bus for its bits at ``bitrate_hz`` (START,
address and data bytes of 9 bits with the acknowledge, STOP; 100 kHz standard mode: 0.2 ms for
the ADS1100's one-byte write, 0.38 ms for its three-byte read), so reading a plate costs the
station time it costs on the wire; without a Clock transfers take no time. The time passes on
the clock of the thread that makes the transfer: buses read by workers of their own on
:meth:`VirtualClock.timeline <drivers.base.VirtualClock.timeline>` (as
:func:`drivers.ads1100.read_parallel` does) overlap like separate adapters, while transfers on
one bus still take their turns under its lock.

Fault injection (:meth:`SimI2cBus.inject_nack`): the next N transfers to an address NACK, or all
of them until cleared, with a chosen errno (121, 6 ENXIO or 5 EIO, as adapters differ).

:class:`IoctlI2cAdapter` goes one level lower: it answers the i2c-dev ``ioctl`` requests that
the *real* ``smbus2.SMBus`` makes (``I2C_FUNCS``, ``I2C_SLAVE``, ``I2C_RDWR``) and refuses
``I2C_SMBUS`` with EOPNOTSUPP, so ``monkeypatch.setattr(smbus2.smbus2, "ioctl", adapter.ioctl)``
runs smbus2's own ctypes marshalling byte for byte against the same device models, and any
SMBus-protocol call on an ADS1100 fails loudly.
"""

from __future__ import annotations

import ctypes
import errno
import os
import threading
from collections import Counter, deque
from dataclasses import dataclass
from typing import Any, Protocol

from smbus2 import I2cFunc, i2c_msg
from smbus2.smbus2 import (
    I2C_FUNCS,
    I2C_M_RD,
    I2C_PEC,
    I2C_RDWR,
    I2C_SLAVE,
    I2C_SLAVE_FORCE,
    I2C_SMBUS,
    i2c_rdwr_ioctl_data,
)

from drivers.base import Clock
from drivers.i2c import I2cBus

GENERAL_CALL_ADDRESS = 0x00
I2C_RDWR_IOCTL_MAX_MSGS = 42
I2C_MSG_MAX_LEN = 8192
I2C_M_TEN = 0x0010


def _oserror(code: int) -> OSError:
    return OSError(code, os.strerror(code))


class I2cDevice(Protocol):
    """A device model on a :class:`SimI2cBus`."""

    def i2c_write(self, data: bytes) -> int:
        """Take a write; return how many bytes were acknowledged."""
        ...

    def i2c_read(self, n: int) -> bytes:
        """Answer a read of ``n`` bytes (exactly ``n`` bytes)."""
        ...

    def general_call(self, command: int) -> bool:
        """Take a general-call data byte; True when acknowledged."""
        ...


@dataclass(frozen=True)
class Transaction:
    """One message as the bus saw it: ``kind`` ``"R"`` or ``"W"``, ``ok`` False on NACK."""

    kind: str
    address: int
    data: bytes
    ok: bool = True


@dataclass
class _Nack:
    remaining: int | None  # None: persistent
    errno: int


class SimI2cBus:
    """Simulated adapter ``i2c-<number>``; thread-safe (one transfer at a time, like the
    kernel's adapter lock). ``record`` keeps the last ``log_size`` messages in
    :attr:`transactions`."""

    def __init__(self, number: int = 1, *, record: bool = False, log_size: int = 100_000,
                 clock: Clock | None = None, bitrate_hz: float = 100_000.0) -> None:
        if not bitrate_hz > 0:
            raise ValueError(f"bitrate_hz {bitrate_hz!r}: expected a positive rate")
        self.number = int(number)
        self._clock = clock
        self.bitrate_hz = float(bitrate_hz)
        self._devices: dict[int, I2cDevice] = {}
        self._nacks: dict[int, _Nack] = {}
        self._lock = threading.RLock()
        self.transactions: deque[Transaction] | None = deque(maxlen=log_size) if record else None
        #: messages handled (acknowledged or not), for tests and speed checks
        self.message_count = 0

    @property
    def name(self) -> str:
        return f"i2c-{self.number}"

    # --- wiring --------------------------------------------------------------------------

    def attach(self, address: int, device: I2cDevice) -> None:
        """Put ``device`` at 7-bit ``address`` (ValueError if taken or invalid)."""
        if not 0x03 <= address <= 0x77:
            raise ValueError(f"address 0x{address:02x}: expected 0x03–0x77")
        with self._lock:
            if address in self._devices:
                raise ValueError(f"{self.name}: address 0x{address:02x} already in use")
            self._devices[address] = device

    def detach(self, address: int) -> I2cDevice:
        """Remove the device at ``address`` (an absent device from now on)."""
        with self._lock:
            return self._devices.pop(address)

    def device(self, address: int) -> I2cDevice | None:
        with self._lock:
            return self._devices.get(address)

    @property
    def addresses(self) -> tuple[int, ...]:
        with self._lock:
            return tuple(sorted(self._devices))

    # --- faults --------------------------------------------------------------------------

    def inject_nack(self, address: int, count: int | None = None, *,
                    errno_code: int = errno.EREMOTEIO) -> None:
        """NACK the next ``count`` messages to ``address`` (None: every one, until
        :meth:`clear_faults`), failing the transfer with ``errno_code``."""
        if count is not None and count < 0:
            raise ValueError("count must be non-negative or None")
        with self._lock:
            self._nacks[address] = _Nack(remaining=count, errno=errno_code)

    def clear_faults(self, address: int | None = None) -> None:
        with self._lock:
            if address is None:
                self._nacks.clear()
            else:
                self._nacks.pop(address, None)

    # --- transfers -----------------------------------------------------------------------

    def i2c_rdwr(self, *i2c_msgs: i2c_msg) -> None:
        """One combined transfer (repeated START between messages), like ``SMBus.i2c_rdwr``."""
        if len(i2c_msgs) > I2C_RDWR_IOCTL_MAX_MSGS:
            raise _oserror(errno.EINVAL)
        for m in i2c_msgs:
            if int(m.len) > I2C_MSG_MAX_LEN or int(m.flags) & I2C_M_TEN or int(m.addr) > 0x7F:
                raise _oserror(errno.EINVAL)
        with self._lock:
            for m in i2c_msgs:
                self._one(m)

    def message_time_s(self, n_bytes: int) -> float:
        """Time one message of ``n_bytes`` data bytes holds the bus, seconds."""
        return (2 + 9 * (1 + n_bytes)) / self.bitrate_hz

    def _one(self, m: i2c_msg) -> None:
        self.message_count += 1
        address = int(m.addr)
        n = int(m.len)
        if self._clock is not None:
            # the device acts on the message when its last byte is through
            self._clock.sleep(self.message_time_s(n))
        is_read = bool(int(m.flags) & I2C_M_RD)
        kind = "R" if is_read else "W"
        written = b"" if is_read else ctypes.string_at(m.buf, n)
        nack = self._nacks.get(address)
        if nack is not None and nack.remaining != 0:
            if nack.remaining is not None:
                nack.remaining -= 1
            self._log(kind, address, written, ok=False)
            raise _oserror(nack.errno)
        if address == GENERAL_CALL_ADDRESS:
            self._general_call(is_read, written)
            return
        device = self._devices.get(address)
        if device is None:
            self._log(kind, address, written, ok=False)
            raise _oserror(errno.EREMOTEIO)
        if is_read:
            data = device.i2c_read(n)
            if len(data) != n:
                raise RuntimeError(f"device at 0x{address:02x} answered {len(data)} of {n} bytes")
            if n:
                ctypes.memmove(m.buf, data, n)
            if self.transactions is not None:
                self._log(kind, address, data)
            return
        acked = device.i2c_write(written)
        if acked < n:
            self._log(kind, address, written, ok=False)
            raise _oserror(errno.EREMOTEIO)
        if self.transactions is not None:  # the common path of a plate's reads: no call
            self._log(kind, address, written)

    def _general_call(self, is_read: bool, written: bytes) -> None:
        if is_read or not self._devices:
            self._log("R" if is_read else "W", GENERAL_CALL_ADDRESS, written, ok=False)
            raise _oserror(errno.EREMOTEIO)
        if written:
            # every device sees the byte (a reset resets them all), whoever acknowledges it
            acks = [d.general_call(written[0]) for d in list(self._devices.values())]
            if not any(acks) or len(written) > 1:
                self._log("W", GENERAL_CALL_ADDRESS, written, ok=False)
                raise _oserror(errno.EREMOTEIO)
        self._log("W", GENERAL_CALL_ADDRESS, written)

    def _log(self, kind: str, address: int, data: bytes, ok: bool = True) -> None:
        if self.transactions is not None:
            self.transactions.append(Transaction(kind, address, bytes(data), ok))

    def general_call_reset(self) -> None:
        """Send the General Call reset (0x00, 0x06) as a master would."""
        self.i2c_rdwr(i2c_msg.write(GENERAL_CALL_ADDRESS, [0x06]))

    def close(self) -> None:
        """Nothing to release (present so the bus can stand in for ``smbus2.SMBus``)."""


class IoctlI2cAdapter:
    """The kernel side of ``/dev/i2c-N`` for the real ``smbus2.SMBus``.

    Patch it in with ``monkeypatch.setattr(smbus2.smbus2, "ioctl", adapter.ioctl)`` and open
    ``SMBus(<any existing file>)``. ``funcs`` is what ``I2C_FUNCS`` reports (default: plain I2C
    only). :attr:`requests` counts every ioctl request; :attr:`refused_smbus` counts the
    ``I2C_SMBUS`` calls refused with EOPNOTSUPP.
    """

    def __init__(self, bus: I2cBus, *, funcs: int = int(I2cFunc.I2C)) -> None:
        self._bus = bus
        self.funcs = int(funcs)
        self.slave_address: int | None = None
        self.requests: Counter[int] = Counter()
        self.refused_smbus = 0

    def ioctl(self, fd: int, request: int, arg: Any = 0, mutate_flag: bool = True) -> int:
        """``fcntl.ioctl`` as i2c-dev answers it."""
        self.requests[request] += 1
        if request == I2C_FUNCS:
            arg.value = self.funcs
            return 0
        if request in (I2C_SLAVE, I2C_SLAVE_FORCE):
            address = int(arg)
            if not 0 <= address <= 0x7F:
                raise _oserror(errno.EINVAL)
            self.slave_address = address
            return 0
        if request == I2C_RDWR:
            data = arg if isinstance(arg, i2c_rdwr_ioctl_data) else \
                i2c_rdwr_ioctl_data.from_buffer(arg)
            count = int(data.nmsgs)
            if count > I2C_RDWR_IOCTL_MAX_MSGS:
                raise _oserror(errno.EINVAL)
            msgs = [data.msgs[i] for i in range(count)]
            self._bus.i2c_rdwr(*msgs)
            return count
        if request == I2C_SMBUS:
            self.refused_smbus += 1
            raise _oserror(errno.EOPNOTSUPP)
        if request == I2C_PEC:
            raise _oserror(errno.EOPNOTSUPP)
        raise _oserror(errno.ENOTTY)
