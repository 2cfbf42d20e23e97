"""Zaber ASCII protocol codec: pure encode/parse of command and reply lines, no I/O.

Grammar (reference/hardware.md §1.2)::

    command := '/' [dev [' ' axis [' ' id]]] [' ' data] [':' LRC2] ('\\r' | '\\n' | '\\r\\n')
    reply   := '@' dd ' ' axis [' ' id] ' ' (OK|RJ) ' ' (IDLE|BUSY) ' ' WARN [' ' data] [':' LRC2]
    info    := '#' dd ' ' axis [' ' id] [' ' data] [':' LRC2]
    alert   := '!' dd ' ' axis ' ' (IDLE|BUSY) ' ' WARN [' ' data] [':' LRC2]

Device lines end in CRLF. The LRC is the two's complement of the byte sum (mod 256) of the
text between the leading ``/``, ``@``, ``#`` or ``!`` and the ``:``; a data field that ends in
``\\`` marks a packet continued on further lines.

Every malformed line raises :class:`drivers.errors.ProtocolError`, never anything else, so a
fuzzer can hammer :func:`parse_line` and the driver can treat every parse failure alike.
Programming errors in arguments to the encoders raise :class:`ValueError`.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field

from drivers.errors import ProtocolError

#: Warning flags in priority order (the reply's WARN field shows the first active one):
#: faults ``F*``, then warnings ``W*``, then notices ``N*`` (Zaber's ``WarningFlags`` class).
FLAG_DESCRIPTIONS: Mapping[str, str] = {
    "FF": "critical system error",
    "FN": "peripheral not supported",
    "FZ": "peripheral inactive",
    "FH": "hardware emergency stop",
    "FV": "over- or under-voltage",
    "FO": "driver disabled",
    "FC": "current inrush error",
    "FM": "motor temperature error",
    "FD": "driver disabled",
    "FQ": "encoder error",
    "FI": "index error",
    "FA": "analog encoder sync error",
    "FR": "overdrive limit exceeded",
    "FS": "stalled and stopped",
    "FB": "stream bounds error",
    "FP": "interpolated path deviation",
    "FE": "limit error",
    "FT": "excessive twist",
    "WL": "unexpected limit trigger",
    "WV": "voltage out of range",
    "WT": "controller temperature high",
    "WS": "stalled with recovery",
    "WM": "displaced when stationary",
    "WP": "invalid calibration type",
    "WR": "no reference position",
    "WH": "device not homed",
    "NC": "manual control",
    "NI": "movement interrupted",
    "ND": "stream discontinuity",
    "NR": "value rounded",
    "NT": "value truncated",
    "NU": "setting update pending",
    "NJ": "joystick calibrating",
    "NB": "firmware update mode",
}
_PRIORITY = {flag: i for i, flag in enumerate(FLAG_DESCRIPTIONS)}

#: Reject reasons seen in the sources (BADCOMMAND [R]; the rest [M], check on the firmware).
REJECT_REASONS = frozenset({
    "AGAIN", "BADAXIS", "BADCOMMAND", "BADDATA", "BADMESSAGEID", "DEVICEONLY", "FULL",
    "LOCKSTEP", "NOACCESS", "PARKED", "STATUSBUSY",
})

MAX_DEVICE = 99
MAX_AXIS = 9
MAX_MESSAGE_ID = 99

_DEVICE_NAME = "zaber-ascii"
_DATA_RE = re.compile(r"[!-~]+(?: [!-~]+)*")  # printable tokens, single-space separated
_FLAG_RE = re.compile(r"--|[A-Z]{2}")
_REPLY_RE = re.compile(
    r"(?P<dev>\d{2}) (?P<axis>\d)(?: (?P<id>\d{1,2}))? (?P<flag>OK|RJ) (?P<status>IDLE|BUSY)"
    r" (?P<warn>--|[A-Z]{2})(?: (?P<data>[!-~]+(?: [!-~]+)*))?")
_INFO_RE = re.compile(
    r"(?P<dev>\d{2}) (?P<axis>\d)(?: (?P<id>\d{1,2})(?= |$))?(?: (?P<data>[!-~]+(?: [!-~]+)*))?")
_ALERT_RE = re.compile(
    r"(?P<dev>\d{2}) (?P<axis>\d) (?P<status>IDLE|BUSY) (?P<warn>--|[A-Z]{2})"
    r"(?: (?P<data>[!-~]+(?: [!-~]+)*))?")


def lrc(payload: bytes) -> int:
    """Zaber's longitudinal redundancy check of ``payload`` (the text between the leading
    ``/``/``@``/``#``/``!`` and the ``:``): two's complement of the byte sum, mod 256."""
    return (((sum(payload) & 0xFF) ^ 0xFF) + 1) & 0xFF


