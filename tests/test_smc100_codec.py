"""SMC100 codec: the tables against the manual, examples, and hypothesis round trips / fuzzing."""

from __future__ import annotations

import contextlib
import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from drivers import smc100_codec as codec
from drivers.errors import ProtocolError
from drivers.smc100_codec import PositionerError, StateKind

# --- the tables, transcribed from the manual (TS and TE command pages) -------------------------

MANUAL_STATES = {
    "0A": StateKind.NOT_REFERENCED, "0B": StateKind.NOT_REFERENCED,
    "0C": StateKind.NOT_REFERENCED, "0D": StateKind.NOT_REFERENCED,
    "0E": StateKind.NOT_REFERENCED, "0F": StateKind.NOT_REFERENCED,
    "10": StateKind.NOT_REFERENCED, "11": StateKind.NOT_REFERENCED,
    "14": StateKind.CONFIGURATION,
    "1E": StateKind.HOMING, "1F": StateKind.HOMING,
    "28": StateKind.MOVING,
    "32": StateKind.READY, "33": StateKind.READY, "34": StateKind.READY, "35": StateKind.READY,
    "3C": StateKind.DISABLE, "3D": StateKind.DISABLE, "3E": StateKind.DISABLE,
    "46": StateKind.JOGGING, "47": StateKind.JOGGING,
}


def test_state_table_is_the_manuals() -> None:
    assert {s.hex: s.kind for s in codec.STATES.values()} == MANUAL_STATES
    for code, state in codec.STATES.items():
        assert state.code == code
        assert state.description.startswith(state.kind.value)


def test_ready_from_moving_is_ready_not_disabled() -> None:
    # pySMC100 lists 33 among its "disabled" states; the manual says READY from MOVING.
    state = codec.STATES[0x33]
    assert state.kind is StateKind.READY
    assert state.description == "READY from MOVING"
    assert state.referenced
    disabled = {s.hex for s in codec.STATES.values() if s.kind is StateKind.DISABLE}
    assert disabled == {"3C", "3D", "3E"}
    ready = {s.hex for s in codec.STATES.values() if s.kind is StateKind.READY}
    assert ready == {"32", "33", "34", "35"}


def test_referenced_states() -> None:
    for state in codec.STATES.values():
        expected = state.kind in (StateKind.READY, StateKind.MOVING, StateKind.DISABLE,
                                  StateKind.JOGGING)
        assert state.referenced is expected, state


def test_named_state_codes_match_the_table() -> None:
    assert codec.STATES[codec.READY_FROM_HOMING].description == "READY from HOMING"
    assert codec.STATES[codec.READY_FROM_MOVING].description == "READY from MOVING"
    assert codec.STATES[codec.READY_FROM_DISABLE].description == "READY from DISABLE"
    assert codec.STATES[codec.DISABLE_FROM_READY].description == "DISABLE from READY"
    assert codec.STATES[codec.DISABLE_FROM_MOVING].description == "DISABLE from MOVING"
    assert codec.STATES[codec.NOT_REFERENCED_FROM_RESET].description == \
        "NOT REFERENCED from reset"
    assert codec.STATES[codec.HOMING_RS232].kind is StateKind.HOMING
    assert codec.STATES[codec.MOVING].kind is StateKind.MOVING
    assert codec.STATES[codec.CONFIGURATION].kind is StateKind.CONFIGURATION


def test_error_bits_low_to_high_as_in_the_manual() -> None:
    order = [PositionerError.NEG_END_OF_RUN, PositionerError.POS_END_OF_RUN,
             PositionerError.PEAK_CURRENT_LIMIT, PositionerError.RMS_CURRENT_LIMIT,
             PositionerError.SHORT_CIRCUIT, PositionerError.FOLLOWING_ERROR,
             PositionerError.HOMING_TIMEOUT, PositionerError.WRONG_ESP_STAGE,
             PositionerError.DC_VOLTAGE_LOW, PositionerError.OUTPUT_POWER_EXCEEDED]
    assert [int(b) for b in order] == [1 << i for i in range(10)]
    assert codec.describe_errors(PositionerError.FOLLOWING_ERROR) == "following error"
    both = PositionerError.NEG_END_OF_RUN | PositionerError.FOLLOWING_ERROR
    assert codec.describe_errors(both) == "negative end of run, following error"
    assert codec.describe_errors(PositionerError(0)) == "none"


