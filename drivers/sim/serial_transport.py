"""Serving a line-oriented device simulator over a real pty or an in-process pyserial URL.

A simulator implements :class:`LineDevice` (bytes of one command line in, replies out); this
module frames the byte stream into lines and delivers the replies — on a pty (the real tty code
path of ``serial.Serial``) or through the ``simserial://NAME`` URL handler (fast, no thread for
replies without delay). Both run the same simulator object, so a scripted exchange gives
byte-identical replies on either transport.
"""

from __future__ import annotations

import contextlib
import errno
import os
import pty
import select
import threading
import time
import tty
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol


@dataclass(frozen=True)
class Reply:
    """Bytes a device sends back; ``delay_s`` is wall-clock latency before they appear (a slow
    device, or a reply late past the client's timeout)."""

    data: bytes
    delay_s: float = 0.0


class LineDevice(Protocol):
    """A device that answers command lines (without their terminator)."""

    def handle_line(self, line: bytes) -> Sequence[Reply]: ...


class LineFramer:
    """Splits a byte stream on CR and/or LF; empty lines (the LF of a CRLF) are dropped."""

    def __init__(self, max_line: int = 4096) -> None:
        self._buf = bytearray()
        self._max = max_line

    def feed(self, data: bytes) -> list[bytes]:
        self._buf += data
        lines: list[bytes] = []
        while True:
            cut = [i for i in (self._buf.find(b"\r"), self._buf.find(b"\n")) if i >= 0]
            if not cut:
                break
            i = min(cut)
            line = bytes(self._buf[:i])
            del self._buf[: i + 1]
            if line:
                lines.append(line)
        if len(self._buf) > self._max:  # a device discards an overlong unterminated line
            self._buf.clear()
        return lines


class PtyServer:
    """Runs ``device`` behind a pseudo-terminal; :attr:`port` is the path a client opens.

    The slave is put in raw mode before anyone can open it and kept open for the server's
    lifetime, so the simulator never reads its own echo and never sees EIO between clients.
    """

    def __init__(self, device: LineDevice) -> None:
        self._device = device
        self._master, self._slave = pty.openpty()
        tty.setraw(self._slave)
        self.port = os.ttyname(self._slave)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, name=f"pty-sim {self.port}",
                                        daemon=True)
        self._framer = LineFramer()

    def start(self) -> PtyServer:
        self._thread.start()
        return self

    def _serve(self) -> None:
        while not self._stop.is_set():
            try:
                ready, _, _ = select.select([self._master], [], [], 0.05)
                if not ready:
                    continue
                data = os.read(self._master, 4096)
            except OSError as exc:
                if exc.errno in (errno.EIO, errno.EBADF):
                    if self._stop.is_set():
                        return
                    time.sleep(0.01)
                    continue
                raise
            for line in self._framer.feed(data):
                for reply in self._device.handle_line(line):
                    if reply.delay_s > 0 and self._stop.wait(reply.delay_s):
                        return
                    if reply.data:
                        os.write(self._master, reply.data)

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        for fd in (self._master, self._slave):
            with contextlib.suppress(OSError):
                os.close(fd)

    def __enter__(self) -> PtyServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


class DeviceRegistry:
    """Named simulators reachable as ``simserial://NAME`` from ``serial.serial_for_url``."""

    def __init__(self) -> None:
        self._devices: dict[str, LineDevice] = {}
        self._lock = threading.Lock()

    def add(self, name: str, device: LineDevice) -> str:
        with self._lock:
            if name in self._devices:
                raise ValueError(f"simulated serial device {name!r} exists already")
            self._devices[name] = device
        return f"simserial://{name}"

    def remove(self, name: str) -> None:
        with self._lock:
            self._devices.pop(name, None)

    def get(self, name: str) -> LineDevice | None:
        with self._lock:
            return self._devices.get(name)


#: The registry the URL handler looks names up in (one per process, like pyserial's own
#: handler table: a URL is a process-wide name by nature).
REGISTRY = DeviceRegistry()
