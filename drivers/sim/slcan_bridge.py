"""A simulated serial-line CAN adapter (slcan, the Lawicel ASCII protocol of USB-CAN adapters
such as the CANable) on a pseudo-terminal, bridged to a python-can bus of this process.

python-can's ``virtual`` interface does not cross processes, and ``udp_multicast`` needs
msgpack and a multicast route. A pty does both: ``harness simulate stage --protocol cia402``
puts the drive simulator on a ``virtual`` channel inside its own process and serves this
adapter on a pty, and the production driver opens it with python-can's own ``slcan``
interface (``interface = "slcan"``, ``channel = "/dev/pts/N"``) — the same driver, canopen
and python-can code as on a station with a USB-CAN adapter.

Frames: the host's ``tIIILDD…\\r`` (standard) and ``TIIIIIIIILDD…\\r`` (extended) go onto the
bus and are acknowledged ``z\\r``/``Z\\r``; frames on the bus come back in the same notation.
Adapter commands (``O``, ``C``, ``L``, ``Sn``, ...) are acknowledged with ``\\r``.
"""

from __future__ import annotations

import contextlib
import errno
import os
import pty
import select
import threading
import tty

import can


def encode_frame(msg: can.Message) -> bytes:
    """One frame in slcan notation, with its CR."""
    if msg.is_extended_id:
        head = f"T{msg.arbitration_id:08X}{msg.dlc:d}"
    else:
        head = f"t{msg.arbitration_id:03X}{msg.dlc:d}"
    return (head + bytes(msg.data).hex().upper() + "\r").encode("ascii")


def decode_frame(line: bytes) -> can.Message | None:
    """The data frame of a host line, or None for an adapter command or a malformed line."""
    text = line.decode("ascii", "replace")
    width = {"t": 3, "T": 8}.get(text[:1])
    if width is None or len(text) < 2 + width:
        return None
    try:
        arbitration_id = int(text[1:1 + width], 16)
        dlc = int(text[1 + width])
        data = bytes.fromhex(text[2 + width:2 + width + 2 * dlc])
    except ValueError:
        return None
    if not 0 <= dlc <= 8 or len(data) != dlc:
        return None
    return can.Message(arbitration_id=arbitration_id, is_extended_id=width == 8, data=data)


class SlcanPtyBridge:
    """The adapter on a pty; :attr:`port` is the path the host opens. ``bus`` is the
    python-can bus of this process the frames are bridged to (owned by the caller)."""

    def __init__(self, bus: can.BusABC) -> None:
        self._bus = bus
        self._master, self._slave = pty.openpty()
        tty.setraw(self._slave)  # before the host can open it: no echo, no line discipline
        self.port = os.ttyname(self._slave)
        self._stop = threading.Event()
        self._write_lock = threading.Lock()
        self._threads = [threading.Thread(target=self._from_host, daemon=True,
                                          name=f"slcan-rx {self.port}"),
                         threading.Thread(target=self._to_host, daemon=True,
                                          name=f"slcan-tx {self.port}")]

    def start(self) -> SlcanPtyBridge:
        for t in self._threads:
            t.start()
        return self

    def _write(self, data: bytes) -> None:
        with self._write_lock, contextlib.suppress(OSError):
            os.write(self._master, data)

    def _from_host(self) -> None:
        buffer = bytearray()
        while not self._stop.is_set():
            try:
                ready, _, _ = select.select([self._master], [], [], 0.05)
                if not ready:
                    continue
                buffer += os.read(self._master, 4096)
            except OSError as exc:
                if exc.errno in (errno.EIO, errno.EBADF):  # no host has the pty open
                    self._stop.wait(0.01)
                    continue
                raise
            while b"\r" in buffer:
                line, _, rest = bytes(buffer).partition(b"\r")
                buffer[:] = rest
                self._handle(line)

    def _handle(self, line: bytes) -> None:
        if not line:
            return
        msg = decode_frame(line)
        if msg is None:
            # an adapter command (open, close, bit rate, ...): acknowledged, nothing to do
            self._write(b"\a" if line[:1] in (b"t", b"T") else b"\r")
            return
        self._bus.send(msg)
        self._write(b"Z\r" if msg.is_extended_id else b"z\r")

    def _to_host(self) -> None:
        while not self._stop.is_set():
            msg = self._bus.recv(0.05)
            if msg is not None and not msg.is_remote_frame and not msg.is_error_frame:
                self._write(encode_frame(msg))

    def stop(self) -> None:
        self._stop.set()
        for t in self._threads:
            if t.is_alive():
                t.join(timeout=2.0)
        for fd in (self._master, self._slave):
            with contextlib.suppress(OSError):
                os.close(fd)
