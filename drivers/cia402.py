"""A CiA 402 positioning drive on CANopen (``canopen`` on ``python-can``) as a :class:`Positioner`.

The drive is a ``canopen.RemoteNode`` built from the EDS shipped in ``drivers/data`` (or a vendor
EDS). Before its first command the stage reads the drive's PDO mapping by SDO (0x1400-0x1403 /
0x1600-0x1603, 0x1800-0x1803 / 0x1A00-0x1A03). When a valid RPDO maps the controlword 0x6040
and a valid *synchronous* TPDO (transmission type 1-240) maps the statusword 0x6041, the stage
starts the node (NMT operational) and uses them: controlword, target position 0x607A and modes
of operation 0x6060 go out in the RPDOs that map them; each statusword read is a SYNC the stage
sends and the TPDO it brings, position actual 0x6064 comes from the same sample when the TPDO
maps it. A SYNC-sampled TPDO is fresh on any station clock (the drive samples when it receives
the SYNC); an event-driven one is only as fresh as the last change the drive noticed, which a
master cannot tell from a stale one on a virtual clock, so such a mapping leaves the stage on
SDO. Everything else, and every drive without such a mapping, is plain, expedited or segmented
SDO through a small wrapper, not through ``canopen.profiles.p402.BaseNode402``, because:

- ``BaseNode402.op_mode``'s setter swallows SDO errors and timeouts (it only logs them), and its
  state-machine timeouts are real-time class constants; here every wait runs on the station
  :class:`~drivers.base.Clock` (virtual in simulation) and every failure becomes a typed error;
- without PDOs ``BaseNode402`` logs a warning on every statusword read;
- the handshakes (set-point acknowledge, homing attained) are a handful of lines that are easier
  to audit when they are written out.

Units: the drive works in encoder counts (position), counts/s and counts/s²; the station config
gives ``counts_per_deg``, and this API speaks degrees and station seconds.

Errors (all name the drive as ``cia402 <channel> node <id>``):

- no SDO response (or no TPDO after a SYNC) after the bounded retries →
  :class:`~drivers.errors.DeviceNotAnswering`;
- SDO abort → :class:`~drivers.errors.DeviceFault` for aborts that mean "not now / not this
  value / hardware" (0x0606…, 0x0609003x, 0x0800…, 0x060A0023), else
  :class:`~drivers.errors.ProtocolError` (toggle, command, access, length, unknown object);
- drive in FAULT → :class:`DriveFault` (a ``DeviceFault``) carrying 0x603F in hex;
- a transition, handshake or motion that does not finish within its timeout →
  :class:`StageTimeout` (a ``DeviceFault``; the drive is halted first);
- a move that ends anywhere but on target (stall, clipped by a drive limit, halted) →
  ``DeviceFault``; so is a target outside :meth:`Cia402Stage.limits` (refused before anything
  is sent).
"""

from __future__ import annotations

import contextlib
import math
import os
import queue
import struct
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from importlib import resources
from types import MappingProxyType

import can
import canopen
from canopen import SdoAbortedError, SdoCommunicationError
from canopen.objectdictionary import ObjectDictionary, ODVariable
from canopen.pdo import PdoMap
from canopen.sdo.client import SdoClient
from canopen.sdo.constants import ABORT_TIMED_OUT, RESPONSE_ABORTED

from drivers.base import Clock, Identity, Positioner, StageStatus
from drivers.errors import DeviceError, DeviceFault, DeviceNotAnswering, ProtocolError

EDS_RESOURCE = "data/cia402_drive.eds"
"""The shipped EDS, relative to the ``drivers`` package."""

# --- CiA 402 objects -------------------------------------------------------------------------
OD_DEVICE_TYPE = 0x1000
OD_DEVICE_NAME = 0x1008
OD_SOFTWARE_VERSION = 0x100A
OD_IDENTITY = 0x1018
OD_ERROR_CODE = 0x603F
OD_CONTROLWORD = 0x6040
OD_STATUSWORD = 0x6041
OD_MODE = 0x6060
OD_MODE_DISPLAY = 0x6061
OD_POSITION_ACTUAL = 0x6064
OD_TARGET_POSITION = 0x607A
OD_SOFTWARE_LIMITS = 0x607D
OD_PROFILE_VELOCITY = 0x6081
OD_PROFILE_ACCELERATION = 0x6083
OD_PROFILE_DECELERATION = 0x6084
OD_HOMING_METHOD = 0x6098

MODE_PROFILE_POSITION = 1
MODE_HOMING = 6

# --- controlword -----------------------------------------------------------------------------
CW_DISABLE_VOLTAGE = 0x0000
CW_SHUTDOWN = 0x0006
CW_SWITCH_ON = 0x0007
CW_ENABLE_OPERATION = 0x000F
CW_NEW_SETPOINT = 0x0010  # pp: new set-point on the rising edge; homing: start / keep homing
CW_CHANGE_IMMEDIATELY = 0x0020
CW_FAULT_RESET = 0x0080  # acts on the rising edge
CW_HALT = 0x0100

# --- statusword ------------------------------------------------------------------------------
SW_WARNING = 0x0080
SW_REMOTE = 0x0200
SW_TARGET_REACHED = 0x0400  # pp and homing: on target / homing finished; with halt: speed 0
SW_INTERNAL_LIMIT = 0x0800
SW_ACK = 0x1000  # pp: set-point acknowledge; homing: homing attained
SW_ERROR = 0x2000  # pp: following error; homing: homing error

