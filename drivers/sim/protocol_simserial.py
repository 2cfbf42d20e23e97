"""pyserial URL handler ``simserial://NAME``: a serial port whose far end is the simulator
registered under NAME in :data:`drivers.sim.serial_transport.REGISTRY`.

Enable it with ``serial.protocol_handler_packages.append("drivers.sim")`` (done by
:func:`drivers.transport.open_serial`).
"""

from __future__ import annotations

import threading
import urllib.parse
from typing import Any

from serial import SerialException
from serial.serialutil import PortNotOpenError, to_bytes
from serial.urlhandler import protocol_loop

from drivers.sim.serial_transport import REGISTRY, LineDevice, LineFramer


class Serial(protocol_loop.Serial):  # type: ignore[misc]
    """A loop port whose writes go to a simulated device and whose reads return its replies."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        self._device: LineDevice | None = None
        self._framer = LineFramer()
        self._timers: list[threading.Timer] = []
        super().__init__(*args, **kwargs)

    def from_url(self, url: str) -> None:
        parts = urllib.parse.urlsplit(url)
        if parts.scheme != "simserial" or not parts.netloc:
            raise SerialException(f"expected simserial://NAME, got {url!r}")
        device = REGISTRY.get(parts.netloc)
        if device is None:
            raise SerialException(f"no simulated serial device named {parts.netloc!r}")
        self._device = device

    def write(self, data: Any) -> int:
        if not self.is_open or self._device is None:
            raise PortNotOpenError()
        raw = to_bytes(data)
        for line in self._framer.feed(raw):
            for reply in self._device.handle_line(line):
                if reply.delay_s > 0:
                    timer = threading.Timer(reply.delay_s, self._deliver, args=(reply.data,))
                    timer.daemon = True
                    self._timers.append(timer)
                    timer.start()
                else:
                    self._deliver(reply.data)
        return len(raw)

    def _deliver(self, data: bytes) -> None:
        if not self.is_open or self.queue is None:
            return
        for i in range(len(data)):
            self.queue.put(data[i : i + 1])

    def close(self) -> None:
        for timer in self._timers:
            timer.cancel()
        self._timers.clear()
        super().close()
