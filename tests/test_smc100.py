"""SMC100 simulator grammar, motion model, and the driver against it: URL handler with a virtual
clock for most tests, one pty class for the real tty path and transport equivalence."""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Iterator
from dataclasses import dataclass

import pytest

from drivers import smc100_codec as codec
from drivers.base import StageStatus, VirtualClock
from drivers.errors import DeviceFault, DeviceNotAnswering, ProtocolError
from drivers.sim.serial_transport import REGISTRY, PtyServer
from drivers.sim.smc100_sim import (
    FAULTS,
    Fault,
    FaultKind,
    Smc100Simulator,
    decelerate,
    describe_faults,
    parse_fault,
    registered,
    trapezoid,
)
from drivers.sim.world import World
from drivers.smc100 import Smc100Stage
from drivers.smc100_codec import PositionerError, StateKind

TIMEOUT_S = 0.2  # serial read timeout (wall seconds) in fault tests: what a lost reply costs, and
#                  long enough that a reply sent in time is read in time on a loaded machine
_names = itertools.count()


@dataclass
class Rig:
    clock: VirtualClock
    world: World
    sim: Smc100Simulator
    stage: Smc100Stage


@pytest.fixture
def rig() -> Iterator[Rig]:
    clock = VirtualClock()
    world = World(clock)
    sim = Smc100Simulator(clock, world, start_deg=7.5, record=True)
    with registered(sim, f"smc-test-{next(_names)}") as url:
        stage = Smc100Stage.open(url, clock=clock, timeout_s=TIMEOUT_S)
        yield Rig(clock, world, sim, stage)
        stage.close()


@pytest.fixture
def homed(rig: Rig) -> Rig:
    rig.stage.home()
    return rig


def ask(sim: Smc100Simulator, line: bytes) -> bytes:
    return b"".join(r.data for r in sim.handle_line(line))


# --- motion model ------------------------------------------------------------------------------


def test_trapezoid_timing_and_shape() -> None:
    p = trapezoid(10.0, 0.0, 90.0, 20.0, 80.0)
    assert p.end_s == pytest.approx(10.0 + 90.0 / 20.0 + 20.0 / 80.0)
    assert p.position(10.0) == 0.0 and p.position(p.end_s) == 90.0
    assert p.position(10.25) == pytest.approx(0.5 * 80 * 0.25**2)
    assert p.velocity(12.0) == pytest.approx(20.0)
    positions = [p.position(10.0 + 0.01 * i) for i in range(500)]
    assert positions == sorted(positions)


def test_triangular_and_backward_moves() -> None:
    p = trapezoid(0.0, 5.0, 4.0, 20.0, 80.0)  # too short to reach 20 deg/s
    assert p.end_s == pytest.approx(2 * math.sqrt(1.0 / 80.0))
    assert max(abs(p.velocity(0.001 * i)) for i in range(300)) < 20.0
    assert p.position(p.end_s / 2) == pytest.approx(4.5)
    assert p.end_position == 4.0
    d = decelerate(1.0, 10.0, -20.0, 80.0)
    assert d.end_s == pytest.approx(1.25)
    assert d.end_position == pytest.approx(10.0 - 0.5 * 20.0**2 / 80.0)


def test_truncated_profile_and_time_at() -> None:
    p = trapezoid(0.0, 0.0, 100.0, 20.0, 80.0)
    t = p.time_at(50.0)
    assert p.position(t) == pytest.approx(50.0, abs=1e-9)
    cut = p.truncated(t)
    assert cut.end_s == pytest.approx(t)
    assert cut.end_position == pytest.approx(50.0, abs=1e-9)