def flag_priority(flag: str) -> int:
    """Sort key of a warning flag: lower is more severe; unknown flags rank by their class."""
    if flag in _PRIORITY:
        return _PRIORITY[flag]
    return len(_PRIORITY) + {"F": 0, "W": 1, "N": 2}.get(flag[:1], 3)


def highest_flag(flags: Iterable[str]) -> str | None:
    """The flag a reply's WARN field shows for the active set ``flags`` (None for none)."""
    ordered = sorted(flags, key=flag_priority)
    return ordered[0] if ordered else None


def is_fault(flag: str | None) -> bool:
    """True for fault flags (``F*``): the device stopped, or cannot be trusted to move."""
    return flag is not None and flag.startswith("F")


def describe_flag(flag: str) -> str:
    """``'FS (stalled and stopped)'``; unknown flags are named as they are."""
    text = FLAG_DESCRIPTIONS.get(flag)
    return f"{flag} ({text})" if text else flag


@dataclass(frozen=True)
class Command:
    """A command line as the device sees it. ``device`` 0 addresses every device on the chain
    and ``axis`` 0 the whole device; ``checksum`` is the LRC the line carried (None: none);
    ``id_text`` is the message id as written (``'01'`` for ``/1 0 01 get pos``), which the
    reply echoes (left out of comparisons: ``01`` and ``1`` are the same id)."""

    device: int
    axis: int
    message_id: int | None
    data: str
    checksum: int | None = None
    id_text: str | None = field(default=None, compare=False)


@dataclass(frozen=True)
class Response:
    """An ``@`` reply. ``warning`` is the highest-priority active flag (None for ``--``);
    ``data`` is ``'0'`` for nothing, the reject reason for RJ, the value(s) otherwise;
    ``continued`` marks a packet whose data continues on ``#`` lines; ``id_text`` is the id
    as written (None: ``str(message_id)``), so that a device echoes a zero-padded id as it
    was sent (left out of comparisons)."""

    device: int
    axis: int
    message_id: int | None
    rejected: bool
    busy: bool
    warning: str | None
    data: str
    continued: bool = False
    checksummed: bool = False
    id_text: str | None = field(default=None, compare=False)

    @property
    def ok(self) -> bool:
        return not self.rejected


@dataclass(frozen=True)
class Info:
    """A ``#`` info line following a reply. A first data token of one or two digits is read
    as the message id (the grammar is ambiguous there; Zaber adds the id when the command had
    one). ``id_text`` as for :class:`Response`."""

    device: int
    axis: int
    message_id: int | None
    data: str
    continued: bool = False
    checksummed: bool = False
    id_text: str | None = field(default=None, compare=False)


@dataclass(frozen=True)
class Alert:
    """A ``!`` unsolicited alert (``comm.alert 1``), e.g. at the end of a move."""

    device: int
    axis: int
    busy: bool
    warning: str | None
    data: str = ""
    checksummed: bool = False


Message = Response | Info | Alert


def _check_address(device: int, axis: int, message_id: int | None) -> None:
    if not 0 <= device <= MAX_DEVICE:
        raise ValueError(f"device {device}: expected 0..{MAX_DEVICE}")
    if not 0 <= axis <= MAX_AXIS:
        raise ValueError(f"axis {axis}: expected 0..{MAX_AXIS}")
    if message_id is not None and not 0 <= message_id <= MAX_MESSAGE_ID:
        raise ValueError(f"message id {message_id}: expected 0..{MAX_MESSAGE_ID}")


def _check_data(data: str) -> None:
    if data and (not _DATA_RE.fullmatch(data) or ":" in data or "\\" in data):
        raise ValueError(f"data {data!r}: expected printable ASCII tokens without ':' or '\\'")


def _seal(lead: str, body: str, checksum: bool, terminator: str) -> bytes:
    text = f"{lead}{body}"
    if checksum:
        text += f":{lrc(body.encode('ascii')):02X}"
    return (text + terminator).encode("ascii")


