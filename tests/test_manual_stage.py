"""ManualStage through the simulated operator, a script file, a terminal and hostile answers;
SimOperator's model of the person and the inclinometer."""

from __future__ import annotations

import io
import json
import math
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from drivers.base import Operator, Prompt, VirtualClock
from drivers.errors import DeviceFault, OperatorAbort
from drivers.manual import ManualStage, ManualStageConfig, parse_angle
from drivers.operators import ScriptedOperator, TerminalOperator, UnscriptedPromptError
from drivers.sim.operator_sim import SimOperator
from drivers.sim.world import World
from harness.core.errors import InputError

PLAN = [float(a) for a in np.arange(0.0, 91.0, 5.0)]
READ_BACK = ManualStageConfig(mode="read-back", tolerance_deg=0.5)


class ListOperator(Operator):
    """Answers from a list, records every prompt; a used-up list is end of input."""

    def __init__(self, answers: Iterable[str]) -> None:
        self.answers = list(answers)
        self.prompts: list[Prompt] = []

    def ask(self, prompt: Prompt) -> str:
        self.prompts.append(prompt)
        if not self.answers:
            raise OperatorAbort("end of operator input")
        return self.answers.pop(0)


def _sim(seed: int = 7, **kw: Any) -> tuple[World, SimOperator]:
    world = World(VirtualClock(), seed=seed)
    return world, SimOperator(world, **kw)


# --------------------------------------------------------------------------- with SimOperator


def test_read_back_plan_records_the_angle_actually_set() -> None:
    world, op = _sim(setting_error_deg=0.05, inclinometer_resolution_deg=0.01,
                     inclinometer_noise_deg=0.002, settle_s=20.0)
    stage = ManualStage(op, READ_BACK)
    stage.home()
    assert stage.status().homed
    for deg in PLAN:
        stage.move_to(deg)
        pos = stage.position()
        assert abs(pos - deg) <= READ_BACK.tolerance_deg
        # the journal gets the inclinometer's view of the true angle, not the commanded one
        assert abs(pos - world.table_angle_deg()) <= 0.005 + 5 * 0.002
    assert [p.key() for p in op.asked] == ["home", *(f"set_angle deg={d}" for d in PLAN)]
    assert world.clock.now() == pytest.approx(20.0 * (len(PLAN) + 1))  # the person's time
    assert not stage.status().busy and stage.status().fault is None


def test_confirm_plan_world_follows_within_the_setting_error() -> None:
    world, op = _sim(setting_error_deg=0.02)
    stage = ManualStage(op)  # confirm mode
    stage.home()
    offsets = []
    for deg in PLAN:
        stage.move_to(deg)
        assert stage.position() == deg  # confirm mode can only record the commanded angle
        offsets.append(world.table_angle_deg() - deg)
    assert max(abs(o) for o in offsets) < 5 * 0.02
    assert len(set(offsets)) == len(offsets)  # every setting has its own error
    assert all(p.expect == "confirm" for p in op.asked)


def test_sim_operator_replays_identically_and_depends_on_the_seed() -> None:
    def readings(seed: int) -> list[float]:
        _, op = _sim(seed, setting_error_deg=0.1, inclinometer_resolution_deg=0.001)
        stage = ManualStage(op, READ_BACK)
        out = []
        for deg in PLAN[:5]:
            stage.move_to(deg)
            out.append(stage.position())
        return out

    assert readings(3) == readings(3)
    assert readings(3) != readings(4)


