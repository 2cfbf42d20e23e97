"""Per-bus reading of a plate: each I2C bus's ADS1100s are read by a worker of their own, so the
buses' transfers overlap in station time, while the codes, their order, the errors and the
retry counts are those of a single-threaded read, and a simulated read replays bit-identically
whatever the threads' scheduling (decision 6 of docs/design.md)."""

from __future__ import annotations

import errno
import os
import random
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass

import pytest

from drivers.ads1100 import Ads1100, bus_groups, read_parallel
from drivers.base import MonotonicClock, Samples, VirtualClock, run_overlapped
from drivers.errors import DeviceError, DeviceFault, DeviceNotAnswering
from drivers.sim.ads1100_chip import Ads1100Chip
from drivers.sim.i2c_bus import SimI2cBus
from drivers.sim.station import SimStation, build_sim_station

#: ADS1100 single-shot at 128 SPS: a start (0.2 ms) and a poll (0.38 ms) per conversion at
#: 100 kHz, so 16 channels on one bus (9.3 ms) outlast the 7.8 ms conversion and 8 do not
RATE_SPS = 128
PERIOD_S = 1.0 / RATE_SPS
TRANSFERS_S = (20 + 38) / 100_000.0


@dataclass
class Plate:
    """A simulated plate (8 dual-axis units, four per bus) and a driver per channel."""

    sim: SimStation
    channels: list[Ads1100]

    def chip(self, bus: int, address: int) -> Ads1100Chip:
        chip = self.sim.buses[bus].device(address)
        assert isinstance(chip, Ads1100Chip)
        return chip


def _plate(seed: int = 7, *, units: int = 8, single_shot: bool = True,
           rate: int = RATE_SPS) -> Plate:
    sim = build_sim_station(n_units=units, seed=seed, use_pty=False)
    chans = [Ads1100(sim.bus(c.bus_number), c.address, sim.clock, bus_number=c.bus_number)
             for rig in sim.rigs for c in rig.channels]
    for ch in chans:
        ch.configure(data_rate_sps=rate, pga=1, single_shot=single_shot)
    sim.on_position(0, 0)  # the noise streams' context: run 1, position 1
    return Plate(sim, chans)


@pytest.fixture
def plates() -> Iterator[Callable[..., Plate]]:
    made: list[Plate] = []

    def make(seed: int = 7, *, units: int = 8, single_shot: bool = True,
             rate: int = RATE_SPS) -> Plate:
        made.append(_plate(seed, units=units, single_shot=single_shot, rate=rate))
        return made[-1]

    yield make
    for p in made:
        p.sim.close()


def _timed(plate: Plate, chans: Sequence[Ads1100], n: int, **kw: bool
           ) -> tuple[list[Samples], float]:
    clock = plate.sim.clock
    t0 = clock.now()
    got = read_parallel(chans, n, **kw)
    return got, clock.now() - t0


def _codes(samples: Sequence[Samples]) -> list[tuple[int, ...]]:
    return [s.codes for s in samples]


# --- overlap ------------------------------------------------------------------------------------


def test_two_buses_are_read_in_the_time_of_one(plates: Callable[..., Plate]) -> None:
    n = 32
    one_bus = plates()
    bus1 = [c for c in one_bus.channels if c.bus_number == 1]
    assert len(bus1) == 8
    _, t_one = _timed(one_bus, bus1, n)
    both = plates()
    assert {c.bus_number for c in both.channels} == {1, 2}
    _, t_both = _timed(both, both.channels, n)
    # each bus has its own worker: the second bus's transfers overlap the first's
    assert t_both == pytest.approx(t_one, rel=1e-9)
    # n conversions paced by the period plus one start and poll each, the channels' first
    # conversions staggered by their transfers: not bus-limited
    assert t_both == pytest.approx(n * (PERIOD_S + TRANSFERS_S) + 7 * TRANSFERS_S, rel=0.01)
    # one thread serving both buses is bus-limited: 16 starts and polls per conversion
    lockstep = plates()
    _, t_lockstep = _timed(lockstep, lockstep.channels, n, per_bus=False)
    assert n * 16 * TRANSFERS_S <= t_lockstep <= (n + 1) * 16 * TRANSFERS_S + PERIOD_S
    assert t_lockstep > 1.08 * t_both


