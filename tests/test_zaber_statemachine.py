"""Stateful property test of the Zaber driver on its simulator: random home / move / stop /
fault sequences keep the invariants (reported position within the limits; a move returns only
idle on target; a fault is always surfaced as a typed error, never as a wrong position)."""

from __future__ import annotations

from typing import Any

from hypothesis import settings
from hypothesis import strategies as st
from hypothesis.stateful import RuleBasedStateMachine, invariant, precondition, rule

from drivers.errors import DeviceError, DeviceFault
from tests.test_zaber import build_station

LIMIT_DEG = 180.0
REPLY_FAULTS = ("drop", "lost_command", "corrupt", "bad_checksum", "truncate", "slow")
NO_REFERENCE = frozenset({"WR", "WH"})
TIMEOUT_S = 0.02  # serial timeout, wall clock: a transient fault costs about this much


class ZaberStageMachine(RuleBasedStateMachine):
    """Model: which faults are armed, and whether the driver knows the stage is referenced;
    the simulator is the ground truth for everything else."""

    def __init__(self) -> None:
        super().__init__()
        # A fast stage keeps the polling short; the timing itself is tested in test_zaber.
        self.s, self._teardown = build_station(
            timeout_s=TIMEOUT_S, max_retries=1, power_on_deg=12.0, speed_deg_s=180.0,
            accel_deg_s2=720.0, stage_kwargs={"poll_interval_s": 0.05})
        self.referenced = False           # WR/WH are faults to the driver from now on
        self.fault_flags: set[str] = set()  # persistent injected flags
        self.move_faults = 0              # stalls / limit switches armed for the next moves

    def teardown(self) -> None:
        self._teardown()

    def _faulted(self) -> bool:
        """What a read must surface: any F* flag, or a lost reference once referenced."""
        flags = self.s.sim.flags()
        return any(f.startswith("F") for f in flags) or (
            self.referenced and bool(flags & NO_REFERENCE))

    def _blocks_fault_flag(self) -> bool:
        """A persistent injected F* flag: the motor will not turn (moves are not planned)."""
        return any(f.startswith("F") for f in self.fault_flags)

    # -- rules --------------------------------------------------------------------------

    @rule()
    def home(self) -> None:
        sim = self.s.sim
        blocked = bool(self.fault_flags)   # F*: no motion; WR/WH: never referenced
        armed = self.move_faults > 0
        at_home = abs(sim.true_deg()) < 1e-9
        self.referenced = False
        try:
            self.s.stage.home()
        except DeviceFault:
            assert blocked or armed, "home failed without a fault to explain it"
        else:
            assert not blocked and (not armed or at_home)
            self.referenced = True
            assert sim.counter_steps() == 0 and not sim.motion.state().busy
        if armed and not self._blocks_fault_flag():
            self.move_faults -= 1  # the homing motion used one up

    @rule(deg=st.integers(-2 * int(LIMIT_DEG) - 40, 2 * int(LIMIT_DEG) + 40).map(lambda h: h / 2))
    def move(self, deg: float) -> None:
        stage, sim = self.s.stage, self.s.sim
        homed, in_limits = sim.homed, abs(deg) <= LIMIT_DEG
        blocked = self._blocks_fault_flag() or (
            bool(self.fault_flags & NO_REFERENCE) and self.referenced)
        armed = self.move_faults > 0
        zero_length = sim.counter_steps() == stage.steps(deg)
        try:
            stage.move_to(deg)
        except DeviceFault:
            assert blocked or armed or not homed or not in_limits
        else:
            assert homed and in_limits and not blocked and (not armed or zero_length)
            # returned only idle and on target
            assert sim.counter_steps() == stage.steps(deg)
            assert not sim.motion.state().busy
            assert abs(self.s.world.table_angle_deg() - deg) <= sim.deg_per_step
        if armed and homed and in_limits and not self._blocks_fault_flag():
            self.move_faults -= 1

    @precondition(lambda self: not self.fault_flags)
    @rule(deg=st.integers(-170, 170).map(float), dt=st.floats(0.0, 2.0))
    def start_then_stop(self, deg: float, dt: float) -> None:
        stage, sim = self.s.stage, self.s.sim
        if not sim.homed:
            return
        stage.start_move(deg)
        self.move_faults = max(0, self.move_faults - 1)
        self.s.clock.advance(dt)
        stage.stop()
        assert not sim.motion.state().busy
        status = stage.status()
        assert not status.busy
        if status.homed:
            self.referenced = True  # status() tells the driver the stage is referenced

    @rule(fault=st.sampled_from(REPLY_FAULTS))
    def transient_reply_fault(self, fault: str) -> None:
        self.s.sim.inject(fault, count=1, delay_s=3 * TIMEOUT_S)

    @rule(fault=st.sampled_from(["stall", "limit_switch"]), warn=st.booleans(),
          fraction=st.floats(0.1, 0.9))
    def arm_move_fault(self, fault: str, warn: bool, fraction: float) -> None:
        flag = {"stall": "WS", "limit_switch": "WL"}[fault] if warn else ""
        self.s.sim.inject(fault, flag=flag, fraction=fraction)
        self.move_faults += 1

    @rule(flag=st.sampled_from(["FQ", "FF", "FD"]))
    def transient_fault_flag(self, flag: str) -> None:
        # F* flags outrank every other flag, so even one reply shows them. (A one-reply WR
        # could hide behind a higher warning such as WS; a lost reference is never that brief.)
        self.s.sim.inject("flag", flag=flag, count=1)

    @rule(flag=st.sampled_from(["FQ", "FF", "FD", "WR"]))
    def persistent_fault_flag(self, flag: str) -> None:
        self.s.sim.inject("flag", flag=flag, count=None)
        self.fault_flags.add(flag)

    @rule()
    def clear(self) -> None:
        self.s.sim.clear_faults()
        self.move_faults = 0
        self.fault_flags.clear()
        self.s.stage.clear_warnings()

    @rule()
    def status(self) -> None:
        faulted = self._faulted()
        flags = self.s.sim.flags()
        status = self.s.stage.status()
        assert (status.fault is not None) == faulted
        assert status.homed == (not flags & NO_REFERENCE)
        assert status.warnings == flags
        if status.homed:
            self.referenced = True

    # -- invariants ---------------------------------------------------------------------

    @invariant()
    def position_is_within_limits_or_a_fault_is_raised(self) -> None:
        faulted = self._faulted()
        try:
            pos = self.s.stage.position()
        except DeviceFault:
            assert faulted, "a DeviceFault without a fault flag"
            return
        except DeviceError as exc:  # one transient reply fault is always retried away
            raise AssertionError(f"unexpected {exc!r}") from exc
        assert not faulted, "a fault flag was active, yet a position was returned"
        assert -LIMIT_DEG - 1e-9 <= pos <= LIMIT_DEG + 1e-9
        assert pos == self.s.sim.counter_steps() * self.s.stage.deg_per_step


ZaberStageMachine.TestCase.settings = settings(max_examples=50, stateful_step_count=25,
                                               deadline=None)
TestZaberStageMachine: Any = ZaberStageMachine.TestCase