def test_sim_operator_reset_after_rejection_is_a_new_attempt() -> None:
    """A large setting error gets rejected; the re-asked person sets the fixture again."""
    world, op = _sim(seed=1, setting_error_deg=0.4, inclinometer_resolution_deg=0.01)
    stage = ManualStage(op, ManualStageConfig(mode="read-back", tolerance_deg=0.3,
                                              max_attempts=10))
    for deg in PLAN:
        stage.move_to(deg)
        assert abs(stage.position() - deg) <= 0.3
        assert abs(stage.position() - world.table_angle_deg()) <= 0.005 + 1e-9
    keys = [p.key() for p in op.asked]
    retried = len(keys) - len(set(keys))
    assert retried > 0  # σ 0.4 against ±0.3: some settings must have been redone
    redo = [p for p in op.asked if "rejected" in p.text]
    assert len(redo) == retried and all("beyond ±0.3°" in p.text for p in redo)


def test_sim_operator_injected_abort_stops_the_plan() -> None:
    _, op = _sim(abort_at_prompt=4)
    stage = ManualStage(op, READ_BACK)
    stage.home()
    stage.move_to(0.0)
    stage.move_to(5.0)
    with pytest.raises(OperatorAbort, match=r"manual stage: .*abort injected at prompt 4 "
                                            r"\('set_angle deg=10.0'\)"):
        stage.move_to(10.0)
    with pytest.raises(DeviceFault, match="position unknown"):
        stage.position()


def test_sim_operator_readings_are_rounded_to_the_display_resolution() -> None:
    world, op = _sim(inclinometer_resolution_deg=0.25)
    world.table_error_deg = 0.1  # the fixture is off: the inclinometer sees the true angle
    answer = op.ask(Prompt("set_angle", "", {"deg": 45.0}, expect="float"))
    assert answer == "45.00"
    world.table_error_deg = 0.2
    assert op.ask(Prompt("set_angle", "", {"deg": 45.0}, expect="float")) == "45.25"
    _, whole = _sim(inclinometer_resolution_deg=1.0)
    assert whole.ask(Prompt("set_angle", "", {"deg": 44.6}, expect="float")) == "45"


def test_sim_operator_refuses_prompts_it_cannot_answer() -> None:
    _, op = _sim()
    with pytest.raises(UnscriptedPromptError, match="'mount_unit face=A'"):
        op.ask(Prompt("mount_unit", "", {"face": "A"}))
    with pytest.raises(UnscriptedPromptError, match="finite 'deg'"):
        op.ask(Prompt("set_angle", "", {}))
    with pytest.raises(UnscriptedPromptError, match="expect='text'"):
        op.ask(Prompt("set_angle", "", {"deg": 1.0}, expect="text"))
    with pytest.raises(ValueError):
        SimOperator(World(VirtualClock()), setting_error_deg=-1.0)
    with pytest.raises(ValueError):
        SimOperator(World(VirtualClock()), abort_at_prompt=0)


# --------------------------------------------------------------------------- with scripts


def test_scripted_read_back_plan_from_a_file(tmp_path: Path) -> None:
    answers = {f"set_angle deg={d:g}": f"{d + 0.02:.2f}" for d in PLAN}
    answers["home"] = "-0.01"
    script = tmp_path / "operator.json"
    script.write_text(json.dumps({"answers": answers}))
    stage = ManualStage(ScriptedOperator.from_file(script), READ_BACK)
    stage.home()
    assert stage.position() == -0.01
    for deg in PLAN:
        stage.move_to(deg)
        assert stage.position() == pytest.approx(deg + 0.02, abs=1e-9)


def test_unscripted_prompt_propagates_not_a_device_fault() -> None:
    stage = ManualStage(ScriptedOperator({"home": "ok"}, source="s.toml"))
    stage.home()
    with pytest.raises(UnscriptedPromptError, match=r"set_angle deg=30\.0"):
        stage.move_to(30.0)


def test_scripted_abort_and_terminal_eof_are_operator_aborts() -> None:
    stage = ManualStage(ScriptedOperator({"set_angle": "abort"}))
    with pytest.raises(OperatorAbort, match="scripted operator abort"):
        stage.move_to(10.0)
    term = TerminalOperator(stdin=io.StringIO("ok\n"), stdout=io.StringIO(), tty_path=None)
    stage = ManualStage(term)
    stage.move_to(10.0)
    with pytest.raises(OperatorAbort, match="end of operator input"):
        stage.move_to(20.0)


