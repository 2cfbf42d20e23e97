"""Plain-I2C buses for the ADS1100s: opening ``/dev/i2c-N`` with smbus2, and a bus scan.

Everything here talks to a bus through ``i2c_rdwr(*msgs)`` only (hardware.md §4.2,
calibration.md §8): the ADS1100 has no register pointer, so the SMBus register calls
(``read_byte_data``, ``read_i2c_block_data``, ...) would write their register byte into the
chip's configuration register. A scan therefore probes with a 3-byte *read* and never writes, so
it cannot disturb a configured converter.
"""

from __future__ import annotations

import errno
import os
from collections.abc import Iterable, Sequence
from typing import Protocol

from smbus2 import I2cFunc, SMBus, i2c_msg

from drivers.errors import DeviceError, DeviceNotAnswering

#: 7-bit addresses of the ADS1100A0…A7 (factory-set per part; verify by scan, calibration.md §7).
ADS1100_ADDRESSES: tuple[int, ...] = tuple(range(0x48, 0x50))

#: errno values with which Linux adapter drivers report an address or data NACK. Which one a
#: station's adapter uses varies (hardware.md §7), so all three mean "nobody acknowledged".
NACK_ERRNOS: frozenset[int] = frozenset({errno.EREMOTEIO, errno.ENXIO, errno.EIO})

#: Transient bus errors worth a bounded retry: NACKs plus clock-stretch timeout and lost
#: arbitration / bus busy (ETIMEDOUT, EAGAIN), which some adapters report on a glitch.
RETRY_ERRNOS: frozenset[int] = NACK_ERRNOS | {errno.ETIMEDOUT, errno.EAGAIN}


class I2cBus(Protocol):
    """Anything that performs combined I2C transfers: ``smbus2.SMBus`` or a simulated bus."""

    def i2c_rdwr(self, *i2c_msgs: i2c_msg) -> None: ...


class ClosableI2cBus(I2cBus, Protocol):
    """A bus its opener owns and closes."""

    def close(self) -> None: ...


def bus_name(bus_number: int) -> str:
    """``i2c-N``, the kernel's name of adapter N (used in every error message)."""
    return f"i2c-{bus_number}"


def device_name(bus_number: int, address: int) -> str:
    """``i2c-N:0xAA``: names one device in errors and in its Identity."""
    return f"i2c-{bus_number}:0x{address:02x}"


def describe_oserror(exc: OSError) -> str:
    """``[Errno 121] Remote I/O error`` (also for an OSError built without a message)."""
    text = exc.strerror or (os.strerror(exc.errno) if exc.errno is not None else str(exc))
    return f"[Errno {exc.errno}] {text}"


def open_bus(bus_number: int, *, path: str | os.PathLike[str] | None = None) -> SMBus:
    """Open ``/dev/i2c-N`` (or ``path``, e.g. a temp file under the kernel-ABI fake of the
    simulator) and check that the adapter can do plain I2C transfers (``I2C_FUNC_I2C``, which
    ``I2C_RDWR`` needs; an SMBus-only adapter cannot talk to an ADS1100).

    Raises DeviceNotAnswering when the device node cannot be opened, DeviceError when the adapter
    lacks plain I2C.
    """
    if isinstance(bus_number, bool) or not isinstance(bus_number, int) or bus_number < 0:
        raise DeviceError("i2c", f"bus number {bus_number!r}: expected a non-negative integer")
    name = bus_name(bus_number)
    where = os.fspath(path) if path is not None else f"/dev/i2c-{bus_number}"
    try:
        bus = SMBus(where)
    except OSError as exc:
        raise DeviceNotAnswering(name, f"cannot open {where}: {describe_oserror(exc)}") from None
    if not (int(bus.funcs) & int(I2cFunc.I2C)):
        bus.close()
        raise DeviceError(name, f"{where}: the adapter does not support plain I2C transfers "
                                "(I2C_FUNC_I2C), which the ADS1100 needs")
    return bus


def probe(bus: I2cBus, address: int, *, bus_number: int, attempts: int = 1) -> bool:
    """True when ``address`` acknowledges a 3-byte read (no write: a configured ADS1100 keeps
    its configuration). A NACK is False; any other bus error raises DeviceError."""
    if not 0x03 <= address <= 0x77:
        raise DeviceError(bus_name(bus_number), f"address 0x{address:02x}: not a 7-bit "
                                                "device address (0x03–0x77)")
    for _ in range(max(1, attempts)):
        msg = i2c_msg.read(address, 3)
        try:
            bus.i2c_rdwr(msg)
        except OSError as exc:
            if exc.errno in RETRY_ERRNOS:
                continue
            raise DeviceError(device_name(bus_number, address),
                              f"probe failed: {describe_oserror(exc)}") from None
        return True
    return False


def scan(bus: I2cBus, *, bus_number: int, addresses: Iterable[int] = ADS1100_ADDRESSES,
         attempts: int = 1) -> tuple[int, ...]:
    """The addresses among ``addresses`` (default 0x48–0x4F) that answer, in ascending order."""
    return tuple(a for a in sorted(set(addresses))
                 if probe(bus, a, bus_number=bus_number, attempts=attempts))


def require_addresses(bus: I2cBus, expected: Sequence[int], *, bus_number: int,
                      attempts: int = 3) -> None:
    """Raise DeviceNotAnswering listing every expected address that does not answer (each is
    probed up to ``attempts`` times, so one glitch does not fail a station check)."""
    missing = [a for a in sorted(set(expected))
               if not probe(bus, a, bus_number=bus_number, attempts=attempts)]
    if missing:
        raise DeviceNotAnswering(
            bus_name(bus_number),
            f"no answer at {format_addresses(missing)} "
            f"(expected {format_addresses(sorted(set(expected)))})")


def format_addresses(addresses: Iterable[int]) -> str:
    """``0x48, 0x4a``."""
    return ", ".join(f"0x{a:02x}" for a in addresses)
