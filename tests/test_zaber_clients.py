"""Independent clients on the Zaber simulator: Zaber's own libraries, not the project's driver.

The simulator is served on a pty exactly as ``harness simulate stage --protocol zaber-ascii``
serves it (the project's PtyServer), and two libraries no one here wrote talk to it:

- **zaber-motion** (Zaber's official library, a Python front end over a compiled core): device
  detection without identification, home, absolute and relative moves, positions, settings
  reads and writes, warnings, ``is_homed``, velocity moves and stop, all in native units.
  Identification is not possible offline (it ends in a look-up of Zaber's device database);
  the test points the library at an absent database file, so nothing leaves the machine, and
  checks that every setting identification asks of the device is answered.
- **zaber-serial** (Zaber's older pure-Python library): message ids, checksummed replies
  (``comm.checksum 1``) verified by the library's own LRC check, moves, ``move vel``, stop.

Every position and setting is checked against the simulator's own state. The simulator runs
on a scaled clock, so moves take milliseconds of wall time; no test sleeps against it.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass

import pytest
import zaber.serial as zs
from zaber_motion import DeviceDbSourceType, Library
from zaber_motion.ascii import Connection
from zaber_motion.exceptions import DeviceDbFailedException

from drivers.base import ScaledClock
from drivers.errors import ProtocolError
from drivers.sim.serial_transport import PtyServer, Reply
from drivers.sim.zaber_sim import (
    DEFAULT_DEG_PER_STEP,
    SPEED_UNITS_PER_STEP_S,
    ZaberSimulator,
)
from drivers.zaber_codec import Response, lrc, parse_command, parse_line

SCALE = 20.0  # station seconds per wall second: a 10° homing takes ~20 ms of wall time
TIMEOUT_S = 10.0  # generous: a loaded 2-core machine must not make these flaky
REQUEST_TIMEOUT_MS = int(TIMEOUT_S * 1000)
#: Detection broadcasts and collects replies for the whole request timeout (however soon the
#: one device answers), so it gets a shorter one: still ~1000 × the pty's round trip.
DETECT_TIMEOUT_MS = 1000
SLOW_VEL = 2000  # maxspeed units: ~0.3 °/s, so a velocity move cannot reach a limit mid-test
#: What zaber-motion's identification asks of a FW 7.x device (observed on the wire).
IDENTIFY_SETTINGS = (
    "deviceid", "system.serial", "version", "version.build", "device.hw.modified",
    "comm.command.packets.max", "comm.word.size.max", "get.settings.max",
    "system.axiscount", "resolution", "peripheralid", "peripheral.serial",
    "peripheral.hw.modified",
)


@dataclass(frozen=True)
class Exchange:
    """One command line the simulator got and the reply lines it sent."""

    line: bytes
    replies: tuple[bytes, ...]


class Recorder:
    """A LineDevice in front of the simulator that keeps every exchange (thread-safe)."""

    def __init__(self, sim: ZaberSimulator) -> None:
        self.sim = sim
        self._lock = threading.Lock()
        self._log: list[Exchange] = []

    def handle_line(self, line: bytes) -> Sequence[Reply]:
        replies = self.sim.handle_line(line)
        with self._lock:
            self._log.append(Exchange(line, tuple(r.data for r in replies)))
        return replies

    def log(self) -> list[Exchange]:
        with self._lock:
            return list(self._log)

    def data_sent(self) -> list[str]:
        out: list[str] = []
        for ex in self.log():
            try:
                out.append(parse_command(ex.line).data)
            except ProtocolError:
                continue  # a line the device ignores has no data
        return out


@dataclass(frozen=True)
class Served:
    sim: ZaberSimulator
    recorder: Recorder
    port: str


@pytest.fixture
def served() -> Iterator[Served]:
    clock = ScaledClock(SCALE)
    sim = ZaberSimulator(clock, power_on_deg=10.0)
    recorder = Recorder(sim)
    with PtyServer(recorder) as server:
        yield Served(sim, recorder, server.port)


@pytest.fixture(scope="module", autouse=True)
def _offline_zaber_motion() -> None:
    """Keep zaber-motion on this machine: an absent device-database file instead of Zaber's
    web service, no on-disk store, and a quick idle poll (its default is for real hardware)."""
    Library.set_device_db_source(DeviceDbSourceType.FILE, "/nonexistent/zaber-device-db.sqlite")
    Library.disable_device_db_store()
    Library.set_idle_polling_period(5)


def _wait_until(pred: Callable[[], bool], what: str) -> None:
    """Poll ``pred`` until true (a deadline, not a sleep that races the simulator)."""
    deadline = time.monotonic() + TIMEOUT_S
    while not pred():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.005)


# -- zaber-motion ---------------------------------------------------------------------------


def test_zaber_motion_detects_the_device_and_every_reply_echoes_its_padded_id(
        served: Served) -> None:
    with Connection.open_serial_port(served.port) as conn:
        conn.default_request_timeout = DETECT_TIMEOUT_MS
        devices = conn.detect_devices(identify_devices=False)
        conn.default_request_timeout = REQUEST_TIMEOUT_MS
        assert [d.device_address for d in devices] == [1]
        assert devices[0].settings.get("system.axiscount") == 1
    exchanges = [ex for ex in served.recorder.log() if ex.replies]
    assert exchanges, "zaber-motion sent nothing the device answered"
    padded = 0
    for ex in exchanges:
        cmd = parse_command(ex.line)
        reply = parse_line(ex.replies[-1])
        assert isinstance(reply, Response) and reply.ok, ex
        if cmd.id_text is not None:
            # The id comes back exactly as sent: '01', never '1'.
            assert reply.id_text == cmd.id_text, ex
            padded += len(cmd.id_text) == 2 and cmd.id_text.startswith("0")
    assert padded >= 1  # zaber-motion does send zero-padded ids


def test_zaber_motion_identification_gets_every_fw7_setting_it_asks(served: Served) -> None:
    """Identification reads the device's settings, then needs Zaber's device database, which
    is absent offline: every setting must be answered before that last step fails."""
    with Connection.open_serial_port(served.port) as conn:
        conn.default_request_timeout = DETECT_TIMEOUT_MS
        device = conn.detect_devices(identify_devices=False)[0]
        conn.default_request_timeout = REQUEST_TIMEOUT_MS
        with pytest.raises(DeviceDbFailedException, match="offline source"):
            device.identify()
    asked = {data.removeprefix("get ") for data in served.recorder.data_sent()
             if data.startswith("get ")}
    assert set(IDENTIFY_SETTINGS) <= asked
    for ex in served.recorder.log():
        reply = parse_line(ex.replies[-1])
        assert isinstance(reply, Response) and reply.ok, ex
        if parse_command(ex.line).data == "get resolution":
            assert reply.data == "64"


def test_zaber_motion_homes_moves_and_reads_positions_in_native_units(served: Served) -> None:
    sim = served.sim
    with Connection.open_serial_port(served.port) as conn:
        conn.default_request_timeout = REQUEST_TIMEOUT_MS
        axis = conn.get_device(1).get_axis(1)  # detection has its own test
        assert not axis.is_homed() and not sim.homed
        assert "WR" in axis.warnings.get_flags()
        axis.home()
        assert axis.is_homed() and sim.homed
        assert axis.get_position() == sim.counter_steps() == 0
        assert sim.true_deg() == pytest.approx(0.0, abs=1e-9)
        axis.move_absolute(10000)
        assert axis.get_position() == sim.counter_steps() == 10000
        assert sim.true_deg() == pytest.approx(10000 * DEFAULT_DEG_PER_STEP)
        axis.move_relative(-2500)
        assert axis.get_position() == sim.counter_steps() == 7500
        assert not axis.is_busy()
        assert axis.warnings.get_flags() == set()


def test_zaber_motion_reads_and_writes_settings_the_simulator_holds(served: Served) -> None:
    sim = served.sim
    with Connection.open_serial_port(served.port) as conn:
        conn.default_request_timeout = REQUEST_TIMEOUT_MS
        device = conn.get_device(1)
        axis = device.get_axis(1)
        limit_max = round(180.0 / DEFAULT_DEG_PER_STEP)
        assert axis.settings.get("limit.max") == limit_max
        assert axis.settings.get("limit.min") == -limit_max
        speed = round(sim.motion.speed_deg_s / DEFAULT_DEG_PER_STEP * SPEED_UNITS_PER_STEP_S)
        assert axis.settings.get("maxspeed") == speed
        assert axis.settings.get("accel") > 0
        assert axis.settings.get("encoder.pos") == axis.settings.get("pos")
        assert device.settings.get_string("version") == "7.38"
        assert device.settings.get("system.current") > 0
        axis.settings.set("maxspeed", 104858)
        assert sim.motion.speed_deg_s == pytest.approx(
            104858 / SPEED_UNITS_PER_STEP_S * DEFAULT_DEG_PER_STEP)
        assert axis.settings.get("maxspeed") == 104858


def test_zaber_motion_velocity_move_stop_and_the_interrupted_notice(served: Served) -> None:
    sim = served.sim
    with Connection.open_serial_port(served.port) as conn:
        conn.default_request_timeout = REQUEST_TIMEOUT_MS
        axis = conn.get_device(1).get_axis(1)
        axis.home()
        axis.move_velocity(SLOW_VEL)
        assert axis.is_busy()
        _wait_until(lambda: sim.counter_steps() > 50, "the velocity move to get going")
        axis.stop()
        assert not axis.is_busy() and not sim.motion.state().busy
        stopped = axis.get_position()
        assert stopped == sim.counter_steps() > 50
        assert stopped < round(180.0 / DEFAULT_DEG_PER_STEP)  # stopped, not at the limit
        # The device flags the interrupted move (NI); zaber-motion clears the notice itself,
        # since its own stop caused it.
        assert axis.warnings.get_flags() == set() and sim.flags() == frozenset()
    log = served.recorder.log()
    data = [parse_command(ex.line).data for ex in log]
    assert "move vel 2000" in data
    i = data.index("stop")
    stop_reply = parse_line(log[i].replies[-1])
    assert isinstance(stop_reply, Response) and stop_reply.warning == "NI"
    assert data[i + 1] == "warnings clear"


# -- zaber-serial ---------------------------------------------------------------------------


def test_zaber_serial_ids_checksummed_replies_moves_and_stop(served: Served) -> None:
    sim = served.sim
    port = zs.AsciiSerial(served.port, timeout=TIMEOUT_S)
    try:
        device = zs.AsciiDevice(port, 1)
        reply = device.send("/1 0 07 set comm.checksum 1")
        assert (reply.reply_flag, reply.message_id) == ("OK", 7)
        # From here on every reply carries an LRC that zaber-serial itself verifies.
        reply = device.send("/1 0 42 get deviceid")
        assert reply.message_id == 42 and reply.checksum is not None
        assert reply.data == "50081"
        axis = device.axis(1)
        home = axis.home()
        assert home.reply_flag == "OK" and sim.homed
        assert axis.move_abs(4267).reply_flag == "OK"
        assert axis.get_position() == sim.counter_steps() == 4267
        assert axis.move_rel(-267).reply_flag == "OK"
        assert axis.get_position() == sim.counter_steps() == 4000
        assert axis.move_vel(SLOW_VEL).reply_flag == "OK"
        _wait_until(lambda: sim.counter_steps() > 4050, "the velocity move to get going")
        stop = axis.stop()
        assert stop.reply_flag == "OK" and stop.checksum is not None
        assert sim.motion.state().busy is False
        assert axis.get_position() == sim.counter_steps() > 4050
        warnings = axis.send("warnings")
        assert warnings.warning_flag == "NI" and warnings.data == "01 NI"
        assert axis.send("get resolution").data == "64"
        assert axis.send("fly").reply_flag == "RJ"  # BADCOMMAND, checksummed too
    finally:
        port.close()


def test_zaber_serial_refuses_a_reply_whose_checksum_is_wrong(served: Served) -> None:
    served.sim.inject("bad_checksum")
    port = zs.AsciiSerial(served.port, timeout=TIMEOUT_S)
    try:
        command = f"/1 0 get deviceid:{lrc(b'1 0 get deviceid'):02X}"
        port.write(command)
        with pytest.raises(ValueError, match="Checksum incorrect"):
            port.read()
        port.write(command)
        assert port.read().data == "50081"  # the fault was for one reply only
    finally:
        port.close()