def test_parse_fault() -> None:
    assert parse_fault("stall") == Fault(FaultKind.STALL, count=None)
    assert parse_fault("drop,command=tp,count=2") == Fault(FaultKind.DROP, count=2,
                                                           command="TP")
    assert parse_fault("slow,delay_s=0.3,count=inf", default_count=1) == \
        Fault(FaultKind.SLOW, count=None, delay_s=0.3)
    assert parse_fault("stage_fault,bits=following_error|neg_end_of_run").bits == \
        PositionerError.FOLLOWING_ERROR | PositionerError.NEG_END_OF_RUN
    assert parse_fault("truncate").kind is FaultKind.PARTIAL  # the Zaber simulator's names
    assert parse_fault("limit_switch,fraction=0.2") == Fault(FaultKind.LIMIT_HIT, count=None,
                                                             fraction=0.2)
    for bad in ("melt", "stall,fraction=1.5", "drop,count=0", "drop,when=now", "drop,x",
                "stage_fault,bits=overheat", "drop,command=TPX", "slow,delay_s=-1"):
        with pytest.raises(ValueError):
            parse_fault(bad)
    assert set(FAULTS) == set(FaultKind)
    assert "stall:" in describe_faults()


# --- simulator grammar -------------------------------------------------------------------------


def test_grammar_replies_and_silent_sets(rig: Rig) -> None:
    sim = rig.sim
    assert ask(sim, b"1TS") == b"1TS00000A\r\n"
    assert ask(sim, b" 1 t s ? ") == b"1TS00000A\r\n"  # blanks, case, trailing '?' ignored
    assert ask(sim, b"1sl?") == b"1SL-360\r\n"
    assert ask(sim, b"1VA?") == b"1VA20\r\n"
    assert ask(sim, b"1VA30") == b""  # set commands are silent
    assert ask(sim, b"1TE") == b"1TE@\r\n"
    assert ask(sim, b"1VA?") == b"1VA30\r\n"
    assert ask(sim, b"2TS") == b""  # another controller's address
    assert ask(sim, b"TS") == b""  # no address: every controller hears it, none answers
    assert ask(sim, b"1ID?") == b"1IDURS100BCC\r\n"
    assert ask(sim, b"1VE").startswith(b"1VE SMC_CC")


@pytest.mark.parametrize(("line", "code"), [
    (b"1XX", "A"), (b"1.5TS", "A"), (b"zz", "A"), (b"40TS", "B"), (b"1PA", "C"),
    (b"1PAabc", "C"), (b"1PA10", "H"), (b"1MM1", "H"), (b"1VA-1", "C"), (b"1PW0", "H"),
])
def test_command_errors_go_to_te(rig: Rig, line: bytes, code: str) -> None:
    assert ask(rig.sim, line) == b""
    assert ask(rig.sim, b"1TE") == f"1TE{code}\r\n".encode()
    assert ask(rig.sim, b"1TE") == b"1TE@\r\n"  # TE clears the memorized error


def test_state_machine_of_the_controller(rig: Rig) -> None:
    sim, clock = rig.sim, rig.clock
    assert sim.state.code == 0x0A
    ask(sim, b"1OR")
    assert sim.state.code == 0x1E
    ask(sim, b"1OR")
    assert ask(sim, b"1TE") == b"1TEE\r\n"  # home sequence already started
    ask(sim, b"1PA10")
    assert ask(sim, b"1TE") == b"1TEL\r\n"
    clock.advance(10.0)
    assert sim.state.code == 0x32  # READY from HOMING
    assert ask(sim, b"1TP") == b"1TP0\r\n"
    ask(sim, b"1OR")
    assert ask(sim, b"1TE") == b"1TEK\r\n"
    ask(sim, b"1PA400")
    assert ask(sim, b"1TE") == b"1TEG\r\n"  # displacement out of limits
    assert sim.state.code == 0x32
    ask(sim, b"1PA10")
    assert ask(sim, b"1TE") == b"1TE@\r\n"
    assert sim.state.code == 0x28
    ask(sim, b"1PA20")
    assert ask(sim, b"1TE") == b"1TEM\r\n"
    clock.advance(0.3)
    mid = sim.true_angle_deg()
    assert 0.0 < mid < 10.0 and rig.world.table_angle_deg() == mid
    clock.advance(5.0)
    assert sim.state.code == 0x33  # READY from MOVING
    assert ask(sim, b"1TP") == b"1TP10\r\n" and rig.world.table_angle_deg() == 10.0
    ask(sim, b"1MM0")
    assert sim.state.code == 0x3C
    ask(sim, b"1PA0")
    assert ask(sim, b"1TE") == b"1TEJ\r\n"
    ask(sim, b"1MM1")
    assert sim.state.code == 0x34
    ask(sim, b"1RS")
    assert sim.state.code == 0x0A
    assert ask(sim, b"1TP") == b"1TP0\r\n"  # the encoder restarts at the reset position
    assert sim.true_angle_deg() == 10.0


