"""ADS1100 driver and chip model over the simulated I2C bus (real ``smbus2.i2c_msg`` objects):
codec properties, register/timing semantics, acquisition modes, and every injected fault."""

from __future__ import annotations

import ctypes
import errno
import itertools
import math
from dataclasses import dataclass

import pytest
from hypothesis import given
from hypothesis import strategies as st
from smbus2 import i2c_msg

from drivers.ads1100 import (
    DATA_RATES_SPS,
    RESOLUTION_BITS,
    Ads1100,
    Ads1100Config,
    RetryEvent,
    decode_code,
    decode_reply,
    encode_code,
    read_parallel,
)
from drivers.base import Channel, VirtualClock
from drivers.errors import DeviceError, DeviceFault, DeviceNotAnswering, ProtocolError
from drivers.sim.ads1100_chip import Ads1100Chip
from drivers.sim.i2c_bus import SimI2cBus, Transaction
from harness.core.errors import InputError
from harness.core.model import ADS1100_MIN_CODE

PGAS = (1, 2, 4, 8)


@dataclass
class Rig:
    clock: VirtualClock
    bus: SimI2cBus
    chip: Ads1100Chip
    drv: Ads1100
    vin: list[float]


def make_rig(vin_v: float = 0.0, *, rate_error: float = 0.0, vdd_v: float = 5.0,
             **driver_kw: object) -> Rig:
    clock = VirtualClock(start_s=100.0)
    bus = SimI2cBus(3, record=True)
    vin = [vin_v]
    chip = Ads1100Chip(clock, lambda: vin[0], vdd_v=vdd_v, rate_error=rate_error)
    bus.attach(0x48, chip)
    drv = Ads1100(bus, 0x48, clock, bus_number=3, **driver_kw)  # type: ignore[arg-type]
    return Rig(clock, bus, chip, drv, vin)


def raw_read(bus: SimI2cBus, address: int = 0x48, n: int = 3) -> bytes:
    m = i2c_msg.read(address, n)
    bus.i2c_rdwr(m)
    return ctypes.string_at(m.buf, n)


def raw_write(bus: SimI2cBus, *data: int, address: int = 0x48) -> None:
    bus.i2c_rdwr(i2c_msg.write(address, list(data)))


# --- codec properties -----------------------------------------------------------------------


@given(st.sampled_from(DATA_RATES_SPS), st.sampled_from(PGAS), st.booleans(), st.booleans())
def test_config_codec_round_trips(rate: int, pga: int, single: bool, start: bool) -> None:
    config = Ads1100Config(data_rate_sps=rate, pga=pga, single_shot=single)
    byte = config.encode(start=start)
    assert byte & 0x60 == 0
    assert Ads1100Config.decode(byte) == (config, start)


def test_config_codec_matches_the_datasheet_bytes() -> None:
    assert Ads1100Config().encode() == 0x0C
    assert Ads1100Config(single_shot=True).encode(start=True) == 0x9C
    assert Ads1100Config(data_rate_sps=128, pga=2, single_shot=True).encode() == 0x11
    assert Ads1100Config.decode(0x8C) == (Ads1100Config(), True)


@given(st.integers(0, 255).filter(lambda b: b & 0x60))
def test_reserved_bits_in_a_readback_are_a_protocol_error(byte: int) -> None:
    with pytest.raises(ProtocolError, match="reserved"):
        Ads1100Config.decode(byte, device="i2c-3:0x48")


@pytest.mark.parametrize("rate", DATA_RATES_SPS)
def test_twos_complement_decode_at_every_resolution_exhaustively(rate: int) -> None:
    lo, hi = ADS1100_MIN_CODE[rate], -ADS1100_MIN_CODE[rate] - 1
    for code in range(lo, hi + 1):
        b = encode_code(code, rate)
        assert decode_code(b[0], b[1], rate) == code
    assert encode_code(-1, rate) == b"\xff\xff" and encode_code(lo, rate)[0] >= 0x80


@given(st.sampled_from(DATA_RATES_SPS), st.integers(0, 0xFFFF))
def test_decode_accepts_only_sign_extended_codes(rate: int, raw: int) -> None:
    bits = RESOLUTION_BITS[rate]
    try:
        code = decode_code(raw >> 8, raw & 0xFF, rate)
    except ProtocolError:
        # upper bits not a copy of the sign bit: no ADS1100 sends that at this resolution
        assert not -(1 << (bits - 1)) <= (raw - 0x10000 if raw & 0x8000 else raw) < 1 << (bits - 1)
        return
    assert -(1 << (bits - 1)) <= code < 1 << (bits - 1)
    assert code & 0xFFFF == raw