NOT_READY = "NOT READY TO SWITCH ON"
SWITCH_ON_DISABLED = "SWITCH ON DISABLED"
READY_TO_SWITCH_ON = "READY TO SWITCH ON"
SWITCHED_ON = "SWITCHED ON"
OPERATION_ENABLED = "OPERATION ENABLED"
QUICK_STOP_ACTIVE = "QUICK STOP ACTIVE"
FAULT_REACTION_ACTIVE = "FAULT REACTION ACTIVE"
FAULT = "FAULT"

# (state, mask, value), the CiA 402 statusword decoding (same masks as canopen's State402).
_STATE_MASKS: tuple[tuple[str, int, int], ...] = (
    (NOT_READY, 0x4F, 0x00),
    (SWITCH_ON_DISABLED, 0x4F, 0x40),
    (READY_TO_SWITCH_ON, 0x6F, 0x21),
    (SWITCHED_ON, 0x6F, 0x23),
    (OPERATION_ENABLED, 0x6F, 0x27),
    (QUICK_STOP_ACTIVE, 0x6F, 0x07),
    (FAULT_REACTION_ACTIVE, 0x4F, 0x0F),
    (FAULT, 0x4F, 0x08),
)

# The enable path: from each state, the controlword that leads one step towards OPERATION ENABLED.
_ENABLE_STEPS: Mapping[str, tuple[int, str]] = MappingProxyType({
    QUICK_STOP_ACTIVE: (CW_DISABLE_VOLTAGE, SWITCH_ON_DISABLED),
    SWITCH_ON_DISABLED: (CW_SHUTDOWN, READY_TO_SWITCH_ON),
    READY_TO_SWITCH_ON: (CW_SWITCH_ON, SWITCHED_ON),
    SWITCHED_ON: (CW_ENABLE_OPERATION, OPERATION_ENABLED),
})

ERROR_CODES: Mapping[int, str] = MappingProxyType({
    0x0000: "no error",
    0x1000: "generic error",
    0x2310: "continuous overcurrent",
    0x3210: "DC link overvoltage",
    0x3220: "DC link undervoltage",
    0x4310: "drive overtemperature",
    0x5441: "enable input off",
    0x7300: "sensor (encoder) error",
    0x7305: "incremental sensor 1 fault",
    0x8611: "following error",
    0x8612: "reference limit (software position limit)",
    0xFF00: "manufacturer specific",
})
"""Readable names of common CiA 402 / CiA 301 error codes (0x603F), for messages only."""

# Abort codes that mean the drive refuses the request in its present state, for this value or
# because of its hardware: a device problem, not a protocol one.
_FAULT_ABORTS = frozenset({0x06060000, 0x06090030, 0x06090031, 0x06090032, 0x06090036,
                           0x060A0023, 0x08000000, 0x08000020, 0x08000021, 0x08000022,
                           0x08000024})
_MISSING_OBJECT_ABORTS = frozenset({0x06020000, 0x06090011})


def state_name(statusword: int) -> str:
    """The CiA 402 state a statusword encodes (``"UNKNOWN"`` for a value no state matches)."""
    for name, mask, value in _STATE_MASKS:
        if statusword & mask == value:
            return name
    return "UNKNOWN"


def error_code_text(code: int) -> str:
    """``0x8611 (following error)``: the code in hex with its name when known."""
    name = ERROR_CODES.get(code)
    return f"0x{code:04X}" + (f" ({name})" if name else "")


def load_drive_od(node_id: int, eds_path: str | os.PathLike[str] | None = None) -> ObjectDictionary:
    """The drive's object dictionary from ``eds_path``, or from the EDS shipped with the project."""
    if eds_path is not None:
        return canopen.import_od(os.fspath(eds_path), node_id)
    with resources.as_file(resources.files("drivers").joinpath(EDS_RESOURCE)) as path:
        return canopen.import_od(str(path), node_id)


class _MultiplexedSdoClient(SdoClient):  # type: ignore[misc]
    """canopen's SDO client, except that an initiate response whose index and subindex are not
    the request's is dropped and the wait goes on.

    A response that comes after its request timed out (a slow drive, a loaded host) is
    otherwise taken as the answer to whatever request is in flight when it lands, and canopen
    fails that one with "Unexpected response" — or, worse, returns the old value. SDO has no
    transaction id, but every expedited initiate request and response carries the multiplexer
    (index, subindex): an answer to a different object is a late one. Segment transfers carry
    no multiplexer and go through unchanged.
    """

    stale_responses = 0

    def request_response(self, sdo_request: bytes | bytearray) -> bytes | bytearray:
        if sdo_request[0] & 0xE0 not in (0x20, 0x40):  # not an initiate download or upload
            return super().request_response(sdo_request)  # type: ignore[no-untyped-call,no-any-return]
        multiplexer = bytes(sdo_request[1:4])
        retries_left = self.MAX_RETRIES
        if not self.responses.empty():
            self.responses = queue.Queue()
        while True:
            self.send_request(sdo_request)  # type: ignore[no-untyped-call]
            try:
                return self._response_for(multiplexer)
            except SdoCommunicationError:
                retries_left -= 1
                if not retries_left:
                    self.abort(ABORT_TIMED_OUT)  # type: ignore[no-untyped-call]
                    raise

    def _response_for(self, multiplexer: bytes) -> bytes | bytearray:
        deadline = time.monotonic() + self.RESPONSE_TIMEOUT
        while True:
            try:
                response = self.responses.get(block=True,
                                              timeout=max(deadline - time.monotonic(), 0.0))
            except queue.Empty:
                raise SdoCommunicationError("No SDO response received") from None
            if bytes(response[1:4]) != multiplexer:
                self.stale_responses += 1
                continue
            if response[0] == RESPONSE_ABORTED:
                raise SdoAbortedError(struct.unpack_from("<L", response, 4)[0])
            return response  # type: ignore[no-any-return]