def test_configuration_state(rig: Rig) -> None:
    sim = rig.sim
    ask(sim, b"1PW1")
    assert sim.state.kind is StateKind.CONFIGURATION and ask(sim, b"1PW?") == b"1PW1\r\n"
    ask(sim, b"1SL-10")
    ask(sim, b"1SL5")  # SL must be <= 0
    assert ask(sim, b"1TE") == b"1TEC\r\n"
    ask(sim, b"1PW0")
    assert sim.state.code == 0x0C
    ask(sim, b"1RS")
    assert ask(sim, b"1SL?") == b"1SL-10\r\n"  # PW0 saved it


def test_ts_clears_latched_error_bits(rig: Rig) -> None:
    sim = rig.sim
    sim.inject(Fault(FaultKind.STAGE_FAULT, bits=PositionerError.RMS_CURRENT_LIMIT))
    assert ask(sim, b"1TS") == b"1TS00080A\r\n"
    assert ask(sim, b"1TS") == b"1TS00000A\r\n"


def test_stop_decelerates_to_ready(rig: Rig) -> None:
    sim, clock = rig.sim, rig.clock
    ask(sim, b"1OR")
    clock.advance(10.0)
    ask(sim, b"1PA100")
    clock.advance(2.0)
    ask(sim, b"ST")  # broadcast stop
    clock.advance(1.0)
    assert sim.state.code == 0x33
    assert 20.0 < sim.true_angle_deg() < 100.0
    ask(sim, b"1OR")
    ask(sim, b"1TE")
    ask(sim, b"1RS")
    ask(sim, b"1OR")
    clock.advance(0.1)
    ask(sim, b"1ST")
    clock.advance(10.0)
    assert sim.state.code == 0x0B  # NOT REFERENCED from HOMING


def test_units_per_degree(rig: Rig) -> None:
    clock = VirtualClock()
    sim = Smc100Simulator(clock, units_per_deg=2.0)
    with registered(sim, f"smc-units-{next(_names)}") as url:
        stage = Smc100Stage.open(url, clock=clock, units_per_deg=2.0, timeout_s=TIMEOUT_S)
        stage.home()
        stage.move_to(30.0)
        assert stage.position() == pytest.approx(30.0)
        assert sim.true_angle_deg() == pytest.approx(30.0)
        assert ask(sim, b"1TP") == b"1TP60\r\n"
        assert stage.limits() == (-360.0, 360.0)
        stage.close()


# --- driver on the URL handler -----------------------------------------------------------------


def test_identity_limits_status(rig: Rig) -> None:
    stage = rig.stage
    ident = stage.identity()
    assert (ident.kind, ident.model, ident.firmware, ident.address) == \
        ("smc100", "SMC_CC URS100BCC", "3.1.2", "1")
    assert stage.limits() == (-360.0, 360.0)
    assert stage.status() == StageStatus(busy=False, homed=False,
                                         warnings=frozenset({"NOT REFERENCED"}))


