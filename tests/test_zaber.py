"""The Zaber ASCII driver against its simulator: moves, timing, every injected fault, the
simulator's grammar, and the same script through the URL handler and a real pty."""

from __future__ import annotations

import itertools
import time
import uuid
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import pytest
from hypothesis import given
from hypothesis import strategies as st

from drivers.base import Positioner, StageStatus, VirtualClock
from drivers.errors import DeviceFault, DeviceNotAnswering, ProtocolError
from drivers.sim.serial_transport import REGISTRY, PtyServer, Reply
from drivers.sim.stage_motion import StageMotion
from drivers.sim.world import World
from drivers.sim.zaber_sim import FAULTS, FaultSpec, ZaberSimulator, parse_fault
from drivers.transport import open_serial
from drivers.zaber import ZaberAsciiStage
from drivers.zaber_codec import (
    Info,
    Response,
    encode_command,
    encode_line,
    parse_command,
    parse_line,
)

TIMEOUT_S = 0.2  # per-reply serial timeout in the fault tests (wall clock): what a lost reply
#                  costs, and long enough that a reply sent in time is read in time under load
LATE_S = 2 * TIMEOUT_S  # a "slow" reply arrives this late: past the timeout by a margin
PTY_TIMEOUT_S = 1.0  # the pty's server is a thread: a reply in time must be read in time under load
SPEED, ACCEL, SETTLE = 30.0, 120.0, 0.05  # the simulator's defaults: deg/s, deg/s², s


@dataclass
class Station:
    """A simulated Zaber stage and the real driver on it, sharing one virtual clock."""

    clock: VirtualClock
    world: World
    sim: ZaberSimulator
    stage: ZaberAsciiStage
    traffic: list[tuple[str, bytes]] = field(default_factory=list)

    def rx(self) -> list[bytes]:
        return [raw for direction, raw in self.traffic if direction == "rx"]

    def sent(self, data: str) -> int:
        """How many times the device received a command with ``data``."""
        return sum(1 for c in self.sim.received if c.data == data)


def build_station(*, timeout_s: float = TIMEOUT_S, max_retries: int = 2,
                  device: LineDeviceFactory | None = None,
                  stage_kwargs: dict[str, Any] | None = None,
                  **sim_kwargs: Any) -> tuple[Station, Callable[[], None]]:
    """A Station on the ``simserial://`` URL handler, and its teardown; ``device`` wraps the
    simulator (replies it cannot produce), ``stage_kwargs`` go to the driver."""
    clock = VirtualClock()
    world = World(clock)
    sim_kwargs.setdefault("power_on_deg", 12.0)
    sim = ZaberSimulator(clock, world, **sim_kwargs)
    name = f"zaber-{uuid.uuid4().hex[:12]}"
    url = REGISTRY.add(name, device(sim) if device is not None else sim)
    traffic: list[tuple[str, bytes]] = []
    stage = ZaberAsciiStage.open(url, 1, 1, deg_per_step=sim.deg_per_step, clock=clock,
                                 timeout_s=timeout_s, max_retries=max_retries,
                                 on_traffic=lambda d, raw: traffic.append((d, raw)),
                                 **(stage_kwargs or {}))

    def teardown() -> None:
        stage.close()
        REGISTRY.remove(name)

    return Station(clock, world, sim, stage, traffic), teardown


LineDeviceFactory = Callable[[ZaberSimulator], Any]


@pytest.fixture
def make() -> Iterator[Callable[..., Station]]:
    teardowns: list[Callable[[], None]] = []

    def factory(**kwargs: Any) -> Station:
        station, teardown = build_station(**kwargs)
        teardowns.append(teardown)
        return station

    yield factory
    for teardown in teardowns:
        teardown()


@pytest.fixture
def station(make: Callable[..., Station]) -> Station:
    s = make()
    s.stage.home()
    return s


def _within(limit_s: float) -> Callable[[], None]:
    t0 = time.perf_counter()

    def check() -> None:
        # slack for a loaded machine: what this catches is an unbounded wait, not a slow one
        assert time.perf_counter() - t0 < limit_s + 10.0

    return check


# -- basics -----------------------------------------------------------------------------------


def test_is_a_positioner_and_reports_identity_limits_and_status(make: Callable[..., Station]
                                                                ) -> None:
    s = make()
    assert isinstance(s.stage, Positioner)
    ident = s.stage.identity()
    assert (ident.kind, ident.model, ident.serial, ident.firmware) == (
        "zaber-ascii", "50081", "12345", "7.38")
    assert ident.address.endswith(" 1/1")
    assert s.stage.limits() == pytest.approx((-180.0, 180.0))
    assert s.stage.status() == StageStatus(busy=False, homed=False, warnings=frozenset({"WR"}))