class _DriveNode(canopen.RemoteNode):  # type: ignore[misc]
    """canopen's remote node, its SDO channels being :class:`_MultiplexedSdoClient`."""

    def add_sdo(self, rx_cobid: int, tx_cobid: int) -> SdoClient:
        client = _MultiplexedSdoClient(rx_cobid, tx_cobid,  # type: ignore[no-untyped-call]
                                       self.object_dictionary)
        self.sdo_channels.append(client)
        if self.has_network():
            self.network.subscribe(client.tx_cobid, client.on_response)
        return client


@dataclass(frozen=True)
class Cia402Config:
    """Station configuration of one CiA 402 tilt table.

    - ``counts_per_deg``: encoder counts per degree of table angle (negative if the drive counts
      the other way);
    - ``limits_deg``: travel (min, max) in degrees; None reads the drive's software position
      limits 0x607D once;
    - ``tolerance_deg``: how far position actual 0x6064 may be from the target once the drive
      says target reached;
    - ``velocity_deg_s`` / ``acceleration_deg_s2``: written to 0x6081 / 0x6083 and 0x6084 at the
      first enable; None keeps the drive's own settings;
    - ``homing_method``: written to 0x6098 before homing; None keeps the drive's setting;
    - ``poll_interval_s``: station seconds between statusword polls;
    - ``state_timeout_s``: station seconds allowed for each state-machine transition, the
      mode display 0x6061 to follow 0x6060, a set-point acknowledge or a fault reset;
    - ``sdo_timeout_s``: canopen's SDO response timeout, in *real* seconds (the bus is real I/O);
    - ``read_retries``: extra attempts of an idempotent SDO read after no response (writes are
      never retried: a lost response may hide a write that took effect);
    - ``notifier_cycle_s``: python-can notifier cycle of a network this driver opens (real
      seconds; it bounds how long ``close()`` waits for the receive thread);
    - ``use_pdo``: use the drive's PDO mapping when it has a usable one (module docstring);
      False: SDO only, the node's NMT state left alone.
    """

    node_id: int
    counts_per_deg: float
    limits_deg: tuple[float, float] | None = None
    tolerance_deg: float = 0.01
    velocity_deg_s: float | None = None
    acceleration_deg_s2: float | None = None
    homing_method: int | None = None
    poll_interval_s: float = 0.02
    state_timeout_s: float = 1.0
    sdo_timeout_s: float = 0.3
    read_retries: int = 2
    notifier_cycle_s: float = 0.1
    use_pdo: bool = True

    def __post_init__(self) -> None:
        if not 1 <= self.node_id <= 127:
            raise ValueError(f"node_id {self.node_id}: expected 1..127")
        if not (math.isfinite(self.counts_per_deg) and self.counts_per_deg != 0):
            raise ValueError(f"counts_per_deg {self.counts_per_deg!r}: expected a non-zero number")
        if self.limits_deg is not None:
            lo, hi = self.limits_deg
            if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
                raise ValueError(f"limits_deg {self.limits_deg!r}: expected finite (min, max)")
        for name in ("tolerance_deg", "poll_interval_s", "state_timeout_s", "sdo_timeout_s",
                     "notifier_cycle_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} {value!r}: expected a positive number")
        for name in ("velocity_deg_s", "acceleration_deg_s2"):
            value = getattr(self, name)
            if value is not None and not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} {value!r}: expected a positive number or None")
        if self.read_retries < 0:
            raise ValueError(f"read_retries {self.read_retries}: expected >= 0")


class DriveFault(DeviceFault):
    """The drive is in FAULT; ``error_code`` is its error code 0x603F (None if unreadable)."""

    def __init__(self, device: str, what: str, error_code: int | None) -> None:
        super().__init__(device, what)
        self.error_code = error_code


class StageTimeout(DeviceFault):
    """The drive answers but did not finish a transition, handshake or motion within its
    timeout (station time)."""


