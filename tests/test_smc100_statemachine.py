"""Hypothesis state machine over home / move / stop / faults on the SMC100 driver + simulator.

Invariants: the table never leaves the soft limits and a reported position is the encoder's;
a move that returns is READY on its target; an injected fault that takes effect is surfaced
(as the right typed error, or — for a stage fault read while idle — as a recorded fault).
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from typing import Any

from hypothesis import event, settings
from hypothesis import strategies as st
from hypothesis.stateful import RuleBasedStateMachine, initialize, invariant, rule

from drivers.base import VirtualClock
from drivers.errors import DeviceError, DeviceFault, DeviceNotAnswering, ProtocolError
from drivers.sim.serial_transport import REGISTRY
from drivers.sim.smc100_sim import (
    MOTION_FAULTS,
    REPLY_FAULTS,
    Fault,
    FaultKind,
    FiredFault,
    Smc100Simulator,
)
from drivers.smc100 import Smc100Stage
from drivers.smc100_codec import READY_FROM_HOMING, PositionerError, StateKind

LIMITS = (-90.0, 270.0)
TOL_DEG = 0.01
TIMEOUT_S = 0.01  # serial read timeout, wall seconds
# Reply faults that the URL handler delivers synchronously, so every run replays exactly
# (SLOW replies come from a timer thread; tests/test_smc100.py covers them).
SYNC_REPLY_FAULTS = sorted(REPLY_FAULTS - {FaultKind.SLOW}, key=lambda k: k.value)
_names = itertools.count()

targets = st.floats(-120.0, 300.0).map(lambda x: round(x, 3))
inside = st.floats(LIMITS[0], LIMITS[1]).map(lambda x: round(x, 3))


def _named(name: str, op: Callable[[], Any]) -> Callable[[], Any]:
    op.__name__ = name
    return op


def expected_error(fault: FiredFault) -> type[DeviceError]:
    if fault.kind in (FaultKind.DROP, FaultKind.PARTIAL, FaultKind.SLOW,
                      FaultKind.LOST_COMMAND):
        return DeviceNotAnswering if fault.command in ("TS", "TE", "TP") else DeviceFault
    if fault.kind in (FaultKind.CORRUPT, FaultKind.WRONG_ECHO):
        return ProtocolError
    return DeviceFault


def must_surface(fault: FiredFault) -> bool:
    """Faults no retry may hide: motion faults (in the call that waits for the move), and any
    loss of a TS/TE reply (they clear what they report) or of a command that starts motion."""
    if fault.kind in MOTION_FAULTS:
        return True
    if fault.kind in REPLY_FAULTS or fault.kind is FaultKind.LOST_COMMAND:
        return fault.command in ("TS", "TE", "OR")
    return False


class Smc100Machine(RuleBasedStateMachine):
    def __init__(self) -> None:
        super().__init__()
        self.clock = VirtualClock()
        self.sim = Smc100Simulator(self.clock, limits_deg=LIMITS, velocity_deg_s=90.0,
                                   acceleration_deg_s2=360.0, home_velocity_deg_s=90.0,
                                   settle_s=0.02, start_deg=17.0)
        self.name = f"smc-sm-{next(_names)}"
        url = REGISTRY.add(self.name, self.sim)
        self.stage = Smc100Stage.open(url, clock=self.clock, timeout_s=TIMEOUT_S,
                                      poll_interval_s=0.02, settle_timeout_s=0.1,
                                      tolerance_deg=TOL_DEG)
        self.pending_target: float | None = None  # a move started without waiting
        self.unseen_stage_fault: int | None = None  # len(stage.faults) when one was injected
        self.persistent_stage_fault = False
        self._last_op = ""

    def teardown(self) -> None:
        self.stage.close()
        REGISTRY.remove(self.name)

    # --- helpers ---

    def _run(self, op: Callable[[], Any]) -> tuple[Any, DeviceError | None, list[FiredFault]]:
        n = len(self.sim.fired)
        faults_before = len(self.stage.faults)
        try:
            result, exc = op(), None
        except DeviceError as error:
            result, exc = None, error
        fired = self.sim.fired[n:]
        name = getattr(op, "__name__", "op")
        event(f"{name}: {type(exc).__name__ if exc else 'ok'}")
        if name not in ("move", "wait") and self.unseen_stage_fault is None \
                and any(f.kind in MOTION_FAULTS for f in fired):
            # a move nobody waits for failed: like a stage fault, it must reach the record
            self.unseen_stage_fault = faults_before
        if self.unseen_stage_fault is not None and (
                len(self.stage.faults) > self.unseen_stage_fault
                or any(f.kind in REPLY_FAULTS and f.command == "TS" for f in fired)):
            # recorded by the driver, or its TS reply was lost and the call raised
            self.unseen_stage_fault = None
        self._last_op = name
        return result, exc, fired

    def _check_surfaced(self, exc: DeviceError | None, fired: list[FiredFault]) -> None:
        waiting = self._last_op in ("move", "wait")
        surfacing = [f for f in fired
                     if must_surface(f) and (waiting or f.kind not in MOTION_FAULTS)]
        if surfacing:
            assert exc is not None, f"{surfacing} went unreported"
        if exc is not None and len(fired) == 1 and surfacing:
            assert isinstance(exc, expected_error(fired[0])), (fired, exc)

    def _check_seen_stage_fault(self) -> None:
        """After a call that read TS and returned, an injected stage fault is on record."""
        assert self.unseen_stage_fault is None, "a stage fault was read but not recorded"

    @initialize(home=st.booleans())
    def start(self, home: bool) -> None:
        # Mostly start referenced, so the budget goes to motion and faults.
        if home:
            self.stage.home()

    # --- fault injection ---

    @rule(kind=st.sampled_from(SYNC_REPLY_FAULTS),
          command=st.sampled_from(["TP", "TS", "TE"]), persistent=st.booleans())
    def inject_reply_fault(self, kind: FaultKind, command: str, persistent: bool) -> None:
        self.sim.inject(Fault(kind, count=None if persistent else 1, command=command))

    @rule(kind=st.sampled_from([FaultKind.STALL, FaultKind.LIMIT_HIT]),
          fraction=st.floats(0.05, 0.95))
    def inject_motion_fault(self, kind: FaultKind, fraction: float) -> None:
        self.sim.inject(Fault(kind, fraction=fraction))

    @rule(bits=st.sampled_from([PositionerError.FOLLOWING_ERROR,
                                PositionerError.RMS_CURRENT_LIMIT,
                                PositionerError.POS_END_OF_RUN]), persistent=st.booleans())
    def inject_stage_fault(self, bits: PositionerError, persistent: bool) -> None:
        if self.unseen_stage_fault is None:
            self.unseen_stage_fault = len(self.stage.faults)
        self.persistent_stage_fault |= persistent
        self.sim.inject(Fault(FaultKind.STAGE_FAULT, count=None if persistent else 1,
                              bits=bits))

    @rule(command=st.sampled_from(["PA", "OR", "TP"]))
    def lose_command(self, command: str) -> None:
        self.sim.inject(Fault(FaultKind.LOST_COMMAND, command=command))

    @rule()
    def repair(self) -> None:
        self.sim.clear_faults()
        self.persistent_stage_fault = False

    # --- operations ---

    @rule()
    def home(self) -> None:
        self.pending_target = None
        _, exc, fired = self._run(_named("home", lambda: self.stage.home(timeout_s=10.0)))
        self._check_surfaced(exc, fired)
        if exc is None:
            assert self.sim.state.code == READY_FROM_HOMING
            assert self.sim.true_angle_deg() == 0.0
            assert self.stage.fault is None
            self._check_seen_stage_fault()
        else:
            assert fired or self.persistent_stage_fault, exc

    @rule(deg=targets)
    def move(self, deg: float) -> None:
        target = deg
        self.pending_target = None
        before = self.sim.state
        sticky = self.stage.fault
        start = self.sim.true_angle_deg()
        _, exc, fired = self._run(_named("move",
                                         lambda: self.stage.move_to(target, timeout_s=20.0)))
        lost_pa = [f for f in fired if f.kind is FaultKind.LOST_COMMAND and f.command == "PA"]
        self._check_surfaced(exc, fired)
        if lost_pa and abs(start - target) > TOL_DEG:
            assert exc is not None, "a lost PA was taken for an arrival"
        inside_limits = LIMITS[0] <= target <= LIMITS[1]
        if exc is None:
            assert inside_limits
            assert self.sim.state.kind is StateKind.READY
            assert abs(self.sim.true_angle_deg() - target) <= TOL_DEG
            assert self.stage.fault is None
            self._check_seen_stage_fault()
        else:
            assert (not inside_limits or before.kind is not StateKind.READY or sticky
                    or fired or self.persistent_stage_fault), exc

    @rule(deg=inside)
    def start_move(self, deg: float) -> None:
        target = deg
        _, exc, fired = self._run(_named("start_move",
                                         lambda: self.stage.move_to(target, wait=False)))
        self._check_surfaced(exc, fired)
        self.pending_target = target if exc is None else None

    @rule(dt=st.floats(0.0, 3.0))
    def advance(self, dt: float) -> None:
        self.clock.advance(dt)

    @rule()
    def stop(self) -> None:
        self.pending_target = None
        _, exc, fired = self._run(self.stage.stop)
        self._check_surfaced(exc, fired)
        if exc is not None:
            assert fired, exc

    @rule()
    def wait(self) -> None:
        target, self.pending_target = self.pending_target, None
        _, exc, fired = self._run(_named("wait",
                                         lambda: self.stage.wait_settled(timeout_s=20.0)))
        self._check_surfaced(exc, fired)
        if exc is None:
            self._check_seen_stage_fault()
            state = self.sim.state
            assert state.kind not in (StateKind.MOVING, StateKind.HOMING)
            if target is not None:
                assert state.kind is StateKind.READY
                assert abs(self.sim.true_angle_deg() - target) <= TOL_DEG

    @rule()
    def position(self) -> None:
        result, exc, fired = self._run(self.stage.position)
        self._check_surfaced(exc, fired)
        if exc is None:
            # never a wrong position: exactly what the encoder says
            assert abs(result - self.sim.encoder_deg()) <= 1e-6
            if self.sim.state.referenced:
                assert LIMITS[0] - TOL_DEG <= result <= LIMITS[1] + TOL_DEG
        else:
            assert fired, exc

    @rule()
    def status(self) -> None:
        result, exc, fired = self._run(self.stage.status)
        self._check_surfaced(exc, fired)
        if exc is None:
            self._check_seen_stage_fault()
            state = self.sim.state
            assert result.homed is state.referenced
            assert result.busy is (state.kind in (StateKind.MOVING, StateKind.HOMING))
            if self.persistent_stage_fault:
                assert result.fault is not None

    @invariant()
    def table_within_soft_limits(self) -> None:
        assert LIMITS[0] <= self.sim.true_angle_deg() <= LIMITS[1]


Smc100Machine.TestCase.settings = settings(max_examples=100, stateful_step_count=30,
                                           deadline=None)
TestSmc100StateMachine = Smc100Machine.TestCase