def test_home_then_move_settles_on_target(rig: Rig) -> None:
    stage, sim, clock = rig.stage, rig.sim, rig.clock
    stage.home(timeout_s=10.0)
    assert sim.state.code == 0x32 and stage.position() == 0.0
    assert rig.world.table_angle_deg() == 0.0
    t0 = clock.now()
    stage.move_to(45.5)
    assert sim.state.code == 0x33
    assert sim.true_angle_deg() == pytest.approx(45.5, abs=1e-9)
    assert stage.position() == pytest.approx(45.5, abs=1e-9)
    expected = 45.5 / 20.0 + 20.0 / 80.0 + sim.settle_s
    assert expected <= clock.now() - t0 <= expected + 2 * stage.poll_interval_s
    assert stage.status() == StageStatus(busy=False, homed=True)
    assert stage.retries == 0 and stage.faults == []
    # Every set command was followed by TE.
    lines = [line for line, _ in sim.transcript]
    for i, line in enumerate(lines):
        if line[1:3] in (b"OR", b"PA", b"RS"):
            assert lines[i + 1] == b"1TE" or line[1:3] == b"RS"


def test_home_from_ready_and_from_disable_re_references(homed: Rig) -> None:
    stage, sim = homed.stage, homed.sim
    stage.move_to(30.0)
    stage.home()
    assert sim.true_angle_deg() == 0.0 and sim.state.code == 0x32
    stage.enable(False)
    assert stage.status().warnings == {"DISABLE"}
    stage.home()
    assert sim.state.code == 0x32


def test_move_errors_from_te(rig: Rig) -> None:
    stage = rig.stage
    with pytest.raises(DeviceFault, match=r"error H \(command not allowed in NOT REF"):
        stage.move_to(10.0)
    stage.home()
    with pytest.raises(DeviceFault, match=r"PA400: controller error G \(displacement out"):
        stage.move_to(400.0)
    assert rig.sim.state.code == 0x32  # nothing moved
    with pytest.raises(ValueError):
        stage.move_to(math.nan)
    stage.enable(False)
    with pytest.raises(DeviceFault, match="error J"):
        stage.move_to(10.0)
    stage.enable(True)
    stage.move_to(10.0)
    assert rig.sim.true_angle_deg() == pytest.approx(10.0)


def test_move_without_wait_then_stop(homed: Rig) -> None:
    stage, sim, clock = homed.stage, homed.sim, homed.clock
    stage.move_to(200.0, wait=False)
    clock.advance(1.0)
    status = stage.status()
    assert status.busy and status.homed
    stage.stop()
    stage.wait_settled(timeout_s=5.0)
    assert sim.state.code == 0x33
    assert 10.0 < stage.position() < 200.0
    stage.stop()  # idle: not an error
    stage.move_to(-10.0, wait=False)
    stage.wait_settled(timeout_s=30.0)
    assert sim.true_angle_deg() == pytest.approx(-10.0)


def test_move_timeout_is_a_fault_and_stops_the_table(homed: Rig) -> None:
    stage, sim, clock = homed.stage, homed.sim, homed.clock
    t0 = clock.now()
    with pytest.raises(DeviceFault, match="not done by the deadline"):
        stage.move_to(300.0, timeout_s=2.0)
    assert 2.0 <= clock.now() - t0 <= 2.0 + 2 * stage.poll_interval_s
    clock.advance(2.0)
    assert sim.state.code == 0x33 and sim.true_angle_deg() < 300.0  # ST was sent


# --- faults: each surfaces as the right typed error, in time, never as a wrong position --------


def test_transient_drop_of_an_idempotent_query_is_retried(homed: Rig) -> None:
    stage, sim = homed.stage, homed.sim
    stage.move_to(12.25)
    sim.inject(Fault(FaultKind.DROP, command="TP"))
    assert stage.position() == 12.25
    assert stage.retries == 1
    assert [f.kind for f in sim.fired] == [FaultKind.DROP]


@pytest.mark.parametrize(("kind", "error"), [
    (FaultKind.DROP, DeviceNotAnswering), (FaultKind.PARTIAL, DeviceNotAnswering),
    (FaultKind.SLOW, DeviceNotAnswering), (FaultKind.CORRUPT, ProtocolError),
    (FaultKind.WRONG_ECHO, ProtocolError),
])
def test_persistent_reply_fault_on_tp_raises_after_bounded_retries(
        homed: Rig, kind: FaultKind, error: type[Exception]) -> None:
    stage, sim = homed.stage, homed.sim
    sim.inject(Fault(kind, count=None, command="TP", delay_s=1.5 * TIMEOUT_S))
    t0 = time.monotonic()
    with pytest.raises(error, match="after 3 attempts"):
        stage.position()
    # three attempts, each at most a read timeout plus a resync read; the slack is for a loaded
    # machine: what this catches is an unbounded wait, not a slow one
    assert time.monotonic() - t0 < 3 * 2 * TIMEOUT_S + 10.0
    assert stage.retries == 2
    sim.clear_faults()
    time.sleep(2 * TIMEOUT_S)
    assert stage.position() == 0.0


