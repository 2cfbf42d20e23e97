"""The ADS1100 driver on the REAL ``smbus2.SMBus`` with the kernel's i2c-dev ioctls faked
(hardware.md §4.3 fake 2): smbus2's own ctypes marshalling runs byte for byte against the same
chip model, the SMBus-protocol ioctl is refused, and bus opening/scanning behave as on a
station PC."""

from __future__ import annotations

import errno
from pathlib import Path

import pytest
import smbus2
import smbus2.smbus2 as smbus2_impl
from smbus2 import I2cFunc, SMBus

from drivers import i2c
from drivers.ads1100 import Ads1100
from drivers.base import VirtualClock
from drivers.errors import DeviceError, DeviceFault, DeviceNotAnswering
from drivers.sim.ads1100_chip import Ads1100Chip
from drivers.sim.i2c_bus import IoctlI2cAdapter, SimI2cBus

VIN_V = {0x48: 1.234, 0x4A: -0.5}


def _station() -> tuple[VirtualClock, SimI2cBus, dict[int, Ads1100Chip]]:
    clock = VirtualClock()
    sim = SimI2cBus(1, record=True)
    chips = {a: Ads1100Chip(clock, lambda v=v: v) for a, v in VIN_V.items()}  # type: ignore[misc]
    for a, chip in chips.items():
        sim.attach(a, chip)
    return clock, sim, chips


@pytest.fixture
def devnode(tmp_path: Path) -> str:
    path = tmp_path / "i2c-1"
    path.write_bytes(b"")
    return str(path)


def _session(bus: object, clock: VirtualClock) -> list[tuple[int, ...]]:
    """The same driver operations, whatever bus they run on."""
    out = []
    for address, single_shot in ((0x48, False), (0x4A, True)):
        drv = Ads1100(bus, address, clock, bus_number=1)  # type: ignore[arg-type]
        drv.configure(data_rate_sps=128, pga=2, single_shot=single_shot)
        out.append(drv.read_codes(5).codes)
        drv.configure(data_rate_sps=8, pga=1, single_shot=True)
        out.append(drv.read_codes(2).codes)
    return out


def test_driver_is_byte_exact_through_real_smbus_ioctls(
        monkeypatch: pytest.MonkeyPatch, devnode: str) -> None:
    clock_a, sim_a, _ = _station()
    direct = _session(sim_a, clock_a)

    clock_b, sim_b, _ = _station()
    adapter = IoctlI2cAdapter(sim_b)
    monkeypatch.setattr(smbus2_impl, "ioctl", adapter.ioctl)
    with SMBus(devnode) as bus:
        assert bus.funcs & I2cFunc.I2C
        via_kernel = _session(bus, clock_b)

    assert via_kernel == direct
    assert list(sim_b.transactions or ()) == list(sim_a.transactions or ())
    assert clock_b.now() == clock_a.now()
    # the prototype's figures (hardware.md §4.3): 1.234 V at 8 SPS, −0.5 V at 128 SPS PGA 2
    assert direct[1] == (8087,) * 2
    assert pytest.approx(1.234, abs=2e-4) == 8087 * 5 / 32768
    assert direct[2] == (-410,) * 5
    assert pytest.approx(-0.5005, abs=1e-4) == -410 * 5 / (2048 * 2)
    assert set(adapter.requests) == {smbus2_impl.I2C_FUNCS, smbus2_impl.I2C_RDWR}
    assert adapter.refused_smbus == 0


