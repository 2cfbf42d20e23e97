"""The clocks of drivers.base (virtual, scaled, monotonic) and Prompt.key."""

from __future__ import annotations

import math
import threading
import time

import pytest
from hypothesis import given
from hypothesis import strategies as st

from drivers.base import Clock, MonotonicClock, Prompt, ScaledClock, VirtualClock


@pytest.mark.parametrize("clock", [MonotonicClock(), VirtualClock(), ScaledClock(100.0)])
def test_every_clock_is_a_clock(clock: object) -> None:
    assert isinstance(clock, Clock)


def test_virtual_clock_sleep_advances_at_once() -> None:
    clock = VirtualClock(start_s=10.0)
    assert clock.now() == 10.0
    wall = time.monotonic()
    clock.sleep(3600.0)  # an hour of station time
    assert time.monotonic() - wall < 0.5
    assert clock.now() == 3610.0
    assert clock.time_scale is None


@pytest.mark.parametrize("seconds", [0.0, -1.0, -math.inf])
def test_virtual_clock_ignores_non_positive_sleeps(seconds: float) -> None:
    clock = VirtualClock()
    clock.sleep(seconds)
    assert clock.now() == 0.0


def test_virtual_clock_advance_never_goes_back() -> None:
    clock = VirtualClock()
    clock.advance(2.5)
    clock.advance(-10.0)
    assert clock.now() == 2.5


def test_virtual_clock_paced_against_real_time() -> None:
    clock = VirtualClock(time_scale=20.0)  # 20 station seconds per wall second
    wall = time.monotonic()
    clock.sleep(1.0)
    elapsed = time.monotonic() - wall
    assert elapsed >= 0.045  # waited 1/20 s of real time
    assert clock.now() == 1.0  # but station time is exact, not measured
    assert clock.time_scale == 20.0


@pytest.mark.parametrize("scale", [0.0, -1.0, math.nan])
def test_clock_scales_must_be_positive(scale: float) -> None:
    with pytest.raises(ValueError, match="time_scale"):
        VirtualClock(time_scale=scale)
    with pytest.raises(ValueError, match="time_scale"):
        ScaledClock(scale)


def test_virtual_clock_is_thread_safe() -> None:
    clock = VirtualClock()

    def work() -> None:
        for _ in range(2000):
            clock.sleep(0.5)

    threads = [threading.Thread(target=work) for _ in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert clock.now() == 8 * 2000 * 0.5


@given(st.lists(st.floats(min_value=-10, max_value=1e6, allow_nan=False), max_size=30))
def test_virtual_clock_is_monotonic_and_sums_positive_sleeps(steps: list[float]) -> None:
    clock = VirtualClock()
    last = clock.now()
    for s in steps:
        clock.sleep(s)
        assert clock.now() >= last
        last = clock.now()
    assert clock.now() == pytest.approx(math.fsum(s for s in steps if s > 0))


def test_scaled_clock_runs_at_its_scale() -> None:
    clock = ScaledClock(time_scale=50.0)
    t0 = clock.now()
    wall = time.monotonic()
    clock.sleep(2.5)  # 2.5 station s = 50 ms of wall time
    wall_elapsed = time.monotonic() - wall
    assert wall_elapsed >= 0.045
    assert clock.now() - t0 == pytest.approx(wall_elapsed * 50.0, rel=0.5, abs=0.5)
    wall = time.monotonic()
    clock.sleep(0.0)
    clock.sleep(-1.0)
    assert time.monotonic() - wall < 0.02


def test_monotonic_clock() -> None:
    clock = MonotonicClock()
    a = clock.now()
    clock.sleep(0.01)
    b = clock.now()
    assert b - a >= 0.009
    wall = time.monotonic()
    clock.sleep(-5.0)  # never raises, never waits
    assert time.monotonic() - wall < 0.02


# --------------------------------------------------------------------------- Prompt.key


def test_prompt_key() -> None:
    assert Prompt("home", "level the fixture").key() == "home"
    assert Prompt("set_angle", "t", {"deg": 45.0}, "float").key() == "set_angle deg=45.0"
    assert Prompt("p", "t", {"b": 2, "a": "x"}).key() == "p a=x b=2"
    assert Prompt("p", "t").expect == "confirm"


_names = st.text(alphabet="abcdefghijklmnopqrstuvwxyz_", min_size=1, max_size=6)


@given(_names, st.dictionaries(_names, st.floats(allow_nan=False) | st.integers(), max_size=4))
def test_prompt_key_ignores_param_order_and_text(pid: str, params: dict[str, object]) -> None:
    reordered = dict(reversed(list(params.items())))
    a = Prompt(pid, "one text", params)
    b = Prompt(pid, "another text", reordered, expect="float")
    assert a.key() == b.key()
    assert a.key().split()[0] == pid
    assert len(a.key().split()) == 1 + len(params)
