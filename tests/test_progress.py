"""Progress of an acceptance: the per-position station-time prediction, a time-to-go that never
goes up and reaches zero, and its two displays (terminal line, timestamped lines)."""

from __future__ import annotations

import datetime as dt
import io
import itertools
import os
import pty
import re
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from drivers.operators import ScriptedOperator
from drivers.sim.station import build_sim_station
from harness.core.stationtime import REMOUNT_S, position_times_s, predicted
from harness.station.acquisition import Progress, run_acquisition
from harness.station.build import build_station
from harness.station.config import PlanConfig, TableConfig, parse_station
from harness.station.journal import JournalWriter
from harness.station.preflight import SIM_SPEC
from harness.station.progress import (
    PLAIN_EVERY_S,
    REDRAW_S,
    PlainRenderer,
    ProgressDisplay,
    TerminalRenderer,
    TimeToGo,
    clock_text,
    display_for,
    next_remaining_s,
)
from tests.journal_helpers import new_signer

TABLE = TableConfig(min_deg=0.0, max_deg=90.0, max_speed_deg_s=30.0, accel_deg_s2=120.0,
                    in_position_s=0.05)
STAMP = re.compile(r"^\d{4}-\d\d-\d\dT\d\d:\d\d:\d\dZ harness: run \d+/\d+  position \d+/\d+  "
                   r"to go \S+  elapsed \S+  -?\d+\.\d°  mounting \w+  \d+ units?$")
ROOT = Path(__file__).resolve().parent.parent


def _progresses(durations_s: list[float], predictions_s: list[float] | None, runs: int,
                remount_s: float = 0.0) -> list[Progress]:
    """The reports of an acquisition of ``runs`` runs whose positions took ``durations_s``
    (one list for all runs, run-major) against the model's ``predictions_s``."""
    positions = len(durations_s) // runs
    out: list[Progress] = []
    elapsed = 0.0
    for k, took in enumerate(durations_s[:runs * positions]):
        elapsed += took
        run, i = divmod(k, positions)
        left = None
        predicted_here = None
        if predictions_s is not None:
            predicted_here = predictions_s[k]
            left = sum(predictions_s[k + 1:runs * positions]) + remount_s * (runs - run - 1)
        out.append(Progress(run + 1, runs, i + 1, positions, float(i), "A", 2, elapsed, took,
                            predicted_here, left))
    return out


def _estimates(reports: list[Progress]) -> list[float]:
    state = TimeToGo()
    out = []
    for p in reports:
        state = state.update(p)
        out.append(state.remaining_s)
    return out


# --- the per-position prediction ---------------------------------------------------------------

@given(angles=st.lists(st.sampled_from([0.0, 1.5, 10.0, 45.0, 90.0]), min_size=1, max_size=12),
       runs=st.integers(1, 4), samples=st.integers(1, 64), rate=st.sampled_from([8, 32, 128]),
       channels=st.integers(1, 16), mode=st.sampled_from(["single-shot", "continuous"]),
       mountings=st.sampled_from([("A",), ("A", "B")]))
def test_position_times_add_up_to_the_predicted_station_time_without_remounting(
        angles: list[float], runs: int, samples: int, rate: int, channels: int, mode: str,
        mountings: tuple[str, ...]) -> None:
    plan = PlanConfig("list", tuple(angles), samples, 0.5, mode)
    times = position_times_s(plan, runs=runs, data_rate_sps=rate, table=TABLE,
                             channels=channels)
    total = predicted(plan, runs=runs, data_rate_sps=rate, table=TABLE, channels=channels,
                      mountings=mountings)
    assert [len(r) for r in times] == [len(angles)] * runs
    assert sum(map(sum, times)) == pytest.approx(total.total_s - total.remount_s, rel=1e-9)
    # every position at least settles and samples
    assert min(min(r) for r in times) >= 0.5 + samples / rate


# --- the time-to-go ----------------------------------------------------------------------------

@given(st.floats(0.0, 1e6), st.floats(-10.0, 1e6), st.floats(-10.0, 1e7))
def test_one_step_never_goes_up_nor_below_zero(previous: float, since: float,
                                               candidate: float) -> None:
    new = next_remaining_s(previous, since, candidate)
    assert 0.0 <= new <= previous
    if candidate <= 0.0:
        assert new == 0.0
    if 0.0 <= candidate <= previous - max(0.0, since):
        assert new == candidate  # a lower corrected prediction is taken as it is


durations = st.lists(st.floats(0.0, 500.0), min_size=1, max_size=60)


