"""TI ADS1100 16-bit ΔΣ ADC (SBAS239B) on I2C through smbus2's plain transfers.

Wire protocol (hardware.md §4, calibration.md §7–8):

- write: ONE byte, the configuration register (``i2c_msg.write(addr, [config])``);
- read: 3 bytes, output high, output low, configuration (``i2c_msg.read(addr, 3)``).

Only ``bus.i2c_rdwr`` is used: the SMBus register calls prepend a register byte that the chip
would take as its configuration.

Configuration byte: bit 7 ST/BSY, bits 6–5 reserved (0), bit 4 SC (1 = single-shot), bits 3–2 DR
(00 = 128, 01 = 32, 10 = 16, 11 = 8 samples/s), bits 1–0 PGA (×1, 2, 4, 8); power-up 0x8C.

Output: 16-bit two's complement, MSB first; at 12/14/15-bit resolution the value is right-aligned
and sign-extended, so the valid range is [MinCode, −MinCode − 1]. A code at either end is clipped
(saturated) and counted in :attr:`Samples.saturated`.

Two acquisition modes:

- **single-shot** (``single_shot=True``): each conversion is started by writing ST = 1 and polled
  until ST/BSY reads 0; a busy flag that never clears raises DeviceFault after
  ``busy_timeout_periods`` conversion periods;
- **continuous**: the chip converts back to back and has no data-ready flag (ST/BSY always reads
  1), so reads are paced by time on the Clock, at least ``(1 + rate_margin)/DR`` apart, measured
  from the end of the previous read; a conversion is therefore never returned twice as long as
  the chip's oscillator is not slower than nominal by more than ``rate_margin``. The first
  conversion after a configuration change is read and discarded by :meth:`Ads1100.configure`,
  and the first conversion of every ``read_codes``/``read_code`` call began after the call (a
  "fresh" conversion).

A plate is read by :func:`read_parallel`: the channels of one bus interleaved on one thread,
every bus on a worker of its own, so that separate buses' transfers overlap in time.

Every read checks the configuration byte against the configured one, so a chip that was reset
(general call, brown-out) or a garbled transfer raises ProtocolError instead of returning a code
taken with the wrong gain or resolution. NACKs and other transient bus errors are retried a
bounded number of times (:attr:`Ads1100.retries` counts them), then DeviceNotAnswering.
"""

from __future__ import annotations

import ctypes
import heapq
import math
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from smbus2 import i2c_msg

from drivers.base import Channel, Clock, Identity, Samples, run_overlapped
from drivers.errors import DeviceError, DeviceFault, DeviceNotAnswering, ProtocolError
from drivers.i2c import RETRY_ERRNOS, I2cBus, describe_oserror, device_name
from harness.core.errors import InputError
from harness.core.model import ADS1100_MIN_CODE, ADS1100_PGA

#: Data rates by DR1:DR0 code (Linux ti-ads1100.c ``ads1100_data_rate[]``).
DATA_RATES_SPS: tuple[int, ...] = (128, 32, 16, 8)
#: Resolution in bits per data rate (datasheet Table I).
RESOLUTION_BITS: dict[int, int] = {128: 12, 32: 14, 16: 15, 8: 16}

ST_BSY = 0x80
RESERVED_BITS = 0x60
SC = 0x10
DR_MASK = 0x0C
PGA_MASK = 0x03
#: Power-up configuration: continuous, 8 SPS, PGA 1 (ST/BSY reads 1 in continuous mode).
POWER_UP_CONFIG = 0x8C


def _one_of(value: object, allowed: tuple[int, ...]) -> bool:
    """An int (not a bool, not a float that happens to compare equal) among ``allowed``."""
    return isinstance(value, int) and not isinstance(value, bool) and value in allowed


def _device(device: str) -> str:
    return device or "ADS1100"