# --------------------------------------------------------------------------- hostile answers


def test_not_a_number_is_asked_again_with_the_reason() -> None:
    op = ListOperator(["forty-five", "45,0", "45.1 deg"])
    stage = ManualStage(op, READ_BACK)
    stage.move_to(45.0)
    assert stage.position() == 45.1
    assert [p.key() for p in op.prompts] == ["set_angle deg=45.0"] * 3  # a stable key
    assert "answer 'forty-five' rejected: not a number of degrees; attempt 2 of 3" in (
        op.prompts[1].text)


def test_out_of_tolerance_is_asked_again_then_a_device_fault_naming_stage_and_answer() -> None:
    cfg = ManualStageConfig(mode="read-back", tolerance_deg=0.2, name="fixture B")
    op = ListOperator(["45.5", "44.7", "4.5"])
    stage = ManualStage(op, cfg)
    with pytest.raises(DeviceFault, match=r"^fixture B: no acceptable answer to "
                                          r"'set_angle deg=45.0' after 3 attempts; "
                                          r"last answer '4.5': 4.5° is -40.5°") as info:
        stage.move_to(45.0)
    assert info.value.device == "fixture B"
    fault = stage.status().fault
    assert fault is not None and "4.5" in fault
    with pytest.raises(DeviceFault, match="position unknown"):
        stage.position()
    op.answers = ["45.1"]  # a later successful setting clears the fault
    stage.move_to(45.0)
    assert stage.status().fault is None and stage.position() == 45.1


def test_confirm_mode_needs_an_explicit_confirmation() -> None:
    op = ListOperator(["", "no", "YES"])
    stage = ManualStage(op)
    stage.move_to(30.0)
    assert stage.position() == 30.0 and len(op.prompts) == 3
    with pytest.raises(DeviceFault, match="last answer '45'"):
        ManualStage(ListOperator(["x", "y?", "45"])).move_to(45.0)


@pytest.mark.parametrize("word", ["abort", "q", " Q "])
def test_abort_answers_from_any_operator(word: str) -> None:
    op = ListOperator(["nonsense", word, "45"])
    with pytest.raises(OperatorAbort, match="manual stage: operator aborted at"):
        ManualStage(op, READ_BACK).move_to(45.0)
    assert len(op.prompts) == 2  # stopped at once, not asked again


def test_end_of_input_propagates_as_an_abort_with_the_stage_name() -> None:
    with pytest.raises(OperatorAbort, match="manual stage: end of operator input"):
        ManualStage(ListOperator([])).home()


@pytest.mark.parametrize("deg", [-400.0, 361.0, math.nan, math.inf])
def test_targets_outside_the_limits_are_refused_unasked(deg: float) -> None:
    op = ListOperator(["ok"])
    with pytest.raises(DeviceFault, match="outside the limits"):
        ManualStage(op).move_to(deg)
    assert op.prompts == []


def test_prompt_text_and_params() -> None:
    op = ListOperator(["0.0", "-90.02"])
    cfg = ManualStageConfig(mode="read-back", min_deg=-90.5, max_deg=90.5, name="fixture A")
    stage = ManualStage(op, cfg, context=lambda: "SN0001 run 2")
    stage.home()
    stage.move_to(-90)
    home, move = op.prompts
    assert (home.id, dict(home.params), home.expect) == ("home", {}, "float")
    assert (move.id, dict(move.params), move.expect) == ("set_angle", {"deg": -90.0}, "float")
    assert isinstance(move.params["deg"], float)  # keys read deg=-90.0, never deg=-90
    assert move.text.startswith("SN0001 run 2: fixture A: set the tilt fixture to -90.000° "
                                "(move 1), then type the angle read on the reference "
                                "inclinometer, in degrees (within ±0.5°)")
    assert stage.limits() == (-90.5, 90.5)