@given(durations, st.floats(0.1, 50.0), st.integers(1, 3), st.floats(0.0, 200.0))
def test_time_to_go_never_goes_up_and_is_zero_at_the_end(took: list[float], model_s: float,
                                                         runs: int, remount_s: float) -> None:
    took = took * runs  # at least one position per run
    predictions = [model_s * (1 + (k % 7) / 10) for k in range(len(took))]
    for model in (predictions, None):
        estimates = _estimates(_progresses(took, model, runs, remount_s))
        assert all(b <= a for a, b in itertools.pairwise(estimates)), estimates
        assert all(e >= 0.0 for e in estimates)
        assert estimates[-1] == 0.0


def test_first_estimate_is_the_model_when_the_station_keeps_to_it() -> None:
    predictions = [3.0] * 100
    estimates = _estimates(_progresses(predictions, predictions, 1))
    assert estimates[0] == pytest.approx(99 * 3.0)
    assert estimates == pytest.approx([3.0 * (99 - k) for k in range(100)])


def test_a_slower_station_is_predicted_at_its_own_pace() -> None:
    # every position takes 1.5 times its prediction: measured/predicted corrects the model
    estimates = _estimates(_progresses([4.5] * 200, [3.0] * 200, 2))
    assert estimates == pytest.approx([4.5 * (199 - k) for k in range(200)])


def test_a_station_slowing_down_halfway_closes_in_and_is_never_done_early() -> None:
    took = [3.0] * 100 + [4.5] * 100
    estimates = _estimates(_progresses(took, [3.0] * 200, 1))
    truth = [sum(took[k + 1:]) for k in range(200)]
    # an estimate may not go up: it falls behind the truth when the station slows down ...
    assert estimates[120] < truth[120]
    # ... but it is never "done" while a position is left
    assert all(e > 0.0 for e in estimates[:-1])


def test_an_estimate_behind_the_truth_closes_in_on_it() -> None:
    # a candidate that is the truth, counting down at the station's pace, and an estimate at
    # half of it: the estimate counts down slower until it nearly meets the truth
    shown, fractions = 500.0, []
    for t in range(1, 1000):
        shown = next_remaining_s(shown, 1.0, 1000.0 - t)
        fractions.append(shown / (1000.0 - t))
    # (while the steps are small beside what is left)
    assert all(b >= a for a, b in itertools.pairwise(fractions[:900]))
    assert fractions[899] > 0.85  # at 100 s to go
    assert 0.0 < shown < 1.0  # at 1 s to go


def test_quick_first_positions_do_not_set_the_estimate_low() -> None:
    took = [1.0] * 3 + [3.0] * 197
    estimates = _estimates(_progresses(took, [3.0] * 200, 1))
    assert estimates[2] >= 0.9 * sum(took[3:])


def test_without_a_model_the_estimate_is_the_mean_position_time() -> None:
    estimates = _estimates(_progresses([2.0] * 20, None, 2))
    assert estimates[0] == pytest.approx(19 * 2.0)
    assert estimates[9] == pytest.approx(10 * 2.0)


def _sim_reports(tmp: Path, runs: int, units: int, mountings: tuple[str, ...] = ("A",)
                 ) -> tuple[list[Progress], float, float]:
    """Reports of a simulated acquisition, its station time and the model's prediction."""
    plan = {"kind": "sweep", "start_deg": 0.0, "stop_deg": 90.0, "step_deg": 3.0,
            "samples": 8, "settle_s": 0.5}
    sim = build_sim_station(n_units=units, seed=5, use_pty=False)
    table = sim.station_table(product_spec=str(SIM_SPEC), reports_dir=str(tmp), runs=runs,
                              plan=plan, data_rate_sps=8, mountings=mountings)
    cfg = parse_station(table, "simulated station", "0" * 64, tmp)
    serials = [u.serial for u in sim.units]
    station = build_station(cfg, serials, operator=ScriptedOperator({"remount": "ok"}), sim=sim)
    signer = new_signer(simulated=True)
    writers = {s: JournalWriter.create(tmp / f"{s}.journal.jsonl", {"unit": s}, signer)
               for s in serials}
    reports: list[Progress] = []
    try:
        run_acquisition(station, writers, progress=reports.append)
        end_s = station.clock.now()
    finally:
        station.close()
    assert cfg.table is not None
    pred = predicted(cfg.plan, runs=runs, data_rate_sps=8, table=cfg.table,
                     channels=2 * units, mountings=cfg.mountings)
    return reports, end_s, pred.total_s