@dataclass(frozen=True)
class Ads1100Config:
    """The settable fields of the configuration register."""

    data_rate_sps: int = 8
    pga: int = 1
    single_shot: bool = False

    def __post_init__(self) -> None:
        if not _one_of(self.data_rate_sps, DATA_RATES_SPS):
            raise InputError(f"data rate {self.data_rate_sps!r}: expected one of 8, 16, 32, "
                             "128 samples/s")
        if not _one_of(self.pga, ADS1100_PGA):
            raise InputError(f"pga {self.pga!r}: expected one of 1, 2, 4, 8")
        if not isinstance(self.single_shot, bool):
            raise InputError(f"single_shot {self.single_shot!r}: expected True or False")

    @property
    def min_code(self) -> int:
        """Most negative output code (−2048 … −32768)."""
        return ADS1100_MIN_CODE[self.data_rate_sps]

    @property
    def max_code(self) -> int:
        """Most positive output code, −MinCode − 1."""
        return -self.min_code - 1

    @property
    def resolution_bits(self) -> int:
        return RESOLUTION_BITS[self.data_rate_sps]

    @property
    def period_s(self) -> float:
        """Nominal conversion period 1/DR, seconds."""
        return 1.0 / self.data_rate_sps

    def encode(self, *, start: bool = False) -> int:
        """The configuration byte; ``start`` sets ST (starts a conversion in single-shot mode,
        ignored by the chip in continuous mode)."""
        dr = DATA_RATES_SPS.index(self.data_rate_sps)
        byte = (dr << 2) | ADS1100_PGA.index(self.pga)
        if self.single_shot:
            byte |= SC
        if start:
            byte |= ST_BSY
        return byte

    @staticmethod
    def decode(byte: int, *, device: str = "") -> tuple[Ads1100Config, bool]:
        """(configuration, ST/BSY bit) of a configuration byte as read back; ProtocolError when
        the reserved bits 6–5 are not 0 (the chip always reads them as 0)."""
        if not 0 <= byte <= 0xFF:
            raise ProtocolError(_device(device), f"configuration byte {byte!r}: not a byte")
        if byte & RESERVED_BITS:
            raise ProtocolError(_device(device), f"configuration readback 0x{byte:02x} has the "
                                                 "reserved bits 6–5 set")
        config = Ads1100Config(data_rate_sps=DATA_RATES_SPS[(byte & DR_MASK) >> 2],
                               pga=ADS1100_PGA[byte & PGA_MASK], single_shot=bool(byte & SC))
        return config, bool(byte & ST_BSY)


def encode_code(code: int, data_rate_sps: int) -> bytes:
    """The two output bytes the chip sends for ``code`` (sign-extended 16-bit, MSB first)."""
    min_code = ADS1100_MIN_CODE[data_rate_sps]
    if not min_code <= code <= -min_code - 1:
        raise ValueError(f"code {code} outside [{min_code}, {-min_code - 1}] at "
                         f"{data_rate_sps} SPS")
    return (code & 0xFFFF).to_bytes(2, "big")


def decode_code(hi: int, lo: int, data_rate_sps: int, *, device: str = "") -> int:
    """Signed code of the output bytes at a data rate's resolution.

    The low ``bits`` bits are a two's complement number; the chip sign-extends it to 16 bits, so
    upper bits that are not copies of the sign bit cannot come from an ADS1100 and raise
    ProtocolError (a garbled or misattributed reply, never a silently wrong code).
    """
    bits = RESOLUTION_BITS[data_rate_sps]
    raw = ((hi & 0xFF) << 8) | (lo & 0xFF)
    low = raw & ((1 << bits) - 1)
    code = low - (1 << bits) if low & (1 << (bits - 1)) else low
    if (code & 0xFFFF) != raw:
        raise ProtocolError(_device(device), f"output 0x{raw:04x} is not a sign-extended "
                                             f"{bits}-bit code at {data_rate_sps} SPS")
    return code


@dataclass(frozen=True)
class Reading:
    """One decoded 3-byte read."""

    code: int
    config: Ads1100Config
    busy: bool
    saturated: bool


def decode_reply(data: bytes, *, device: str = "") -> Reading:
    """Decode a 3-byte read (output high, output low, configuration). The resolution comes from
    the configuration byte in the same reply. Raises ProtocolError for anything an ADS1100
    cannot send."""
    if len(data) != 3:
        raise ProtocolError(_device(device), f"reply of {len(data)} bytes: expected 3")
    config, busy = Ads1100Config.decode(data[2], device=device)
    code = decode_code(data[0], data[1], config.data_rate_sps, device=device)
    return Reading(code=code, config=config, busy=busy,
                   saturated=code in (config.min_code, config.max_code))


@dataclass(frozen=True)
class RetryEvent:
    """A transient bus error that was retried (for the journal)."""

    device: str
    operation: str
    errno: int | None
    attempt: int
    t_s: float


