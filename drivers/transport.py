"""Opening serial transports by pyserial URL (device path, ``socket://``, ``simserial://``...)."""

from __future__ import annotations

from typing import Any

import serial

from drivers.errors import DeviceNotAnswering

_HANDLERS = "drivers.sim"


def open_serial(url: str, *, baudrate: int, timeout_s: float, xonxoff: bool = False,
                exclusive: bool = True, device: str = "serial port") -> serial.SerialBase:
    """Open ``url`` with pyserial; ``exclusive`` locks a real tty so that a second harness on
    the same table fails at once instead of interleaving commands."""
    if _HANDLERS not in serial.protocol_handler_packages:
        serial.protocol_handler_packages.append(_HANDLERS)
    kwargs: dict[str, Any] = {"baudrate": baudrate, "timeout": timeout_s, "xonxoff": xonxoff,
                              "write_timeout": timeout_s}
    if "://" not in url:
        kwargs["exclusive"] = exclusive
    try:
        return serial.serial_for_url(url, **kwargs)
    except (serial.SerialException, OSError, ValueError) as exc:
        raise DeviceNotAnswering(f"{device} {url}", f"cannot open: {exc}") from None
