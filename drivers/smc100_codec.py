"""Newport SMC100CC/PP command grammar, as pure functions (no I/O), so hypothesis can fuzz it.

Source: the SMC100CC/PP user manual, §2.7 and §5.3–5.5 and the command pages (see
``reference/hardware.md`` §1.3)::

    command     := [nn] AA [value | '?'] CRLF   nn = 1..31, AA two letters, case-insensitive,
                                                blanks ignored anywhere, one command per line
    query reply := nn AA value CRLF             e.g. "1TP" -> "1TP12.5"
    set command -> no reply; an error is memorized and fetched with "nnTE" -> "nnTE@"

Positions and speeds are in the stage's native unit (degrees for a rotary stage). The driver
(:mod:`drivers.smc100`) and the simulator (:mod:`drivers.sim.smc100_sim`) share these tables, and
``tests/test_smc100_codec.py`` checks the tables against the manual.

Every parse function raises :class:`drivers.errors.ProtocolError` (naming ``device``) on a reply
that breaks the grammar, and nothing else.
"""

from __future__ import annotations

import enum
import math
import re
from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType

from drivers.errors import ProtocolError

TERMINATOR = b"\r\n"
MIN_ADDRESS = 1
MAX_ADDRESS = 31
#: Largest magnitude the controller's float parameters accept (manual: 1E12).
MAX_FLOAT = 1e12


# --- controller states (TS "ef") ---------------------------------------------------------------


class StateKind(enum.Enum):
    """The manual's state groups; the two-digit code also says where the state came from."""

    NOT_REFERENCED = "NOT REFERENCED"
    CONFIGURATION = "CONFIGURATION"
    HOMING = "HOMING"
    MOVING = "MOVING"
    READY = "READY"
    DISABLE = "DISABLE"
    JOGGING = "JOGGING"


@dataclass(frozen=True)
class ControllerState:
    """One row of the manual's TS state table: ``code`` (0x0A..0x47), group, full text."""

    code: int
    kind: StateKind
    description: str

    @property
    def hex(self) -> str:
        """The code as the controller prints it, e.g. ``"33"``."""
        return f"{self.code:02X}"

    @property
    def referenced(self) -> bool:
        """True where the controller knows its home (READY, MOVING, DISABLE, JOGGING)."""
        return self.kind in _REFERENCED_KINDS


_REFERENCED_KINDS = frozenset({StateKind.READY, StateKind.MOVING, StateKind.DISABLE,
                               StateKind.JOGGING})

_STATE_ROWS: tuple[tuple[int, StateKind, str], ...] = (
    (0x0A, StateKind.NOT_REFERENCED, "NOT REFERENCED from reset"),
    (0x0B, StateKind.NOT_REFERENCED, "NOT REFERENCED from HOMING"),
    (0x0C, StateKind.NOT_REFERENCED, "NOT REFERENCED from CONFIGURATION"),
    (0x0D, StateKind.NOT_REFERENCED, "NOT REFERENCED from DISABLE"),
    (0x0E, StateKind.NOT_REFERENCED, "NOT REFERENCED from READY"),
    (0x0F, StateKind.NOT_REFERENCED, "NOT REFERENCED from MOVING"),
    (0x10, StateKind.NOT_REFERENCED, "NOT REFERENCED ESP stage error"),
    (0x11, StateKind.NOT_REFERENCED, "NOT REFERENCED from JOGGING"),
    (0x14, StateKind.CONFIGURATION, "CONFIGURATION"),
    (0x1E, StateKind.HOMING, "HOMING commanded from RS-232-C"),
    (0x1F, StateKind.HOMING, "HOMING commanded by SMC-RC"),
    (0x28, StateKind.MOVING, "MOVING"),
    (0x32, StateKind.READY, "READY from HOMING"),
    (0x33, StateKind.READY, "READY from MOVING"),
    (0x34, StateKind.READY, "READY from DISABLE"),
    (0x35, StateKind.READY, "READY from JOGGING"),
    (0x3C, StateKind.DISABLE, "DISABLE from READY"),
    (0x3D, StateKind.DISABLE, "DISABLE from MOVING"),
    (0x3E, StateKind.DISABLE, "DISABLE from JOGGING"),
    (0x46, StateKind.JOGGING, "JOGGING from READY"),
    (0x47, StateKind.JOGGING, "JOGGING from DISABLE"),
)