class Ads1100(Channel):
    """One ADS1100 at ``address`` on ``bus`` (a ``smbus2.SMBus`` or the simulated bus).

    ``bus_number`` names the bus in errors and the Identity (``i2c-N:0x48``); the bus itself is
    owned by the caller. ``max_retries`` retries per transfer on NACK (errno 121/6/5) and other
    transient errors, ``retry_sleep_s`` apart; ``rate_margin`` is the tolerated slowness of the
    chip's oscillator in continuous mode (reads are ``(1 + rate_margin)/DR`` apart);
    ``busy_timeout_periods`` bounds a single-shot conversion in nominal periods;
    ``on_retry`` is called with a :class:`RetryEvent` for each retry (from the thread reading
    the channel's bus: in :func:`read_parallel`, the bus's worker).
    """

    def __init__(self, bus: I2cBus, address: int, clock: Clock, *, bus_number: int,
                 max_retries: int = 3, retry_sleep_s: float = 0.002, rate_margin: float = 0.05,
                 busy_timeout_periods: float = 5.0,
                 on_retry: Callable[[RetryEvent], None] | None = None) -> None:
        if not 0x03 <= address <= 0x77:
            raise InputError(f"I2C address 0x{address:x}: expected a 7-bit address")
        if max_retries < 0 or retry_sleep_s < 0:
            raise InputError("max_retries and retry_sleep_s must be non-negative")
        if not 0.0 <= rate_margin < 1.0:
            raise InputError(f"rate_margin {rate_margin!r}: expected [0, 1)")
        if not busy_timeout_periods >= 1.5:
            raise InputError(f"busy_timeout_periods {busy_timeout_periods!r}: expected ≥ 1.5")
        self._bus = bus
        self._address = address
        self._read_msg = i2c_msg.read(address, 3)
        self._write_msgs: dict[int, i2c_msg] = {}
        self._clock = clock
        self._bus_number = bus_number
        self._device = device_name(bus_number, address)
        self._max_retries = max_retries
        self._retry_sleep_s = retry_sleep_s
        self._rate_margin = rate_margin
        self._busy_timeout_periods = busy_timeout_periods
        self._on_retry = on_retry
        self._config = Ads1100Config()
        self._configured = False
        self._next_read_s = -math.inf
        #: Transfers retried after a transient error, since construction.
        self.retries = 0
        #: Continuous-mode conversions discarded after a configuration change.
        self.discarded = 0

    # --- Channel -------------------------------------------------------------------------

    @property
    def device(self) -> str:
        """``i2c-N:0xAA``."""
        return self._device

    @property
    def address(self) -> int:
        return self._address

    @property
    def bus_number(self) -> int:
        return self._bus_number

    @property
    def config(self) -> Ads1100Config:
        return self._config

    @property
    def data_rate_sps(self) -> int:
        return self._config.data_rate_sps

    @property
    def pga(self) -> int:
        return self._config.pga

    @property
    def single_shot(self) -> bool:
        return self._config.single_shot

    @property
    def read_period_s(self) -> float:
        """Minimum time between continuous-mode reads: (1 + rate_margin)/DR."""
        return self._config.period_s * (1.0 + self._rate_margin)

    @property
    def busy_timeout_s(self) -> float:
        """How long a single-shot conversion may stay busy before DeviceFault."""
        return self._config.period_s * self._busy_timeout_periods

    def identity(self) -> Identity:
        return Identity(kind="ADS1100", model="ADS1100", address=self._device)

    def configure(self, *, data_rate_sps: int, pga: int, single_shot: bool = False) -> None:
        """Write the configuration and verify it by reading it back (ProtocolError on
        mismatch). Continuous mode starts converting at once, and configure returns after the
        first conversion under the new settings was read and discarded (about 1/DR); single-shot
        mode powers down until a conversion is requested."""
        config = Ads1100Config(data_rate_sps=data_rate_sps, pga=pga, single_shot=single_shot)
        self._configured = False  # until verified: a failed configure is redone before reading
        self._write(config.encode(), "configuration write")
        readback = self._read(config, "configuration readback", check=False)
        got = readback[2]
        want = config.encode()
        # ST/BSY is 1 in continuous mode; in single-shot mode it may still show a conversion
        # that was running when the mode changed, so only bits 6–0 are compared there.
        ok = (got & 0x7F) == want if single_shot else got == (want | ST_BSY)
        if not ok:
            raise ProtocolError(self._device, f"configuration readback 0x{got:02x} after "
                                              f"writing 0x{want:02x}")
        self._config = config
        self._configured = True
        self._next_read_s = self._clock.now() + self.read_period_s
        if not single_shot:
            # The first conversion after a configuration change may have begun under the old
            # settings: wait for it and discard it here, so that every conversion read_codes
            # returns — and the number of conversions it reads — does not depend on whether a
            # configuration preceded it.
            self._clock.sleep(self._next_read_s - self._clock.now())
            self._read(config, "first conversion after configuration")
            self.discarded += 1
            self._next_read_s = self._clock.now() + self.read_period_s

    def read_code(self) -> int:
        return self.read_codes(1).codes[0]

    def read_codes(self, n: int) -> Samples:
        return read_parallel([self], n)[0]

    # --- transfers -----------------------------------------------------------------------

    def _transfer(self, msg: i2c_msg, operation: str) -> None:
        last: OSError | None = None
        attempts = self._max_retries + 1
        for attempt in range(1, attempts + 1):
            try:
                self._bus.i2c_rdwr(msg)
                return
            except OSError as exc:
                if exc.errno not in RETRY_ERRNOS:
                    raise DeviceError(self._device, f"{operation} failed: "
                                                    f"{describe_oserror(exc)}") from None
                last = exc
            if attempt == attempts:
                break
            self.retries += 1
            if self._on_retry is not None:
                self._on_retry(RetryEvent(device=self._device, operation=operation,
                                          errno=last.errno, attempt=attempt,
                                          t_s=self._clock.now()))
            self._clock.sleep(self._retry_sleep_s)
        assert last is not None
        raise DeviceNotAnswering(self._device, f"{operation}: no acknowledge after {attempts} "
                                               f"attempts ({describe_oserror(last)})")

    def _write(self, byte: int, operation: str) -> None:
        # one message per configuration byte, built once: a plate's single-shot reading sends
        # one per conversion and channel
        msg = self._write_msgs.get(byte)
        if msg is None:
            msg = self._write_msgs[byte] = i2c_msg.write(self._address, [byte])
        self._transfer(msg, operation)

    def _read(self, config: Ads1100Config, operation: str, *, check: bool = True) -> bytes:
        msg = self._read_msg  # reused: its bytes are copied out before the next transfer
        self._transfer(msg, operation)
        data = ctypes.string_at(msg.buf, 3)
        if check:
            self._check(data, config)
        return data

    def _check(self, data: bytes, config: Ads1100Config) -> Reading:
        """Decode a reply and insist it was taken with ``config``."""
        reading = decode_reply(data, device=self._device)
        if reading.config != config or (not config.single_shot and not reading.busy):
            raise ProtocolError(self._device, f"configuration readback 0x{data[2]:02x}, "
                                              f"configured 0x{config.encode():02x}: device "
                                              "reset or bus error")
        return reading

    def _ensure_configured(self) -> None:
        if not self._configured:
            c = self._config
            self.configure(data_rate_sps=c.data_rate_sps, pga=c.pga, single_shot=c.single_shot)