def test_home_references_the_stage_and_zeroes_the_counter(make: Callable[..., Station]) -> None:
    s = make()
    assert s.stage.position() == 0.0  # an unhomed counter reads 0 where it was powered on
    assert s.world.table_angle_deg() == pytest.approx(12.0)
    s.stage.home()
    assert s.stage.status() == StageStatus(busy=False, homed=True)
    assert s.stage.position() == 0.0 and s.world.table_angle_deg() == pytest.approx(0.0)
    # 12° back to the home sensor: ramp up, cruise, ramp down, settle
    assert s.clock.now() == pytest.approx(12 / SPEED + SPEED / ACCEL + SETTLE, abs=0.021)


def test_move_before_homing_is_refused_with_the_reason_and_the_flag(
        make: Callable[..., Station]) -> None:
    s = make()
    with pytest.raises(DeviceFault, match=r"BADDATA.*WR"):
        s.stage.move_to(10.0)
    assert s.world.table_angle_deg() == pytest.approx(12.0)


@pytest.mark.parametrize("accel", [ACCEL, None])
def test_a_90_degree_move_takes_the_right_station_time_and_little_wall_time(
        make: Callable[..., Station], accel: float | None) -> None:
    s = make(accel_deg_s2=accel)
    s.stage.home()
    t0, wall = s.clock.now(), time.perf_counter()
    s.stage.move_to(90.0)
    took = s.clock.now() - t0
    expected = 90 / SPEED + (SPEED / accel if accel else 0.0) + SETTLE
    assert expected - 1e-9 <= took <= expected + s.stage.poll_interval_s + 1e-9
    assert time.perf_counter() - wall < 1.0
    assert s.stage.position() == pytest.approx(90.0, abs=s.sim.deg_per_step)
    assert s.world.table_angle_deg() == pytest.approx(90.0, abs=s.sim.deg_per_step)


def test_moves_round_to_microsteps_and_land_exactly(station: Station) -> None:
    for deg in (45.0, -33.3, 0.001, 179.9):
        station.stage.move_to(deg)
        steps = station.stage.steps(deg)
        assert station.sim.counter_steps() == steps
        assert station.stage.position_steps() == steps
        assert abs(station.stage.position() - deg) <= station.sim.deg_per_step / 2


def test_move_beyond_the_limits_is_a_device_fault_and_does_not_move(station: Station) -> None:
    station.stage.move_to(10.0)
    with pytest.raises(DeviceFault, match="BADDATA"):
        station.stage.move_to(181.0)
    assert station.stage.position() == pytest.approx(10.0, abs=1e-3)


def test_stop_mid_move_leaves_ni_and_the_next_move_works(station: Station) -> None:
    target = station.stage.start_move(90.0)
    assert target == station.stage.steps(90.0)
    station.clock.advance(1.0)
    station.stage.stop()
    status = station.stage.status()
    assert not status.busy and status.fault is None and "NI" in status.warnings
    assert 0.0 < station.stage.position() < 90.0
    station.stage.move_to(20.0)
    assert "NI" not in station.stage.status().warnings


def test_wait_settled_after_start_move(station: Station) -> None:
    station.stage.start_move(30.0)
    station.stage.wait_settled(timeout_s=10.0)
    assert station.stage.position() == pytest.approx(30.0, abs=1e-3)


def test_a_move_that_outlasts_its_timeout_is_stopped_and_raised(station: Station) -> None:
    with pytest.raises(DeviceFault, match=r"still busy after 1\.0 s"):
        station.stage.move_to(90.0, timeout_s=1.0)
    assert not station.sim.motion.state().busy
    assert station.world.table_angle_deg() < 90.0


def test_stop_when_idle_is_harmless(station: Station) -> None:
    station.stage.stop()
    assert station.stage.status() == StageStatus(busy=False, homed=True)


def test_an_unknown_command_is_a_protocol_error(station: Station) -> None:
    with pytest.raises(ProtocolError, match="BADCOMMAND"):
        station.stage.query("frobnicate")
    with pytest.raises(ProtocolError, match="DEVICEONLY"):
        station.stage.query("get deviceid")  # a device setting asked of an axis


def test_message_ids_roll_over_and_every_reply_matches(station: Station) -> None:
    for _ in range(120):
        station.stage.position()
    ids = [parse_line(raw).message_id for raw in station.rx()]  # type: ignore[union-attr]
    assert all(b == (a + 1) % 100 for a, b in itertools.pairwise(ids))  # type: ignore[operator]
    assert ids.count(99) >= 1 and len(ids) > 100
    assert station.stage.retries == 0 and station.stage.discarded_lines == 0