def test_each_bus_keeps_its_own_timeline_and_the_clock_ends_at_the_slower(
        plates: Callable[..., Plate]) -> None:
    p = plates()
    slow = [c for c in p.channels if c.bus_number == 1]          # 8 channels
    fast = [c for c in p.channels if c.bus_number == 2][:1]      # 1 channel
    t0 = p.sim.clock.now()
    got, elapsed = _timed(p, fast + slow, 16)
    # both buses started at the call: the first conversions of both begin at once
    assert got[0].t_first_s == pytest.approx(got[1].t_first_s, abs=1e-9)
    assert got[0].t_first_s - t0 < PERIOD_S + 2 * TRANSFERS_S
    # the caller's clock moved on by the busier bus's time, as one sleep of it would
    assert p.sim.clock.now() == pytest.approx(max(s.t_last_s for s in got), abs=1e-12)
    assert elapsed == pytest.approx(max(s.t_last_s for s in got) - t0)
    # the busy bus's last channel started 7 transfers later, so it ends after the lone one
    assert got[-1].t_last_s == pytest.approx(got[0].t_last_s + 7 * TRANSFERS_S, rel=1e-6)


# --- order and values ---------------------------------------------------------------------------


@pytest.mark.parametrize("single_shot", [True, False])
def test_same_seed_gives_the_same_codes_as_a_single_threaded_read(
        plates: Callable[..., Plate], single_shot: bool) -> None:
    rate = RATE_SPS if single_shot else 32
    per_bus = plates(11, single_shot=single_shot, rate=rate)
    lockstep = plates(11, single_shot=single_shot, rate=rate)
    order = list(range(16))
    random.Random(3).shuffle(order)  # the buses' channels interleaved in the order asked
    got = read_parallel([per_bus.channels[i] for i in order], 24)
    want = read_parallel([lockstep.channels[i] for i in order], 24, per_bus=False)
    assert _codes(got) == _codes(want)
    assert [s.saturated for s in got] == [s.saturated for s in want]
    assert len({s.codes for s in got}) == 16  # every channel its own stream: order matters
    # the codes really are per channel: asking in plate order returns them permuted back
    again = plates(11, single_shot=single_shot, rate=rate)
    plate_order = read_parallel(again.channels, 24)
    assert [plate_order[i].codes for i in order] == _codes(got)


def test_a_plate_on_one_bus_reads_exactly_as_before(plates: Callable[..., Plate]) -> None:
    a, b = plates(5, units=4), plates(5, units=4)
    got = read_parallel(a.channels, 20)
    want = read_parallel(b.channels, 20, per_bus=False)
    assert got == want  # codes and times alike: one bus, one worker, the calling thread
    assert a.sim.clock.now() == b.sim.clock.now()


def test_bus_groups_follow_the_bus_object_in_plate_order(plates: Callable[..., Plate]) -> None:
    p = plates()
    chans = [p.channels[i] for i in (9, 0, 1, 8, 15)]
    assert bus_groups(chans) == [[0, 3, 4], [1, 2]]
    # two buses that share a number are still two adapters
    clock = VirtualClock()
    x, y = SimI2cBus(1, clock=clock), SimI2cBus(1, clock=clock)
    twins = [Ads1100(x, 0x48, clock, bus_number=1), Ads1100(y, 0x48, clock, bus_number=1)]
    assert bus_groups(twins) == [[0], [1]]


# --- errors and retries -------------------------------------------------------------------------


def _error(plate: Plate, **kw: bool) -> DeviceError:
    with pytest.raises(DeviceError) as info:
        read_parallel(plate.channels, 16, **kw)
    return info.value


@pytest.mark.parametrize("errno_code", [errno.EREMOTEIO, errno.ENXIO, errno.EIO,
                                        errno.ETIMEDOUT])
