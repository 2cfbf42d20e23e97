"""The CiA 402 drive simulator as a CiA 301/402 device that clients no one here wrote accept:
canopen's own CiA 402 master (``canopen.profiles.p402.BaseNode402``) over PDOs with SYNC,
without one warning; the boot-up message, the heartbeat, the NMT states and EMCY seen on the
bus; and the project's driver over PDOs (a handful of SDO exchanges per move) or, against a
node without a PDO mapping, over SDO.

BaseNode402 waits in real time, so the drive runs on a :class:`~drivers.base.ScaledClock`
(20 station seconds per wall second) for it; the project's driver runs on a VirtualClock.
"""

from __future__ import annotations

import logging
import struct
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from itertools import pairwise
from typing import Any

import canopen
import pytest
from canopen.profiles.p402 import BaseNode402

from drivers.base import ScaledClock, VirtualClock
from drivers.cia402 import Cia402Config, Cia402Stage, DriveFault, load_drive_od
from drivers.sim.cia402_sim import Cia402DriveSim, unique_channel
from drivers.sim.world import World

NODE = 5
CPD = 1000.0
TIME_SCALE = 20.0  # station seconds per wall second for the real-time clients
SYNC_PERIOD_S = 0.005  # the client's SYNC producer (real seconds)

pytestmark = pytest.mark.filterwarnings("error")


@dataclass
class Bus:
    """A client Network on its own virtual channel, with every frame it receives logged."""

    channel: str
    network: canopen.Network
    frames: list[tuple[float, int, bytes]]
    lock: threading.Lock

    def seen(self, can_id: int) -> list[bytes]:
        with self.lock:
            return [data for _, cid, data in self.frames if cid == can_id]

    def times(self, can_id: int) -> list[float]:
        with self.lock:
            return [t for t, cid, _ in self.frames if cid == can_id]


class _Recorder(canopen.network.MessageListener):  # type: ignore[misc]
    def __init__(self, network: canopen.Network, bus: Bus) -> None:
        super().__init__(network)
        self.bus = bus

    def on_message_received(self, msg: object) -> None:
        with self.bus.lock:
            self.bus.frames.append((time.monotonic(), msg.arbitration_id,  # type: ignore[attr-defined]
                                    bytes(msg.data)))  # type: ignore[attr-defined]


@pytest.fixture
def bus() -> Iterator[Bus]:
    channel = unique_channel("test-cia402-client")
    network = canopen.Network()
    network.NOTIFIER_CYCLE = 0.05
    network.connect(interface="virtual", channel=channel)
    b = Bus(channel, network, [], threading.Lock())
    assert network.notifier is not None
    network.notifier.add_listener(_Recorder(network, b))
    yield b
    network.disconnect()


@pytest.fixture
def no_warnings(caplog: pytest.LogCaptureFixture) -> Iterator[None]:
    """canopen reports its troubles (SDO fallback, mode switch timeouts) as log warnings."""
    caplog.set_level(logging.WARNING)
    yield
    bad = [r for r in caplog.records if r.levelno >= logging.WARNING]
    assert not bad, [f"{r.name}: {r.getMessage()}" for r in bad]


def _drive(bus: Bus, clock: object, **kwargs: object) -> Cia402DriveSim:
    options: dict[str, object] = {"node_id": NODE, "counts_per_deg": CPD, "pdo": True,
                                  "notifier_cycle_s": 0.05}
    options.update(kwargs)
    return Cia402DriveSim.start(bus.channel, clock=clock, **options)  # type: ignore[arg-type]


def _wait(predicate: object, timeout_s: float = 2.0) -> bool:
    """Whether ``predicate()`` comes true within ``timeout_s`` real seconds."""
    assert callable(predicate)
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(0.002)
    return bool(predicate())


# --- CiA 301: boot-up, heartbeat, NMT, EMCY ----------------------------------------------------