def test_alerts_are_ignored(make: Callable[..., Station]) -> None:
    s = make(alerts=True)
    s.stage.home()
    s.stage.move_to(45.0)
    s.stage.move_to(-45.0)
    assert s.stage.position() == pytest.approx(-45.0, abs=1e-3)
    assert any(raw.startswith(b"!") for raw in s.rx())


def test_constructor_validation() -> None:
    loop = open_serial("loop://", baudrate=115200, timeout_s=0.01)
    try:
        for kwargs in ({"device": 0}, {"axis": 0}, {"deg_per_step": 0.0}, {"max_retries": -1}):
            args: dict[str, Any] = {"device": 1, "axis": 1, "deg_per_step": 1e-3, **kwargs}
            with pytest.raises(ValueError):
                ZaberAsciiStage(loop, args.pop("device"), args.pop("axis"),
                                args.pop("deg_per_step"), **args)
        loop.timeout = None
        with pytest.raises(ValueError, match="timeout"):
            ZaberAsciiStage(loop, 1, 1, 1e-3)
    finally:
        loop.close()


def test_no_device_on_the_port_is_not_answering_within_the_timeout() -> None:
    loop = open_serial("loop://", baudrate=115200, timeout_s=TIMEOUT_S)
    stage = ZaberAsciiStage(loop, 1, 1, 1e-3, clock=VirtualClock())
    check = _within(1.0)
    with pytest.raises((DeviceNotAnswering, ProtocolError)):
        stage.position()  # loop:// echoes the command back: never a reply
    check()
    stage.close()


# -- faults: each one surfaces as the right typed error, within its timeout --------------------

QUERY_ERRORS = {"drop": DeviceNotAnswering, "lost_command": DeviceNotAnswering,
                "truncate": DeviceNotAnswering, "slow": DeviceNotAnswering,
                "corrupt": ProtocolError, "bad_checksum": ProtocolError}


@pytest.mark.parametrize("fault", sorted(QUERY_ERRORS))
def test_a_persistent_reply_fault_raises_the_typed_error_and_never_a_position(
        station: Station, fault: str) -> None:
    station.stage.move_to(25.0)
    # every reply later than the whole exchange (each attempt waits up to two timeouts: a
    # matching line read within the port timeout after its deadline is still taken): with
    # LATE_S, twice one timeout, the reply to one attempt could land in a later attempt's wait
    exchange_s = (1 + station.stage.max_retries) * 2 * TIMEOUT_S
    station.sim.inject(fault, count=None, delay_s=exchange_s + LATE_S)
    check = _within(exchange_s + 0.5)
    with pytest.raises(QUERY_ERRORS[fault]):
        station.stage.position()
    check()
    assert station.stage.retries == station.stage.max_retries


@pytest.mark.parametrize("fault", sorted(QUERY_ERRORS))
def test_a_transient_reply_fault_on_a_query_is_retried_and_counted(
        station: Station, fault: str) -> None:
    station.stage.move_to(25.0)
    station.sim.inject(fault, count=1, delay_s=LATE_S)
    assert station.stage.position() == pytest.approx(25.0, abs=1e-3)
    assert station.stage.retries == 1


@pytest.mark.parametrize("fault", sorted(QUERY_ERRORS))
def test_a_transient_fault_on_a_move_ack_never_resends_blindly(
        station: Station, fault: str) -> None:
    station.sim.inject(fault, count=1, delay_s=LATE_S)
    station.stage.move_to(40.0)
    assert station.stage.position() == pytest.approx(40.0, abs=1e-3)
    move = f"move abs {station.stage.steps(40.0)}"
    # The device executed the move once: a lost reply leads to a state query, not a resend;
    # a lost command (the device never saw it) is resent once the state proved it idle.
    assert station.sent(move) == 1
    assert station.stage.retries >= 1


@pytest.mark.parametrize("fault", sorted(QUERY_ERRORS))
def test_a_persistent_fault_on_a_move_raises_and_does_not_flood_moves(
        station: Station, fault: str) -> None:
    station.sim.inject(fault, count=None, delay_s=LATE_S)
    with pytest.raises(QUERY_ERRORS[fault]):
        station.stage.move_to(40.0)
    assert station.sent(f"move abs {station.stage.steps(40.0)}") <= 1


