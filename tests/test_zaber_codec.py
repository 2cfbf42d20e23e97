"""The Zaber ASCII codec: LRC vectors, the grammar, round trips, and garbage → ProtocolError."""

from __future__ import annotations

import contextlib

import pytest
from hypothesis import given
from hypothesis import strategies as st

from drivers.base import VirtualClock
from drivers.errors import ProtocolError
from drivers.sim.zaber_sim import ZaberSimulator
from drivers.zaber_codec import (
    FLAG_DESCRIPTIONS,
    Alert,
    Command,
    Info,
    Response,
    describe_flag,
    encode_command,
    encode_line,
    format_warnings,
    highest_flag,
    is_fault,
    lrc,
    parse_command,
    parse_line,
    parse_warnings,
)

# -- LRC and command encoding ----------------------------------------------------------------


@pytest.mark.parametrize(("line", "payload"), [
    # zproto's test vectors, re-checked in reference/hardware.md §1.2
    (b"/1:CF", b"1"), (b"/0 1:7F", b"0 1"), (b"/2 0 5 get maxspeed:52", b"2 0 5 get maxspeed"),
])
def test_lrc_vectors(line: bytes, payload: bytes) -> None:
    assert f"{lrc(payload):02X}".encode() == line.rsplit(b":", 1)[1]
    parse_command(line)  # a device accepts it: the LRC verifies


def test_encode_command_matches_the_vector() -> None:
    assert encode_command(2, 0, "get maxspeed", message_id=5) == b"/2 0 5 get maxspeed:52\n"
    assert encode_command(1, 1, checksum=False) == b"/1 1\n"
    assert encode_command(1, 1, "home", message_id=0, checksum=False) == b"/1 1 0 home\n"


