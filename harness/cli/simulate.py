"""``harness simulate stage``: serve a simulated stage controller on a pseudo-terminal.

    harness simulate stage --protocol zaber-ascii|smc100|cia402 [--time-scale X] [--fault SPEC]...

The device path (e.g. ``/dev/pts/7``) is printed alone on the first line of stdout, so a
script or a test can ``readline()`` it and open it with the real driver; the simulator serves
until SIGINT or SIGTERM and then exits 0. Time runs at X station seconds per wall-clock second
(default 1 = real time), so a driver using ``ScaledClock(X)`` sees consistent motion.

Fault specs: ``NAME[,key=value...]``, persistent unless ``count=N`` is given, e.g.
``--fault stall``, ``--fault flag,flag=FQ``, ``--fault drop,count=3``,
``--fault slow,delay_s=0.5``, parsed by the simulator's own ``parse_fault``
(:data:`drivers.sim.zaber_sim.FAULTS`; the SMC100 simulator's ``FaultKind`` values).

``--protocol cia402`` serves a CiA 402 drive (node ``--address``, 1000 counts/°) behind a
simulated slcan USB-CAN adapter on the pty (:mod:`drivers.sim.slcan_bridge`): a station file
reaches it with ``interface = "slcan"``, ``channel = "<the pty>"``. It takes no ``--fault``.

This module imports no driver at import time (only when a simulator is started), so the core
stays hardware-free and the SMC100 simulator is needed only for ``--protocol smc100``.
"""

from __future__ import annotations

import argparse
import contextlib
import signal
import sys
import threading
from collections.abc import Iterator, Sequence
from types import FrameType
from typing import Any

from harness.core.errors import HarnessError, InputError

PROTOCOLS = ("zaber-ascii", "smc100", "cia402")
#: Encoder counts per degree of the simulated CiA 402 drive (what its station file must say).
CIA402_COUNTS_PER_DEG = 1000.0


def _positive(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a number") from None
    if not value > 0:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a positive number")
    return value


def register(sub: Any) -> None:
    """Add the ``simulate`` sub-command to ``sub`` (an argparse sub-parsers action)."""
    p: argparse.ArgumentParser = sub.add_parser(
        "simulate", help="serve a simulated device on a pty",
        description="Serve a simulated device on a pseudo-terminal for a driver to talk to.")
    targets = p.add_subparsers(dest="target", required=True, metavar="DEVICE")
    s: argparse.ArgumentParser = targets.add_parser(
        "stage", help="a stage controller (Zaber ASCII, Newport SMC100 or CiA 402 on slcan)",
        description="Serve a simulated stage controller on a pty: prints the device path on "
                    "the first line of stdout, serves until SIGINT/SIGTERM, exits 0.")
    s.add_argument("--protocol", choices=PROTOCOLS, default="zaber-ascii",
                   help="controller protocol (default zaber-ascii)")
    s.add_argument("--time-scale", type=_positive, default=1.0, metavar="X",
                   help="station seconds per wall-clock second (default 1 = real time)")
    s.add_argument("--fault", action="append", default=[], metavar="SPEC",
                   help="inject a fault, NAME[,key=value...] (persistent unless count=N); "
                        "repeatable")
    s.add_argument("--address", type=int, default=1,
                   help="device address (Zaber 1..99, SMC100 1..31, CiA 402 node id 1..127; "
                        "default 1)")
    s.add_argument("--homed", action="store_true",
                   help="zaber-ascii: start referenced (no homing needed)")
    s.add_argument("--start-deg", type=float, default=0.0,
                   help="true table angle at power on, degrees (default 0)")
    s.set_defaults(func=run_stage)


def build_stage_simulator(protocol: str, clock: Any, world: Any, *, address: int = 1,
                          homed: bool = False, start_deg: float = 0.0,
                          faults: Sequence[str] = ()) -> Any:
    """A stage simulator (a LineDevice) for ``protocol`` on ``clock``/``world``, with the
    fault specs armed. Raises InputError for a bad address or fault spec."""
    try:
        if protocol == "zaber-ascii":
            from drivers.sim.zaber_sim import ZaberSimulator, parse_fault

            sim: Any = ZaberSimulator(clock, world, device=address, homed=homed,
                                      power_on_deg=start_deg)
            for spec in faults:
                sim.inject(parse_fault(spec, default_count=None))
            return sim
        if protocol == "smc100":
            try:
                from drivers.sim import smc100_sim
            except ImportError as exc:
                raise InputError(f"the smc100 simulator is not available "
                                 f"({exc})") from None
            if start_deg:
                sim = smc100_sim.Smc100Simulator(clock, world=world, address=address,
                                                 start_deg=start_deg)
            else:
                sim = smc100_sim.Smc100Simulator(clock, world=world, address=address)
            for spec in faults:
                sim.inject(smc100_sim.parse_fault(spec, default_count=None))
            return sim
    except ValueError as exc:
        raise InputError(str(exc)) from None
    raise InputError(f"unknown stage protocol {protocol!r}; expected one of "
                     f"{', '.join(PROTOCOLS)}")


@contextlib.contextmanager
def _served(args: argparse.Namespace, clock: Any, world: Any) -> Iterator[str]:
    """The simulator for ``args`` running on a pty; yields the pty's path."""
    if args.protocol != "cia402":
        from drivers.sim.serial_transport import PtyServer

        sim = build_stage_simulator(args.protocol, clock, world, address=args.address,
                                    homed=args.homed, start_deg=args.start_deg,
                                    faults=args.fault)
        with PtyServer(sim) as server:
            yield server.port
        return
    import can

    from drivers.sim.cia402_sim import Cia402DriveSim, unique_channel
    from drivers.sim.slcan_bridge import SlcanPtyBridge

    if args.fault:
        raise InputError("--fault: the cia402 simulator takes no faults from the command line")
    if not 1 <= args.address <= 127:
        raise InputError(f"--address {args.address}: a CANopen node id is 1..127")
    channel = unique_channel()
    drive = Cia402DriveSim.start(channel, clock=clock, world=world, node_id=args.address,
                                 counts_per_deg=CIA402_COUNTS_PER_DEG,
                                 power_on_angle_deg=args.start_deg, pdo=True)
    bus = can.Bus(interface="virtual", channel=channel)
    bridge = SlcanPtyBridge(bus).start()
    try:
        yield bridge.port
    finally:
        bridge.stop()
        bus.shutdown()
        drive.close()


def run_stage(args: argparse.Namespace) -> int:
    from drivers.base import ScaledClock
    from drivers.sim.world import World

    clock = ScaledClock(args.time_scale)
    world = World(clock)
    stop = threading.Event()

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop.set()

    previous = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        with _served(args, clock, world) as port:
            print(port, flush=True)
            print(f"harness simulate: {args.protocol} stage on {port} at time scale "
                  f"{args.time_scale:g}; SIGINT or SIGTERM stops it", file=sys.stderr,
                  flush=True)
            while not stop.wait(0.2):  # a timed wait: signal handlers run between waits
                pass
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m harness.cli.simulate stage ...``: the sub-command on its own (the same as
    ``harness simulate stage ...`` once it is wired into :mod:`harness.cli`)."""
    parser = argparse.ArgumentParser(prog="harness")
    register(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["simulate", *(sys.argv[1:] if argv is None else argv)])
    try:
        code: int = args.func(args)
    except HarnessError as exc:
        print(f"harness simulate: {exc}", file=sys.stderr)
        return exc.exit_code
    return code


if __name__ == "__main__":
    raise SystemExit(main())