#: State code -> state, exactly the manual's table (codes absent here are a protocol error).
STATES: Mapping[int, ControllerState] = MappingProxyType(
    {code: ControllerState(code, kind, text) for code, kind, text in _STATE_ROWS})

# Named codes the simulator enters (one name per code it uses).
NOT_REFERENCED_FROM_RESET = 0x0A
NOT_REFERENCED_FROM_HOMING = 0x0B
NOT_REFERENCED_FROM_CONFIGURATION = 0x0C
NOT_REFERENCED_FROM_MOVING = 0x0F
CONFIGURATION = 0x14
HOMING_RS232 = 0x1E
MOVING = 0x28
READY_FROM_HOMING = 0x32
READY_FROM_MOVING = 0x33
READY_FROM_DISABLE = 0x34
DISABLE_FROM_READY = 0x3C
DISABLE_FROM_MOVING = 0x3D


# --- positioner errors (TS "abcd") -------------------------------------------------------------


class PositionerError(enum.IntFlag):
    """TS positioner error bits, low to high (manual). Bits 10..15 are unused."""

    NEG_END_OF_RUN = 0x0001
    POS_END_OF_RUN = 0x0002
    PEAK_CURRENT_LIMIT = 0x0004
    RMS_CURRENT_LIMIT = 0x0008
    SHORT_CIRCUIT = 0x0010
    FOLLOWING_ERROR = 0x0020
    HOMING_TIMEOUT = 0x0040
    WRONG_ESP_STAGE = 0x0080
    DC_VOLTAGE_LOW = 0x0100
    OUTPUT_POWER_EXCEEDED = 0x0200


NO_POSITIONER_ERROR = PositionerError(0)
_ALL_ERROR_BITS = 0x03FF

POSITIONER_ERROR_TEXT: Mapping[PositionerError, str] = MappingProxyType({
    PositionerError.NEG_END_OF_RUN: "negative end of run",
    PositionerError.POS_END_OF_RUN: "positive end of run",
    PositionerError.PEAK_CURRENT_LIMIT: "peak current limit",
    PositionerError.RMS_CURRENT_LIMIT: "RMS current limit",
    PositionerError.SHORT_CIRCUIT: "short circuit detection",
    PositionerError.FOLLOWING_ERROR: "following error",
    PositionerError.HOMING_TIMEOUT: "homing time-out",
    PositionerError.WRONG_ESP_STAGE: "wrong ESP stage",
    PositionerError.DC_VOLTAGE_LOW: "DC voltage too low",
    PositionerError.OUTPUT_POWER_EXCEEDED: "80 W output power exceeded",
})


def describe_errors(errors: PositionerError) -> str:
    """Comma-separated manual texts of the set bits, low bit first; ``"none"`` when clear."""
    names = [text for bit, text in POSITIONER_ERROR_TEXT.items() if errors & bit]
    return ", ".join(names) if names else "none"


@dataclass(frozen=True)
class TsReply:
    """A parsed ``TS`` reply. The controller clears the error bits when it sends them, so a
    reading must be kept, not re-asked."""

    errors: PositionerError
    state: ControllerState

    def __str__(self) -> str:
        return f"{int(self.errors):04X}{self.state.hex} ({self.state.description}; " \
               f"errors: {describe_errors(self.errors)})"


# --- command errors (TE) -----------------------------------------------------------------------

#: TE code -> the manual's meaning; ``@`` is "no error".
COMMAND_ERRORS: Mapping[str, str] = MappingProxyType({
    "@": "no error",
    "A": "unknown message code or floating point controller address",
    "B": "controller address not correct",
    "C": "parameter missing or out of range",
    "D": "command not allowed",
    "E": "home sequence already started",
    "F": "ESP stage name unknown",
    "G": "displacement out of limits",
    "H": "command not allowed in NOT REFERENCED state",
    "I": "command not allowed in CONFIGURATION state",
    "J": "command not allowed in DISABLE state",
    "K": "command not allowed in READY state",
    "L": "command not allowed in HOMING state",
    "M": "command not allowed in MOVING state",
    "N": "current position out of software limit",
    "S": "communication time out",
    "U": "error during EEPROM access",
    "V": "error during command execution",
    "W": "command not allowed for PP version",
    "X": "command not allowed for CC version",
})

NO_ERROR = "@"