@given(st.binary(min_size=0, max_size=6))
def test_fuzzed_replies_decode_or_raise_protocol_error(data: bytes) -> None:
    try:
        r = decode_reply(data, device="i2c-3:0x48")
    except ProtocolError as exc:
        assert exc.device == "i2c-3:0x48"
        return
    assert len(data) == 3
    assert r.config.min_code <= r.code <= r.config.max_code
    assert r.saturated == (r.code in (r.config.min_code, r.config.max_code))
    assert r.busy == bool(data[2] & 0x80)


def test_invalid_settings_are_input_errors() -> None:
    with pytest.raises(InputError, match="data rate"):
        Ads1100Config(data_rate_sps=860)
    with pytest.raises(InputError, match="pga"):
        Ads1100Config(pga=16)
    for bad in (8.0, True, "8", [8]):
        with pytest.raises(InputError):
            Ads1100Config(data_rate_sps=bad)  # type: ignore[arg-type]
    rig = make_rig()
    with pytest.raises(InputError):
        rig.drv.configure(data_rate_sps=10, pga=1)
    assert not rig.bus.transactions  # nothing was sent


# --- chip model semantics -------------------------------------------------------------------


def test_power_up_default_and_continuous_busy_always_reads_1() -> None:
    rig = make_rig(1.234)
    assert raw_read(rig.bus) == b"\x00\x00\x8c"  # output 0 until the first conversion
    rig.clock.advance(0.126)
    data = raw_read(rig.bus)
    assert data[2] == 0x8C and int.from_bytes(data[:2], "big", signed=True) == 8087
    raw_write(rig.bus, 0x00)  # continuous, 128 SPS: ST/BSY still reads 1
    assert raw_read(rig.bus)[2] == 0x80


def test_writes_are_masked_with_0x9f_and_single_shot_busy_clears_after_one_period() -> None:
    rig = make_rig(0.5)
    raw_write(rig.bus, 0xFF)  # ST=1, reserved set, SC=1, 8 SPS, PGA 8
    assert raw_read(rig.bus)[2] == 0x9F  # busy; reserved bits read 0
    rig.clock.advance(0.124)
    assert raw_read(rig.bus)[2] == 0x9F
    rig.clock.advance(0.002)
    data = raw_read(rig.bus)
    assert data[2] == 0x1F
    assert int.from_bytes(data[:2], "big", signed=True) == 26214  # 32768·8·0.5/5
    raw_write(rig.bus, 0x1F)  # ST=0 in single-shot: no conversion
    assert raw_read(rig.bus)[2] == 0x1F


def test_only_the_first_written_byte_is_acknowledged() -> None:
    rig = make_rig()
    with pytest.raises(OSError) as info:
        raw_write(rig.bus, 0x1C, 0x0C)
    assert info.value.errno == errno.EREMOTEIO
    assert raw_read(rig.bus)[2] == 0x1C  # the first byte became the configuration


def test_reads_beyond_three_bytes_are_0xff_and_two_bytes_give_the_output() -> None:
    rig = make_rig(-0.5)
    rig.clock.advance(0.2)
    five = raw_read(rig.bus, n=5)
    assert five[2:] == b"\x8c\xff\xff"
    assert raw_read(rig.bus, n=2) == five[:2]
    assert int.from_bytes(five[:2], "big", signed=True) == -3277


def test_general_call_reset_restores_defaults_on_every_chip_and_latch_is_ignored() -> None:
    rig = make_rig(1.0)
    other = Ads1100Chip(rig.clock, lambda: 1.0)
    rig.bus.attach(0x4C, other)
    raw_write(rig.bus, 0x13)
    raw_write(rig.bus, 0x11, address=0x4C)
    rig.clock.advance(1.0)
    assert raw_read(rig.bus)[2] == 0x13
    raw_write(rig.bus, 0x04, address=0x00)  # latch: acknowledged, no effect
    assert raw_read(rig.bus)[2] == 0x13
    rig.bus.general_call_reset()
    for address in (0x48, 0x4C):
        assert raw_read(rig.bus, address) == b"\x00\x00\x8c"
    with pytest.raises(OSError):
        raw_write(rig.bus, 0x07, address=0x00)  # not a general-call command the chip takes