def test_simulated_station_first_estimate_is_within_a_few_percent(tmp_path: Path) -> None:
    reports, end_s, predicted_s = _sim_reports(tmp_path, runs=2, units=2)
    assert [p.position for p in reports] == list(range(1, 32)) * 2
    assert [p.angle_deg for p in reports[:3]] == [0.0, 3.0, 6.0]
    assert {(p.mounting, p.n_units, p.runs) for p in reports} == {("A", 2, 2)}
    estimates = _estimates(reports)
    first = reports[0].elapsed_s + estimates[0]
    assert first == pytest.approx(predicted_s, rel=0.03)
    assert first == pytest.approx(end_s, rel=0.03)
    assert all(b <= a for a, b in itertools.pairwise(estimates))
    assert estimates[-1] == 0.0 and reports[-1].predicted_left_s == 0.0
    # the prediction of a position's time is the measured one within a few percent
    for p in reports:
        assert p.position_predicted_s is not None
        assert p.position_s == pytest.approx(p.position_predicted_s, rel=0.05)


def test_a_reversal_sequence_reports_its_mountings_and_predicts_the_remounting(
        tmp_path: Path) -> None:
    reports, _, _ = _sim_reports(tmp_path, runs=2, units=1, mountings=("A", "B"))
    assert [p.mounting for p in reports] == ["A"] * 31 + ["B"] * 31
    last_of_a, first_of_b = reports[30], reports[31]
    assert last_of_a.predicted_left_s is not None and first_of_b.predicted_left_s is not None
    # what is left after run A: run B's positions and its remounting
    assert last_of_a.predicted_left_s >= REMOUNT_S + first_of_b.predicted_left_s
    assert last_of_a.predicted_left_s - REMOUNT_S == pytest.approx(
        first_of_b.predicted_left_s + (first_of_b.position_predicted_s or 0.0))
    estimates = _estimates(reports)
    assert all(b <= a for a, b in itertools.pairwise(estimates)) and estimates[-1] == 0.0


def test_remounting_still_to_come_is_in_the_prediction() -> None:
    plan = PlanConfig("list", (0.0, 90.0), 4, 0.5, "single-shot")
    times = position_times_s(plan, runs=2, data_rate_sps=8, table=TABLE, channels=2)
    reports = _progresses([t for r in times for t in r], [t for r in times for t in r], 2,
                          REMOUNT_S)
    assert reports[1].predicted_left_s == pytest.approx(sum(times[1]) + REMOUNT_S)


# --- the displays ------------------------------------------------------------------------------

def _render(renderer: TerminalRenderer | PlainRenderer, reports: list[Progress]) -> None:
    for p, remaining in zip(reports, _estimates(reports), strict=True):
        renderer.show(p, remaining)
    renderer.close()


def test_plain_lines_are_timestamped_and_at_most_a_dozen_per_run() -> None:
    out = io.StringIO()
    utc = dt.datetime(2026, 1, 2, 3, 4, 5, tzinfo=dt.UTC)
    _render(PlainRenderer(out.write, lambda: utc), _progresses([3.0] * 400, [3.0] * 400, 4))
    lines = out.getvalue().splitlines()
    assert 4 * 2 <= len(lines) <= 4 * 12
    assert all(STAMP.match(line) for line in lines), lines[:3]
    assert lines[0].startswith("2026-01-02T03:04:05Z harness: run 1/4  position 1/100  to go "
                               "19:57  elapsed 0:03  0.0°")
    assert lines[-1].endswith("position 100/100  to go 0:00  elapsed 20:00  99.0°  mounting A  "
                              "2 units")


def test_plain_lines_come_at_least_every_few_minutes_when_positions_are_slow() -> None:
    out = io.StringIO()
    slow = PLAIN_EVERY_S / 2
    _render(PlainRenderer(out.write), _progresses([slow] * 100, [slow] * 100, 1))
    lines = out.getvalue().splitlines()
    assert len(lines) == 51  # every second position, the last included
    stamps = [dt.datetime.fromisoformat(line.split()[0]) for line in lines]
    assert all(s.tzinfo is not None and s.utcoffset() == dt.timedelta(0) for s in stamps)