def test_a_bus_that_stops_answering_raises_the_same_error_as_before(
        plates: Callable[..., Plate], errno_code: int) -> None:
    errors = []
    for per_bus in (True, False):
        p = plates()
        p.sim.buses[2].inject_nack(0x4B, None, errno_code=errno_code)
        errors.append(_error(p, per_bus=per_bus))
    got, want = errors
    assert isinstance(got, DeviceNotAnswering)
    assert type(got) is type(want)
    assert got.device == want.device == "i2c-2:0x4b"
    assert str(got) == str(want)
    assert f"[Errno {errno_code}]" in str(got)


def test_a_stuck_converter_raises_the_same_fault_as_before(plates: Callable[..., Plate]) -> None:
    errors = []
    for per_bus in (True, False):
        p = plates()
        p.chip(1, 0x4A).stuck_busy = True
        errors.append(_error(p, per_bus=per_bus))
    got, want = errors
    assert isinstance(got, DeviceFault) and isinstance(want, DeviceFault)
    assert got.device == want.device == "i2c-1:0x4a"
    assert "ST/BSY never cleared" in str(got)


def test_of_two_failing_buses_the_earlier_failure_is_raised(
        plates: Callable[..., Plate]) -> None:
    # bus 1: a converter that never finishes (seen after 5 periods); bus 2: a NACK at once
    for per_bus in (True, False):
        p = plates()
        p.chip(1, 0x48).stuck_busy = True
        p.sim.buses[2].inject_nack(0x4C, None)
        err = _error(p, per_bus=per_bus)
        assert isinstance(err, DeviceNotAnswering) and err.device == "i2c-2:0x4c"
    # listed the other way round, the error is still the one that happened first
    p = plates()
    p.chip(1, 0x48).stuck_busy = True
    p.sim.buses[2].inject_nack(0x4C, None)
    with pytest.raises(DeviceNotAnswering, match="i2c-2:0x4c"):
        read_parallel(p.channels[8:] + p.channels[:8], 16)


def test_a_failing_bus_leaves_the_plate_readable_once_cleared(
        plates: Callable[..., Plate]) -> None:
    p = plates()
    p.sim.buses[1].inject_nack(0x49, None)
    t0 = p.sim.clock.now()
    _error(p)
    assert p.sim.clock.now() > t0  # the read's time went by, none of it went back
    p.sim.buses[1].clear_faults()
    got = read_parallel(p.channels, 4)
    assert all(len(s.codes) == 4 for s in got)


def test_retries_are_counted_per_channel_as_before(plates: Callable[..., Plate]) -> None:
    counts = []
    codes = []
    for per_bus in (True, False):
        p = plates(2)
        p.sim.buses[2].inject_nack(0x49, 2)      # transient: two NACKs, then answers
        p.sim.buses[1].inject_nack(0x4E, 1, errno_code=errno.ETIMEDOUT)
        got = read_parallel(p.channels, 16, per_bus=per_bus)
        counts.append([c.retries for c in p.channels])
        codes.append(_codes(got))
    assert counts[0] == counts[1]
    by_device = {f"i2c-{c.bus_number}:0x{c.address:02x}": r
                 for c, r in zip(plates().channels, counts[0], strict=True)}
    assert by_device["i2c-2:0x49"] == 2 and by_device["i2c-1:0x4e"] == 1
    assert sum(counts[0]) == 3
    assert codes[0] == codes[1]  # a retried transfer costs time, never a different code


# --- determinism --------------------------------------------------------------------------------


def _fingerprint(seed: int) -> tuple[object, ...]:
    p = _plate(seed)
    try:
        p.sim.buses[2].inject_nack(0x4A, 1)
        reads = [read_parallel(p.channels, 12) for _ in range(3)]
        return (tuple(tuple(r) for r in reads), p.sim.clock.now(),
                tuple(c.retries for c in p.channels))
    finally:
        p.sim.close()