def encode_command(device: int, axis: int, data: str = "", *, message_id: int | None = None,
                   checksum: bool = True) -> bytes:
    """``/1 1 23 get pos:XX\\n``: one command line (LF-terminated; the device accepts CR, LF
    or CRLF). An empty ``data`` is the status poll."""
    _check_address(device, axis, message_id)
    _check_data(data)
    parts = [str(device), str(axis)]
    if message_id is not None:
        parts.append(str(message_id))
    if data:
        parts.append(data)
    return _seal("/", " ".join(parts), checksum, "\n")


def encode_line(message: Message) -> bytes:
    """A device line (CRLF-terminated) for ``message``; the LRC is added when
    ``message.checksummed``. Used by the simulator, and by tests as the parser's inverse."""
    _check_address(message.device, message.axis, getattr(message, "message_id", None))
    if message.device == 0:
        raise ValueError("replies come from devices 1..99")
    _check_data(message.data)
    head = f"{message.device:02d} {message.axis}"
    if isinstance(message, Response):
        if message.message_id is not None:
            head += f" {_id_text(message.message_id, message.id_text)}"
        fields = [head, "RJ" if message.rejected else "OK", "BUSY" if message.busy else "IDLE",
                  _warn_text(message.warning)]
        if message.data:
            fields.append(message.data)
        body = " ".join(fields) + ("\\" if message.continued else "")
        return _seal("@", body, message.checksummed, "\r\n")
    if isinstance(message, Info):
        if message.message_id is not None:
            head += f" {_id_text(message.message_id, message.id_text)}"
        body = f"{head} {message.data}" if message.data else head
        body += "\\" if message.continued else ""
        return _seal("#", body, message.checksummed, "\r\n")
    fields = [head, "BUSY" if message.busy else "IDLE", _warn_text(message.warning)]
    if message.data:
        fields.append(message.data)
    return _seal("!", " ".join(fields), message.checksummed, "\r\n")


def _id_text(message_id: int, id_text: str | None) -> str:
    """The id field of a device line: ``id_text`` as the command wrote it, else the number."""
    if id_text is None:
        return str(message_id)
    if not (1 <= len(id_text) <= 2 and id_text.isdigit() and int(id_text) == message_id):
        raise ValueError(f"id_text {id_text!r}: expected 1-2 digits spelling {message_id}")
    return id_text


def _warn_text(flag: str | None) -> str:
    if flag is None:
        return "--"
    if not _FLAG_RE.fullmatch(flag) or flag == "--":
        raise ValueError(f"warning flag {flag!r}: expected two capital letters or None")
    return flag


def _split_checksum(text: str, lead: str, device_name: str) -> tuple[str, bool]:
    """The line's body without its ``:LRC``; raises ProtocolError on a bad or broken LRC."""
    body, sep, check = text.partition(":")
    if not sep:
        return body, False
    # Devices send upper-case hex; accepting lower case would let a flipped bit 5 pass.
    if len(check) != 2 or any(c not in "0123456789ABCDEF" for c in check):
        raise ProtocolError(device_name, f"malformed checksum in {lead}{text!r}")
    want = lrc(body.encode("ascii"))
    if int(check, 16) != want:
        raise ProtocolError(device_name,
                            f"bad checksum in {lead}{text!r}: got {check}, expected {want:02X}")
    return body, True


def _decode(line: bytes, device_name: str, *, allow_tab: bool = False) -> str:
    try:
        text = line.decode("ascii")
    except UnicodeDecodeError:
        raise ProtocolError(device_name, f"non-ASCII bytes in {line!r}") from None
    if text.endswith("\r\n"):
        text = text[:-2]
    elif text.endswith("\n") or text.endswith("\r"):
        text = text[:-1]
    if any(not (" " <= c <= "~" or (allow_tab and c == "\t")) for c in text):
        raise ProtocolError(device_name, f"control characters in {line!r}")
    return text