def test_a_late_reply_is_never_taken_as_the_answer_to_a_newer_command(
        make: Callable[..., Station]) -> None:
    s = make(max_retries=0)
    s.stage.home()
    s.sim.inject("slow", delay_s=LATE_S)
    with pytest.raises(DeviceNotAnswering):
        s.stage.position()  # its reply, "pos 0", is on its way
    s.stage.move_to(10.0)   # the late reply may or may not have arrived yet
    time.sleep(LATE_S)      # now it has: it waits in the input buffer
    assert s.stage.position() == pytest.approx(10.0, abs=1e-3)
    assert s.stage.discarded_lines == 1


def test_partial_reply_is_reported_as_such(station: Station) -> None:
    station.sim.inject("truncate", count=None)
    with pytest.raises(DeviceNotAnswering, match="partial reply"):
        station.stage.position()


def test_bad_checksum_is_named(make: Callable[..., Station]) -> None:
    s = make(max_retries=0)
    s.sim.inject("bad_checksum")
    with pytest.raises(ProtocolError, match="bad checksum"):
        s.stage.position()


@pytest.mark.parametrize("flag", ["FQ", "FF", "FV"])
def test_a_fault_flag_during_a_move_is_a_device_fault_naming_it(station: Station,
                                                                 flag: str) -> None:
    station.stage.start_move(90.0)
    station.clock.advance(1.0)
    station.sim.inject("flag", flag=flag, count=None)
    with pytest.raises(DeviceFault, match=flag):
        station.stage.wait_settled()
    halted = station.world.table_angle_deg()
    assert 0 < halted < 90
    with pytest.raises(DeviceFault, match=flag):
        station.stage.position()  # a faulted stage's position is not to be trusted
    status = station.stage.status()
    assert status.fault is not None and status.fault.startswith(flag)
    station.stage.stop()  # never raises for the fault itself
    station.sim.clear_faults()
    station.stage.move_to(0.0)
    assert station.stage.position() == 0.0


def test_a_transient_fault_flag_is_surfaced_once(station: Station) -> None:
    station.sim.inject("flag", flag="FQ", count=1)
    with pytest.raises(DeviceFault, match="FQ"):
        station.stage.position()
    assert station.stage.position() == 0.0


@pytest.mark.parametrize(("fault", "flag"), [("stall", "FS"), ("stall", "WS"),
                                             ("limit_switch", "FE"), ("limit_switch", "WL")])
def test_a_move_that_stops_short_is_a_device_fault(station: Station, fault: str,
                                                   flag: str) -> None:
    station.sim.inject(fault, flag=flag, fraction=0.5)
    with pytest.raises(DeviceFault, match=flag):
        station.stage.move_to(80.0)
    assert station.world.table_angle_deg() == pytest.approx(40.0, abs=1e-3)
    status = station.stage.status()
    assert flag in status.warnings and not status.busy
    assert (status.fault is not None) == flag.startswith("F")
    assert station.stage.clear_warnings() >= {flag}
    station.stage.move_to(80.0)  # recovered: the fault was once
    assert station.stage.position() == pytest.approx(80.0, abs=1e-3)


def test_a_lost_reference_after_homing_is_a_fault(station: Station) -> None:
    station.sim.inject("flag", flag="WR", count=None)
    with pytest.raises(DeviceFault, match="lost its reference"):
        station.stage.position()
    assert station.stage.status().fault is not None


def test_wr_is_accepted_before_homing(make: Callable[..., Station]) -> None:
    s = make()
    assert s.stage.position() == 0.0
    assert s.stage.status().fault is None


def test_status_of_an_already_homed_stage_arms_the_reference_check(
        make: Callable[..., Station]) -> None:
    s = make(homed=True)
    assert s.stage.status().homed
    s.sim.inject("flag", flag="WH", count=None)
    with pytest.raises(DeviceFault, match="WH"):
        s.stage.position()


def test_homing_that_stalls_is_a_fault_and_stays_unhomed(make: Callable[..., Station]) -> None:
    s = make()
    s.sim.inject("stall")
    with pytest.raises(DeviceFault, match="FS"):
        s.stage.home()
    assert not s.stage.status().homed


# -- replies the simulator does not produce: wrapped devices ------------------------------------


class _Wrapped:
    """A LineDevice that rewrites the simulator's replies with ``edit``."""

    def __init__(self, sim: ZaberSimulator,
                 edit: Callable[[bytes, Response], Sequence[bytes]]) -> None:
        self.sim = sim
        self.edit = edit

    def handle_line(self, line: bytes) -> Sequence[Reply]:
        out: list[Reply] = []
        for reply in self.sim.handle_line(line):
            msg = parse_line(reply.data)
            assert isinstance(msg, Response)
            out += [Reply(d) for d in self.edit(reply.data, msg)]
        return out


def _resealed(msg: Response, **changes: Any) -> bytes:
    return encode_line(replace(msg, **changes))


