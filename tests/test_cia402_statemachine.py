"""Stateful property test of the CiA 402 stage against its simulator: random sequences of home,
move, move-and-stop, stall and drive faults (with resets) over the real virtual-bus transport.

Invariants: the reported position is within the travel limits and equals the true table angle;
after a successful move (or homing) the table sits on that target until told otherwise; an
active drive fault is always surfaced (status, position and motion calls), with its error code.
"""

from __future__ import annotations

import pytest
from hypothesis import assume, settings
from hypothesis import strategies as st
from hypothesis.stateful import RuleBasedStateMachine, invariant, precondition, rule

from drivers.base import VirtualClock
from drivers.cia402 import Cia402Config, Cia402Stage, DriveFault
from drivers.sim.cia402_sim import Cia402DriveSim, unique_channel
from drivers.sim.world import World

NODE = 9
CPD = 1000.0
LIMITS = (-90.0, 90.0)
TOL_DEG = 0.01
STALL_DEG = 2.0

angles = st.floats(min_value=LIMITS[0], max_value=LIMITS[1], allow_nan=False)


class Cia402Machine(RuleBasedStateMachine):
    def __init__(self) -> None:
        super().__init__()
        self.clock = VirtualClock()
        self.world = World(self.clock)
        channel = unique_channel("test-cia402-sm")
        self.sim = Cia402DriveSim.start(channel, clock=self.clock, world=self.world,
                                        node_id=NODE, counts_per_deg=CPD, limits_deg=LIMITS,
                                        notifier_cycle_s=0.02)
        config = Cia402Config(node_id=NODE, counts_per_deg=CPD, tolerance_deg=TOL_DEG,
                              velocity_deg_s=45.0, acceleration_deg_s2=90.0,
                              sdo_timeout_s=1.0, read_retries=1, notifier_cycle_s=0.02)
        try:
            self.stage = Cia402Stage.open(config, clock=self.clock, interface="virtual",
                                          channel=channel)
        except BaseException:
            self.sim.close()
            raise
        self.fault: int | None = None  # the error code the drive must be reporting
        self.on_target: float | None = 0.0  # where the table must sit, when known

    def teardown(self) -> None:
        self.stage.close()
        self.sim.close()

    def _expect_fault(self, call: object) -> None:
        assert callable(call)
        with pytest.raises(DriveFault) as info:
            call()
        assert info.value.error_code == self.fault
        assert f"0x{self.fault:04X}" in str(info.value)

    @rule()
    def home(self) -> None:
        if self.fault is not None:
            self._expect_fault(lambda: self.stage.home(timeout_s=30.0))
            return
        self.stage.home(timeout_s=30.0)
        assert self.stage.status().homed
        assert self.world.table_angle_deg() == pytest.approx(0.0, abs=TOL_DEG)
        self.on_target = 0.0

    @rule(deg=angles)
    def move(self, deg: float) -> None:
        if self.fault is not None:
            self._expect_fault(lambda: self.stage.move_to(deg, timeout_s=30.0))
            return
        self.stage.move_to(deg, timeout_s=30.0)
        self.on_target = deg
        assert self.stage.position() == pytest.approx(deg, abs=TOL_DEG)

    @precondition(lambda self: self.fault is None)
    @rule(deg=angles, dwell_s=st.floats(min_value=0.0, max_value=3.0))
    def move_and_stop(self, deg: float, dwell_s: float) -> None:
        start = self.sim.true_angle_deg()
        self.stage.move_to(deg, wait=False)
        self.clock.sleep(dwell_s)
        self.stage.stop()
        self.stage.wait_settled(timeout_s=10.0)
        stopped = self.stage.position()
        # A halt decelerates at the profile deceleration, so it never overshoots the target.
        assert min(start, deg) - TOL_DEG <= stopped <= max(start, deg) + TOL_DEG
        self.on_target = stopped

    @precondition(lambda self: self.fault is None)
    @rule(deg=angles)
    def stalled_move(self, deg: float) -> None:
        start = self.sim.true_angle_deg()
        assume(abs(deg - start) > STALL_DEG + 3.0)  # far enough for the following error
        self.sim.inject_stall(after_deg=STALL_DEG)
        with pytest.raises(DriveFault) as info:
            self.stage.move_to(deg, timeout_s=30.0)
        assert info.value.error_code == 0x8611
        blocked = start + STALL_DEG * (1 if deg > start else -1)
        assert self.sim.true_angle_deg() == pytest.approx(blocked, abs=TOL_DEG)
        self.fault = 0x8611
        self.on_target = blocked

    @rule(code=st.sampled_from([0x7300, 0x2310, 0x4310]))
    def drive_fault(self, code: int) -> None:
        self.sim.inject_fault(code)
        self.fault = code

    @rule()
    def reset(self) -> None:
        self.stage.reset_fault()
        self.fault = None

    @invariant()
    def fault_is_surfaced_and_position_is_true(self) -> None:
        status = self.stage.status()
        if self.fault is not None:
            assert status.fault is not None and f"0x{self.fault:04X}" in status.fault
            assert not status.busy
            self._expect_fault(self.stage.position)
            return
        assert status.fault is None
        position = self.stage.position()
        assert LIMITS[0] - TOL_DEG <= position <= LIMITS[1] + TOL_DEG
        assert position == pytest.approx(self.world.table_angle_deg(), abs=TOL_DEG)
        if self.on_target is not None:
            assert position == pytest.approx(self.on_target, abs=TOL_DEG)


Cia402Machine.TestCase.settings = settings(max_examples=20, stateful_step_count=10,
                                           deadline=None)
TestCia402StateMachine = Cia402Machine.TestCase