def parse_line(line: bytes, *, device_name: str = _DEVICE_NAME) -> Message:
    """Parse one device line (with or without its CRLF) into a Response, Info or Alert.

    Raises ProtocolError for anything else: garbage, a bad or malformed LRC, non-ASCII bytes,
    unknown status words. The LRC is verified when present; whether one is *required* is the
    caller's decision (``message.checksummed``).
    """
    text = _decode(line, device_name)
    if not text:
        raise ProtocolError(device_name, "empty line")
    lead, rest = text[0], text[1:]
    if lead not in "@#!":
        raise ProtocolError(device_name, f"not a reply, info or alert line: {line!r}")
    body, checksummed = _split_checksum(rest, lead, device_name)
    continued = False
    if body.endswith("\\"):
        continued, body = True, body[:-1]
    # The LRC covers the exact bytes; the fields themselves are read leniently about extra
    # spaces (zproto's tokenizer accepts a space before the ':' on info lines).
    body = " ".join(t for t in body.split(" ") if t)
    pattern = {"@": _REPLY_RE, "#": _INFO_RE, "!": _ALERT_RE}[lead]
    m = pattern.fullmatch(body)
    if m is None:
        raise ProtocolError(device_name, f"malformed line {line!r}")
    device, axis = int(m["dev"]), int(m["axis"])
    data = m["data"] or ""
    if lead == "@":
        warn = m["warn"]
        return Response(device=device, axis=axis,
                        message_id=None if m["id"] is None else int(m["id"]),
                        rejected=m["flag"] == "RJ", busy=m["status"] == "BUSY",
                        warning=None if warn == "--" else warn, data=data,
                        continued=continued, checksummed=checksummed, id_text=m["id"])
    if lead == "#":
        return Info(device=device, axis=axis,
                    message_id=None if m["id"] is None else int(m["id"]), data=data,
                    continued=continued, checksummed=checksummed, id_text=m["id"])
    if continued:
        raise ProtocolError(device_name, f"continuation marker on an alert: {line!r}")
    warn = m["warn"]
    return Alert(device=device, axis=axis, busy=m["status"] == "BUSY",
                 warning=None if warn == "--" else warn, data=data, checksummed=checksummed)


def parse_command(line: bytes, *, device_name: str = "zaber-ascii device") -> Command:
    """Parse a command line (without or with its terminator) as a device does.

    Tokens after ``/``: the first, if numeric, is the device (else the line is for device 0
    and the tokens are data); the next numeric one the axis; a third of one or two digits the
    message id; the rest is data. Raises ProtocolError for a line that is not a command or
    whose LRC is wrong (the device drops both silently).
    """
    text = _decode(line, device_name, allow_tab=True).strip()
    if not text.startswith("/"):
        raise ProtocolError(device_name, f"not a command: {line!r}")
    body, sep, check = text[1:].partition(":")
    checksum: int | None = None
    if sep:
        if len(check) != 2 or any(c not in "0123456789ABCDEFabcdef" for c in check):
            raise ProtocolError(device_name, f"malformed checksum in {line!r}")
        checksum = int(check, 16)
        if checksum != lrc(body.encode("ascii")):
            raise ProtocolError(device_name, f"bad checksum in {line!r}")
    tokens = body.split()
    numbers: list[str] = []
    while tokens and len(numbers) < 3 and tokens[0].isdigit():
        if len(numbers) == 2 and len(tokens[0]) > 2:
            break  # a third number of 3+ digits is data, not a message id
        numbers.append(tokens.pop(0))
    device = int(numbers[0]) if numbers else 0
    axis = int(numbers[1]) if len(numbers) > 1 else 0
    id_text = numbers[2] if len(numbers) > 2 else None
    return Command(device=device, axis=axis,
                   message_id=None if id_text is None else int(id_text),
                   data=" ".join(tokens), checksum=checksum, id_text=id_text)


def parse_warnings(data: str, *, device_name: str = _DEVICE_NAME) -> frozenset[str]:
    """The flag set of a ``warnings`` reply's data ``'NN F1 F2 ...'`` (count, then flags)."""
    tokens = data.split()
    if not tokens or not tokens[0].isdigit():
        raise ProtocolError(device_name, f"malformed warnings data {data!r}")
    count, flags = int(tokens[0]), tokens[1:]
    if count != len(flags) or any(not _FLAG_RE.fullmatch(f) or f == "--" for f in flags):
        raise ProtocolError(device_name, f"malformed warnings data {data!r}")
    return frozenset(flags)


def format_warnings(flags: Iterable[str]) -> str:
    """``'02 FS WR'``: the data of a ``warnings`` reply for ``flags`` (priority order)."""
    ordered = sorted(set(flags), key=flag_priority)
    return " ".join([f"{len(ordered):02d}", *ordered])
