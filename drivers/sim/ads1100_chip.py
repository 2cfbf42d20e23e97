"""A register- and timing-level model of the TI ADS1100 (SBAS239B) on a :class:`SimI2cBus`.

Behaviour (hardware.md §4.1, calibration.md §7):

- **configuration register**: a write stores ``byte & 0x9F`` (reserved bits 6–5 read 0); only
  the first written byte is acknowledged (the bus then fails the transfer with errno 121);
  power-up and general-call reset give 0x8C (continuous, 8 SPS, PGA 1) and output 0;
- **ST/BSY**: continuous mode always reads 1; in single-shot mode writing ST = 1 starts a
  conversion (restarting one in progress), which reads 1 while busy and 0 when done;
  writing ST = 0 has no effect;
- **timing**: a conversion takes 1/DR (times ``1/(1 + rate_error)`` for a fast or slow
  oscillator); continuous mode converts back to back from the time of the configuration write;
  the output register holds the latest completed conversion;
- **code**: ``−MinCode·PGA·(Vin+ − Vin−)/VDD`` rounded half up, clipped to
  [MinCode, −MinCode − 1], sent sign-extended to 16 bits, MSB first;
- **reads**: output high, output low, configuration; bytes beyond the third read 0xFF;
- **general call**: 0x06 resets (every chip on the bus), 0x04 (latch address pins) is
  acknowledged and ignored, anything else is not acknowledged.

The input is an :class:`AnalogInput` whose ``mean_v(t_start_s, duration_s)`` is the mean
differential input over a conversion window — the ΔΣ converter averages its input over the
conversion, which matters for noise (see :mod:`drivers.sim.adxl203`). A plain callable returning
the differential voltage *now* is accepted as well and is read when the conversion is
evaluated. Conversions are evaluated lazily, when a read (or a configuration write) observes
them, so an unread stream of conversions costs nothing.

In the simulated station the ADXL203 output drives Vin+ and Vin− is wired to a Vs/2 reference
(calibration.md §6.4), so 0 g reads ≈ code 0 and VDD = Vs makes the chain ratiometric.

Faults for tests: :attr:`Ads1100Chip.stuck_busy` (the converter stops: a single-shot conversion
never completes, so ST/BSY stays 1; in continuous mode, where ST/BSY always reads 1, the output
register keeps the last completed conversion), :attr:`Ads1100Chip.input_override_v` (e.g. an
input beyond full scale); NACKs and absent devices are injected on the bus.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Protocol, runtime_checkable

from drivers.base import Clock
from harness.core.model import ADS1100_MIN_CODE, ADS1100_PGA

DATA_RATES_SPS: tuple[int, ...] = (128, 32, 16, 8)
POWER_UP_CONFIG = 0x8C
_WRITE_MASK = 0x9F  # reserved bits 6–5 cannot be set
_ST = 0x80
_SC = 0x10


@runtime_checkable
class AnalogInput(Protocol):
    """A differential input voltage source seen by the converter."""

    def mean_v(self, t_start_s: float, duration_s: float) -> float:
        """Mean of Vin+ − Vin− over [t_start_s, t_start_s + duration_s], volts."""
        ...


class CallableInput:
    """Adapts ``fn() -> volts now`` to :class:`AnalogInput` (read when the conversion is
    evaluated; right for inputs that are constant over a conversion)."""

    def __init__(self, fn: Callable[[], float]) -> None:
        self._fn = fn

    def mean_v(self, t_start_s: float, duration_s: float) -> float:
        return float(self._fn())


class Ads1100Chip:
    """One ADS1100; attach it to a bus with ``bus.attach(0x48, chip)``.

    ``vdd_v`` is the supply, which is also the reference; ``rate_error`` is the relative error
    of the internal oscillator (+0.02: conversions 2 % faster than nominal).
    """

    def __init__(self, clock: Clock, vin: AnalogInput | Callable[[], float], *,
                 vdd_v: float = 5.0, rate_error: float = 0.0) -> None:
        if not (math.isfinite(vdd_v) and vdd_v > 0):
            raise ValueError(f"vdd_v {vdd_v!r}: expected a positive voltage")
        if not -0.5 < rate_error < 0.5:
            raise ValueError(f"rate_error {rate_error!r}: expected within ±0.5")
        self._clock = clock
        self._vin: AnalogInput = vin if isinstance(vin, AnalogInput) else CallableInput(vin)
        self.vdd_v = float(vdd_v)
        self.rate_error = float(rate_error)
        #: fault: the converter stops. Single-shot: the conversion never completes (ST/BSY
        #: stays 1); continuous: no further conversion completes, the output register keeps
        #: the last one (reads look as they always do: ST/BSY is 1 in continuous mode anyway)
        self.stuck_busy = False
        #: fault/test hook: differential input in volts used instead of ``vin``
        self.input_override_v: float | None = None
        #: fault: output-register bits stuck (16-bit two's complement): the bits set in
        #: ``stuck_bits_mask`` read as they are in ``stuck_bits_value``, whatever was converted
        self.stuck_bits_mask = 0
        self.stuck_bits_value = 0
        #: conversions evaluated (each at most once) and reads that returned an output already
        #: returned by an earlier read (a driver reading faster than the data rate)
        self.conversions = 0
        self.stale_reads = 0
        self.power_on_reset()

    # --- state ---------------------------------------------------------------------------

    def power_on_reset(self) -> None:
        """State after power-up or a general-call reset: 0x8C, output 0, converting."""
        self._cfg = POWER_UP_CONFIG & 0x1F
        self._output = 0
        self._output_id = 0
        self._served_id = -1
        self._t0 = self._clock.now()
        self._last_index = -1
        self._pending: tuple[float, float, int] | None = None  # single-shot (start, T, cfg)

    @property
    def single_shot(self) -> bool:
        return bool(self._cfg & _SC)

    def period_s(self, cfg: int | None = None) -> float:
        """Actual conversion time at the current (or given) configuration, seconds."""
        rate = DATA_RATES_SPS[((self._cfg if cfg is None else cfg) >> 2) & 0x3]
        return 1.0 / (rate * (1.0 + self.rate_error))

    def busy(self) -> bool:
        """ST/BSY as it reads now."""
        self._update()
        return self._busy_now()

    def _busy_now(self) -> bool:
        return not self._cfg & _SC or self._pending is not None

    @property
    def config_register(self) -> int:
        """The configuration byte as a read returns it now."""
        self._update()
        return self._cfg | (_ST if self._busy_now() else 0)

    @property
    def output_code(self) -> int:
        self._update()
        return self._output

    def _code(self, cfg: int, t_start_s: float, duration_s: float) -> int:
        rate = DATA_RATES_SPS[(cfg >> 2) & 0x3]
        min_code = ADS1100_MIN_CODE[rate]
        pga = ADS1100_PGA[cfg & 0x3]
        v = (self.input_override_v if self.input_override_v is not None
             else self._vin.mean_v(t_start_s, duration_s))
        x = -min_code * pga * v / self.vdd_v
        if not math.isfinite(x):
            raise ValueError(f"ADS1100 input {v!r} V is not a number")
        code = math.floor(x + 0.5)
        return min(max(code, min_code), -min_code - 1)

    def _latch(self, cfg: int, t_start_s: float, duration_s: float) -> None:
        self._output = self._code(cfg, t_start_s, duration_s)
        if self.stuck_bits_mask:  # fault: stuck output bits
            mask = self.stuck_bits_mask & 0xFFFF
            raw = (self._output & 0xFFFF & ~mask) | (self.stuck_bits_value & mask)
            self._output = raw - 0x10000 if raw & 0x8000 else raw
        self._output_id += 1
        self.conversions += 1

    def _update(self) -> None:
        """Evaluate the conversion that completed most recently, if not done yet."""
        now = self._clock.now()
        if self.single_shot:
            if self._pending is not None and not self.stuck_busy:
                start, period, cfg = self._pending
                if now >= start + period:
                    self._pending = None
                    self._latch(cfg, start, period)
            return
        if self.stuck_busy:
            return  # the modulator stopped: the output register keeps the last conversion
        period = self.period_s()
        index = math.floor((now - self._t0) / period) - 1  # latest completed conversion
        if index > self._last_index:
            self._last_index = index
            self._latch(self._cfg, self._t0 + index * period, period)

    # --- I2cDevice -----------------------------------------------------------------------

    def i2c_write(self, data: bytes) -> int:
        if not data:
            return 0
        self._update()  # a conversion that completed before the write stays in the output
        byte = data[0] & _WRITE_MASK
        self._cfg = byte & 0x1F
        if not self._cfg & _SC:
            # continuous: restart the conversion cycle at the write
            self._pending = None
            self._t0 = self._clock.now()
            self._last_index = -1
        elif byte & _ST:
            self._pending = (self._clock.now(), self.period_s(), self._cfg)
        # single-shot with ST = 0: no effect on a conversion in progress; coming from
        # continuous mode the chip powers down and keeps the last completed output
        return 1  # the ADS1100 acknowledges only the first byte

    def i2c_read(self, n: int) -> bytes:
        self._update()
        cfg = self._cfg | (_ST if self._busy_now() else 0)
        out = (self._output & 0xFFFF).to_bytes(2, "big") + bytes([cfg])
        if n >= 2:
            if self._output_id == self._served_id:
                self.stale_reads += 1
            self._served_id = self._output_id
        return out[:n] + b"\xff" * max(0, n - 3)

    def general_call(self, command: int) -> bool:
        if command == 0x06:
            self.power_on_reset()
            return True
        return command == 0x04