def test_smbus_register_calls_are_refused_and_never_made_by_the_driver(
        monkeypatch: pytest.MonkeyPatch, devnode: str) -> None:
    clock, sim, chips = _station()
    adapter = IoctlI2cAdapter(sim)
    monkeypatch.setattr(smbus2_impl, "ioctl", adapter.ioctl)
    with SMBus(devnode) as bus:
        for call in (lambda: bus.read_i2c_block_data(0x48, 0, 3),
                     lambda: bus.read_byte_data(0x48, 0),
                     lambda: bus.write_byte_data(0x48, 0, 0x1C),
                     lambda: bus.read_word_data(0x48, 0)):
            with pytest.raises(OSError) as info:
                call()
            assert info.value.errno == errno.EOPNOTSUPP
        refused = adapter.refused_smbus
        assert refused == 4
        assert chips[0x48].config_register == 0x8C  # nothing reached the chip

        drv = Ads1100(bus, 0x48, clock, bus_number=1)
        drv.configure(data_rate_sps=16, pga=1)
        assert drv.read_codes(10).codes == (4044,) * 10  # 16384·1.234/5 = 4043.6
        drv.configure(data_rate_sps=16, pga=1, single_shot=True)
        drv.read_code()
        assert i2c.scan(bus, bus_number=1) == (0x48, 0x4A)
        assert adapter.refused_smbus == refused  # the driver and the scan made no SMBus call


def test_faults_surface_through_the_kernel_path(monkeypatch: pytest.MonkeyPatch,
                                                devnode: str) -> None:
    clock, sim, chips = _station()
    monkeypatch.setattr(smbus2_impl, "ioctl", IoctlI2cAdapter(sim).ioctl)
    with SMBus(devnode) as bus:
        drv = Ads1100(bus, 0x48, clock, bus_number=1)
        drv.configure(data_rate_sps=32, pga=1, single_shot=True)
        sim.inject_nack(0x48, 1, errno_code=errno.ENXIO)
        assert drv.read_code() == 2022 and drv.retries == 1  # 8192·1.234/5 = 2021.8
        chips[0x48].stuck_busy = True
        with pytest.raises(DeviceFault, match="i2c-1:0x48"):
            drv.read_code()
        sim.inject_nack(0x48)
        with pytest.raises(DeviceNotAnswering, match="i2c-1:0x48"):
            drv.read_code()


def test_open_bus_checks_plain_i2c_support(monkeypatch: pytest.MonkeyPatch,
                                           devnode: str) -> None:
    _, sim, _ = _station()
    monkeypatch.setattr(smbus2_impl, "ioctl", IoctlI2cAdapter(sim).ioctl)
    bus = i2c.open_bus(1, path=devnode)
    assert isinstance(bus, smbus2.SMBus)
    assert i2c.scan(bus, bus_number=1) == (0x48, 0x4A)
    i2c.require_addresses(bus, [0x48, 0x4A], bus_number=1)
    with pytest.raises(DeviceNotAnswering, match=r"^i2c-1: no answer at 0x49, 0x4b "
                                                 r"\(expected 0x48, 0x49, 0x4a, 0x4b\)$"):
        i2c.require_addresses(bus, [0x4B, 0x48, 0x49, 0x4A], bus_number=1)
    bus.close()

    smbus_only = IoctlI2cAdapter(sim, funcs=int(I2cFunc.SMBUS_BYTE | I2cFunc.SMBUS_BYTE_DATA))
    monkeypatch.setattr(smbus2_impl, "ioctl", smbus_only.ioctl)
    with pytest.raises(DeviceError, match=r"i2c-1: .* does not support plain I2C"):
        i2c.open_bus(1, path=devnode)


def test_open_bus_names_the_missing_device_node(tmp_path: Path) -> None:
    missing = tmp_path / "i2c-9"
    with pytest.raises(DeviceNotAnswering, match=r"^i2c-9: cannot open .*i2c-9: \[Errno 2\]"):
        i2c.open_bus(9, path=missing)
    with pytest.raises(DeviceError):
        i2c.open_bus(-1)


def test_scan_does_not_disturb_a_configured_converter() -> None:
    clock, sim, chips = _station()
    drv = Ads1100(sim, 0x4A, clock, bus_number=1)
    drv.configure(data_rate_sps=128, pga=4)
    before = chips[0x4A].config_register
    assert i2c.scan(sim, bus_number=1) == (0x48, 0x4A)
    assert chips[0x4A].config_register == before
    assert all(t.kind == "R" for t in list(sim.transactions or ())[-8:])
    sim.inject_nack(0x48, 1)
    assert i2c.scan(sim, bus_number=1) == (0x4A,)  # one probe: a glitch looks absent
    sim.inject_nack(0x48, 1)
    assert i2c.scan(sim, bus_number=1, attempts=2) == (0x48, 0x4A)