def test_boot_up_message_then_heartbeat_every_100_ms_in_pre_operational(bus: Bus) -> None:
    sim = _drive(bus, VirtualClock())
    try:
        assert _wait(lambda: len(bus.seen(0x700 + NODE)) >= 4, 2.0)
        frames = bus.seen(0x700 + NODE)
        assert frames[0] == b"\x00"  # boot-up
        assert set(frames[1:]) == {b"\x7f"}  # heartbeat: PRE-OPERATIONAL
        times = bus.times(0x700 + NODE)[1:]
        gaps = [b - a for a, b in pairwise(times)]
        assert all(0.05 < g < 0.5 for g in gaps), gaps  # 100 ms, real time, under load
        assert sim.nmt_state == "PRE-OPERATIONAL"
    finally:
        sim.close()


def test_nmt_states_reset_and_heartbeat_time(bus: Bus) -> None:
    clock = VirtualClock()
    sim = _drive(bus, clock, power_on_angle_deg=3.0)
    node = bus.network.add_node(canopen.RemoteNode(NODE, load_drive_od(NODE)))
    try:
        node.nmt.wait_for_heartbeat(timeout=2.0)
        assert node.nmt.state == "PRE-OPERATIONAL"
        node.nmt.state = "OPERATIONAL"
        assert _wait(lambda: sim.nmt_state == "OPERATIONAL")
        node.nmt.wait_for_heartbeat(timeout=2.0)
        assert node.nmt.state == "OPERATIONAL"
        node.nmt.state = "STOPPED"
        assert _wait(lambda: sim.nmt_state == "STOPPED")
        node.sdo.RESPONSE_TIMEOUT = 0.1
        with pytest.raises(canopen.SdoCommunicationError):
            node.sdo[0x6041].raw  # noqa: B018 - no SDO in STOPPED
        node.nmt.state = "PRE-OPERATIONAL"
        node.sdo.RESPONSE_TIMEOUT = 1.0
        node.sdo[0x6040].raw = 0x06
        node.sdo[0x607C].raw = 777  # home offset: an application object
        node.sdo[0x1017].raw = 20  # heartbeat every 20 ms from now
        node.nmt.wait_for_heartbeat(timeout=2.0)
        start = len(bus.seen(0x700 + NODE))
        time.sleep(0.3)
        assert len(bus.seen(0x700 + NODE)) - start >= 6  # about 15 in 0.3 s
        # (canopen's wait_for_bootup misses a boot-up that comes before it waits: count them)
        node.nmt.state = "RESET COMMUNICATION"
        assert _wait(lambda: bus.seen(0x700 + NODE).count(b"\x00") == 2)
        assert node.sdo[0x1017].raw == 100  # communication objects at power-on values
        assert node.sdo[0x607C].raw == 777  # the application kept its own
        assert node.sdo[0x6041].raw & 0x6F == 0x21  # and its state: READY TO SWITCH ON
        node.nmt.state = "RESET"
        assert _wait(lambda: bus.seen(0x700 + NODE).count(b"\x00") == 3)
        assert node.sdo[0x607C].raw == 0 and node.sdo[0x6041].raw & 0x4F == 0x40
        assert sim.true_angle_deg() == pytest.approx(3.0)  # a reset does not move the table
        assert sim.nmt_state == "PRE-OPERATIONAL"
    finally:
        sim.close()


def test_emcy_on_a_fault_and_error_reset_after_fault_reset(bus: Bus) -> None:
    sim = _drive(bus, VirtualClock())
    node = bus.network.add_node(canopen.RemoteNode(NODE, load_drive_od(NODE)))
    try:
        sim.inject_fault(0x2310)  # continuous overcurrent
        assert _wait(lambda: node.emcy.active)
        error = node.emcy.active[0]
        assert error.code == 0x2310 and error.register == 0x03  # generic + current
        assert node.sdo[0x1001].raw == 0x03 and node.sdo[0x603F].raw == 0x2310
        node.sdo[0x6040].raw = 0x80  # fault reset
        assert _wait(lambda: len(node.emcy.log) == 2)
        assert node.emcy.log[1].code == 0x0000 and not node.emcy.active  # error reset
        assert sim.emcy_sent == [0x2310, 0x0000]
    finally:
        sim.close()


