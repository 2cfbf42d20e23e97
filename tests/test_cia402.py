"""The CiA 402 stage driver against the simulated drive, over the real transport: two canopen
Networks on a python-can ``virtual`` channel of their own, SDO both ways, station time on a
VirtualClock."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from typing import Any

import canopen
import pytest

from drivers.base import MonotonicClock, Positioner, VirtualClock
from drivers.cia402 import (
    Cia402Config,
    Cia402Stage,
    DriveFault,
    StageTimeout,
    error_code_text,
    load_drive_od,
    state_name,
)
from drivers.errors import DeviceFault, DeviceNotAnswering, ProtocolError
from drivers.sim.cia402_sim import FAULT_NAMES, Cia402DriveSim, unique_channel
from drivers.sim.world import World

NODE = 5
CPD = 1000.0  # counts per degree, the EDS defaults assume it
SDO_TIMEOUT_S = 0.25  # real seconds: what a silent node costs a test; an answer must come in it on
#                      a loaded machine too (the SDO round trip is ~0.1 ms idle)

Pair = tuple[Cia402DriveSim, Cia402Stage]
PairFactory = Callable[..., Pair]


@pytest.fixture
def clock() -> VirtualClock:
    return VirtualClock()


@pytest.fixture
def world(clock: VirtualClock) -> World:
    return World(clock)


@pytest.fixture
def make_pair(clock: VirtualClock, world: World) -> Iterator[PairFactory]:
    """Builds a connected (simulator, stage) pair on a fresh channel; all are closed after."""
    made: list[tuple[Cia402DriveSim, Cia402Stage]] = []

    def factory(sim_kwargs: dict[str, Any] | None = None,
                **config_kwargs: Any) -> tuple[Cia402DriveSim, Cia402Stage]:
        channel = unique_channel("test-cia402")
        sim = Cia402DriveSim.start(channel, clock=clock, world=world, node_id=NODE,
                                   counts_per_deg=CPD, **(sim_kwargs or {}))
        options: dict[str, Any] = {"sdo_timeout_s": SDO_TIMEOUT_S, "read_retries": 1,
                                   "notifier_cycle_s": 0.05}
        options.update(config_kwargs)
        try:
            stage = Cia402Stage.open(Cia402Config(node_id=NODE, counts_per_deg=CPD, **options),
                                     clock=clock, interface="virtual", channel=channel)
        except BaseException:
            sim.close()
            raise
        made.append((sim, stage))
        return sim, stage

    yield factory
    for sim, stage in made:
        stage.close()
        sim.close()


@pytest.fixture
def pair(make_pair: PairFactory) -> Pair:
    return make_pair()


# --- the simulator on its own, through a bare canopen client -----------------------------------

def test_simulator_statusword_follows_the_cia402_tables(clock: VirtualClock) -> None:
    channel = unique_channel("test-cia402-raw")
    sim = Cia402DriveSim.start(channel, clock=clock, node_id=NODE)
    net = canopen.Network()
    net.NOTIFIER_CYCLE = 0.05
    net.connect(interface="virtual", channel=channel)
    try:
        node = net.add_node(canopen.RemoteNode(NODE, load_drive_od(NODE)))
        sw = node.sdo[0x6041]
        cw = node.sdo[0x6040]
        always = 0x10 | 0x200  # voltage enabled, remote
        assert sw.raw == 0x40 | always  # SWITCH ON DISABLED, no mode yet
        cw.raw = 0x06
        assert sw.raw == 0x21 | always
        cw.raw = 0x07
        assert sw.raw == 0x23 | always
        cw.raw = 0x0F
        assert sw.raw == 0x27 | always
        node.sdo[0x6060].raw = 1
        assert node.sdo[0x6061].raw == 1
        assert sw.raw == 0x27 | always | 0x400  # pp: at rest on target
        node.sdo[0x607A].raw = 9000
        cw.raw = 0x1F  # bit 4 rising edge: new set-point
        assert sw.raw & 0x1400 == 0x1000  # acknowledged, not yet reached
        cw.raw = 0x0F
        assert sw.raw & 0x1000 == 0
        clock.sleep(5.0)
        assert sw.raw & 0x400 and node.sdo[0x6064].raw == 9000
        cw.raw = 0x02  # quick stop
        assert sw.raw & 0x6F == 0x07
        cw.raw = 0x00  # disable voltage
        assert sw.raw & 0x4F == 0x40
        sim.inject_fault(0x7300)
        assert sw.raw & 0x4F == 0x08 and node.sdo[0x603F].raw == 0x7300
        cw.raw = 0x80  # fault reset, rising edge of bit 7
        assert sw.raw & 0x4F == 0x40 and node.sdo[0x603F].raw == 0
        with pytest.raises(canopen.SdoAbortedError) as info:
            node.sdo[0x6060].raw = 3  # profile velocity mode: not supported here
        assert info.value.code == 0x06090030
    finally:
        net.disconnect()
        sim.close()


def test_state_names_decode_the_statusword() -> None:
    assert state_name(0x0250) == "SWITCH ON DISABLED"
    assert state_name(0x0231) == "READY TO SWITCH ON"
    assert state_name(0x0233) == "SWITCHED ON"
    assert state_name(0x1637) == "OPERATION ENABLED"
    assert state_name(0x0217) == "QUICK STOP ACTIVE"
    assert state_name(0x0618) == "FAULT"
    assert error_code_text(0x8611) == "0x8611 (following error)"


def test_shipped_eds_has_every_object_the_driver_uses() -> None:
    od = load_drive_od(NODE)
    for index, sub in [(0x1000, 0), (0x1008, 0), (0x100A, 0), (0x1018, 4), (0x603F, 0),
                       (0x6040, 0), (0x6041, 0), (0x6060, 0), (0x6061, 0), (0x6064, 0),
                       (0x607A, 0), (0x607D, 1), (0x607D, 2), (0x6081, 0), (0x6083, 0),
                       (0x6084, 0), (0x6098, 0), (0x6502, 0)]:
        assert od.get_variable(index, sub) is not None, hex(index)


# --- enable, move, home, stop, limits, identity ------------------------------------------------

def test_stage_is_a_positioner_and_enables_through_the_state_machine(pair: Pair) -> None:
    sim, stage = pair
    assert isinstance(stage, Positioner)
    assert stage.state() == "SWITCH ON DISABLED"
    stage.enable()
    assert stage.state() == "OPERATION ENABLED" == sim.state
    stage.enable()  # already enabled: nothing to do
    assert stage.status().warnings == frozenset()


def test_enable_from_quick_stop(pair: Pair) -> None:
    _sim, stage = pair
    stage.enable()
    stage._controlword(0x02)  # quick stop, as an emergency path would
    assert stage.state() == "QUICK STOP ACTIVE"
    stage.enable()
    assert stage.state() == "OPERATION ENABLED"


def test_move_reaches_target_in_station_time_and_publishes_the_angle(pair: Pair,
                                                                     clock: VirtualClock,
                                                                     world: World) -> None:
    sim, stage = pair
    wall = time.perf_counter()
    stage.move_to(30.0)
    # 30 000 counts at 10 000 counts/s with 20 000 counts/s² ramps: 0.5 + 2.5 + 0.5 s.
    assert 3.5 <= clock.now() <= 3.5 + 0.1
    assert stage.position() == pytest.approx(30.0, abs=0.002)
    assert world.table_angle_deg() == pytest.approx(30.0, abs=0.002)
    assert not stage.status().busy
    stage.move_to(-12.345)
    assert stage.position() == pytest.approx(-12.345, abs=0.002)
    assert sim.true_angle_deg() == pytest.approx(-12.345, abs=0.002)
    assert time.perf_counter() - wall < 3.0
    assert stage.retries == 0


def test_configured_profile_is_written_to_the_drive(make_pair: PairFactory,
                                                    clock: VirtualClock) -> None:
    _sim, stage = make_pair(velocity_deg_s=30.0, acceleration_deg_s2=60.0)
    stage.move_to(30.0)
    assert stage._read_int(0x6081, 0, "v") == 30_000
    assert stage._read_int(0x6084, 0, "d") == 60_000
    assert clock.now() < 1.6  # 0.5 s ramps + 0.5 s cruise instead of 3.5 s


def test_move_without_wait_then_wait_settled(pair: Pair, clock: VirtualClock) -> None:
    sim, stage = pair
    stage.move_to(20.0, wait=False)
    assert stage.status().busy
    clock.sleep(1.0)
    assert 0.0 < sim.true_angle_deg() < 20.0
    assert stage.status().busy
    stage.wait_settled(timeout_s=10.0)
    assert stage.position() == pytest.approx(20.0, abs=0.002)
    stage.wait_settled(timeout_s=1.0)  # nothing pending: at rest already


def test_home_moves_to_the_reference(make_pair: PairFactory, world: World) -> None:
    _sim, stage = make_pair(sim_kwargs={"power_on_angle_deg": 7.5})
    assert stage.position() == pytest.approx(0.0)  # the encoder counts from power-on...
    assert world.table_angle_deg() == pytest.approx(7.5)  # ...but the table is elsewhere
    assert not stage.status().homed
    stage.home(timeout_s=10.0)
    assert stage.status().homed
    assert world.table_angle_deg() == pytest.approx(0.0, abs=1e-6)
    assert stage.position() == pytest.approx(0.0, abs=1e-3)
    stage.move_to(10.0)
    assert world.table_angle_deg() == pytest.approx(10.0, abs=0.002)


def test_home_on_the_spot_method(make_pair: PairFactory, world: World) -> None:
    _sim, stage = make_pair(sim_kwargs={"power_on_angle_deg": 7.5}, homing_method=35)
    stage.home(timeout_s=10.0)
    assert stage.position() == pytest.approx(0.0)
    assert world.table_angle_deg() == pytest.approx(7.5)  # method 35: here is home


def test_stop_halts_a_move_and_a_new_move_still_works(pair: Pair, clock: VirtualClock) -> None:
    sim, stage = pair
    stage.move_to(90.0, wait=False)
    clock.sleep(2.0)
    stage.stop()
    stage.wait_settled(timeout_s=5.0)  # no target pending after stop: waits for rest
    stopped = stage.position()
    assert 10.0 < stopped < 40.0
    assert not stage.status().busy
    assert sim.true_angle_deg() == pytest.approx(stopped, abs=0.002)
    clock.sleep(5.0)
    assert stage.position() == pytest.approx(stopped, abs=0.002)  # it stays stopped
    stage.move_to(0.0)  # halt released by the next move
    assert stage.position() == pytest.approx(0.0, abs=0.002)


def test_stop_on_an_idle_or_disabled_drive_is_harmless(pair: Pair) -> None:
    _sim, stage = pair
    stage.stop()
    stage.enable()
    stage.stop()
    stage.move_to(1.0)
    assert stage.position() == pytest.approx(1.0, abs=0.002)


def test_limits_come_from_the_drive_unless_configured(make_pair: PairFactory) -> None:
    _, stage = make_pair(sim_kwargs={"limits_deg": (-100.0, 120.0)})
    assert stage.limits() == (-100.0, 120.0)
    _, configured = make_pair(limits_deg=(-10.0, 10.0))
    assert configured.limits() == (-10.0, 10.0)


def test_target_outside_limits_is_refused_before_anything_moves(make_pair: PairFactory) -> None:
    sim, stage = make_pair(limits_deg=(-10.0, 10.0))
    with pytest.raises(DeviceFault, match="outside the travel limits"):
        stage.move_to(11.0)
    with pytest.raises(ValueError):
        stage.move_to(float("nan"))
    assert sim.state == "SWITCH ON DISABLED"  # not even enabled
    assert sim.true_angle_deg() == 0.0


def test_identity_from_the_eds_objects(make_pair: PairFactory) -> None:
    _, stage = make_pair(sim_kwargs={"serial_number": 123456})
    ident = stage.identity()
    assert ident.kind == "cia402"
    assert ident.model.startswith("TiltDrive 402")
    assert "vendor 0x00000ACC" in ident.model and "device type 0x00020192" in ident.model
    assert ident.serial == "123456"
    assert ident.firmware == "1.0.0"
    assert f"node {NODE}" in ident.address and "virtual:test-cia402" in ident.address


def test_identity_skips_objects_the_drive_lacks(pair: Pair) -> None:
    sim, stage = pair
    sim.inject_abort(0x100A, 0x06020000)  # object does not exist
    ident = stage.identity()
    assert ident.firmware == "" and ident.serial == "1"


def test_a_stage_on_a_given_network_leaves_it_usable(clock: VirtualClock, world: World) -> None:
    channel = unique_channel("test-cia402-given")
    sim = Cia402DriveSim.start(channel, clock=clock, world=world, node_id=NODE)
    net = canopen.Network()
    net.NOTIFIER_CYCLE = 0.05
    net.connect(interface="virtual", channel=channel)
    try:
        config = Cia402Config(node_id=NODE, counts_per_deg=CPD, sdo_timeout_s=SDO_TIMEOUT_S)
        stage = Cia402Stage(net, config, clock=clock, channel="sim")
        with stage:
            stage.move_to(2.0)
            assert stage.device == f"cia402 sim node {NODE}"
        assert NODE not in net
        again = Cia402Stage(net, config, clock=clock)
        with pytest.raises(ValueError, match="already has a node"):
            Cia402Stage(net, config, clock=clock)
        assert again.position() == pytest.approx(2.0, abs=0.002)
        again.close()
        again.close()  # idempotent
    finally:
        net.disconnect()
        sim.close()


def test_opening_a_missing_interface_is_not_answering(clock: VirtualClock) -> None:
    config = Cia402Config(node_id=NODE, counts_per_deg=CPD)
    with pytest.raises(DeviceNotAnswering, match="cannot open CAN bus"):
        Cia402Stage.open(config, clock=clock, interface="no-such-interface", channel="x")


@pytest.mark.parametrize("kwargs", [{"counts_per_deg": 0.0}, {"node_id": 0},
                                    {"limits_deg": (5.0, -5.0)}, {"read_retries": -1},
                                    {"sdo_timeout_s": 0.0}, {"velocity_deg_s": -1.0}])
def test_config_is_validated(kwargs: dict[str, Any]) -> None:
    options: dict[str, Any] = {"node_id": NODE, "counts_per_deg": CPD, **kwargs}
    with pytest.raises(ValueError):
        Cia402Config(**options)


# --- faults ------------------------------------------------------------------------------------

def test_silent_node_is_not_answering_and_names_node_and_channel(pair: Pair) -> None:
    sim, stage = pair
    stage.enable()
    sim.inject_silent()
    wall = time.perf_counter()
    with pytest.raises(DeviceNotAnswering) as info:
        stage.position()
    assert time.perf_counter() - wall < 1.0
    assert f"node {NODE}" in str(info.value) and "virtual:test-cia402" in str(info.value)
    assert "0x6041" in str(info.value)
    assert stage.retries == 1  # read_retries=1: one bounded retry, counted
    with pytest.raises(DeviceNotAnswering):
        stage.move_to(5.0)
    with pytest.raises(DeviceNotAnswering):
        stage.stop()  # a stop that may not have happened is not swallowed
    sim.clear_injections()
    stage.move_to(5.0)
    assert stage.position() == pytest.approx(5.0, abs=0.002)


def test_transient_silence_is_bridged_by_a_counted_retry(pair: Pair) -> None:
    sim, stage = pair
    sim.inject_silent(requests=1)
    assert stage.position() == 0.0
    assert stage.retries == 1
    assert sim.requests_dropped >= 1


def test_node_going_silent_during_a_move(pair: Pair, clock: VirtualClock) -> None:
    sim, stage = pair
    stage.move_to(40.0, wait=False)
    sim.inject_silent()
    with pytest.raises(DeviceNotAnswering):
        stage.wait_settled(timeout_s=10.0)


def test_writes_are_not_retried(pair: Pair) -> None:
    sim, stage = pair
    stage.enable()
    sim.inject_silent(requests=1)
    with pytest.raises(DeviceNotAnswering, match="write controlword"):
        stage._controlword(0x0F)
    assert stage.retries == 0


def test_slow_answers_within_the_sdo_timeout_are_fine(pair: Pair) -> None:
    sim, stage = pair
    sim.inject_slow(0.002)  # 2 ms late: slow, but well inside the SDO timeout
    stage.move_to(1.0)
    assert stage.position() == pytest.approx(1.0, abs=0.002)
    assert stage.retries == 0


def test_answers_later_than_the_sdo_timeout_are_not_answering(pair: Pair) -> None:
    sim, stage = pair
    sim.inject_slow(SDO_TIMEOUT_S * 5)
    with pytest.raises(DeviceNotAnswering):
        stage.position()
    sim.clear_injections()


def test_drive_in_fault_raises_with_the_error_code(pair: Pair) -> None:
    sim, stage = pair
    stage.enable()
    sim.inject_fault(0x7300)
    with pytest.raises(DriveFault) as info:
        stage.move_to(10.0)
    assert info.value.error_code == 0x7300 and "0x7300" in str(info.value)
    with pytest.raises(DriveFault):
        stage.position()  # the encoder itself is suspect: no position
    with pytest.raises(DriveFault):
        stage.enable()  # no silent fault reset
    status = stage.status()
    assert status.fault is not None and "0x7300" in status.fault and not status.busy
    stage.stop()  # harmless on a faulted drive


def test_fault_in_the_middle_of_a_move_stops_the_table_there(pair: Pair,
                                                             clock: VirtualClock) -> None:
    sim, stage = pair
    sim.inject_fault(0x2310, at_s=clock.now() + 1.5)
    with pytest.raises(DriveFault) as info:
        stage.move_to(30.0)
    assert info.value.error_code == 0x2310
    assert clock.now() < 1.5 + 0.1  # surfaced at the next poll
    held = sim.true_angle_deg()
    assert 0.0 < held < 30.0
    clock.sleep(10.0)
    assert sim.true_angle_deg() == held


def test_transient_fault_is_cleared_by_fault_reset(pair: Pair) -> None:
    sim, stage = pair
    sim.inject_fault(0x7300)
    stage.reset_fault()
    assert stage.state() == "SWITCH ON DISABLED"
    stage.move_to(5.0)
    assert stage.position() == pytest.approx(5.0, abs=0.002)
    stage.reset_fault()  # nothing to reset


def test_persistent_fault_survives_fault_reset(pair: Pair, clock: VirtualClock) -> None:
    sim, stage = pair
    sim.inject_fault(0x4310, persistent=True)
    start = clock.now()
    with pytest.raises(DriveFault) as info:
        stage.reset_fault(timeout_s=0.5)
    assert info.value.error_code == 0x4310 and "0x4310" in str(info.value)
    assert clock.now() - start <= 0.5 + 0.05
    sim.clear_injections()
    stage.reset_fault()
    stage.move_to(1.0)


def test_stall_faults_with_following_error_and_never_claims_the_target(pair: Pair) -> None:
    sim, stage = pair
    sim.inject_stall(after_deg=5.0)
    with pytest.raises(DriveFault) as info:
        stage.move_to(30.0)
    assert info.value.error_code == 0x8611
    assert sim.true_angle_deg() == pytest.approx(5.0, abs=0.002)
    with pytest.raises(DriveFault):
        stage.position()
    stage.reset_fault()
    assert stage.position() == pytest.approx(5.0, abs=0.002)
    stage.move_to(30.0)  # transient: the next move is fine
    assert stage.position() == pytest.approx(30.0, abs=0.002)


def test_persistent_stall_fails_every_move(pair: Pair) -> None:
    sim, stage = pair
    sim.inject_stall(after_deg=2.0, persistent=True)
    for target in (10.0, -10.0):
        with pytest.raises(DriveFault, match="0x8611"):
            stage.move_to(target)
        stage.reset_fault()


def test_drive_limit_clips_the_target_and_the_move_fails(make_pair: PairFactory) -> None:
    sim, stage = make_pair(limits_deg=(-90.0, 90.0))
    sim.set_limits_deg(-45.0, 45.0)  # the drive is stricter than the station config
    with pytest.raises(DeviceFault, match="internal limit") as info:
        stage.move_to(60.0)
    assert not isinstance(info.value, DriveFault)
    assert stage.position() == pytest.approx(45.0, abs=0.002)
    assert "internal limit active" in stage.status().warnings
    stage.move_to(40.0)
    assert "internal limit active" not in stage.status().warnings


def test_drive_limit_can_fault_the_drive(make_pair: PairFactory) -> None:
    sim, stage = make_pair(limits_deg=(-90.0, 90.0), sim_kwargs={"limit_action": "fault"})
    sim.inject("limit", min_deg=-45.0, max_deg=45.0)
    with pytest.raises(DriveFault) as info:
        stage.move_to(-60.0)
    assert info.value.error_code == 0x8612
    assert sim.true_angle_deg() == 0.0


def test_homing_error_is_a_fault(pair: Pair) -> None:
    sim, stage = pair
    sim.inject_homing_error()
    with pytest.raises(DeviceFault, match="homing error"):
        stage.home(timeout_s=10.0)
    assert not stage.status().homed
    stage.home(timeout_s=10.0)  # transient
    assert stage.status().homed


def test_homing_mode_refused_by_the_drive_is_an_abort_fault(make_pair: PairFactory) -> None:
    _, stage = make_pair(sim_kwargs={"supported_modes": (1,)})
    with pytest.raises(DeviceFault, match="0x06090030"):
        stage.home(timeout_s=10.0)


def test_mode_display_must_follow_the_mode_written(pair: Pair, clock: VirtualClock) -> None:
    sim, stage = pair
    sim.inject_mode_ignored()
    start = clock.now()
    with pytest.raises(StageTimeout, match="0x6061"):
        stage.move_to(10.0)
    assert clock.now() - start <= stage.config.state_timeout_s + 0.05
    assert sim.true_angle_deg() == 0.0


def test_missing_set_point_acknowledge_times_out(pair: Pair, clock: VirtualClock) -> None:
    sim, stage = pair
    sim.inject_no_ack()
    with pytest.raises(StageTimeout, match="set-point acknowledge"):
        stage.move_to(10.0)
    assert clock.now() <= stage.config.state_timeout_s + 0.05
    assert sim.true_angle_deg() == 0.0


def test_move_timeout_halts_the_table(make_pair: PairFactory, clock: VirtualClock) -> None:
    sim, stage = make_pair(velocity_deg_s=1.0)
    with pytest.raises(StageTimeout, match="move to 90 deg not within"):
        stage.move_to(90.0, timeout_s=3.0)
    assert clock.now() <= 3.0 + 0.05
    stage.wait_settled(timeout_s=5.0)  # halted: comes to rest
    rest = sim.true_angle_deg()
    assert 0.0 < rest < 5.0
    clock.sleep(5.0)
    assert sim.true_angle_deg() == rest


def test_sdo_abort_codes_map_to_typed_errors(pair: Pair) -> None:
    sim, stage = pair
    sim.inject_abort(0x6064, 0x06060000, requests=1)  # hardware error: a device fault
    with pytest.raises(DeviceFault, match="0x06060000"):
        stage.position()
    sim.inject_abort(0x6064, 0x05040001, requests=1)  # unknown command: a protocol error
    with pytest.raises(ProtocolError, match="0x05040001"):
        stage.position()
    assert stage.position() == 0.0
    assert stage.retries == 0  # aborts are answers, not silence


def test_every_named_fault_can_be_injected(pair: Pair) -> None:
    sim, _ = pair
    params: dict[str, dict[str, Any]] = {"slow": {"delay_s": 0.0}, "abort": {"index": 0x6064},
                                         "limit": {"min_deg": -1.0, "max_deg": 1.0}}
    for name in FAULT_NAMES:
        sim.inject(name, **params.get(name, {}))
    with pytest.raises(ValueError, match="unknown drive fault"):
        sim.inject("smoke")
    sim.clear_injections()


def test_virtual_channels_do_not_leak_between_pairs(make_pair: PairFactory) -> None:
    _sim_a, stage_a = make_pair()
    sim_b, stage_b = make_pair()
    stage_a.move_to(3.0)
    assert sim_b.true_angle_deg() == 0.0
    assert stage_b.position() == 0.0


def test_real_time_clock_path() -> None:
    """The same code on a real monotonic clock: a short move takes real time."""
    clock = MonotonicClock()
    channel = unique_channel("test-cia402-rt")
    sim = Cia402DriveSim.start(channel, clock=clock, node_id=NODE)
    config = Cia402Config(node_id=NODE, counts_per_deg=CPD, poll_interval_s=0.005,
                          notifier_cycle_s=0.05)
    stage = Cia402Stage.open(config, clock=clock, interface="virtual", channel=channel)
    try:
        start = time.monotonic()
        stage.move_to(1.0, timeout_s=5.0)  # 1000 counts: two 0.2236 s ramps (triangle)
        assert 0.44 <= time.monotonic() - start < 2.0
        assert stage.position() == pytest.approx(1.0, abs=0.002)
    finally:
        stage.close()
        sim.close()


class _ScriptedNetwork:
    """A network whose drive answers each SDO request with ``script(request)``, delivered
    before the client starts to wait: a late answer to an earlier request lands first."""

    def __init__(self, client: Any, script: Callable[[bytes], list[bytes]]) -> None:
        self.client, self.script = client, script

    def send_message(self, can_id: int, data: bytes, remote: bool = False) -> None:
        for reply in self.script(bytes(data)):
            self.client.on_response(self.client.tx_cobid, bytearray(reply), 0.0)


def _upload_response(index: int, subindex: int, value: int) -> bytes:
    return bytes([0x43, index & 0xFF, index >> 8, subindex]) + value.to_bytes(4, "little")


@pytest.mark.parametrize(("late_index", "ours"), [(0x6041, 12345), (0x6064, 0x0237)])
def test_a_late_sdo_answer_to_another_object_is_never_taken_for_the_answer(
        late_index: int, ours: int) -> None:
    """Position actual 0x6064 is read; the drive's late answer to an earlier read lands first
    (a slow drive, a loaded host). When that read was of another object (statusword 0x6041),
    canopen's own client fails the read ("returned a value for 0x6041:00 instead") — under load
    that ended a good unit with ERROR; the driver's client drops it by its multiplexer and
    takes the real answer. A late answer for the same object cannot be told apart (SDO has no
    transaction id): both clients take it."""
    from canopen import ObjectDictionary
    from canopen.sdo.client import SdoClient

    from drivers.cia402 import _MultiplexedSdoClient

    def script(request: bytes) -> list[bytes]:
        assert request[0] == 0x40 and request[1:4] == bytes([0x64, 0x60, 0])
        return [_upload_response(late_index, 0, 0x0237), _upload_response(0x6064, 0, 12345)]

    def read(client: Any) -> int:
        client.network = _ScriptedNetwork(client, script)
        client.RESPONSE_TIMEOUT = 1.0
        return int.from_bytes(client.upload(0x6064, 0), "little")

    mine = _MultiplexedSdoClient(0x605, 0x585, ObjectDictionary())
    assert read(mine) == ours
    assert mine.stale_responses == (1 if late_index != 0x6064 else 0)
    plain = SdoClient(0x605, 0x585, ObjectDictionary())
    if late_index != 0x6064:
        with pytest.raises(canopen.SdoCommunicationError, match="instead"):
            read(plain)
    else:
        assert read(plain) == 0x0237


# --- the same stage over PDOs (a drive powered on with the EDS's mapping live) ------------------

@pytest.fixture
def pdo_pair(make_pair: PairFactory) -> Pair:
    sim, stage = make_pair(sim_kwargs={"pdo": True})
    stage.enable()
    assert stage.uses_pdo and sim.nmt_state == "OPERATIONAL"
    return sim, stage


def test_pdo_move_home_and_stop_match_the_sdo_behaviour(make_pair: PairFactory,
                                                        clock: VirtualClock,
                                                        world: World) -> None:
    sim, stage = make_pair(sim_kwargs={"pdo": True, "power_on_angle_deg": 7.5})
    stage.home(timeout_s=10.0)
    assert stage.uses_pdo and stage.status().homed
    assert world.table_angle_deg() == pytest.approx(0.0, abs=1e-6)
    start = clock.now()
    stage.move_to(30.0)
    assert 3.5 <= clock.now() - start <= 3.5 + 0.1  # polled at the same 20 ms as over SDO
    assert stage.position() == pytest.approx(30.0, abs=0.002)
    stage.move_to(90.0, wait=False)
    clock.sleep(1.0)
    stage.stop()
    stage.wait_settled(timeout_s=5.0)
    stopped = stage.position()
    assert 30.0 < stopped < 90.0 and sim.true_angle_deg() == pytest.approx(stopped, abs=0.002)
    assert stage.pdo_samples > 100 and stage.retries == 0


def test_pdo_faults_are_surfaced_with_their_error_code(pdo_pair: Pair,
                                                       clock: VirtualClock) -> None:
    sim, stage = pdo_pair
    sim.inject_fault(0x2310, at_s=clock.now() + 1.5)
    with pytest.raises(DriveFault) as info:
        stage.move_to(30.0)
    assert info.value.error_code == 0x2310 and sim.emcy_sent == [0x2310]
    stage.reset_fault()
    sim.inject_stall(after_deg=5.0)
    with pytest.raises(DriveFault, match="0x8611"):
        stage.move_to(30.0)
    stage.reset_fault()
    stage.move_to(2.0)
    assert stage.position() == pytest.approx(2.0, abs=0.002)


def test_pdo_silent_drive_is_not_answering_and_a_lost_sync_is_retried(pdo_pair: Pair) -> None:
    sim, stage = pdo_pair
    sim.inject_silent(requests=1)  # the next SYNC is lost
    assert stage.position() == 0.0
    assert stage.retries == 1 and sim.requests_dropped == 1
    sim.inject_silent()
    with pytest.raises(DeviceNotAnswering, match="0x6041"):
        stage.position()
    sim.clear_injections()
    stage.move_to(1.0)


def test_pdo_mode_the_drive_ignores_times_out(pdo_pair: Pair) -> None:
    sim, stage = pdo_pair
    sim.inject_mode_ignored()  # 0x6060 written by RPDO2 is taken but not followed
    with pytest.raises(StageTimeout, match="0x6061"):
        stage.move_to(10.0)


def test_sdo_only_when_told_or_when_the_tpdo_is_event_driven(make_pair: PairFactory) -> None:
    sim, stage = make_pair(sim_kwargs={"pdo": True}, use_pdo=False)
    stage.move_to(1.0)
    assert not stage.uses_pdo and sim.nmt_state == "PRE-OPERATIONAL"
    _sim2, stage2 = make_pair(sim_kwargs={"pdo": True})
    # Before the first command: the mapping is read after this write.
    stage2._write(0x1800, 2, 255, "TPDO1 transmission type")  # event-driven
    stage2.move_to(1.0)
    assert not stage2.uses_pdo and stage2.position() == pytest.approx(1.0, abs=0.002)