class _Acquisition:
    """The read schedule of one channel inside :func:`read_parallel`."""

    def __init__(self, ch: Ads1100, n: int, now: float) -> None:
        self.ch = ch
        self.n = n
        self.codes: list[int] = []
        self.saturated = 0
        self.t_first = math.nan
        self.t_last = math.nan
        self.config = ch.config
        self.period = self.config.period_s
        self.starting = True
        self.t_start = now
        if self.config.single_shot:
            self.due = now
        else:
            # The conversion seen by a read at r completed after r − P and so began after
            # r − 2P (P ≥ the true period): reading at ≥ now + 2P returns one that began after
            # the call, and ≥ P after the previous read a conversion not returned before.
            self.due = max(now + 2.0 * ch.read_period_s, ch._next_read_s)

    @property
    def done(self) -> bool:
        return len(self.codes) >= self.n

    def step(self) -> None:
        if self.config.single_shot:
            self._step_single()
        else:
            self._step_continuous()

    def _record(self, reading: Reading, t: float) -> None:
        if not self.codes:
            self.t_first = t
        self.t_last = t
        self.codes.append(reading.code)
        self.saturated += reading.saturated

    def _step_continuous(self) -> None:
        ch = self.ch
        data = ch._read(self.config, "read", check=False)
        reading = ch._check(data, self.config)
        t = ch._clock.now()
        ch._next_read_s = t + ch.read_period_s
        self.due = ch._next_read_s
        self._record(reading, t)

    def _start(self) -> None:
        ch = self.ch
        ch._write(self.config.encode(start=True), "conversion start")
        self.t_start = ch._clock.now()
        self.starting = False
        self.due = self.t_start + self.period

    def _step_single(self) -> None:
        ch = self.ch
        if self.starting:
            self._start()
            return
        data = ch._read(self.config, "conversion poll", check=False)
        reading = ch._check(data, self.config)
        t = ch._clock.now()
        if reading.busy:
            if t - self.t_start >= ch.busy_timeout_s:
                raise DeviceFault(ch.device, f"conversion still busy after "
                                             f"{t - self.t_start:.3f} s (ST/BSY never cleared; "
                                             f"limit {ch.busy_timeout_s:.3f} s)")
            # poll often enough to lose little time (a chip whose oscillator runs slow by a
            # few % finishes just after the nominal period), rarely enough not to load the bus
            self.due = t + max(self.period / 64.0, 0.0005)
            return
        self._record(reading, t)
        if self.done:
            return
        # start the next conversion at once: queued behind the other channels' polls, it
        # would wait for all of them every cycle
        self._start()