def test_te_codes_as_in_the_manual() -> None:
    assert set(codec.COMMAND_ERRORS) == set("@ABCDEFGHIJKLMNSUVWX")
    assert codec.COMMAND_ERRORS["G"] == "displacement out of limits"
    assert codec.COMMAND_ERRORS["H"] == "command not allowed in NOT REFERENCED state"
    assert codec.COMMAND_ERRORS["M"] == "command not allowed in MOVING state"
    assert codec.CommandError("@").ok
    assert not codec.CommandError("G").ok
    assert codec.NOT_ALLOWED_IN[StateKind.NOT_REFERENCED] == "H"
    assert codec.NOT_ALLOWED_IN[StateKind.READY] == "K"


# --- examples ----------------------------------------------------------------------------------


def test_encode_examples() -> None:
    assert codec.encode_command(1, "PA", 45.5) == b"1PA45.5\r\n"
    assert codec.encode_command(1, "pa", -0.0) == b"1PA0\r\n"
    assert codec.encode_command(12, "TS") == b"12TS\r\n"
    assert codec.encode_command(1, "SL", "?") == b"1SL?\r\n"
    assert codec.encode_command(None, "ST") == b"ST\r\n"
    assert codec.encode_command(3, "PA", 1e-7) == b"3PA0\r\n"
    assert codec.encode_command(3, "PA", 123456789.125) == b"3PA123456789.125\r\n"
    assert codec.encode_command(1, "MM", 1) == b"1MM1\r\n"


@pytest.mark.parametrize("bad", [
    {"address": 0, "command": "TS"}, {"address": 32, "command": "TS"},
    {"address": 1, "command": "T"}, {"address": 1, "command": "T1"},
    {"address": 1, "command": "PA", "argument": math.nan},
    {"address": 1, "command": "PA", "argument": math.inf},
    {"address": 1, "command": "PA", "argument": 1e12},
    {"address": 1, "command": "PA", "argument": "1\r\n2PA3"},
    {"address": 1, "command": "MM", "argument": True},
])
def test_encode_rejects(bad: dict[str, object]) -> None:
    with pytest.raises(ValueError):
        codec.encode_command(**bad)  # type: ignore[arg-type]


def test_parse_reply_examples() -> None:
    assert codec.parse_reply(b"1TP12.5\r\n", 1, "TP") == "12.5"
    assert codec.parse_reply(b"1VE SMC_CC - x\r\n", 1, "VE") == "SMC_CC - x"
    assert codec.parse_reply(b"12TS000033\r\n", 12, "TS") == "000033"
    assert codec.parse_reply(b"1tp5\r\n", 1, "TP") == "5"


@pytest.mark.parametrize(("raw", "needle"), [
    (b"1TP12.5", "no CRLF"),
    (b"1TP12.5\r", "no CRLF"),
    (b"2TP12.5\r\n", "address 2"),
    (b"11TP12.5\r\n", "address 11"),
    (b"1TS000033\r\n", "echoes TS"),
    (b"1TP1\xff2\r\n", "non-printable"),
    (b"1TP1\r2\r\n", "non-printable"),
    (b"TP12\r\n", "not nnAAvalue"),
    (b"\r\n", "not nnAAvalue"),
])
def test_parse_reply_rejects(raw: bytes, needle: str) -> None:
    with pytest.raises(ProtocolError, match=needle) as info:
        codec.parse_reply(raw, 1, "TP", device="dev")
    assert info.value.device == "dev"


def test_parse_ts_examples() -> None:
    ts = codec.parse_ts("000033")
    assert ts.errors == PositionerError(0)
    assert ts.state.description == "READY from MOVING"
    ts = codec.parse_ts("00203d")
    assert ts.errors == PositionerError.FOLLOWING_ERROR
    assert ts.state.description == "DISABLE from MOVING"
    assert "following error" in str(ts)
    for bad in ("00003", "0000333", "000036", "000012", "040033", "00G033", ""):
        with pytest.raises(ProtocolError):
            codec.parse_ts(bad)


def test_parse_te_and_floats() -> None:
    assert codec.parse_te("@").ok
    assert codec.parse_te("g").code == "G"
    for bad in ("", "@@", "Z", "#", "1"):
        with pytest.raises(ProtocolError):
            codec.parse_te(bad)
    assert codec.parse_float("-12.5") == -12.5
    assert codec.parse_float("1E3") == 1000.0
    assert codec.parse_float(".5") == 0.5
    for bad in ("", "nan", "inf", "1.2.3", "--1", "1e999", "0x10", "1 2"):
        with pytest.raises(ProtocolError):
            codec.parse_float(bad)