class FakeTty(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_a_terminal_gets_lines_redrawn_in_place_ending_with_a_newline() -> None:
    tty = FakeTty()
    ticks = iter(range(10**6))
    # a simulated station: positions a tenth of REDRAW_S of wall time apart
    display = ProgressDisplay(TerminalRenderer(tty.write, 120,
                                               lambda: next(ticks) * REDRAW_S / 10))
    for p in _progresses([3.0] * 400, [3.0] * 400, 4):
        display(p)
    display.close()
    text = tty.getvalue()
    assert text.endswith("\n")
    rows = text.split("\n")[:-1]
    assert len(rows) == 4  # one line per run, each ended at its last position
    for r, row in enumerate(rows, start=1):
        draws = row.split("\r")[1:]
        assert 5 <= len(draws) <= 100 // 10 + 1  # at most one per REDRAW_S, and the last
        assert all(len(d.removesuffix("\x1b[K")) <= 119 for d in draws)
        assert draws[-1].startswith("[" + "#" * (5 * r) + "." * (20 - 5 * r) + "] ")
        assert f"run {r}/4  position 100/100" in draws[-1]
    assert "to go 0:00  elapsed 20:00  99.0°  mounting A  2 units\x1b[K" in rows[-1]


def test_a_narrow_terminal_keeps_the_time_to_go_and_drops_the_bar() -> None:
    tty = FakeTty()
    display = display_for(tty, tty.write, 80, {"TERM": "xterm"})
    display(_progresses([3.0] * 10, [3.0] * 10, 1)[0])
    assert tty.getvalue().startswith("\rrun 1/1  position 1/10  to go 0:27")
    assert len(tty.getvalue().removesuffix("\x1b[K")) <= 80  # \r and 79 columns


def test_a_terminal_line_left_open_by_a_stop_is_ended() -> None:
    tty = FakeTty()
    display = display_for(tty, tty.write, 40, {"TERM": "xterm"})
    for p in _progresses([3.0] * 10, [3.0] * 10, 1)[:5]:
        display(p)
    assert not tty.getvalue().endswith("\n")
    assert max(len(d) for d in tty.getvalue().split("\r")) <= 39 + len("\x1b[K")
    display.close()
    assert tty.getvalue().endswith("\n") and tty.getvalue().count("\n") == 1


def test_not_a_terminal_or_a_dumb_one_gets_plain_lines() -> None:
    for stream, env in ((io.StringIO(), {"TERM": "xterm"}), (FakeTty(), {"TERM": "dumb"})):
        display_for(stream, stream.write, 80, env)(_progresses([1.0], [1.0], 1)[0])
        assert STAMP.match(stream.getvalue().rstrip("\n")), stream.getvalue()


def test_clock_text_rounds_up_to_the_second() -> None:
    assert [clock_text(s) for s in (0.0, 0.2, 59.5, 61.0, 3600.0, 3725.0)] == [
        "0:00", "0:01", "1:00", "1:01", "1:00:00", "1:02:05"]
    assert clock_text(-3.0) == "0:00"


# --- the whole acceptance ----------------------------------------------------------------------

def _accept(tmp: Path, out: int, err: int, env: dict[str, str] | None = None
            ) -> subprocess.Popen[bytes]:
    """``harness accept --sim`` of one unit (4 runs of 91 positions) into ``tmp``, started."""
    reports = tmp / "reports"
    reports.mkdir()
    return subprocess.Popen([sys.executable, "-m", "harness.cli", "accept", "--sim",
                             "--sim-units", "1", "--reports-dir", str(reports)], cwd=ROOT,
                            stdout=out, stderr=err, env=env)


def test_accept_to_a_log_prints_a_bounded_number_of_timestamped_lines(tmp_path: Path) -> None:
    proc = _accept(tmp_path, subprocess.PIPE, subprocess.PIPE)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err.decode()
    lines = err.decode().splitlines()
    assert 4 * 2 <= len(lines) <= 4 * 12  # 4 runs of 91 positions
    assert all(STAMP.match(line) for line in lines), lines
    assert "run 4/4  position 91/91  to go 0:00" in lines[-1] and "90.0°" in lines[-1]


def test_accept_on_a_terminal_redraws_and_leaves_it_clean(tmp_path: Path) -> None:
    leader, follower = pty.openpty()
    proc = _accept(tmp_path, follower, follower,
                   {**os.environ, "TERM": "xterm", "COLUMNS": "120"})
    os.close(follower)
    chunks = []
    try:  # read while it runs: a full pty buffer would stop the child
        while chunk := os.read(leader, 65536):
            chunks.append(chunk)
    except OSError:  # EIO: the child's end is closed and drained
        pass
    finally:
        os.close(leader)
    assert proc.wait(timeout=300) == 0
    text = b"".join(chunks).decode()
    bar = text[:text.index("passport verdicts")]
    assert bar.count("\r[") > 4  # redrawn in place, more than once per run
    assert not re.search(r"^\d{4}-\d\d-\d\dT", bar, re.M)  # no log lines on a terminal
    # the last draw ended its line (the terminal turns \n into \r\n): the verdicts start on
    # a fresh one
    end = bar.rindex("run 4/4  position 91/91")
    assert bar[end:].split("\x1b[K", 1)[1].startswith("\r\n")