def test_absent_address_is_nack_121() -> None:
    rig = make_rig()
    with pytest.raises(OSError) as info:
        raw_read(rig.bus, 0x49)
    assert info.value.errno == errno.EREMOTEIO and "Remote I/O" in str(info.value)


def test_continuous_conversions_run_back_to_back_from_the_config_write() -> None:
    rig = make_rig(0.1)
    raw_write(rig.bus, 0x00)  # 128 SPS continuous
    t0 = rig.clock.now()
    seen = []
    for k in range(1, 40):
        rig.clock.advance(0.0005)
        rig.vin[0] = 0.1 + 0.001 * k
        seen.append((rig.clock.now() - t0, raw_read(rig.bus)))
    # the output changes exactly when a multiple of 1/128 s after the write has passed
    for (ta, a), (tb, b) in itertools.pairwise(seen):
        boundary = math.floor(tb * 128 + 1e-9) > math.floor(ta * 128 + 1e-9)
        assert (a != b) == boundary


def test_code_formula_clips_at_full_scale() -> None:
    rig = make_rig()
    for rate, cfg in ((8, 0x0F), (128, 0x03)):
        raw_write(rig.bus, cfg)  # PGA 8: full scale ±0.625 V
        for v, want in ((0.0, 0), (1.0, -ADS1100_MIN_CODE[rate] - 1), (-1.0,
                                                                       ADS1100_MIN_CODE[rate])):
            rig.chip.input_override_v = v
            rig.clock.advance(0.3)
            data = raw_read(rig.bus)
            assert decode_code(data[0], data[1], rate) == want


# --- driver: configure and acquisition ------------------------------------------------------


def test_driver_uses_only_one_byte_writes_and_three_byte_reads() -> None:
    rig = make_rig(1.234)
    rig.drv.configure(data_rate_sps=8, pga=1, single_shot=True)
    assert rig.drv.read_code() == 8087
    rig.drv.configure(data_rate_sps=8, pga=1)
    rig.drv.read_codes(3)
    log = list(rig.bus.transactions or ())
    assert log[:3] == [Transaction("W", 0x48, b"\x1c"), Transaction("R", 0x48, log[1].data),
                       Transaction("W", 0x48, b"\x9c")]
    assert all((t.kind == "W" and len(t.data) == 1) or (t.kind == "R" and len(t.data) == 3)
               for t in log)


def test_identity_and_channel_interface() -> None:
    rig = make_rig()
    assert isinstance(rig.drv, Channel)
    ident = rig.drv.identity()
    assert ident.kind == "ADS1100" and ident.address == "i2c-3:0x48"


def test_configure_readback_mismatch_is_a_protocol_error() -> None:
    class DeafChip(Ads1100Chip):
        def i2c_write(self, data: bytes) -> int:
            return len(data[:1])  # acknowledges, but keeps its power-up configuration

    clock = VirtualClock()
    bus = SimI2cBus(1)
    bus.attach(0x48, DeafChip(clock, lambda: 0.0))
    drv = Ads1100(bus, 0x48, clock, bus_number=1)
    with pytest.raises(ProtocolError, match=r"i2c-1:0x48: configuration readback 0x8c"):
        drv.configure(data_rate_sps=16, pga=2)
    assert drv.data_rate_sps == 8  # the failed settings were not taken
    drv.read_code()  # reconfigures (power-up settings, which the chip holds) before reading
    drv.configure(data_rate_sps=8, pga=1)  # what the chip happens to hold: verified


@pytest.mark.parametrize("single_shot", [False, True])
@pytest.mark.parametrize("rate", DATA_RATES_SPS)
@pytest.mark.parametrize("pga", PGAS)
def test_codes_follow_the_formula_at_every_setting(rate: int, pga: int, single_shot: bool) -> None:
    rig = make_rig(0.2)
    rig.drv.configure(data_rate_sps=rate, pga=pga, single_shot=single_shot)
    want = math.floor(-ADS1100_MIN_CODE[rate] * pga * 0.2 / 5.0 + 0.5)
    s = rig.drv.read_codes(4)
    assert s.codes == (want,) * 4 and s.saturated == 0
    assert rig.drv.data_rate_sps == rate and rig.drv.pga == pga