def test_replies_for_another_axis_or_device_are_discarded(make: Callable[..., Station]) -> None:
    def edit(raw: bytes, msg: Response) -> list[bytes]:
        return [_resealed(msg, axis=2), _resealed(msg, device=7), raw]

    s = make(device=lambda sim: _Wrapped(sim, edit))
    assert s.stage.position() == 0.0
    assert s.stage.discarded_lines == 2


def test_a_reply_without_the_required_checksum_is_a_protocol_error(
        make: Callable[..., Station]) -> None:
    def edit(raw: bytes, msg: Response) -> list[bytes]:
        return [_resealed(msg, checksummed=False)]

    s = make(device=lambda sim: _Wrapped(sim, edit), max_retries=0)
    with pytest.raises(ProtocolError, match="without the required checksum"):
        s.stage.position()
    s.stage.require_reply_lrc = False
    assert s.stage.position() == 0.0


def test_a_continued_reply_is_refused(make: Callable[..., Station]) -> None:
    def edit(raw: bytes, msg: Response) -> list[bytes]:
        return [_resealed(msg, continued=True)]

    s = make(device=lambda sim: _Wrapped(sim, edit), max_retries=0)
    with pytest.raises(ProtocolError, match="continues"):
        s.stage.position()


def test_info_lines_are_collected(make: Callable[..., Station]) -> None:
    def edit(raw: bytes, msg: Response) -> list[bytes]:
        if msg.data != "0" or msg.message_id is None:
            return [raw]
        info = Info(msg.device, msg.axis, msg.message_id, "note one", checksummed=True)
        return [raw, encode_line(info), encode_line(Info(msg.device, msg.axis, msg.message_id,
                                                         "note two", checksummed=True))]

    s = make(device=lambda sim: _Wrapped(sim, edit))
    reply, infos = s.stage.query_info("")
    assert reply.data == "0" and infos == ("note one", "note two")


# -- the simulator's grammar --------------------------------------------------------------------


def _ask(sim: ZaberSimulator, line: bytes) -> list[bytes]:
    return [r.data for r in sim.handle_line(line)]


def test_sim_addressing_broadcast_and_silence() -> None:
    sim = ZaberSimulator(VirtualClock(), device=3, homed=True)
    assert _ask(sim, b"/") == [b"@03 0 OK IDLE -- 0\r\n"]
    assert _ask(sim, b"/0 1 get pos") == [b"@03 1 OK IDLE -- 0\r\n"]
    assert _ask(sim, b"/1 1 get pos") == []       # another device's address
    assert _ask(sim, b"/3 1 get pos:00") == []    # bad LRC: dropped silently
    assert _ask(sim, b"hello") == []              # not a command
    assert _ask(sim, b"/3 2 get pos") == [b"@03 2 RJ IDLE -- BADAXIS\r\n"]
    assert _ask(sim, b"/3 1 17 fly") == [b"@03 1 17 RJ IDLE -- BADCOMMAND\r\n"]
    assert _ask(sim, b"/3 0 get deviceid") == [b"@03 0 OK IDLE -- 50081\r\n"]
    assert _ask(sim, b"/3 1 get deviceid") == [b"@03 1 RJ IDLE -- DEVICEONLY\r\n"]
    assert _ask(sim, b"/3 0 set version 9") == [b"@03 0 RJ IDLE -- BADCOMMAND\r\n"]
    checked = _ask(sim, encode_command(3, 1, "get pos", message_id=9))
    assert checked == [encode_line(Response(3, 1, 9, False, False, None, "0",
                                            checksummed=True))]


def test_sim_settings_and_relative_moves() -> None:
    clock = VirtualClock()
    sim = ZaberSimulator(clock, homed=True, accel_deg_s2=None, settle_s=0.0)
    assert _ask(sim, b"/1 1 get maxspeed") == [b"@01 1 OK IDLE -- 209715\r\n"]
    assert _ask(sim, b"/1 1 set maxspeed 104858")[0].startswith(b"@01 1 OK")  # ~15 deg/s
    assert sim.motion.speed_deg_s == pytest.approx(15.0, rel=1e-5)
    assert _ask(sim, b"/1 1 set maxspeed 0")[0].endswith(b"BADDATA\r\n")
    assert _ask(sim, b"/1 1 set maxspeed fast")[0].endswith(b"BADDATA\r\n")
    assert _ask(sim, b"/1 1 move rel 4267")[0] == b"@01 1 OK BUSY -- 0\r\n"
    clock.advance(0.1)
    assert _ask(sim, b"/1 1")[0] == b"@01 1 OK IDLE -- 0\r\n"
    assert sim.counter_steps() == 4267
    assert _ask(sim, b"/1 1 set limit.max 5000") == [b"@01 1 OK IDLE -- 0\r\n"]
    assert _ask(sim, b"/1 1 move abs 5001")[0].endswith(b"BADDATA\r\n")
    assert _ask(sim, b"/1 1 set limit.min 6000")[0].endswith(b"BADDATA\r\n")
    _ask(sim, b"/1 1 move max")
    clock.advance(1.0)
    assert sim.counter_steps() == 5000
    assert _ask(sim, b"/1 1 set pos 100")[0].startswith(b"@01 1 OK")
    assert _ask(sim, b"/1 1 get pos") == [b"@01 1 OK IDLE -- 100\r\n"]
    _ask(sim, b"/1 1 move abs 0")
    assert _ask(sim, b"/1 1 set pos 0")[0].endswith(b"STATUSBUSY\r\n")