@pytest.mark.parametrize("kind", [FaultKind.CORRUPT, FaultKind.WRONG_ECHO, FaultKind.PARTIAL,
                                  FaultKind.SLOW])
def test_transient_reply_fault_on_tp_gives_the_true_position(homed: Rig,
                                                             kind: FaultKind) -> None:
    stage, sim = homed.stage, homed.sim
    stage.move_to(-33.5)
    sim.inject(Fault(kind, command="TP", delay_s=1.5 * TIMEOUT_S))
    assert stage.position() == -33.5
    assert stage.retries == 1
    # a late reply must not answer a later query
    assert stage.limits() == (-360.0, 360.0)
    assert stage.position() == -33.5


@pytest.mark.parametrize(("kind", "error", "needle"), [
    (FaultKind.DROP, DeviceNotAnswering, "no reply to TS"),
    (FaultKind.PARTIAL, DeviceNotAnswering, "partial reply"),
    (FaultKind.SLOW, DeviceNotAnswering, "no reply to TS"),
    (FaultKind.CORRUPT, ProtocolError, "non-printable"),
    (FaultKind.WRONG_ECHO, ProtocolError, "address 2"),
])
def test_ts_reply_faults_are_never_retried(homed: Rig, kind: FaultKind,
                                           error: type[Exception], needle: str) -> None:
    # TS clears the error bits it reports: asking again could hide a fault.
    stage, sim = homed.stage, homed.sim
    sim.inject(Fault(kind, command="TS", delay_s=1.5 * TIMEOUT_S))
    with pytest.raises(error, match=needle):
        stage.move_to(20.0, timeout_s=30.0)
    assert stage.retries == 0


@pytest.mark.parametrize("kind", [FaultKind.DROP, FaultKind.CORRUPT, FaultKind.PARTIAL])
def test_te_reply_faults_are_never_retried(homed: Rig, kind: FaultKind) -> None:
    stage, sim = homed.stage, homed.sim
    sim.inject(Fault(kind, command="TE"))
    with pytest.raises((DeviceNotAnswering, ProtocolError), match="TE"):
        stage.move_to(400.0)  # refused with G, but the TE reply is lost: never "no error"
    assert stage.retries == 0


def test_stage_fault_while_idle_is_reported_and_blocks_moves(homed: Rig) -> None:
    stage, sim = homed.stage, homed.sim
    sim.inject(Fault(FaultKind.STAGE_FAULT, bits=PositionerError.PEAK_CURRENT_LIMIT))
    status = stage.status()
    assert status.fault is not None and "peak current limit" in status.fault
    assert status.warnings == {"DISABLE"}
    with pytest.raises(DeviceFault, match="unresolved fault"):
        stage.move_to(10.0)
    assert stage.status().fault is not None  # sticky, although TS cleared the bits
    stage.home()
    assert stage.status().fault is None
    stage.move_to(10.0)
    assert len(stage.faults) == 1


def test_stage_fault_during_a_move(homed: Rig) -> None:
    stage, sim, clock = homed.stage, homed.sim, homed.clock
    stage.move_to(90.0, wait=False)
    clock.advance(1.0)
    sim.inject(Fault(FaultKind.STAGE_FAULT, bits=PositionerError.SHORT_CIRCUIT))
    with pytest.raises(DeviceFault, match="short circuit detection"):
        stage.wait_settled(timeout_s=10.0)
    assert sim.state.code == 0x3D