class Cia402Stage(Positioner):
    """A tilt table driven by a CiA 402 drive in profile-position mode, over SDO.

    ``network`` is a connected ``canopen.Network``; the stage adds a ``RemoteNode`` for
    ``config.node_id`` to it (and removes it on :meth:`close`). Use :meth:`open` to let the stage
    open, own and close the network. ``channel`` only names the bus in messages (default: the
    bus's ``channel_info``). Nothing is sent until the first call.

    Not re-entrant, except that :meth:`stop` may be called from another thread: SDO transfers are
    serialized by a lock.
    """

    def __init__(self, network: canopen.Network, config: Cia402Config, *, clock: Clock,
                 channel: str | None = None,
                 eds_path: str | os.PathLike[str] | None = None,
                 owns_network: bool = False) -> None:
        self.config = config
        self._clock = clock
        self._network = network
        self._owns_network = owns_network
        if channel is None:
            channel = str(getattr(network.bus, "channel_info", "can")) if network.bus else "can"
        self.device = f"cia402 {channel} node {config.node_id}"
        if config.node_id in network:
            # canopen would silently replace the other node's SDO client: two drivers for one
            # table would then interleave their handshakes.
            raise ValueError(f"{self.device}: the network already has a node {config.node_id}")
        self._od = load_drive_od(config.node_id, eds_path)
        self._node = _DriveNode(config.node_id, self._od)
        network.add_node(self._node)
        # Instance attributes shadow canopen's class constants: the response timeout is per
        # station, and retries are ours (counted, reads only), so canopen itself tries once.
        self._node.sdo.RESPONSE_TIMEOUT = config.sdo_timeout_s
        self._node.sdo.MAX_RETRIES = 1
        self._sdo_lock = threading.Lock()
        self.retries = 0
        """Bounded retries of idempotent SDO reads taken so far (after no response)."""
        self._homed = False
        self._configured = False
        self._limits: tuple[float, float] | None = config.limits_deg
        self._target_counts: int | None = None
        self._closed = False
        self._linked = False
        self._rpdo_for: dict[int, PdoMap] = {}  # object index -> the RPDO that maps it
        self._tpdo: PdoMap | None = None  # the synchronous TPDO with the statusword
        self._sync_cob_id = 0x80
        self._last_position: int | None = None  # 0x6064 from the last TPDO sample
        self.pdo_samples = 0
        """Statusword reads served by a SYNC-sampled TPDO so far."""

    @classmethod
    def open(cls, config: Cia402Config, *, clock: Clock, interface: str = "virtual",
             channel: str = "can0", bitrate: int | None = None,
             eds_path: str | os.PathLike[str] | None = None) -> Cia402Stage:
        """Open a python-can bus (``interface``/``channel``, e.g. ``socketcan``/``can0`` or
        ``virtual``/a unique name), wrap it in a canopen Network owned by the stage, add the
        drive."""
        network = canopen.Network()
        network.NOTIFIER_CYCLE = config.notifier_cycle_s
        kwargs: dict[str, object] = {"interface": interface, "channel": channel}
        if bitrate is not None:
            kwargs["bitrate"] = bitrate
        try:
            network.connect(**kwargs)
        except (can.CanError, OSError, ValueError) as exc:
            raise DeviceNotAnswering(f"cia402 {channel} node {config.node_id}",
                                     f"cannot open CAN bus {interface}:{channel}: {exc}") from None
        try:
            return cls(network, config, clock=clock, channel=f"{interface}:{channel}",
                       eds_path=eds_path, owns_network=True)
        except BaseException:
            network.disconnect()
            raise

    # --- Positioner ----------------------------------------------------------------------------

    def home(self, timeout_s: float = 60.0) -> None:
        """Run the drive's homing method (mode 6); returns when homing is attained, within
        ``timeout_s`` station seconds."""
        deadline = self._clock.now() + timeout_s
        self._homed = False  # until this homing attains: a failed one leaves no reference
        self.enable(timeout_s=timeout_s)
        if self.config.homing_method is not None:
            self._write(OD_HOMING_METHOD, 0, self.config.homing_method, "homing method")
        self._set_mode(MODE_HOMING, deadline)
        # Bit 4 low first, so that the start is a rising edge; it stays high while homing runs
        # because 1 -> 0 interrupts homing.
        self._controlword(CW_ENABLE_OPERATION)
        self._controlword(CW_ENABLE_OPERATION | CW_NEW_SETPOINT)

        def attained(sw: int) -> bool:
            if sw & SW_ERROR:
                self._halt_quietly()
                raise DeviceFault(self.device, f"homing error (statusword 0x{sw:04X})")
            return bool(sw & SW_ACK and sw & SW_TARGET_REACHED)

        try:
            self._poll("homing", deadline, attained)
        except StageTimeout:
            self._halt_quietly()
            raise
        self._controlword(CW_ENABLE_OPERATION)
        self._homed = True

    def move_to(self, deg: float, timeout_s: float = 60.0, *, wait: bool = True) -> None:
        """Move to ``deg``. With ``wait``, return once the drive reports target reached and
        position actual is within ``tolerance_deg`` of it, all within ``timeout_s`` station
        seconds (enable and handshake included). Without, return once the drive acknowledged
        the set-point (the table is then moving; :meth:`wait_settled` waits for the end).

        A target outside :meth:`limits` is a ``DeviceFault`` raised before anything is sent (as
        a controller would refuse it); a non-finite one a ``ValueError``."""
        deadline = self._clock.now() + timeout_s
        target = self._command_move(deg, deadline)
        if wait:
            self._wait_on_target(target, deadline)

    def _command_move(self, deg: float, deadline: float) -> int:
        """Everything up to the acknowledged set-point; returns the target in counts."""
        if not math.isfinite(deg):
            raise ValueError(f"{self.device}: target {deg!r} deg: expected a finite angle")
        lo, hi = self.limits()
        if not lo <= deg <= hi:
            raise DeviceFault(self.device, f"target {deg:g} deg outside the travel limits "
                              f"[{lo:g}, {hi:g}] deg")
        self.enable(timeout_s=deadline - self._clock.now())
        self._set_mode(MODE_PROFILE_POSITION, deadline)
        target = round(deg * self.config.counts_per_deg)
        in_rpdo = self._rpdo_for.get(OD_TARGET_POSITION) is self._rpdo_for.get(OD_CONTROLWORD)
        if not (in_rpdo and self._rpdo_for):
            self._write(OD_TARGET_POSITION, 0, target, "target position")
        # Bit 4 low (and halt released) first, so that the set-point is a rising edge; "change
        # immediately" makes the new target replace whatever motion is left over. With target
        # and controlword in one RPDO both frames carry the target: the drive takes it whole.
        self._controlword(CW_ENABLE_OPERATION, target=target)
        self._target_counts = target
        self._controlword(CW_ENABLE_OPERATION | CW_NEW_SETPOINT | CW_CHANGE_IMMEDIATELY,
                          target=target)
        ack_deadline = min(deadline, self._clock.now() + self.config.state_timeout_s)
        self._poll("set-point acknowledge", ack_deadline, lambda sw: bool(sw & SW_ACK))
        self._controlword(CW_ENABLE_OPERATION)
        return target

    def wait_settled(self, timeout_s: float = 60.0) -> None:
        """Wait for the move started by ``move_to(..., wait=False)`` to settle on its target, or,
        with no move pending (e.g. after :meth:`stop`), for the drive to come to rest
        (statusword bit 10), within ``timeout_s`` station seconds."""
        deadline = self._clock.now() + timeout_s
        target = self._target_counts
        if target is None:
            self._poll("coming to rest", deadline, lambda sw: bool(sw & SW_TARGET_REACHED))
            return
        self._wait_on_target(target, deadline)

    def position(self) -> float:
        """Position actual 0x6064 in degrees; raises :class:`DriveFault` while the drive is in
        FAULT, because its encoder reading may be what failed."""
        sw = self._statusword()
        self._raise_if_fault(sw, "position")
        counts = self._last_position if self._last_position is not None \
            else self._position_counts()
        return counts / self.config.counts_per_deg

    def status(self) -> StageStatus:
        """Statusword decoded; a FAULT is reported in ``fault``, not raised."""
        sw = self._statusword()
        state = state_name(sw)
        mode = self._read_int(OD_MODE_DISPLAY, 0, "modes of operation display")
        fault: str | None = None
        warnings: set[str] = set()
        if state in (FAULT, FAULT_REACTION_ACTIVE):
            code = self._error_code_quietly()
            fault = f"{state}, error code " + ("unreadable" if code is None
                                               else error_code_text(code))
        elif state != OPERATION_ENABLED:
            warnings.add(f"not enabled ({state})")
        if sw & SW_WARNING:
            warnings.add("drive warning")
        if sw & SW_INTERNAL_LIMIT:
            warnings.add("internal limit active")
        if sw & SW_ERROR:
            warnings.add("homing error" if mode == MODE_HOMING else "following error")
        busy = state == OPERATION_ENABLED and not sw & SW_TARGET_REACHED
        return StageStatus(busy=busy, homed=self._homed, fault=fault,
                           warnings=frozenset(warnings))

    def limits(self) -> tuple[float, float]:
        """Travel (min, max) in degrees: the configured limits, else the drive's 0x607D."""
        if self._limits is None:
            a = self._read_int(OD_SOFTWARE_LIMITS, 1, "min position limit")
            b = self._read_int(OD_SOFTWARE_LIMITS, 2, "max position limit")
            lo, hi = sorted((a / self.config.counts_per_deg, b / self.config.counts_per_deg))
            if not lo < hi:
                raise DeviceFault(self.device, f"software position limits 0x607D [{a}, {b}] "
                                  "counts are empty; set limits_deg in the station config")
            self._limits = (lo, hi)
        return self._limits

    def stop(self) -> None:
        """Halt (controlword bit 8) if the drive is enabled; returns at once, the drive then
        decelerates. Raises only when the drive does not answer."""
        self._target_counts = None
        sw = self._statusword()
        if state_name(sw) == OPERATION_ENABLED:
            self._controlword(CW_ENABLE_OPERATION | CW_HALT)

    def identity(self) -> Identity:
        """Name 0x1008, software version 0x100A, identity 0x1018 and device type 0x1000, for
        those present in the EDS and on the drive."""
        device_type = self._optional_int(OD_DEVICE_TYPE, 0, "device type")
        name = self._optional_str(OD_DEVICE_NAME, "device name")
        firmware = self._optional_str(OD_SOFTWARE_VERSION, "software version")
        vendor = self._optional_int(OD_IDENTITY, 1, "vendor id")
        product = self._optional_int(OD_IDENTITY, 2, "product code")
        revision = self._optional_int(OD_IDENTITY, 3, "revision number")
        serial = self._optional_int(OD_IDENTITY, 4, "serial number")
        details = [f"{label} 0x{value:08X}" for label, value in
                   (("vendor", vendor), ("product", product), ("revision", revision),
                    ("device type", device_type)) if value is not None]
        model = name + (f" ({', '.join(details)})" if details else "")
        return Identity(kind="cia402", model=model.strip(),
                        serial="" if serial is None else str(serial), firmware=firmware,
                        address=self.device.removeprefix("cia402 "))

    def close(self) -> None:
        """Forget the node (and disconnect the network if the stage opened it); idempotent."""
        if self._closed:
            return
        self._closed = True
        for pdo in {id(m): m for m in (self._tpdo, *self._rpdo_for.values()) if m}.values():
            if pdo is self._tpdo and pdo.cob_id is not None:
                self._network.unsubscribe(pdo.cob_id, pdo.on_message)
        if self._owns_network:
            self._network.disconnect()
        elif self._network.get(self.config.node_id) is self._node:
            del self._network[self.config.node_id]

    # --- CiA 402 beyond the Positioner ---------------------------------------------------------

    def state(self) -> str:
        """The drive's CiA 402 state name, from the statusword."""
        return state_name(self._statusword())

    def enable(self, timeout_s: float | None = None) -> None:
        """Walk the state machine to OPERATION ENABLED (shutdown 0x06 → switch on 0x07 →
        enable 0x0F), checking each statusword transition within ``state_timeout_s``. A drive in
        FAULT raises :class:`DriveFault`: resetting a fault is :meth:`reset_fault`'s job."""
        deadline = None if timeout_s is None else self._clock.now() + timeout_s
        sw = self._statusword()
        self._raise_if_fault(sw, "enable")
        state = state_name(sw)
        if state == NOT_READY:  # the drive leaves it on its own after its self-test
            sw = self._wait_state(SWITCH_ON_DISABLED, None, deadline)
            state = state_name(sw)
        while state != OPERATION_ENABLED:
            step = _ENABLE_STEPS.get(state)
            if step is None:
                raise DeviceFault(self.device, f"cannot enable from state {state} "
                                  f"(statusword 0x{sw:04X})")
            command, expected = step
            self._controlword(command)
            sw = self._wait_state(expected, command, deadline)
            state = expected
        if not self._configured:
            self._configure_profile()

    def reset_fault(self, timeout_s: float | None = None) -> None:
        """Fault reset: controlword bit 7 rising edge, then wait until the drive leaves FAULT
        (it goes to SWITCH ON DISABLED; :meth:`enable` or the next move re-enables it). A fault
        that persists raises :class:`DriveFault` with its error code."""
        sw = self._statusword()
        if state_name(sw) not in (FAULT, FAULT_REACTION_ACTIVE):
            return
        limit = self.config.state_timeout_s if timeout_s is None else timeout_s
        deadline = self._clock.now() + limit
        self._controlword(CW_DISABLE_VOLTAGE)  # bit 7 low, so the reset below is a rising edge
        self._controlword(CW_FAULT_RESET)
        while True:
            sw = self._statusword()
            if state_name(sw) not in (FAULT, FAULT_REACTION_ACTIVE):
                self._controlword(CW_DISABLE_VOLTAGE)  # release bit 7 again
                self._target_counts = None
                return
            if self._clock.now() >= deadline:
                code = self._error_code_quietly()
                raise DriveFault(self.device, "fault reset did not clear FAULT within "
                                 f"{limit:g} s, error code "
                                 + ("unreadable" if code is None else error_code_text(code)),
                                 code)
            self._clock.sleep(self.config.poll_interval_s)

    # --- waits ---------------------------------------------------------------------------------

    def _wait_on_target(self, target: int, deadline: float) -> None:
        try:
            self._wait_on_target_counts(target, deadline)
        finally:
            # Waited for, successfully or not: a later wait_settled() waits for rest instead.
            self._target_counts = None

    def _wait_on_target_counts(self, target: int, deadline: float) -> None:
        target_deg = target / self.config.counts_per_deg
        tol_counts = self.config.tolerance_deg * abs(self.config.counts_per_deg)

        def reached(sw: int) -> bool:
            if sw & SW_ERROR:
                self._halt_quietly()
                raise DeviceFault(self.device, f"following error while moving to "
                                  f"{target_deg:g} deg (statusword 0x{sw:04X})")
            return bool(sw & SW_TARGET_REACHED)

        try:
            sw = self._poll(f"move to {target_deg:g} deg", deadline, reached)
        except StageTimeout:
            self._halt_quietly()
            raise
        # The position from the sample that said "target reached", when the TPDO maps it.
        actual = self._last_position if self._last_position is not None \
            else self._position_counts()
        if abs(actual - target) > tol_counts:
            why = " with internal limit active (target clipped?)" if sw & SW_INTERNAL_LIMIT else ""
            raise DeviceFault(self.device, f"target reached{why} but position actual "
                              f"{actual / self.config.counts_per_deg:g} deg is not the target "
                              f"{target_deg:g} deg (tolerance {self.config.tolerance_deg:g} deg)")

    def _poll(self, what: str, deadline: float, done: Callable[[int], bool]) -> int:
        """Poll the statusword until ``done(sw)``; a FAULT raises :class:`DriveFault`, the
        deadline (station time) a ``DeviceFault`` saying what was not done within it."""
        start = self._clock.now()
        while True:
            sw = self._statusword()
            self._raise_if_fault(sw, what)
            if done(sw):
                return sw
            now = self._clock.now()
            if now >= deadline:
                raise StageTimeout(self.device, f"{what} not within "
                                   f"{max(0.0, deadline - start):g} s (statusword 0x{sw:04X}, "
                                   f"{state_name(sw)})")
            self._clock.sleep(min(self.config.poll_interval_s, deadline - now))

    def _wait_state(self, expected: str, command: int | None, deadline: float | None) -> int:
        step_deadline = self._clock.now() + self.config.state_timeout_s
        if deadline is not None:
            step_deadline = min(step_deadline, deadline)
        after = "" if command is None else f" after controlword 0x{command:04X}"
        return self._poll(f"state {expected}{after}", step_deadline,
                          lambda sw: state_name(sw) == expected)

    def _set_mode(self, mode: int, deadline: float | None) -> None:
        """Write modes of operation 0x6060 and wait for the display 0x6061 to show it: a drive may
        refuse a mode without an abort, and canopen's own setter would hide it."""
        if self._read_int(OD_MODE_DISPLAY, 0, "modes of operation display") == mode:
            return
        if OD_MODE in self._rpdo_for:
            self._transmit({OD_MODE: mode})
        else:
            self._write(OD_MODE, 0, mode, "modes of operation")
        start = self._clock.now()
        limit = start + self.config.state_timeout_s
        if deadline is not None:
            limit = min(limit, deadline)
        while True:
            shown = self._read_int(OD_MODE_DISPLAY, 0, "modes of operation display")
            if shown == mode:
                return
            if self._clock.now() >= limit:
                raise StageTimeout(self.device, f"modes of operation display 0x6061 shows "
                                   f"{shown} {max(0.0, limit - start):g} s after writing "
                                   f"0x6060 = {mode}")
            self._clock.sleep(self.config.poll_interval_s)

    def _raise_if_fault(self, sw: int, what: str) -> None:
        state = state_name(sw)
        if state in (FAULT, FAULT_REACTION_ACTIVE):
            code = self._error_code_quietly()
            text = "unreadable" if code is None else error_code_text(code)
            raise DriveFault(self.device, f"{what}: drive in {state}, error code {text} "
                             f"(statusword 0x{sw:04X})", code)

    def _halt_quietly(self) -> None:
        """Halt after a failed wait; the failure being reported matters more than this one."""
        with contextlib.suppress(DeviceError):
            self._controlword(CW_ENABLE_OPERATION | CW_HALT)

    def _error_code_quietly(self) -> int | None:
        try:
            return self._read_int(OD_ERROR_CODE, 0, "error code")
        except DeviceError:
            return None

    def _configure_profile(self) -> None:
        cpd = abs(self.config.counts_per_deg)
        if self.config.velocity_deg_s is not None:
            self._write(OD_PROFILE_VELOCITY, 0, round(self.config.velocity_deg_s * cpd),
                        "profile velocity")
        if self.config.acceleration_deg_s2 is not None:
            counts_s2 = round(self.config.acceleration_deg_s2 * cpd)
            self._write(OD_PROFILE_ACCELERATION, 0, counts_s2, "profile acceleration")
            self._write(OD_PROFILE_DECELERATION, 0, counts_s2, "profile deceleration")
        self._configured = True

    # --- SDO access ----------------------------------------------------------------------------

    @property
    def uses_pdo(self) -> bool:
        """Whether the stage talks to the drive by PDO (known after the first command)."""
        return self._tpdo is not None

    def _statusword(self) -> int:
        self._link()
        self._last_position = None
        if self._tpdo is None:
            return self._read_int(OD_STATUSWORD, 0, "statusword")
        values = self._sample()
        position = values.get(OD_POSITION_ACTUAL)
        self._last_position = None if position is None else int(position)
        return int(values[OD_STATUSWORD])

    def _position_counts(self) -> int:
        return self._read_int(OD_POSITION_ACTUAL, 0, "position actual")

    def _controlword(self, value: int, *, target: int | None = None) -> None:
        self._link()
        if OD_CONTROLWORD not in self._rpdo_for:
            self._write(OD_CONTROLWORD, 0, value, f"controlword 0x{value:04X}")
            return
        objects = {OD_CONTROLWORD: value}
        if target is not None and OD_TARGET_POSITION in self._rpdo_for:
            objects[OD_TARGET_POSITION] = target
        self._transmit(objects)

    # --- PDO access ----------------------------------------------------------------------------

    def _link(self) -> None:
        """Read the PDO mapping once (SDO) and, when it is usable, start the node."""
        if self._linked:
            return
        rpdo_for: dict[int, PdoMap] = {}
        tpdo: PdoMap | None = None
        if self.config.use_pdo:
            for pdo_map in (self._node.rpdo.map or {}).values():
                if self._read_map(pdo_map, 0x1400, 0x1600, "RPDO"):
                    for var in pdo_map.map:
                        rpdo_for.setdefault(var.index, pdo_map)
            for pdo_map in (self._node.tpdo.map or {}).values():
                if tpdo is None and self._read_map(pdo_map, 0x1800, 0x1A00, "TPDO") \
                        and 1 <= int(pdo_map.trans_type or 0) <= 240 \
                        and any(v.index == OD_STATUSWORD for v in pdo_map.map):
                    tpdo = pdo_map
        self._linked = True  # also when reading failed half-way: SDO then, and no retry storm
        if tpdo is None or OD_CONTROLWORD not in rpdo_for:
            return
        if self._od.get_variable(0x1005, 0) is not None:
            self._sync_cob_id = self._read_int(0x1005, 0, "COB-ID SYNC") & 0x7FF
        self._network.subscribe(int(tpdo.cob_id or 0), tpdo.on_message)
        self._rpdo_for, self._tpdo = rpdo_for, tpdo
        self._node.nmt.send_command(0x01)  # start remote node: PDOs run in OPERATIONAL only

    def _read_map(self, pdo_map: PdoMap, com_base: int, map_base: int, kind: str) -> bool:
        """Fill ``pdo_map`` from the drive (SDO); False for a PDO the drive does not have or
        has switched off (COB-ID bit 31)."""
        number = pdo_map.com_record.od.index - com_base
        com, mapping = com_base + number, map_base + number
        if self._od.get_variable(com, 1) is None or self._od.get_variable(mapping, 0) is None:
            return False
        name = f"{kind}{number + 1}"
        try:
            cob_id = self._read_int(com, 1, f"{name} COB-ID")
            if cob_id & (1 << 31):
                return False
            trans_type = self._read_int(com, 2, f"{name} transmission type")
            entries = [self._read_int(mapping, sub, f"{name} mapping entry {sub}")
                       for sub in range(1, self._read_int(mapping, 0, f"{name} mapping") + 1)]
        except _MissingObject:
            return False
        pdo_map.clear()
        for entry in entries:
            index, subindex, bits = entry >> 16, (entry >> 8) & 0xFF, entry & 0xFF
            if not index or not bits:
                continue
            if bits % 8 or self._od.get_variable(index, subindex) is None:
                return False  # not byte-aligned or not in the EDS: not ours to decode
            pdo_map.add_variable(index, subindex, bits)
        pdo_map.cob_id = cob_id & 0x7FF
        pdo_map.enabled = True
        pdo_map.trans_type = trans_type
        return bool(pdo_map.map)

    def _transmit(self, objects: Mapping[int, int]) -> None:
        """Send the RPDO(s) mapping ``objects`` (index → value; other mapped objects keep the
        value last sent); a synchronous RPDO is followed by a SYNC, which makes it act."""
        maps: dict[int, PdoMap] = {}
        for index, value in objects.items():
            pdo_map = self._rpdo_for[index]
            pdo_map[index].raw = value
            maps[id(pdo_map)] = pdo_map
        try:
            with self._sdo_lock:
                for pdo_map in maps.values():
                    self._network.send_message(int(pdo_map.cob_id or 0), bytes(pdo_map.data))
                    if int(pdo_map.trans_type or 255) <= 240:
                        self._network.send_message(self._sync_cob_id, b"")
        except can.CanError as exc:
            raise DeviceNotAnswering(self.device, f"RPDO with 0x{min(objects):04X}: CAN error "
                                     f"{exc}") from None

    def _sample(self) -> dict[int, int | float | str | bytes]:
        """A fresh TPDO: send SYNCs (as many as its transmission type counts) and wait for it,
        retrying like an SDO read (counted in ``retries``)."""
        pdo_map = self._tpdo
        assert pdo_map is not None
        syncs = int(pdo_map.trans_type or 1)
        attempts = 1 + self.config.read_retries
        for attempt in range(attempts):
            if attempt:
                self.retries += 1
            with self._sdo_lock, pdo_map.receive_condition:
                # Armed before the SYNC goes out: the TPDO may arrive before we would wait.
                pdo_map.is_received = False
                try:
                    for _ in range(syncs):
                        self._network.send_message(self._sync_cob_id, b"")
                except can.CanError as exc:
                    raise DeviceNotAnswering(self.device, f"SYNC: CAN error {exc}") from None
                got = pdo_map.receive_condition.wait_for(lambda: pdo_map.is_received,
                                                         self.config.sdo_timeout_s)
                if got:
                    self.pdo_samples += 1
                    return {var.index: var.raw for var in pdo_map.map}
        raise DeviceNotAnswering(self.device, f"no {pdo_map.name} with the statusword 0x6041 "
                                 f"after SYNC in {attempts} attempts of "
                                 f"{self.config.sdo_timeout_s:g} s")

    def _variable(self, index: int, subindex: int, what: str) -> ODVariable:
        var = self._od.get_variable(index, subindex)
        if var is None:
            raise ProtocolError(self.device, f"{what} 0x{index:04X}:{subindex:02X} is not in the "
                                "drive's EDS")
        return var

    def _read(self, index: int, subindex: int, what: str) -> int | float | str | bytes:
        """Upload one object, retrying (counted in ``retries``) when the drive does not answer:
        reads are idempotent."""
        var = self._variable(index, subindex, what)
        ref = f"{what} 0x{index:04X}:{subindex:02X}"
        attempts = 1 + self.config.read_retries
        last = ""
        for attempt in range(attempts):
            if attempt:
                self.retries += 1
            try:
                with self._sdo_lock:
                    data = self._node.sdo.upload(index, subindex)
            except SdoAbortedError as exc:
                raise self._abort_error(exc, f"read {ref}") from None
            except SdoCommunicationError as exc:
                last = str(exc)
                continue
            except can.CanError as exc:
                raise DeviceNotAnswering(self.device, f"read {ref}: CAN error {exc}") from None
            value = var.decode_raw(data)
            return bytes(value) if isinstance(value, bytearray) else value
        if last.startswith("No SDO response"):
            raise DeviceNotAnswering(self.device, f"no SDO response to read {ref} in {attempts} "
                                     f"attempts of {self.config.sdo_timeout_s:g} s")
        raise ProtocolError(self.device, f"read {ref}: {last} ({attempts} attempts)")

    def _read_int(self, index: int, subindex: int, what: str) -> int:
        value = self._read(index, subindex, what)
        if not isinstance(value, int):
            raise ProtocolError(self.device, f"{what} 0x{index:04X}:{subindex:02X}: expected an "
                                f"integer, got {value!r}")
        return value

    def _optional_int(self, index: int, subindex: int, what: str) -> int | None:
        if self._od.get_variable(index, subindex) is None:
            return None
        try:
            return self._read_int(index, subindex, what)
        except _MissingObject:
            return None

    def _optional_str(self, index: int, what: str) -> str:
        if self._od.get_variable(index, 0) is None:
            return ""
        try:
            value = self._read(index, 0, what)
        except _MissingObject:
            return ""
        return value.strip() if isinstance(value, str) else str(value)

    def _write(self, index: int, subindex: int, value: int, what: str) -> None:
        """Download one object; not retried (see ``Cia402Config.read_retries``)."""
        var = self._variable(index, subindex, what)
        ref = f"{what} 0x{index:04X}:{subindex:02X}"
        try:
            data = var.encode_raw(value)
        except (ValueError, TypeError, OverflowError) as exc:  # struct.error is a ValueError
            raise ValueError(f"{self.device}: {ref} = {value!r} does not fit: {exc}") from None
        try:
            with self._sdo_lock:
                self._node.sdo.download(index, subindex, data)
        except SdoAbortedError as exc:
            raise self._abort_error(exc, f"write {ref} = {value}") from None
        except SdoCommunicationError as exc:
            if str(exc).startswith("No SDO response"):
                raise DeviceNotAnswering(self.device, f"no SDO response to write {ref} within "
                                         f"{self.config.sdo_timeout_s:g} s") from None
            raise ProtocolError(self.device, f"write {ref}: {exc}") from None
        except can.CanError as exc:
            raise DeviceNotAnswering(self.device, f"write {ref}: CAN error {exc}") from None

    def _abort_error(self, exc: SdoAbortedError, what: str) -> DeviceError:
        text = f"{what}: SDO abort {exc}"
        if exc.code in _MISSING_OBJECT_ABORTS:
            return _MissingObject(self.device, text)
        if exc.code in _FAULT_ABORTS:
            return DeviceFault(self.device, text)
        return ProtocolError(self.device, text)


class _MissingObject(ProtocolError):
    """The drive has no such object (abort 0x06020000 / 0x06090011): optional objects are
    skipped, mandatory ones stay a protocol error."""
