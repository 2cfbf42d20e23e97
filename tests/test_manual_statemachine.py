"""State machine over the manual stage (home / move / stop / a misbehaving operator), driven by
the simulated operator on a simulated world: the invariants of every stage driver hold."""

from __future__ import annotations

import math

import pytest
from hypothesis import settings
from hypothesis import strategies as st
from hypothesis.stateful import RuleBasedStateMachine, invariant, precondition, rule

from drivers.base import Operator, Prompt, VirtualClock
from drivers.errors import DeviceFault
from drivers.manual import ManualStage, ManualStageConfig
from drivers.sim.operator_sim import SimOperator
from drivers.sim.world import World

LIMITS = (-10.0, 100.0)
TOL = 0.2


class FlakyOperator(Operator):
    """The simulated operator, except that while ``bad`` is set every answer is garbage."""

    def __init__(self, inner: SimOperator) -> None:
        self.inner = inner
        self.bad = False

    def ask(self, prompt: Prompt) -> str:
        answer = self.inner.ask(prompt)  # the fixture is still set: the world follows
        return "forty-five" if self.bad else answer


class ManualStageMachine(RuleBasedStateMachine):
    def __init__(self) -> None:
        super().__init__()
        self.world = World(VirtualClock(), seed=1)
        self.operator = FlakyOperator(SimOperator(self.world, inclinometer_noise_deg=0.01,
                                                  inclinometer_resolution_deg=0.001))
        self.stage = ManualStage(self.operator, ManualStageConfig(
            mode="read-back", tolerance_deg=TOL, min_deg=LIMITS[0], max_deg=LIMITS[1],
            max_attempts=2))
        self.target: float | None = None
        self.faulted = False

    @rule()
    def home(self) -> None:
        self._attempt(0.0, self.stage.home)

    @rule(deg=st.floats(LIMITS[0], LIMITS[1]))
    def move(self, deg: float) -> None:
        self._attempt(deg, lambda: self.stage.move_to(deg))

    @rule(deg=st.one_of(st.floats(-400, LIMITS[0] - 0.01), st.floats(LIMITS[1] + 0.01, 400)))
    def move_outside_limits_is_refused(self, deg: float) -> None:
        with pytest.raises(DeviceFault):
            self.stage.move_to(deg)
        # refused before anyone was asked: the fixture stays where it was

    @rule()
    def stop(self) -> None:
        self.stage.stop()

    @rule(bad=st.booleans())
    def operator_turns(self, bad: bool) -> None:
        self.operator.bad = bad

    def _attempt(self, deg: float, action: object) -> None:
        try:
            action()  # type: ignore[operator]
        except DeviceFault:
            assert self.operator.bad  # only garbage answers may fail a move within limits
            self.target, self.faulted = None, True
        else:
            assert not self.operator.bad
            self.target, self.faulted = deg, False

    @invariant()
    def settled_only_on_target(self) -> None:
        if self.target is not None:
            pos = self.stage.position()
            assert abs(pos - self.target) <= TOL
            assert abs(pos - self.world.table_angle_deg()) <= 0.05
            assert not self.stage.status().busy

    @precondition(lambda self: self.faulted)
    @invariant()
    def a_fault_is_surfaced(self) -> None:
        with pytest.raises(DeviceFault):
            self.stage.position()  # never a stale or guessed position after a failure

    @invariant()
    def position_within_limits(self) -> None:
        if self.target is not None:
            assert LIMITS[0] - TOL <= self.stage.position() <= LIMITS[1] + TOL
            assert math.isfinite(self.stage.position())


ManualStageMachine.TestCase.settings = settings(max_examples=40, stateful_step_count=15,
                                                deadline=None)
TestManualStage = ManualStageMachine.TestCase