# --- canopen's BaseNode402 over PDOs -----------------------------------------------------------

@pytest.fixture
def p402(bus: Bus, no_warnings: None) -> Iterator[tuple[Cia402DriveSim, Any]]:
    clock = ScaledClock(TIME_SCALE)
    world = World(clock)
    sim = _drive(bus, clock, world=world, power_on_angle_deg=4.0)
    node: Any = BaseNode402(NODE, load_drive_od(NODE))  # type: ignore[no-untyped-call]
    bus.network.add_node(node)
    try:
        yield sim, node
    finally:
        bus.network.sync.stop()  # type: ignore[no-untyped-call]
        sim.close()


def _statusword(node: Any) -> int:
    return int(node.check_statusword())


def _until(node: Any, done: object, timeout_s: float = 3.0) -> int:
    assert callable(done)
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        sw = _statusword(node)
        if done(sw):
            return sw
    raise AssertionError(f"statusword 0x{node.statusword:04X} after {timeout_s} s")


def _pp_move(node: Any, counts: int) -> None:
    node.rpdo_pointers[0x607A].raw = counts
    node.controlword = 0x0F  # bit 4 low (homing left it high) ...
    node.controlword = 0x3F  # ... so that the set-point is a rising edge; change immediately
    _until(node, lambda sw: sw & 0x1000)  # acknowledged
    node.controlword = 0x0F
    _until(node, lambda sw: sw & 0x1400 == 0x0400)  # target reached, handshake done


def test_base_node_402_over_pdos(bus: Bus,
                                 p402: tuple[Cia402DriveSim, Any]) -> None:
    sim, node = p402
    assert node.nmt.wait_for_heartbeat(timeout=2.0) == "PRE-OPERATIONAL"
    node.setup_402_state_machine()  # reads the mapping by SDO; warns if anything is not mapped
    assert {0x6040, 0x607A, 0x6060} <= set(node.rpdo_pointers)
    assert {0x6041, 0x6064, 0x6061} <= set(node.tpdo_pointers)
    node.nmt.state = "OPERATIONAL"
    bus.network.sync.start(SYNC_PERIOD_S)
    sdo_before = sim.sdo_requests

    node.state = "OPERATION ENABLED"
    assert node.state == "OPERATION ENABLED" == sim.state

    assert node.homing(timeout=5.0)  # from 4 deg to the reference switch
    assert sim.true_angle_deg() == pytest.approx(0.0, abs=1e-6)
    assert node.is_homed()

    node.op_mode = "PROFILED POSITION"
    assert node.op_mode == "PROFILED POSITION"
    for counts in (15_000, -7_500):
        _pp_move(node, counts)
        assert node.tpdo_values[0x6064] == counts
        assert sim.true_angle_deg() == pytest.approx(counts / CPD, abs=0.002)

    sim.set_limits_deg(-10.0, 10.0)  # the drive clips a target beyond its limits
    node.rpdo_pointers[0x607A].raw = 20_000
    node.controlword = 0x3F
    _until(node, lambda sw: sw & 0x1000)
    node.controlword = 0x0F
    sw = _until(node, lambda sw: sw & 0x1400 == 0x0400)
    assert sw & 0x0800 and node.tpdo_values[0x6064] == 10_000

    sim.inject_fault(0x7300)
    assert _wait(lambda: [e.code for e in node.emcy.active] == [0x7300])
    _until(node, lambda sw: node.is_faulted())
    assert node.state == "FAULT"
    node.reset_from_fault()  # to SWITCH ON DISABLED and on to OPERATION ENABLED
    assert node.state == "OPERATION ENABLED" and not node.is_faulted()
    _pp_move(node, 0)
    assert sim.true_angle_deg() == pytest.approx(0.0, abs=0.002)
    # The whole session after setup: the mode switches' 0x6502 read, nothing else by SDO
    # (over SDO alone the same session took thousands of exchanges).
    assert sim.sdo_requests - sdo_before <= 3