@pytest.mark.parametrize("rate_error", [-0.04, 0.0, 0.03])
def test_continuous_reads_are_paced_and_never_repeat_a_conversion(rate_error: float) -> None:
    rig = make_rig(0.3, rate_error=rate_error)
    rig.drv.configure(data_rate_sps=32, pga=1)
    stale_before = rig.chip.stale_reads  # the configuration readback shows the old output
    conversions_before = rig.chip.conversions
    s = rig.drv.read_codes(500)
    assert rig.chip.stale_reads == stale_before
    assert rig.chip.conversions - conversions_before == 500
    assert rig.drv.discarded == 1  # by configure
    period = rig.drv.read_period_s
    assert s.t_last_s - s.t_first_s == pytest.approx(499 * period, rel=1e-9)
    # a second call starts with a conversion that began after the call
    t_call = rig.clock.now()
    s2 = rig.drv.read_codes(2)
    assert s2.t_first_s >= t_call + 2 * period and rig.chip.stale_reads == stale_before


def test_a_chip_slower_than_the_margin_would_repeat_conversions() -> None:
    # why rate_margin exists: pacing at the nominal rate duplicates a slow chip's samples
    rig = make_rig(0.3, rate_error=-0.04, rate_margin=0.0)
    rig.drv.configure(data_rate_sps=32, pga=1)
    before = rig.chip.stale_reads
    rig.drv.read_codes(100)
    assert rig.chip.stale_reads > before


def test_first_continuous_read_after_a_config_change_is_discarded() -> None:
    rig = make_rig(0.25)
    t0 = rig.clock.now()
    rig.drv.configure(data_rate_sps=8, pga=1)
    # configure waits for the first conversion under the new settings and throws it away
    assert rig.drv.discarded == 1 and rig.chip.conversions == 1
    assert rig.clock.now() - t0 == pytest.approx(rig.drv.read_period_s)
    rig.drv.read_codes(2)
    rig.drv.configure(data_rate_sps=8, pga=2)
    assert rig.drv.discarded == 2
    rig.drv.read_codes(2)
    assert rig.drv.discarded == 2
    rig.drv.configure(data_rate_sps=8, pga=2, single_shot=True)
    assert rig.drv.discarded == 2  # single-shot conversions are fresh by construction


def test_single_shot_mode_converts_on_request() -> None:
    rig = make_rig(-0.75)
    rig.drv.configure(data_rate_sps=16, pga=1, single_shot=True)
    t0 = rig.clock.now()
    s = rig.drv.read_codes(10)
    assert s.codes == (-2458,) * 10
    assert rig.chip.conversions == 10
    # about one conversion period each, polled finely
    assert 10 / 16 <= rig.clock.now() - t0 <= 10 / 16 * 1.1


def test_read_before_configure_programs_the_power_up_settings() -> None:
    rig = make_rig(0.1)
    assert rig.drv.read_code() == 655
    assert rig.bus.transactions is not None and rig.bus.transactions[0].data == b"\x0c"


def test_parallel_reads_take_the_time_of_one_channel() -> None:
    clock = VirtualClock()
    bus = SimI2cBus(1)
    drivers = []
    for i, address in enumerate(range(0x48, 0x50)):
        bus.attach(address, Ads1100Chip(clock, lambda i=i: 0.01 * i))  # type: ignore[misc]
        d = Ads1100(bus, address, clock, bus_number=1)
        d.configure(data_rate_sps=8, pga=1)
        drivers.append(d)
    t0 = clock.now()
    samples = read_parallel(drivers, 40)
    elapsed = clock.now() - t0
    assert elapsed < 43 * drivers[0].read_period_s  # not 8 × 40 periods
    for i, s in enumerate(samples):
        assert s.codes == (round(32768 * 0.01 * i / 5),) * 40


def test_saturated_codes_are_returned_and_counted() -> None:
    rig = make_rig(0.0)
    rig.drv.configure(data_rate_sps=128, pga=8)
    rig.chip.input_override_v = 0.7  # beyond the ±0.625 V full scale at PGA 8
    s = rig.drv.read_codes(5)
    assert s.codes == (2047,) * 5 and s.saturated == 5
    rig.chip.input_override_v = -3.0
    s = rig.drv.read_codes(3)
    assert s.codes == (-2048,) * 3 and s.saturated == 3


# --- faults ---------------------------------------------------------------------------------