def test_sim_estop_warnings_and_clear() -> None:
    clock = VirtualClock()
    sim = ZaberSimulator(clock, power_on_deg=30.0)
    assert _ask(sim, b"/1 1 warnings") == [b"@01 1 OK IDLE WR 01 WR\r\n"]
    _ask(sim, b"/1 1 home")
    clock.advance(0.2)
    assert _ask(sim, b"/1 1 estop")[0] == b"@01 1 OK IDLE WR 0\r\n"
    assert _ask(sim, b"/1 1 warnings") == [b"@01 1 OK IDLE WR 02 WR NI\r\n"]
    assert not sim.homed  # an interrupted homing leaves no reference
    assert _ask(sim, b"/1 1 warnings clear") == [b"@01 1 OK IDLE WR 02 WR NI\r\n"]
    assert _ask(sim, b"/1 1 warnings") == [b"@01 1 OK IDLE WR 01 WR\r\n"]  # WR stays
    _ask(sim, b"/1 1 home")
    clock.advance(5.0)
    assert _ask(sim, b"/1 1 warnings") == [b"@01 1 OK IDLE -- 00\r\n"] and sim.homed


def test_sim_blocked_by_a_fault_flag_accepts_but_does_not_move() -> None:
    clock = VirtualClock()
    sim = ZaberSimulator(clock, homed=True)
    sim.inject("flag", flag="FD", count=None)
    assert _ask(sim, b"/1 1 move abs 1000") == [b"@01 1 OK IDLE FD 0\r\n"]
    clock.advance(1.0)
    assert sim.counter_steps() == 0


def test_fault_specs() -> None:
    assert parse_fault("stall") == FaultSpec("stall", count=None)
    assert parse_fault("stall,flag=ws,count=2,fraction=0.25") == FaultSpec(
        "stall", count=2, flag="WS", fraction=0.25)
    assert parse_fault("slow,delay_s=0.3,count=inf", default_count=1) == FaultSpec(
        "slow", count=None, delay_s=0.3)
    assert FaultSpec("stall").effective_flag == "FS"
    assert FaultSpec("limit_switch").effective_flag == "FE"
    for bad in ("nope", "flag", "flag,flag=x", "stall,flag=FQ", "drop,count=0", "drop,what=1",
                "drop,count", "stall,fraction=1.5"):
        with pytest.raises(ValueError):
            parse_fault(bad)
    assert set(FAULTS) >= set(QUERY_ERRORS) | {"flag", "stall", "limit_switch"}


# -- transports: the same script through the URL handler and a real pty -------------------------


def _script(stage: ZaberAsciiStage, clock: VirtualClock) -> list[object]:
    # the address is the one thing that differs: the URL vs the pty's path
    out: list[object] = [replace(stage.identity(), address=""), stage.limits(), stage.status()]
    stage.home()
    out.append(stage.status())
    for deg in (90.0, -45.5, 10.0):
        stage.move_to(deg)
        out += [stage.position(), stage.status(), clock.now()]
    stage.start_move(60.0)
    clock.advance(0.5)
    stage.stop()
    out += [stage.position(), stage.status(), clock.now()]
    return out


def _run_script_on(url_or_port: str, clock: VirtualClock) -> tuple[list[object], list[bytes]]:
    traffic: list[tuple[str, bytes]] = []
    stage = ZaberAsciiStage.open(url_or_port, 1, 1, deg_per_step=1e-3, clock=clock,
                                 timeout_s=1.0, on_traffic=lambda d, r: traffic.append((d, r)))
    try:
        results = _script(stage, clock)
    finally:
        stage.close()
    return results, [raw for d, raw in traffic if d == "rx"]