def test_a_simulated_read_replays_bit_identically_under_load() -> None:
    reference = _fingerprint(4)
    stop = threading.Event()

    def burn() -> None:  # other Python threads competing for the interpreter
        x = 0
        while not stop.is_set():
            x = (x * 31 + 7) % 1_000_003

    old = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)  # switch threads as often as the interpreter can
    burners = [threading.Thread(target=burn, daemon=True) for _ in range(3)]
    for t in burners:
        t.start()
    try:
        runs = [_fingerprint(4) for _ in range(3)]
    finally:
        stop.set()
        for t in burners:
            t.join()
        sys.setswitchinterval(old)
    assert all(r == reference for r in runs)  # codes, station times, clock and retries
    assert _fingerprint(5)[0] != reference[0]  # and the fingerprint does see the seed


# --- run_overlapped -----------------------------------------------------------------------------


def test_overlapped_tasks_run_on_timelines_of_their_own() -> None:
    clock = VirtualClock(start_s=100.0)
    seen: dict[str, list[float]] = {}

    def task(name: str, steps: Sequence[float]) -> Callable[[threading.Event], str]:
        def run(stop: threading.Event) -> str:
            seen[name] = [clock.now()]
            for s in steps:
                clock.sleep(s)
                seen[name].append(clock.now())
            return name
        return run

    out = run_overlapped(clock, [task("a", [1.0, 1.0]), task("b", [0.5, 3.0])])
    assert [o.value for o in out] == ["a", "b"]
    assert [o.end_s for o in out] == [102.0, 103.5]
    assert seen == {"a": [100.0, 101.0, 102.0], "b": [100.0, 100.5, 103.5]}
    assert clock.now() == 103.5  # the longest task's time, once
    assert run_overlapped(clock, []) == []


def test_one_task_runs_in_the_calling_thread_and_errors_are_returned() -> None:
    clock = VirtualClock()
    caller = threading.current_thread()
    out = run_overlapped(clock, [lambda stop: threading.current_thread() is caller])
    assert out[0].value is True and out[0].error is None

    def fail(stop: threading.Event) -> None:
        clock.sleep(2.0)
        raise DeviceNotAnswering("i2c-9:0x48", "read: no acknowledge")

    out2 = run_overlapped(clock, [fail, lambda stop: clock.sleep(5.0)])
    assert isinstance(out2[0].error, DeviceNotAnswering) and out2[0].end_s == 2.0
    assert out2[1].error is None
    # on a virtual clock the failure stopped nobody: the other task slept its 5 s
    assert clock.now() == 5.0


def test_on_a_real_clock_a_failure_stops_the_other_tasks() -> None:
    stopped = threading.Event()

    def fail(stop: threading.Event) -> None:
        raise DeviceFault("i2c-1:0x48", "stuck")

    def wait(stop: threading.Event) -> None:
        if stop.wait(5.0):
            stopped.set()

    wall = time.monotonic()
    out = run_overlapped(MonotonicClock(), [fail, wait])
    assert stopped.is_set()
    assert time.monotonic() - wall < 4.0
    assert isinstance(out[0].error, DeviceFault)


@pytest.mark.skipif(not hasattr(signal, "pthread_kill"), reason="POSIX signals")
def test_an_interrupt_stops_and_joins_the_workers_before_it_propagates() -> None:
    clock = VirtualClock()
    ended: list[bool] = []
    main = threading.main_thread().ident
    assert main is not None and threading.current_thread().ident == main

    def interrupter(stop: threading.Event) -> None:
        time.sleep(0.05)
        os.kill(os.getpid(), signal.SIGINT)  # Ctrl-C, taken by the main thread
        ended.append(stop.wait(5.0))

    def reader(stop: threading.Event) -> None:
        ended.append(stop.wait(5.0))

    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        with pytest.raises(KeyboardInterrupt):
            run_overlapped(clock, [interrupter, reader])
    finally:
        signal.signal(signal.SIGINT, previous)
    # both workers saw the stop and had ended when the interrupt reached the caller
    assert ended == [True, True]