@pytest.mark.parametrize("code", [errno.EREMOTEIO, errno.ENXIO, errno.EIO])
def test_transient_nack_is_retried_and_counted(code: int) -> None:
    events: list[RetryEvent] = []
    rig = make_rig(0.1, on_retry=events.append)
    rig.drv.configure(data_rate_sps=8, pga=1)
    rig.bus.inject_nack(0x48, 2, errno_code=code)
    assert rig.drv.read_code() == 655
    assert rig.drv.retries == 2
    assert [e.errno for e in events] == [code, code] and events[0].device == "i2c-3:0x48"


@pytest.mark.parametrize("single_shot", [False, True])
def test_persistent_nack_raises_device_not_answering_within_the_retry_budget(
        single_shot: bool) -> None:
    rig = make_rig(0.1)
    rig.drv.configure(data_rate_sps=8, pga=1, single_shot=single_shot)
    rig.bus.inject_nack(0x48)
    t0 = rig.clock.now()
    with pytest.raises(DeviceNotAnswering, match=r"^i2c-3:0x48: .*4 attempts.*Errno 121"):
        rig.drv.read_codes(5)
    # continuous: the wait for a fresh conversion, then 3 retries 2 ms apart
    budget = (0.0 if single_shot else 2 * rig.drv.read_period_s) + 3 * 0.002
    assert rig.clock.now() - t0 <= budget + 1e-9
    assert rig.drv.retries == 3


def test_nack_during_configure_and_absent_device() -> None:
    rig = make_rig()
    rig.bus.detach(0x48)
    with pytest.raises(DeviceNotAnswering, match="i2c-3:0x48: configuration write"):
        rig.drv.configure(data_rate_sps=8, pga=1)


def test_non_transient_os_error_is_a_device_error() -> None:
    class BrokenBus:
        def i2c_rdwr(self, *msgs: i2c_msg) -> None:
            raise OSError(errno.EBADF, "Bad file descriptor")

    drv = Ads1100(BrokenBus(), 0x48, VirtualClock(), bus_number=0)
    with pytest.raises(DeviceError, match="i2c-0:0x48: configuration write failed"):
        drv.configure(data_rate_sps=8, pga=1)
    assert drv.retries == 0


@pytest.mark.parametrize("rate", DATA_RATES_SPS)
def test_stuck_busy_raises_device_fault_within_the_timeout(rate: int) -> None:
    rig = make_rig(0.1)
    rig.drv.configure(data_rate_sps=rate, pga=1, single_shot=True)
    rig.chip.stuck_busy = True
    t0 = rig.clock.now()
    with pytest.raises(DeviceFault, match=r"i2c-3:0x48: conversion still busy"):
        rig.drv.read_code()
    elapsed = rig.clock.now() - t0
    timeout = rig.drv.busy_timeout_s
    assert timeout == pytest.approx(5 / rate)
    assert timeout <= elapsed <= timeout + max(1 / rate / 16, 0.001) + 1e-9


def test_a_chip_reset_mid_run_is_detected_not_read_with_the_wrong_gain() -> None:
    rig = make_rig(0.2)
    rig.drv.configure(data_rate_sps=16, pga=4)
    good = rig.drv.read_codes(3).codes
    rig.bus.general_call_reset()  # someone resets the bus: the chip is back at 0x8C
    with pytest.raises(ProtocolError, match=r"i2c-3:0x48: configuration readback 0x8c.*reset"):
        rig.drv.read_codes(3)
    # single-shot mode rewrites the whole configuration with every start, so it recovers
    rig.drv.configure(data_rate_sps=16, pga=4, single_shot=True)
    rig.bus.general_call_reset()
    assert rig.drv.read_codes(3).codes == good


def test_garbled_reply_is_a_protocol_error() -> None:
    class Garbler(Ads1100Chip):
        garble = False

        def i2c_read(self, n: int) -> bytes:
            if not self.garble:
                return super().i2c_read(n)
            # config says 128 SPS continuous, but 0x7fff is no sign-extended 12-bit code
            return b"\x7f\xff\x80"[:n]

    clock = VirtualClock()
    bus = SimI2cBus(2)
    chip = Garbler(clock, lambda: 0.0)
    bus.attach(0x48, chip)
    drv = Ads1100(bus, 0x48, clock, bus_number=2)
    drv.configure(data_rate_sps=128, pga=1)
    chip.garble = True
    with pytest.raises(ProtocolError, match="i2c-2:0x48: output 0x7fff is not a sign-extended "
                                            "12-bit code"):
        drv.read_code()