def test_url_handler_and_pty_give_identical_results_and_bytes() -> None:
    clock_a = VirtualClock()
    sim_a = ZaberSimulator(clock_a, World(clock_a), deg_per_step=1e-3, power_on_deg=5.0)
    name = f"zaber-{uuid.uuid4().hex[:12]}"
    url = REGISTRY.add(name, sim_a)
    try:
        via_url = _run_script_on(url, clock_a)
    finally:
        REGISTRY.remove(name)
    clock_b = VirtualClock()
    sim_b = ZaberSimulator(clock_b, World(clock_b), deg_per_step=1e-3, power_on_deg=5.0)
    with PtyServer(sim_b) as server:
        via_pty = _run_script_on(server.port, clock_b)
    assert via_url[0] == via_pty[0]
    assert via_url[1] == via_pty[1] and len(via_url[1]) > 20


class TestPtySmoke:
    """The real tty code path of ``serial.Serial`` on a pseudo-terminal."""

    @pytest.fixture
    def pty_station(self) -> Iterator[tuple[ZaberAsciiStage, ZaberSimulator, VirtualClock]]:
        clock = VirtualClock()
        sim = ZaberSimulator(clock, World(clock), power_on_deg=-20.0)
        with PtyServer(sim) as server:
            stage = ZaberAsciiStage.open(server.port, 1, 1, deg_per_step=sim.deg_per_step,
                                         clock=clock, timeout_s=PTY_TIMEOUT_S)
            try:
                yield stage, sim, clock
            finally:
                stage.close()

    def test_home_move_and_read_back(self, pty_station: Any) -> None:
        stage, sim, _ = pty_station
        assert stage.identity().model == "50081"
        stage.home()
        stage.move_to(45.0)
        assert stage.position() == pytest.approx(45.0, abs=sim.deg_per_step)
        assert sim.true_deg() == pytest.approx(45.0, abs=sim.deg_per_step)
        assert stage.status() == StageStatus(busy=False, homed=True)

    def test_dropped_and_late_replies_on_a_tty(self, pty_station: Any) -> None:
        stage, sim, _ = pty_station
        stage.home()
        sim.inject("drop")
        assert stage.position() == 0.0 and stage.retries == 1
        sim.inject("slow", delay_s=PTY_TIMEOUT_S * 1.5)
        assert stage.position() == 0.0 and stage.retries == 2
        time.sleep(PTY_TIMEOUT_S)  # the late reply has arrived: it waits in the input buffer
        stage.move_to(5.0)  # the late reply to the slow query is discarded on the way
        assert stage.position() == pytest.approx(5.0, abs=sim.deg_per_step)
        assert stage.discarded_lines == 1

    def test_a_fault_flag_on_a_tty(self, pty_station: Any) -> None:
        stage, sim, _ = pty_station
        stage.home()
        sim.inject("stall", fraction=0.25)
        with pytest.raises(DeviceFault, match="FS"):
            stage.move_to(40.0)
        with pytest.raises(DeviceFault, match="FS"):
            stage.position()  # a stalled stage's counter is not trusted until cleared
        assert stage.clear_warnings() == {"FS"}
        assert stage.position() == pytest.approx(10.0, abs=sim.deg_per_step)


# -- the reusable motion model ----------------------------------------------------------------


def test_motion_trapezoid_triangle_and_constant_velocity() -> None:
    clock = VirtualClock()
    m = StageMotion(clock, speed_deg_s=30.0, accel_deg_s2=120.0, settle_s=0.05)
    traj = m.move_to(90.0)
    assert traj.t_stop_s == pytest.approx(90 / 30 + 30 / 120)
    assert traj.t_idle_s == pytest.approx(traj.t_stop_s + 0.05)
    assert m.position_at(0.125) == pytest.approx(0.5 * 120 * 0.125**2)
    assert m.state(traj.t_stop_s).busy and not m.state(traj.t_stop_s).moving
    assert m.state(traj.t_idle_s).position_deg == 90.0 and not m.state(traj.t_idle_s).busy
    clock.advance(10.0)
    short = m.move_to(91.0)  # too short to reach the cruise speed: a triangle, 2·sqrt(d/a)
    assert short.t_stop_s - clock.now() == pytest.approx(2 * (1.0 / 120) ** 0.5)
    m2 = StageMotion(clock, speed_deg_s=30.0)
    assert m2.move_to(-60.0).t_stop_s - clock.now() == pytest.approx(2.0)