def test_lrc_sums_to_zero_with_the_payload() -> None:
    for payload in (b"", b"1", b"01 1 OK IDLE -- 0", bytes(range(32, 127))):
        assert (sum(payload) + lrc(payload)) & 0xFF == 0


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"device": 100, "axis": 1}, "device"), ({"device": 1, "axis": 10}, "axis"),
    ({"device": 1, "axis": 1, "message_id": 100}, "message id"),
    ({"device": 1, "axis": 1, "data": "get pos:12"}, "data"),
    ({"device": 1, "axis": 1, "data": "get\npos"}, "data"),
    ({"device": 1, "axis": 1, "data": " get pos"}, "data"),
])
def test_encode_command_refuses_bad_arguments(kwargs: dict[str, object], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        encode_command(**kwargs)  # type: ignore[arg-type]


# -- parsing commands (the simulator's side) -------------------------------------------------


@pytest.mark.parametrize(("line", "want"), [
    (b"/", Command(0, 0, None, "")),
    (b"/\r\n", Command(0, 0, None, "")),
    (b"/1", Command(1, 0, None, "")),
    (b"/1 2", Command(1, 2, None, "")),
    (b"/1 2 3", Command(1, 2, 3, "")),
    (b"/1 2 3 hi", Command(1, 2, 3, "hi")),
    (b"/1 2 hi", Command(1, 2, None, "hi")),
    (b"/1hi", Command(0, 0, None, "1hi")),
    (b"/1 2hi", Command(1, 0, None, "2hi")),
    (b"/1 2 3hi", Command(1, 2, None, "3hi")),
    (b"/1  2\t3hi", Command(1, 2, None, "3hi")),
    (b"/1 1 100 get pos", Command(1, 1, None, "100 get pos")),
    (b"/OK IDLE --", Command(0, 0, None, "OK IDLE --")),
    (b"/1 0 1:2E", Command(1, 0, 1, "", 0x2E)),
])
def test_parse_command_grammar(line: bytes, want: Command) -> None:
    if want.checksum is not None:
        assert lrc(b"1 0 1") == want.checksum
    assert parse_command(line) == want


@pytest.mark.parametrize("line", [b"1 1 get pos", b"", b"@01 1 OK IDLE -- 0", b"/1:CE",
                                  b"/1:C", b"/1:ZZ", b"/1 1 get pos\xff"])
def test_parse_command_rejects_non_commands_and_bad_lrc(line: bytes) -> None:
    with pytest.raises(ProtocolError):
        parse_command(line)


# -- parsing device lines --------------------------------------------------------------------


def test_parse_reply_fields() -> None:
    r = parse_line(b"@01 1 OK IDLE -- 0\r\n")
    assert r == Response(1, 1, None, rejected=False, busy=False, warning=None, data="0")
    assert isinstance(r, Response) and r.ok
    body = b"02 1 42 RJ BUSY WR BADDATA"
    raw = b"@" + body + f":{lrc(body):02X}\r\n".encode()
    r = parse_line(raw)
    assert r == Response(2, 1, 42, rejected=True, busy=True, warning="WR", data="BADDATA",
                         checksummed=True)
    assert encode_line(r) == raw


def test_parse_reply_with_continuation_marker() -> None:
    body = b"01 2 3 OK BUSY WR 0.123 1.234 NA\\"
    r = parse_line(b"@" + body + f":{lrc(body):02X}\r\n".encode())
    assert isinstance(r, Response) and r.continued and r.data == "0.123 1.234 NA"
    assert r.message_id == 3 and r.warning == "WR" and r.busy


def test_parse_info_and_alert() -> None:
    assert parse_line(b"#01 1 12 some info text\r\n") == Info(1, 1, 12, "some info text")
    assert parse_line(b"#01 2\r\n") == Info(1, 2, None, "")
    assert parse_line(b"#01 2 info message \r\n") == Info(1, 2, None, "info message")
    assert parse_line(b"#01 2 cont more\\\r\n") == Info(1, 2, None, "cont more",
                                                         continued=True)
    assert parse_line(b"!01 1 IDLE --\r\n") == Alert(1, 1, busy=False, warning=None)
    assert parse_line(b"!02 1 BUSY FS 12\r\n") == Alert(2, 1, busy=True, warning="FS",
                                                        data="12")


@pytest.mark.parametrize("line", [
    b"", b"\r\n", b"hello\r\n", b"@OK IDLE --\r\n", b"@01 1 OK IDLE\r\n",
    b"@01 1 OK RUNNING -- 0\r\n", b"@01 1 MAYBE IDLE -- 0\r\n", b"@1 1 OK IDLE -- 0\r\n",
    b"@01 1 OK IDLE -- 0:00\r\n", b"@01 1 OK IDLE -- 0:3\r\n", b"@01 1 OK IDLE -- 0:XY\r\n",
    b"@01 1 OK IDLE -- 0:3D:3D\r\n", b"@01 1 OK IDLE -- \xb00\r\n", b"@01 1 OK IDLE -- 0\x00\r\n",
    b"@01 1 123 OK IDLE -- 0\r\n", b"@01 1 OK IDLE W 0\r\n", b"@01 1 OK IDLE wr 0\r\n",
    b"!01 1 IDLE -- x\\\r\n", b"#\r\n", b"!\r\n", b"/1 1\r\n",
])
def test_garbage_is_a_protocol_error(line: bytes) -> None:
    with pytest.raises(ProtocolError):
        parse_line(line)


def test_partial_line_without_terminator_still_parses_as_text() -> None:
    # The codec does not decide about terminators; the driver checks read_until's result.
    assert isinstance(parse_line(b"@01 1 OK IDLE -- 0"), Response)


# -- flags and warnings -----------------------------------------------------------------------


def test_flag_priority_faults_then_warnings_then_notices() -> None:
    assert highest_flag({"NI", "WR", "FS"}) == "FS"
    assert highest_flag({"NI", "WR"}) == "WR"
    assert highest_flag({"NI"}) == "NI"
    assert highest_flag(set()) is None
    assert highest_flag({"FF", "FS"}) == "FF"  # FF critical system error ranks first
    assert highest_flag({"NX", "WX"}) == "WX"  # unknown flags rank by class
    assert is_fault("FQ") and not is_fault("WR") and not is_fault(None)
    assert describe_flag("FS") == "FS (stalled and stopped)" and describe_flag("XY") == "XY"
    assert list(FLAG_DESCRIPTIONS)[:2] == ["FF", "FN"]


def test_warnings_data() -> None:
    assert format_warnings(set()) == "00"
    assert format_warnings({"NI", "FS", "WR"}) == "03 FS WR NI"
    assert parse_warnings("03 FS WR NI") == {"FS", "WR", "NI"}
    assert parse_warnings("00") == frozenset()
    for bad in ("", "x", "02 FS", "01 FS WR", "01 --", "01 fs"):
        with pytest.raises(ProtocolError):
            parse_warnings(bad)


# -- properties -------------------------------------------------------------------------------

_token = st.text(st.characters(min_codepoint=0x21, max_codepoint=0x7E,
                               blacklist_characters=":\\"), min_size=1, max_size=8)
_data = st.lists(_token, max_size=5).map(" ".join)
_flag = st.one_of(st.none(), st.sampled_from(sorted(FLAG_DESCRIPTIONS)))
_ids = st.one_of(st.none(), st.integers(0, 99))


@st.composite
def _responses(draw: st.DrawFn) -> Response:
    return Response(device=draw(st.integers(1, 99)), axis=draw(st.integers(0, 9)),
                    message_id=draw(_ids), rejected=draw(st.booleans()),
                    busy=draw(st.booleans()), warning=draw(_flag), data=draw(_data),
                    continued=draw(st.booleans()), checksummed=draw(st.booleans()))


@st.composite
def _infos(draw: st.DrawFn) -> Info:
    message_id = draw(_ids)
    data = draw(_data)
    if message_id is None and data.split(" ")[0].isdigit() and len(data.split(" ")[0]) <= 2:
        data = "x" + data  # a leading 1-2 digit token would read as the id (grammar ambiguity)
    return Info(device=draw(st.integers(1, 99)), axis=draw(st.integers(0, 9)),
                message_id=message_id, data=data, continued=draw(st.booleans()),
                checksummed=draw(st.booleans()))


@st.composite
def _alerts(draw: st.DrawFn) -> Alert:
    return Alert(device=draw(st.integers(1, 99)), axis=draw(st.integers(0, 9)),
                 busy=draw(st.booleans()), warning=draw(_flag), data=draw(_data),
                 checksummed=draw(st.booleans()))


_messages = st.one_of(_responses(), _infos(), _alerts())


@given(_messages)
def test_device_lines_round_trip(message: Response | Info | Alert) -> None:
    raw = encode_line(message)
    assert raw.endswith(b"\r\n")
    assert parse_line(raw) == message
    assert parse_line(raw.rstrip(b"\r\n")) == message


@given(st.integers(0, 99), st.integers(0, 9), _ids, _data)
def test_commands_round_trip(device: int, axis: int, message_id: int | None, data: str) -> None:
    raw = encode_command(device, axis, data, message_id=message_id)
    cmd = parse_command(raw)
    assert (cmd.device, cmd.axis, cmd.data) == (device, axis, data)
    if message_id is not None:
        assert cmd.message_id == message_id
    assert cmd.checksum == lrc(raw[1:-4])


@given(st.binary(max_size=80))
def test_fuzzed_bytes_raise_only_protocol_errors(raw: bytes) -> None:
    for parse in (parse_line, parse_command):
        with contextlib.suppress(ProtocolError):
            parse(raw)


@given(st.sampled_from(b"@#!/").map(lambda b: bytes([b])),
       st.text(st.sampled_from("0123456789 OKRJIDLEBUSY-FSWRNI:\\#@AF\r\n\t"), max_size=40))
def test_near_valid_lines_raise_only_protocol_errors(lead: bytes, rest: str) -> None:
    raw = lead + rest.encode()
    for parse in (parse_line, parse_command):
        with contextlib.suppress(ProtocolError):
            parse(raw)


@given(_responses().filter(lambda r: r.checksummed), st.data())
def test_a_flipped_bit_never_passes_as_a_checksummed_line(message: Response,
                                                          data: st.DataObject) -> None:
    raw = encode_line(message)
    body_len = len(raw) - 2
    i = data.draw(st.integers(1, body_len - 1), label="byte")  # the lead byte is not covered
    bit = data.draw(st.integers(0, 7), label="bit")
    flipped = raw[:i] + bytes([raw[i] ^ (1 << bit)]) + raw[i + 1:]
    try:
        got = parse_line(flipped)
    except ProtocolError:
        return
    # Only a flip of the ':' itself can hide the LRC; the driver then refuses the line for
    # lacking the required checksum.
    assert not got.checksummed


_sim_commands = st.sampled_from([
    "", "get pos", "get maxspeed", "get limit.min", "get limit.max", "get deviceid",
    "get system.serial", "get version", "home", "move abs 1000", "move abs -5000",
    "move rel 200", "move min", "stop", "estop", "warnings", "warnings clear", "set maxspeed 1000",
    "set limit.max 99999999", "bogus", "move abs x", "get nothing",
])


@given(st.lists(st.tuples(st.integers(0, 2), _ids, _sim_commands, st.booleans(),
                          st.floats(0, 2)), max_size=25))
def test_simulator_replies_parse_and_echo_the_command(
        script: list[tuple[int, int | None, str, bool, float]]) -> None:
    clock = VirtualClock()
    sim = ZaberSimulator(clock, power_on_deg=3.0)
    for axis, message_id, data, checksum, dt in script:
        clock.advance(dt)
        replies = sim.handle_line(encode_command(1, axis, data, message_id=message_id,
                                                 checksum=checksum))
        assert len(replies) == 1
        got = parse_line(replies[0].data)
        assert isinstance(got, Response)
        assert (got.device, got.axis, got.message_id) == (1, axis, message_id)
        assert got.checksummed == checksum
        assert encode_line(got) == replies[0].data
        if axis == 2:
            assert got.rejected and got.data == "BADAXIS"