def test_parse_version() -> None:
    assert codec.parse_version("SMC_CC - Controller-driver version  3. 1. 2") == \
        ("SMC_CC", "3.1.2")
    assert codec.parse_version("SMC100PP") == ("SMC100PP", "")


def test_parse_command_reads_like_the_controller() -> None:
    assert codec.parse_command(b" 1 pa 12.5 ") == codec.ParsedCommand(1, "PA", "12.5")
    assert codec.parse_command(b"1sl?") == codec.ParsedCommand(1, "SL", "?")
    assert codec.parse_command(b"1sl?").query
    assert codec.parse_command(b"ST") == codec.ParsedCommand(None, "ST", "")
    assert codec.parse_command(b"1.5PA3").error == "A"
    assert codec.parse_command(b"40TS").error == "B"
    assert codec.parse_command(b"0TS").error == "B"
    assert codec.parse_command(b"").error == "A"
    assert codec.parse_command(b"1T").error == "A"
    assert codec.parse_command(b"\xff1TS").error == "A"
    assert codec.parse_argument("12.5") == 12.5
    assert codec.parse_argument("") is None
    assert codec.parse_argument("?") is None


# --- properties --------------------------------------------------------------------------------

addresses = st.integers(codec.MIN_ADDRESS, codec.MAX_ADDRESS)
commands = st.sampled_from(["PA", "PR", "SL", "SR", "VA", "AC", "TP", "TS", "TE", "OR", "MM"])
values = st.floats(min_value=-1e11, max_value=1e11, allow_nan=False, allow_infinity=False)
printable = st.text(st.characters(min_codepoint=0x20, max_codepoint=0x7E), max_size=40)


@given(addresses, commands, values)
def test_command_round_trip(address: int, command: str, value: float) -> None:
    line = codec.encode_command(address, command, value)
    assert line.endswith(b"\r\n")
    parsed = codec.parse_command(line[:-2])
    assert "E" not in parsed.argument  # no exponent notation on the wire
    assert (parsed.address, parsed.command, parsed.error) == (address, command, "@")
    assert codec.parse_argument(parsed.argument) == float(f"{value:.6f}")


@given(addresses, commands, printable)
def test_reply_round_trip(address: int, command: str, value: str) -> None:
    raw = codec.format_reply(address, command, value)
    assert codec.parse_reply(raw, address, command) == value.strip(" ")


@given(st.integers(0, 0x3FF), st.sampled_from(sorted(codec.STATES)))
def test_ts_round_trip(bits: int, code: int) -> None:
    ts = codec.parse_ts(codec.format_ts(bits, code))
    assert int(ts.errors) == bits
    assert ts.state is codec.STATES[code]


@given(values)
def test_float_round_trip(value: float) -> None:
    assert codec.parse_float(codec.format_float(value)) == float(f"{value:.6f}") + 0.0


@given(st.binary(max_size=40), addresses, commands)
def test_fuzzed_replies_parse_or_raise_protocol_error(raw: bytes, address: int,
                                                      command: str) -> None:
    try:
        value = codec.parse_reply(raw, address, command)
    except ProtocolError:
        return
    assert raw.endswith(b"\r\n")
    assert raw.upper().startswith(f"{address}{command}".encode())
    assert isinstance(value, str)


@given(st.binary(max_size=12))
def test_fuzzed_ts_replies(tail: bytes) -> None:
    # Keep the echo valid so the fuzz reaches the value parsers.
    raw = b"1TS" + tail + b"\r\n"
    try:
        ts = codec.parse_ts(codec.parse_reply(raw, 1, "TS"))
    except ProtocolError:
        return
    assert ts.state.code in codec.STATES
    assert int(ts.errors) & ~0x3FF == 0


@given(printable)
def test_fuzzed_values(value: str) -> None:
    for parse in (codec.parse_ts, codec.parse_te):
        with contextlib.suppress(ProtocolError):
            parse(value)
    try:
        number = codec.parse_float(value)
    except ProtocolError:
        return
    assert math.isfinite(number)


@given(st.binary(max_size=30))
def test_parse_command_never_raises(line: bytes) -> None:
    parsed = codec.parse_command(line)
    assert parsed.error in codec.COMMAND_ERRORS
    if parsed.error == "@":
        assert len(parsed.command) == 2 and parsed.command.isupper()
