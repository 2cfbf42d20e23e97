"""Typed device errors: each names the device and says what happened, in one line."""

from __future__ import annotations

from harness.core.errors import HarnessError


class DeviceError(HarnessError):
    """A device could not be used; ``device`` names it (e.g. ``zaber-ascii /dev/ttyUSB0 1/1``)."""

    def __init__(self, device: str, what: str) -> None:
        super().__init__(f"{device}: {what}")
        self.device = device
        self.what = what


class DeviceNotAnswering(DeviceError):
    """No reply (or no complete reply) within the timeout; NACK after the bounded retries."""


class ProtocolError(DeviceError):
    """A reply that breaks the protocol: bad checksum, wrong message id, garbage, partial line."""


class DeviceFault(DeviceError):
    """The device reports a fault: stage fault flag, CiA 402 FAULT, ADC stuck busy, limit hit."""


class OperatorAbort(HarnessError):
    """The operator aborted (typed abort, or end of input): the run is INCOMPLETE."""