def test_persistent_stage_fault_blocks_homing(homed: Rig) -> None:
    stage, sim = homed.stage, homed.sim
    sim.inject(Fault(FaultKind.STAGE_FAULT, count=None,
                     bits=PositionerError.DC_VOLTAGE_LOW))
    with pytest.raises(DeviceFault, match=r"OR: controller error D"):
        stage.home()
    assert "DC voltage too low" in (stage.status().fault or "")
    sim.clear_faults()
    stage.home()
    assert stage.status() == StageStatus(busy=False, homed=True)


def test_stall_is_a_following_error(homed: Rig) -> None:
    stage, sim, clock = homed.stage, homed.sim, homed.clock
    sim.inject(Fault(FaultKind.STALL, fraction=0.25))
    t0 = clock.now()
    with pytest.raises(DeviceFault, match="following error"):
        stage.move_to(80.0, timeout_s=30.0)
    assert clock.now() - t0 < 80.0 / 20.0  # surfaced when it happened, not at the deadline
    assert sim.true_angle_deg() == pytest.approx(20.0, abs=1e-6)
    assert sim.state.code == 0x3D
    with pytest.raises(DeviceFault, match="unresolved fault"):
        stage.move_to(0.0)
    stage.home()
    stage.move_to(80.0)
    assert sim.true_angle_deg() == pytest.approx(80.0)


@pytest.mark.parametrize(("target", "needle"), [(100.0, "positive end of run"),
                                                (-100.0, "negative end of run")])
def test_limit_hit(homed: Rig, target: float, needle: str) -> None:
    stage, sim = homed.stage, homed.sim
    sim.inject(Fault(FaultKind.LIMIT_HIT, fraction=0.5))
    with pytest.raises(DeviceFault, match=needle):
        stage.move_to(target)
    assert sim.state.code == 0x0F
    assert stage.status().homed is False


def test_persistent_stall_fails_every_move(homed: Rig) -> None:
    stage, sim = homed.stage, homed.sim
    sim.inject(Fault(FaultKind.STALL, count=None))
    for target in (10.0, -10.0):
        with pytest.raises(DeviceFault, match="following error"):
            stage.move_to(target)
        stage.home()  # homing is not a PA move: it still works


def test_lost_move_command_never_reports_arrival(homed: Rig) -> None:
    # TE says "no error" (the controller never saw PA), TS says READY: only TP tells.
    stage, sim, clock = homed.stage, homed.sim, homed.clock
    sim.inject(Fault(FaultKind.LOST_COMMAND, command="PA"))
    t0 = clock.now()
    with pytest.raises(DeviceFault, match="off target"):
        stage.move_to(50.0, timeout_s=30.0)
    assert clock.now() - t0 <= stage.settle_timeout_s + 2 * stage.poll_interval_s
    assert sim.true_angle_deg() == 0.0


def test_lost_home_command_is_a_fault(rig: Rig) -> None:
    rig.sim.inject(Fault(FaultKind.LOST_COMMAND, command="OR"))
    with pytest.raises(DeviceFault, match="NOT REFERENCED"):
        rig.stage.home()


