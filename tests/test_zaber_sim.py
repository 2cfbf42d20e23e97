"""The Zaber simulator's FW 7.x surface, line by line: the settings table, multi-setting get,
``move vel``, checksum and alert settings, and message ids echoed as written."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from drivers.base import VirtualClock
from drivers.sim.zaber_sim import (
    ACCEL_UNITS_PER_STEP_S2,
    AXIS_SETTINGS,
    DEFAULT_DEG_PER_STEP,
    DEVICE_SETTINGS,
    GET_SETTINGS_MAX,
    SPEED_UNITS_PER_STEP_S,
    ZaberSimulator,
)
from drivers.zaber_codec import Response, encode_line, lrc, parse_command, parse_line


def _ask(sim: ZaberSimulator, line: bytes) -> list[bytes]:
    return [r.data for r in sim.handle_line(line)]


def _data(sim: ZaberSimulator, line: bytes) -> str:
    reply = parse_line(_ask(sim, line)[-1])
    assert isinstance(reply, Response)
    return reply.data if reply.ok else f"RJ {reply.data}"


def test_a_zero_padded_id_is_echoed_as_written() -> None:
    sim = ZaberSimulator(VirtualClock(), homed=True)
    assert _ask(sim, b"/1 0 01 get system.axiscount") == [b"@01 0 01 OK IDLE -- 1\r\n"]
    assert _ask(sim, b"/0 0 00") == [b"@01 0 00 OK IDLE -- 0\r\n"]
    assert _ask(sim, b"/1 1 7 get pos") == [b"@01 1 7 OK IDLE -- 0\r\n"]
    body = b"1 1 05 get resolution"
    checked = _ask(sim, b"/" + body + f":{lrc(body):02X}".encode())[0]
    assert checked.startswith(b"@01 1 05 OK IDLE -- 64:")
    assert parse_line(checked).checksummed  # the LRC covers the id as echoed


@given(st.integers(0, 99), st.booleans())
def test_every_id_spelling_comes_back_unchanged(message_id: int, padded: bool) -> None:
    text = f"{message_id:02d}" if padded else str(message_id)
    sim = ZaberSimulator(VirtualClock(), homed=True)
    reply = parse_line(_ask(sim, f"/1 1 {text} get pos".encode())[0])
    assert isinstance(reply, Response)
    assert (reply.message_id, reply.id_text) == (message_id, text)


def test_every_listed_setting_reads_on_its_scope_and_fw7_identity_values() -> None:
    sim = ZaberSimulator(VirtualClock(), homed=True)
    for name in DEVICE_SETTINGS:
        assert not _data(sim, f"/1 0 get {name}".encode()).startswith("RJ"), name
        assert _data(sim, f"/1 1 get {name}".encode()) == "RJ DEVICEONLY", name
    for name in AXIS_SETTINGS:
        assert not _data(sim, f"/1 1 get {name}".encode()).startswith("RJ"), name
        assert _data(sim, f"/1 0 get {name}".encode()) == _data(sim, f"/1 1 get {name}".encode())
    assert _data(sim, b"/1 0 get version") == "7.38"
    assert _data(sim, b"/1 0 get system.axiscount") == "1"
    assert int(_data(sim, b"/1 0 get comm.word.size.max")) >= len("peripheral.hw.modified")
    assert _data(sim, b"/1 1 get resolution") == "64"
    assert _data(sim, b"/1 1 get limit.max") == str(round(180 / DEFAULT_DEG_PER_STEP))
    assert _data(sim, b"/1 1 get no.such.setting") == "RJ BADCOMMAND"


def test_a_device_without_an_encoder_has_no_encoder_pos() -> None:
    sim = ZaberSimulator(VirtualClock(), homed=True, has_encoder=False)
    assert _data(sim, b"/1 1 get encoder.pos") == "RJ BADCOMMAND"
    assert _data(sim, b"/1 1 get pos") == "0"


def test_read_only_settings_refuse_set_and_writable_ones_take_effect() -> None:
    sim = ZaberSimulator(VirtualClock(), homed=True)
    for name, writable in {**DEVICE_SETTINGS, **AXIS_SETTINGS}.items():
        if not writable:
            axis = 0 if name in DEVICE_SETTINGS else 1
            assert _data(sim, f"/1 {axis} set {name} 1".encode()) == "RJ BADCOMMAND", name
    assert _data(sim, b"/1 1 set comm.alert 1") == "RJ DEVICEONLY"
    assert _data(sim, b"/1 0 set comm.alert 2") == "RJ BADDATA"
    assert _data(sim, b"/1 1 set accel 100") == "0"
    assert sim.motion.accel_deg_s2 == pytest.approx(
        100 / ACCEL_UNITS_PER_STEP_S2 * DEFAULT_DEG_PER_STEP)
    assert _data(sim, b"/1 1 get accel") == "100"
    assert _data(sim, b"/1 0 set maxspeed 50000") == "0"  # axis 0: every axis
    assert _data(sim, b"/1 1 get maxspeed") == "50000"
    assert _data(sim, b"/1 1 set accel -1") == "RJ BADDATA"


def test_comm_checksum_makes_every_reply_carry_an_lrc() -> None:
    sim = ZaberSimulator(VirtualClock(), homed=True)
    assert not parse_line(_ask(sim, b"/1 0 get deviceid")[0]).checksummed
    assert _data(sim, b"/1 0 set comm.checksum 1") == "0"
    assert parse_line(_ask(sim, b"/1 0 get deviceid")[0]).checksummed
    assert _data(sim, b"/1 0 get comm.checksum") == "1"


def test_comm_alert_turns_the_end_of_move_alert_on() -> None:
    clock = VirtualClock()
    sim = ZaberSimulator(clock, homed=True, settle_s=0.0)
    _ask(sim, b"/1 0 set comm.alert 1")
    _ask(sim, b"/1 1 move rel 1000")
    clock.advance(5.0)
    assert _ask(sim, b"/1 1")[0] == b"!01 1 IDLE --\r\n"


def test_multi_get_answers_in_order_with_na_for_a_missing_setting() -> None:
    sim = ZaberSimulator(VirtualClock(), homed=True, has_encoder=False)
    speed = round(30.0 / DEFAULT_DEG_PER_STEP * SPEED_UNITS_PER_STEP_S)
    assert _data(sim, b"/1 1 get pos maxspeed resolution") == f"0 {speed} 64"
    assert _data(sim, b"/1 1 get pos encoder.pos") == "0 NA"
    assert _data(sim, b"/1 0 get 1 maxspeed pos") == f"{speed} 0"  # the axis selector
    assert _data(sim, b"/1 0 get 2 pos") == "NA"  # no axis 2
    assert _data(sim, b"/1 1 get 1 pos") == "RJ BADDATA"
    too_many = " ".join(["pos"] * (GET_SETTINGS_MAX + 1))
    assert _data(sim, f"/1 1 get {too_many}".encode()) == "RJ BADDATA"


def test_system_current_is_higher_while_the_motor_turns() -> None:
    clock = VirtualClock()
    sim = ZaberSimulator(clock, homed=True)
    idle = float(_data(sim, b"/1 0 get system.current"))
    _ask(sim, b"/1 1 move abs 100000")
    clock.advance(0.5)
    assert float(_data(sim, b"/1 0 get system.current")) > idle > 0


def test_move_vel_runs_at_its_speed_to_the_limit_and_keeps_maxspeed() -> None:
    clock = VirtualClock()
    sim = ZaberSimulator(clock, homed=True, accel_deg_s2=None, settle_s=0.0)
    maxspeed = _data(sim, b"/1 1 get maxspeed")
    vel = 16384  # 10000 microsteps/s
    assert _ask(sim, f"/1 1 move vel {vel}".encode()) == [b"@01 1 OK BUSY -- 0\r\n"]
    clock.advance(1.0)
    assert sim.counter_steps() == pytest.approx(vel / SPEED_UNITS_PER_STEP_S, abs=1)
    assert _data(sim, b"/1 1 get maxspeed") == maxspeed  # the velocity is not the setting
    clock.advance(1000.0)
    assert sim.counter_steps() == round(180 / DEFAULT_DEG_PER_STEP)  # stops at limit.max
    assert sim.flags() == frozenset()  # a software limit ends it normally [M]
    _ask(sim, b"/1 1 move vel -16384")
    clock.advance(0.5)
    assert _ask(sim, b"/1 1 stop") == [b"@01 1 OK IDLE NI 0\r\n"]
    assert sim.flags() == frozenset({"NI"})


def test_move_vel_zero_stops_without_an_interruption_notice() -> None:
    clock = VirtualClock()
    sim = ZaberSimulator(clock, homed=True)
    _ask(sim, b"/1 1 move vel 20000")
    clock.advance(1.0)
    assert _ask(sim, b"/1 1 move vel 0")[0].startswith(b"@01 1 OK BUSY -- ")
    clock.advance(5.0)
    assert not sim.motion.state().busy and sim.flags() == frozenset()
    assert _data(sim, b"/1 1 move vel 99999999999") == "RJ BADDATA"


def test_move_vel_before_homing_is_refused_like_every_move() -> None:
    sim = ZaberSimulator(VirtualClock())
    assert _data(sim, b"/1 1 move vel 1000") == "RJ BADDATA"


def test_codec_id_text_round_trips_and_is_checked() -> None:
    assert parse_command(b"/1 0 01 get pos").id_text == "01"
    assert parse_command(b"/1 0 01 get pos") == parse_command(b"/1 0 1 get pos")
    line = encode_line(Response(1, 0, 1, False, False, None, "5", id_text="01"))
    assert line == b"@01 0 01 OK IDLE -- 5\r\n"
    assert parse_line(line).id_text == "01"  # type: ignore[union-attr]
    with pytest.raises(ValueError, match="id_text"):
        encode_line(Response(1, 0, 1, False, False, None, "5", id_text="02"))