#: The TE code a command gets when it is refused in a state of this kind.
NOT_ALLOWED_IN: Mapping[StateKind, str] = MappingProxyType({
    StateKind.NOT_REFERENCED: "H",
    StateKind.CONFIGURATION: "I",
    StateKind.DISABLE: "J",
    StateKind.READY: "K",
    StateKind.HOMING: "L",
    StateKind.MOVING: "M",
    StateKind.JOGGING: "D",
})


@dataclass(frozen=True)
class CommandError:
    """A parsed ``TE`` reply."""

    code: str

    @property
    def ok(self) -> bool:
        return self.code == NO_ERROR

    @property
    def meaning(self) -> str:
        return COMMAND_ERRORS[self.code]


# --- encoding ----------------------------------------------------------------------------------

_COMMAND_RE = re.compile(r"[A-Za-z]{2}")


def format_float(value: float) -> str:
    """A float the controller accepts: fixed point, at most 6 decimals, no exponent (the
    manual's examples never use one), ``-0`` printed as ``0``."""
    if not math.isfinite(value) or abs(value) >= MAX_FLOAT:
        raise ValueError(f"{value!r}: the SMC100 takes finite values below {MAX_FLOAT:g}")
    text = f"{value:.6f}".rstrip("0").rstrip(".")
    return "0" if text in ("", "-0") else text


def _check_text(text: str, what: str) -> None:
    if any(not (0x20 <= ord(ch) <= 0x7E) for ch in text):
        raise ValueError(f"{what} {text!r}: printable ASCII only")


def encode_command(address: int | None, command: str, argument: str | float | int = "") -> bytes:
    """One command line, e.g. ``encode_command(1, "PA", 45.5) == b"1PA45.5\\r\\n"``.

    ``address`` None sends to every controller on the chain (only meaningful for ``ST``).
    Float and int arguments are formatted with :func:`format_float`; a str (``"?"`` for a query)
    is sent as it is.
    """
    if address is not None and not MIN_ADDRESS <= address <= MAX_ADDRESS:
        raise ValueError(f"address {address!r}: expected {MIN_ADDRESS}..{MAX_ADDRESS}")
    if not _COMMAND_RE.fullmatch(command):
        raise ValueError(f"command {command!r}: expected two letters")
    if isinstance(argument, str):
        arg = argument
    elif isinstance(argument, bool):
        raise ValueError("boolean argument: send 0 or 1")
    else:
        arg = format_float(float(argument))
    _check_text(arg, "argument")
    prefix = "" if address is None else str(address)
    return f"{prefix}{command.upper()}{arg}".encode("ascii") + TERMINATOR


def format_reply(address: int, command: str, value: str) -> bytes:
    """What a controller sends back to a query: ``nnAAvalue\\r\\n``."""
    _check_text(value, "value")
    return f"{address}{command.upper()}{value}".encode("ascii") + TERMINATOR


def format_ts(errors: PositionerError | int, state_code: int) -> str:
    """The value of a ``TS`` reply: four hex digits of error bits, two of state."""
    return f"{int(errors) & 0xFFFF:04X}{state_code & 0xFF:02X}"


# --- parsing replies (driver side) -------------------------------------------------------------

_REPLY_RE = re.compile(r"([0-9]{1,2})([A-Za-z]{2})(.*)", re.DOTALL)
_FLOAT_RE = re.compile(r"[+-]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]{1,3})?")
_HEX_RE = re.compile(r"[0-9A-Fa-f]{6}")


def parse_reply(raw: bytes, address: int, command: str, *, device: str = "smc100") -> str:
    """The value of a reply line to ``command`` sent to ``address``, blanks stripped.

    ``raw`` is one line as read, CRLF included. A missing terminator, non-printable bytes, a
    reply from another address, or an echo of another command is a :class:`ProtocolError`.
    """
    if not raw.endswith(TERMINATOR):
        raise ProtocolError(device, f"reply {raw!r} to {command} has no CRLF")
    body = raw[: -len(TERMINATOR)]
    if any(not 0x20 <= b <= 0x7E for b in body):
        raise ProtocolError(device, f"reply {raw!r} to {command} has non-printable bytes")
    text = body.decode("ascii")
    match = _REPLY_RE.fullmatch(text)
    if match is None:
        raise ProtocolError(device, f"reply {text!r} to {command} is not nnAAvalue")
    if int(match.group(1)) != address:
        raise ProtocolError(device, f"reply {text!r} to {command} comes from address "
                                    f"{int(match.group(1))}, expected {address}")
    if match.group(2).upper() != command.upper():
        raise ProtocolError(device, f"reply {text!r} echoes {match.group(2)}, expected "
                                    f"{command.upper()}")
    return match.group(3).strip(" ")