def test_reply_split_by_a_busy_host_is_reassembled(homed: Rig,
                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    # read_until gives up at its timeout even when the rest of the line is already buffered.
    link = homed.stage._link
    real = link.read_until
    calls: list[int] = []

    def give_up_early(expected: bytes = b"\n", size: int | None = None) -> bytes:
        if not calls:
            calls.append(1)
            return bytes(link.read(3))
        return bytes(real(expected, size))

    monkeypatch.setattr(link, "read_until", give_up_early)
    assert homed.stage.position() == 0.0
    assert homed.stage.retries == 0 and calls == [1]


def test_no_device_on_the_url() -> None:
    with pytest.raises(DeviceNotAnswering, match="cannot open"):
        Smc100Stage.open("simserial://nobody-here")


def test_controller_at_another_address_does_not_answer() -> None:
    clock = VirtualClock()
    sim = Smc100Simulator(clock, address=2)
    with registered(sim, f"smc-addr-{next(_names)}") as url:
        stage = Smc100Stage.open(url, 1, clock=clock, timeout_s=TIMEOUT_S)
        with pytest.raises(DeviceNotAnswering, match="no reply to TP"):
            stage.position()
        stage.close()
        stage = Smc100Stage.open(url, 2, clock=clock, timeout_s=TIMEOUT_S)
        stage.home()
        stage.move_to(5.0)
        assert sim.true_angle_deg() == pytest.approx(5.0)
        stage.close()


def test_slow_controller_within_timeout_is_fine() -> None:
    clock = VirtualClock()
    sim = Smc100Simulator(clock, reply_delay_s=0.01)
    with registered(sim, f"smc-slow-{next(_names)}") as url:
        stage = Smc100Stage.open(url, clock=clock, timeout_s=2.0)
        stage.home()
        stage.move_to(2.0)
        assert stage.position() == 2.0 and stage.retries == 0
        stage.close()


# --- the real tty path -------------------------------------------------------------------------


def _script(stage: Smc100Stage, sim: Smc100Simulator) -> list[object]:
    """A fixed sequence of driver calls; returns everything observable."""
    out: list[object] = [stage.identity(), stage.limits(), stage.status()]
    stage.home()
    for target in (10.0, 45.25, -30.0, 90.0, 0.0):
        stage.move_to(target)
        out += [stage.position(), stage.status(), stage.clock.now()]
    try:
        stage.move_to(1000.0)
    except DeviceFault as exc:
        out.append(exc.what)
    sim.inject(Fault(FaultKind.STALL, fraction=0.5))
    try:
        stage.move_to(60.0)
    except DeviceFault as exc:
        out.append(exc.what)
    out += [stage.status(), sim.true_angle_deg(), stage.clock.now(), stage.retries]
    return out


class TestPty:
    """The simulator behind a real pseudo-terminal, opened by path like a USB-serial port."""

    def test_same_results_on_pty_and_url(self) -> None:
        runs: list[tuple[list[object], list[tuple[bytes, bytes]]]] = []
        for transport in ("url", "pty"):
            clock = VirtualClock()
            sim = Smc100Simulator(clock, start_deg=3.0, record=True)
            if transport == "url":
                name = f"smc-eq-{next(_names)}"
                url = REGISTRY.add(name, sim)
                stage = Smc100Stage.open(url, clock=clock, timeout_s=1.0)
                try:
                    results = _script(stage, sim)
                finally:
                    stage.close()
                    REGISTRY.remove(name)
            else:
                with PtyServer(sim) as server:
                    stage = Smc100Stage.open(server.port, clock=clock, timeout_s=1.0,
                                             name="pty")
                    try:
                        results = _script(stage, sim)
                    finally:
                        stage.close()
            runs.append((results, sim.transcript))
        (url_results, url_lines), (pty_results, pty_lines) = runs
        assert url_results == pty_results
        assert url_lines == pty_lines  # byte for byte
        assert any(isinstance(r, str) and "following error" in r for r in pty_results)

    def test_pty_is_a_real_tty_with_xonxoff(self) -> None:
        clock = VirtualClock()
        sim = Smc100Simulator(clock)
        with PtyServer(sim) as server:
            stage = Smc100Stage.open(server.port, clock=clock, timeout_s=1.0)
            link = stage._link
            assert link.xonxoff and link.baudrate == 57600 and link.port == server.port
            sim.inject(Fault(FaultKind.DROP, command="TP"))
            assert stage.position() == 0.0 and stage.retries == 1
            sim.inject(Fault(FaultKind.PARTIAL, command="TS"))
            with pytest.raises(DeviceNotAnswering, match="partial"):
                stage.status()
            assert stage.status().homed is False
            stage.close()


def test_codec_state_for_every_sim_state_code_used() -> None:
    # Every state the simulator can enter is in the manual's table.
    for name in dir(codec):
        value = getattr(codec, name)
        if name.isupper() and isinstance(value, int) and 0x0A <= value <= 0x47 \
                and name not in ("MIN_ADDRESS", "MAX_ADDRESS"):
            assert value in codec.STATES, name