def _read_lockstep(acqs: Sequence[_Acquisition], clock: Clock,
                   stop: threading.Event | None = None) -> None:
    """Serve ``acqs`` in the order their transfers fall due, on one thread; returns early when
    ``stop`` is set (the caller discards the partial reads)."""
    # a heap of (due time, index): the next channel to serve in O(log n), ties in plate order
    due = [(a.due, i) for i, a in enumerate(acqs)]
    heapq.heapify(due)
    while due:
        if stop is not None and stop.is_set():
            return
        _, i = heapq.heappop(due)
        acq = acqs[i]
        wait = acq.due - clock.now()
        if wait > 0:
            clock.sleep(wait)
        acq.step()
        if not acq.done:
            heapq.heappush(due, (acq.due, i))


def bus_groups(channels: Sequence[Ads1100]) -> list[list[int]]:
    """Indices of ``channels`` grouped by the bus they are on (the same bus object), groups in
    the order of their first channel, each in plate order."""
    groups: dict[int, list[int]] = {}
    for i, ch in enumerate(channels):
        groups.setdefault(id(ch._bus), []).append(i)
    return list(groups.values())


def read_parallel(channels: Sequence[Ads1100], n: int, *, per_bus: bool = True
                  ) -> list[Samples]:
    """Read ``n`` fresh conversions from each channel and return them in the order given.

    On one bus the channels' transfers are interleaved on one thread, so converters that run in
    parallel (up to 8 per bus) take about the time of one. With ``per_bus`` (default) the
    channels of each bus are read by a worker of their own (:func:`drivers.base.run_overlapped`):
    buses are separate adapters, so their transfers overlap in time and a plate on two buses
    takes the time of its busiest bus, not of both; ``per_bus=False`` serves every bus from the
    calling thread, one transfer at a time (the reference the per-bus read is checked against).

    Each channel keeps its own pacing, checks and retry count. The first error on a bus stops
    that bus's reads; the read then raises the error that happened first in station time (on
    a tie, of the bus listed first) once every worker has ended — the same DeviceError, naming
    the device, as a single-threaded read. On a real clock a failure also stops the other
    buses' workers at their next transfer; on a VirtualClock they finish their reads, so that a
    simulated run does the same thing whatever the threads' scheduling.
    """
    if n < 1:
        raise InputError(f"n {n!r}: expected at least one sample")
    if len({id(c) for c in channels}) != len(channels):
        raise InputError("read_parallel: a channel is listed twice")
    if not channels:
        return []
    clock = channels[0]._clock
    if any(ch._clock is not clock for ch in channels):
        raise InputError("read_parallel: the channels must share one Clock")
    for ch in channels:
        ch._ensure_configured()
    groups = bus_groups(channels) if per_bus else [list(range(len(channels)))]

    def task(group: list[int]) -> Callable[[threading.Event], list[_Acquisition]]:
        def read(stop: threading.Event) -> list[_Acquisition]:
            # the schedule starts at the task's own present time (the fork's, on a timeline)
            now = clock.now()
            acqs = [_Acquisition(channels[i], n, now) for i in group]
            _read_lockstep(acqs, clock, stop)
            return acqs
        return read

    outcomes = run_overlapped(clock, [task(g) for g in groups])
    failed = [(o.end_s, k, o.error) for k, o in enumerate(outcomes) if o.error is not None]
    if failed:
        raise min(failed, key=lambda f: (f[0], f[1]))[2]
    out: list[Samples | None] = [None] * len(channels)
    for group, o in zip(groups, outcomes, strict=True):
        assert o.value is not None
        for i, a in zip(group, o.value, strict=True):
            out[i] = Samples(codes=tuple(a.codes), saturated=a.saturated, t_first_s=a.t_first,
                             t_last_s=a.t_last)
    return [s for s in out if s is not None]