def parse_float(value: str, *, device: str = "smc100", what: str = "value") -> float:
    """A finite number from a reply value (``TP``, ``SL?``, ...)."""
    if not _FLOAT_RE.fullmatch(value):
        raise ProtocolError(device, f"{what} {value!r} is not a number")
    number = float(value)
    if not math.isfinite(number) or abs(number) > MAX_FLOAT:
        raise ProtocolError(device, f"{what} {value!r} is out of the controller's range")
    return number


def parse_ts(value: str, *, device: str = "smc100") -> TsReply:
    """A ``TS`` value ``abcdef``: error bits ``abcd`` (hex) and a state code ``ef`` from the
    manual's table; unused error bits or an unknown state are a protocol error."""
    if not _HEX_RE.fullmatch(value):
        raise ProtocolError(device, f"TS value {value!r} is not six hex digits")
    bits = int(value[:4], 16)
    code = int(value[4:], 16)
    if bits & ~_ALL_ERROR_BITS:
        raise ProtocolError(device, f"TS value {value!r} sets unused error bits")
    state = STATES.get(code)
    if state is None:
        raise ProtocolError(device, f"TS value {value!r}: unknown state code {value[4:]}")
    return TsReply(PositionerError(bits), state)


def parse_te(value: str, *, device: str = "smc100") -> CommandError:
    """A ``TE`` value: one code character from the manual's table."""
    if len(value) != 1 or value.upper() not in COMMAND_ERRORS:
        raise ProtocolError(device, f"TE value {value!r} is not an error code")
    return CommandError(value.upper())


_VERSION_RE = re.compile(r"(\S+)\s*-.*?version\s*([0-9][0-9.\s]*)", re.IGNORECASE)


def parse_version(value: str) -> tuple[str, str]:
    """``VE`` text -> (controller model, firmware), e.g.
    ``"SMC_CC - Controller-driver version  3. 1. 2"`` -> ``("SMC_CC", "3.1.2")``; text in
    another shape is kept whole as the model, firmware empty."""
    match = _VERSION_RE.fullmatch(value.strip())
    if match is None:
        return value.strip(), ""
    return match.group(1), "".join(match.group(2).split())


# --- parsing commands (simulator side) ---------------------------------------------------------


@dataclass(frozen=True)
class ParsedCommand:
    """A command line as a controller reads it. ``address`` None = no address (all
    controllers); ``error`` is the TE code the line earns before any command runs (``@`` if
    none: ``A`` for an unknown or unparsable line, ``B`` for an address outside 1..31)."""

    address: int | None
    command: str
    argument: str
    error: str = NO_ERROR

    @property
    def query(self) -> bool:
        return self.argument.startswith("?")


_LINE_RE = re.compile(r"([0-9.+-]*)([A-Z]{2})(.*)", re.DOTALL)


def parse_command(line: bytes) -> ParsedCommand:
    """Read one command line (terminator removed) the way the controller does: blanks
    ignored, case-insensitive, a non-integer address is error A, an address outside 1..31 is
    error B."""
    try:
        text = line.decode("ascii")
    except UnicodeDecodeError:
        return ParsedCommand(None, "", "", "A")
    text = "".join(text.split()).upper()
    match = _LINE_RE.fullmatch(text)
    if match is None:
        return ParsedCommand(None, "", "", "A")
    addr_text, command, argument = match.groups()
    if not addr_text:
        return ParsedCommand(None, command, argument)
    if not addr_text.isdigit():
        return ParsedCommand(None, command, argument, "A")
    address = int(addr_text)
    if not MIN_ADDRESS <= address <= MAX_ADDRESS:
        return ParsedCommand(address, command, argument, "B")
    return ParsedCommand(address, command, argument)


def parse_argument(argument: str) -> float | None:
    """A command's numeric argument (None if missing or not a number, i.e. error C)."""
    if not _FLOAT_RE.fullmatch(argument):
        return None
    number = float(argument)
    return number if math.isfinite(number) and abs(number) < MAX_FLOAT else None