def test_event_driven_tpdo_goes_out_on_change(bus: Bus) -> None:
    clock = ScaledClock(TIME_SCALE)
    sim = _drive(bus, clock)
    node = bus.network.add_node(canopen.RemoteNode(NODE, load_drive_od(NODE)))
    try:
        node.sdo[0x1800][2].raw = 255  # TPDO1 event-driven
        node.sdo[0x1800][3].raw = 20  # inhibit time 2 ms
        node.nmt.state = "OPERATIONAL"
        assert _wait(lambda: len(bus.seen(0x180 + NODE)) == 1)  # once on entering OPERATIONAL
        time.sleep(0.05)
        assert len(bus.seen(0x180 + NODE)) == 1  # nothing changes: nothing sent
        cw = bytes([0x06, 0x00, 0, 0, 0, 0])  # RPDO1: controlword + target 0
        bus.network.send_message(0x200 + NODE, cw)
        assert _wait(lambda: len(bus.seen(0x180 + NODE)) == 2)
        assert struct.unpack("<Hi", bus.seen(0x180 + NODE)[1])[0] & 0x6F == 0x21
        for word in (0x07, 0x0F):
            bus.network.send_message(0x200 + NODE, struct.pack("<Hi", word, 0))
        bus.network.send_message(0x300 + NODE, bytes([1]))  # RPDO2: profile position
        bus.network.send_message(0x200 + NODE, struct.pack("<Hi", 0x3F, 2_000))
        assert _wait(lambda: struct.unpack("<Hi", bus.seen(0x180 + NODE)[-1])[1] == 2_000, 3.0)
        during = len(bus.seen(0x180 + NODE))
        assert during >= 6  # the position on the way, as it changed
        time.sleep(0.05)
        assert len(bus.seen(0x180 + NODE)) <= during + 1  # at rest: quiet again
        assert sim.true_angle_deg() == pytest.approx(2.0)
    finally:
        sim.close()


# --- the project's driver: PDOs when mapped, SDO otherwise ------------------------------------

def _stage_move_exchanges(pdo: bool) -> tuple[int, int, Cia402DriveSim]:
    clock = VirtualClock()
    channel = unique_channel("test-cia402-drv")
    sim = Cia402DriveSim.start(channel, clock=clock, node_id=NODE, counts_per_deg=CPD, pdo=pdo,
                               notifier_cycle_s=0.05)
    stage = Cia402Stage.open(Cia402Config(node_id=NODE, counts_per_deg=CPD, sdo_timeout_s=0.5,
                                          notifier_cycle_s=0.05),
                             clock=clock, interface="virtual", channel=channel)
    try:
        stage.enable()
        before = sim.sdo_requests
        stage.move_to(30.0)
        assert stage.position() == pytest.approx(30.0, abs=0.002)
        assert sim.true_angle_deg() == pytest.approx(30.0, abs=0.002)
        assert 3.5 <= clock.now() <= 3.6
        move = sim.sdo_requests - before
        stage.move_to(-5.0)
        stage.home(timeout_s=10.0)
        assert stage.status().homed and stage.position() == pytest.approx(0.0, abs=0.002)
        sim.inject_fault(0x7300)
        with pytest.raises(DriveFault, match="0x7300"):
            stage.move_to(1.0)
        stage.reset_fault()
        stage.move_to(1.0)
        assert stage.position() == pytest.approx(1.0, abs=0.002)
        return move, stage.uses_pdo, sim
    finally:
        stage.close()
        sim.close()


def test_project_driver_uses_pdos_when_the_drive_maps_them() -> None:
    pdo_move, uses_pdo, sim = _stage_move_exchanges(pdo=True)
    sdo_move, sdo_only, _ = _stage_move_exchanges(pdo=False)
    assert uses_pdo and not sdo_only
    assert sdo_move >= 150  # SDO: one statusword read per 20 ms poll of a 3.5 s move
    # PDO: the mode display before and after the switch to profile position, and the travel
    # limits 0x607D (read once); every statusword and controlword went by PDO.
    assert pdo_move <= 5
    assert sim.nmt_state == "OPERATIONAL"  # the driver started the node