def test_motion_replans_from_the_current_velocity_and_stops_with_deceleration() -> None:
    clock = VirtualClock()
    m = StageMotion(clock, speed_deg_s=30.0, accel_deg_s2=120.0)
    m.move_to(90.0)
    clock.advance(1.0)  # cruising at +30 deg/s
    back = m.move_to(0.0)  # brake (0.25 s, 3.75°), turn round, come back
    assert back.phases[0].a_deg_s2 == -120.0 and back.end_deg == 0.0
    assert max(back.position_at(clock.now() + t / 100) for t in range(100)) == pytest.approx(
        26.25 + 3.75)
    clock.advance(0.8)  # cruising back at -30 deg/s
    v = m.state().velocity_deg_s
    assert v == pytest.approx(-30.0)
    stop = m.stop()
    assert stop.ended_short == "stop"
    assert stop.end_deg == pytest.approx(m.position_deg() + v * abs(v) / 240)
    m.halt()  # during a decelerating stop: dead stop now
    assert not m.state().moving


def test_motion_limits_and_stalls_cut_the_move_dead() -> None:
    clock = VirtualClock()
    m = StageMotion(clock, speed_deg_s=30.0, accel_deg_s2=120.0, settle_s=0.05,
                    limits_deg=(-10.0, 10.0))
    cut = m.move_to(20.0)
    assert (cut.end_deg, cut.ended_short, cut.t_idle_s) == (10.0, "limit", cut.t_stop_s)
    clock.advance(5.0)
    assert m.state().ended_short == "limit" and m.position_deg() == 10.0
    stall = m.move_to(-10.0, stall_at_deg=2.0, stall_reason="limit_switch")
    assert (stall.end_deg, stall.ended_short) == (2.0, "limit_switch")
    with pytest.raises(ValueError):
        StageMotion(clock, speed_deg_s=0.0)
    with pytest.raises(ValueError):
        m.limits_deg = (1.0, -1.0)


@given(st.lists(st.tuples(st.sampled_from(["move", "stop", "halt"]),
                          st.floats(-200.0, 200.0), st.floats(0.0, 3.0)), max_size=12),
       st.one_of(st.none(), st.floats(10.0, 500.0)))
def test_motion_stays_in_limits_under_speed_and_ends_where_it_says(
        ops: list[tuple[str, float, float]], accel: float | None) -> None:
    clock = VirtualClock()
    m = StageMotion(clock, speed_deg_s=40.0, accel_deg_s2=accel, settle_s=0.01,
                    limits_deg=(-180.0, 180.0))
    for op, deg, dt in ops:
        traj = m.move_to(deg) if op == "move" else m.stop() if op == "stop" else m.halt()
        for k in range(21):
            t = clock.now() + dt * k / 20
            assert -180.0 - 1e-9 <= m.position_at(t) <= 180.0 + 1e-9
            assert abs(traj.velocity_at(t)) <= 40.0 + 1e-9 or (
                accel is not None and abs(traj.velocity_at(t)) <= abs(traj.phases[0].v0_deg_s))
        assert traj.position_at(traj.t_stop_s) == traj.end_deg
        if traj.phases:  # the path arrives where it says, continuously
            last = traj.phases[-1]
            assert last.position(last.duration_s) == pytest.approx(traj.end_deg, abs=1e-6)
        if traj.ended_short is None:
            assert traj.end_deg == traj.target_deg
        clock.advance(dt)


def test_a_line_whose_rest_is_already_waiting_is_not_called_partial(station: Station) -> None:
    link = station.stage._link
    real = link.read
    calls = {"n": 0}

    def short_read(size: int = 1) -> bytes:
        calls["n"] += 1
        if calls["n"] == 1:
            return bytes(real(min(size, 5)))  # as if descheduled after the first 5 bytes
        return bytes(real(size))

    link.read = short_read
    assert station.stage.position() == 0.0
    assert station.stage.retries == 0 and calls["n"] >= 2


def test_a_late_reply_never_matches_a_newer_command_after_the_ids_wrap(
        make: Callable[..., Station]) -> None:
    s = make(max_retries=0)
    s.stage.home()
    s.sim.inject("slow", delay_s=LATE_S)
    with pytest.raises(DeviceNotAnswering):
        s.stage.position()  # its late reply, "pos 0", carries this id

    def last_sent_id() -> int | None:
        raw = next(r for d, r in reversed(s.traffic) if d == "tx")
        return parse_command(raw).message_id

    late_id = last_sent_id()
    assert late_id is not None
    s.stage.move_to(10.0)
    while last_sent_id() != (late_id - 1) % 100:  # wrap the ids round to just before it
        s.stage.position()
    time.sleep(LATE_S)  # the late reply has arrived and waits in the input buffer
    assert s.stage.position() == pytest.approx(10.0, abs=1e-3)  # not the late "0"
    assert last_sent_id() != late_id  # the unanswered id was kept out of use
    assert s.stage.discarded_lines == 1