def test_status_identity_stop_close() -> None:
    class Peek(Operator):
        def __init__(self) -> None:
            self.busy_seen: list[bool] = []
            self.stage: ManualStage | None = None

        def ask(self, prompt: Prompt) -> str:
            assert self.stage is not None
            self.busy_seen.append(self.stage.status().busy)
            return "ok"

    peek = Peek()
    stage = ManualStage(peek, ManualStageConfig(model="TiltJig-2", serial="J17"))
    peek.stage = stage
    assert not stage.status().homed and not stage.status().busy
    with pytest.raises(DeviceFault, match="position unknown"):
        stage.position()
    with stage:
        stage.home()
        stage.stop()  # nothing moves under software control: a no-op, never raises
    assert peek.busy_seen == [True] and stage.status().homed and stage.position() == 0.0
    ident = stage.identity()
    assert (ident.kind, ident.model, ident.serial) == ("manual", "TiltJig-2", "J17")


def test_config_from_mapping() -> None:
    cfg = ManualStageConfig.from_mapping({"driver": "manual", "mode": "read-back",
                                          "tolerance_deg": 1, "min_deg": -10, "max_deg": 100,
                                          "max_attempts": 5, "model": "jig"})
    assert cfg == ManualStageConfig(mode="read-back", tolerance_deg=1.0, min_deg=-10.0,
                                    max_deg=100.0, max_attempts=5, model="jig")
    bad: list[tuple[dict[str, object], str]] = [
        ({"mode": "auto"}, "mode 'auto'"), ({"speed": 3}, "unknown key 'speed'"),
        ({"tolerance_deg": "1"}, "key 'tolerance_deg': expected a number"),
        ({"tolerance_deg": 0}, "tolerance_deg 0.0"),
        ({"max_attempts": 0}, "max_attempts 0"),
        ({"max_attempts": True}, "expected an integer"),
        ({"min_deg": 5, "max_deg": 5}, "expected finite min_deg < max_deg")]
    for table, msg in bad:
        with pytest.raises(InputError, match=msg) as info:
            ManualStageConfig.from_mapping(table, source="line3.toml [stage]")
        assert str(info.value).startswith("line3.toml [stage]: ")


# --------------------------------------------------------------------------- answer parsing


@pytest.mark.parametrize(("text", "value"), [
    ("45", 45.0), (" -0.5 ", -0.5), ("+45.", 45.0), (".5", 0.5), ("4.5e1", 45.0),
    ("45.02°", 45.02), ("45.02 deg", 45.02), ("\u221290", -90.0), ("12 DEGREES", 12.0),
    ("", None), ("nan", None), ("inf", None), ("1e999", None), ("4_5", None), ("45,0", None),
    ("٤٥", None), ("0x2d", None), ("45 46", None), ("°", None),
])
def test_parse_angle(text: str, value: float | None) -> None:
    assert parse_angle(text) == value


@given(st.text(max_size=30))
def test_parse_angle_never_crashes(text: str) -> None:
    value = parse_angle(text)
    assert value is None or math.isfinite(value)


@given(st.floats(allow_nan=False, allow_infinity=False))
def test_parse_angle_reads_any_printed_float(x: float) -> None:
    assert parse_angle(repr(x)) == x
    assert parse_angle(f" {x}° ") == x


@given(st.lists(st.text(max_size=12), min_size=1, max_size=4),
       st.sampled_from(["confirm", "read-back"]))
def test_random_answers_are_accepted_or_asked_again_never_a_crash(answers: list[str],
                                                                  mode: str) -> None:
    op = ListOperator(answers)
    stage = ManualStage(op, ManualStageConfig(mode=mode, max_attempts=3))  # type: ignore[arg-type]
    try:
        stage.move_to(0.0)
    except (DeviceFault, OperatorAbort):
        return
    assert abs(stage.position()) <= 0.5
    assert len(op.prompts) <= 3
