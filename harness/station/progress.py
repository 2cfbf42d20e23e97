"""What the operator watches during an acquisition: a time-to-go that never goes up, and its two
displays — one line redrawn in place on a terminal, timestamped lines at a bounded rate anywhere
else (CI, a log file, a pipe).

The time-to-go starts from the plan's station-time model (:mod:`harness.core.stationtime`) and is
corrected by what the station has measured: the *candidate* is the model's prediction of what is
left, scaled by measured over predicted station time of the positions done so far. The estimate
shown never goes up: it takes the candidate when that is below the previous estimate minus the
station time since; otherwise (the station is behind its estimate) it counts down at
(previous/candidate)² of the station's pace, so the shown estimate closes in on the candidate
instead of keeping a constant fraction of it (with x = shown/true, dx = x(1 − x)·dt/true). Both
branches subtract a non-negative amount from the previous estimate: monotone non-increasing by
construction, and zero once nothing is left.

An estimate too high is mended at the next position, one too low only by slowing the count; so
the ratio is weighed against :data:`PRIOR_S` of the model's own (ratio 1) only when the station
is faster than its model, where a few quick first positions would otherwise set it low.

Without a station-time model (a station file without ``[table]``) the candidate is the mean
measured position time times the positions left.

The renderers are pure: they are given the stream's write function and their clocks.
"""

from __future__ import annotations

import datetime as dt
import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from typing import Protocol

from harness.station.acquisition import Progress

#: Predicted station time the model's own ratio (1) weighs as much as in the correction of a
#: station faster than its model (s).
PRIOR_S = 120.0
#: Shortest wall time between two redraws of the terminal line (s): a simulated acceptance
#: reports hundreds of positions per wall second.
REDRAW_S = 0.1
#: The plain renderer's rate: a line every tenth of a run, and at least every so much station
#: time (s) when positions are slow.
PLAIN_FRACTION = 0.1
PLAIN_EVERY_S = 300.0
BAR_WIDTH = 20

Write = Callable[[str], None]


class Stream(Protocol):
    """What the display asks of the stream it writes to (stderr)."""

    def isatty(self) -> bool: ...


def next_remaining_s(previous_s: float, since_s: float, candidate_s: float) -> float:
    """The time-to-go after ``since_s`` of station time, given the previous estimate and the
    corrected prediction ``candidate_s`` (all s): never more than ``previous_s`` (module
    docstring), never negative, zero when the candidate is."""
    since = max(0.0, since_s)
    if candidate_s <= 0.0:
        return 0.0
    pace = min(1.0, previous_s / candidate_s) ** 2  # behind the estimate: count down slower
    return max(0.0, min(candidate_s, previous_s - since * pace))


@dataclass(frozen=True)
class TimeToGo:
    """The estimator's state: the estimate shown (s, infinite before the first position, so
    the first candidate is taken as it is), the station time of that estimate, and the measured
    and predicted station time of the positions reported so far (s; ``predicted_s`` counts
    positions when there is no model)."""

    remaining_s: float = math.inf
    at_s: float = 0.0
    measured_s: float = 0.0
    predicted_s: float = 0.0

    def update(self, p: Progress) -> TimeToGo:
        """The state after position ``p``."""
        measured = self.measured_s + max(0.0, p.position_s)
        if p.position_predicted_s is None or p.predicted_left_s is None:
            predicted = self.predicted_s + 1.0
            left = (p.runs - p.run) * p.positions + p.positions - p.position
            candidate = measured / predicted * left
        else:
            predicted = self.predicted_s + p.position_predicted_s
            ratio = measured / predicted if predicted > 0.0 else 1.0
            candidate = p.predicted_left_s * max(ratio, (measured + PRIOR_S)
                                                 / (predicted + PRIOR_S))
        remaining = next_remaining_s(self.remaining_s, p.elapsed_s - self.at_s, candidate)
        return replace(self, remaining_s=remaining, at_s=p.elapsed_s, measured_s=measured,
                       predicted_s=predicted)


def clock_text(seconds: float) -> str:
    """``m:ss`` or ``h:mm:ss`` of a non-negative duration (s), rounded up to the second so a
    time-to-go shows 0:00 only when nothing is left."""
    s = math.ceil(max(0.0, seconds))
    h, rest = divmod(s, 3600)
    m, sec = divmod(rest, 60)
    return f"{h}:{m:02d}:{sec:02d}" if h else f"{m}:{sec:02d}"


def facts(p: Progress, remaining_s: float) -> str:
    """The facts of one display line, the time-to-go early so a narrow terminal keeps it."""
    units = f"{p.n_units} unit{'s' if p.n_units != 1 else ''}"
    return (f"run {p.run}/{p.runs}  position {p.position}/{p.positions}  "
            f"to go {clock_text(remaining_s)}  elapsed {clock_text(p.elapsed_s)}  "
            f"{p.angle_deg:.1f}°  mounting {p.mounting}  {units}")


def _fraction(p: Progress) -> float:
    return ((p.run - 1) * p.positions + p.position) / (p.runs * p.positions)


class TerminalRenderer:
    """One line per run redrawn in place with ``\\r`` (at most every :data:`REDRAW_S` of wall
    time, and always at a run's last position, which ends the line so an operator's prompt
    between runs starts on a clean line). ``width`` is the terminal's column count."""

    def __init__(self, write: Write, width: int, wall: Callable[[], float] = time.monotonic
                 ) -> None:
        self._write = write
        self._width = max(20, width)
        self._wall = wall
        self._drawn_at: float | None = None
        self._open = False

    def show(self, p: Progress, remaining_s: float) -> None:
        last = p.position == p.positions
        now = self._wall()
        if not last and self._drawn_at is not None and now - self._drawn_at < REDRAW_S:
            return
        line = facts(p, remaining_s)
        if len(line) + BAR_WIDTH + 3 < self._width:  # the bar only where the facts fit beside
            done = round(BAR_WIDTH * _fraction(p))
            line = f"[{'#' * done}{'.' * (BAR_WIDTH - done)}] {line}"
        # one column short of the width: a full line would wrap and \r redraw the wrong row
        text = "\r" + line[:self._width - 1] + "\x1b[K" + ("\n" if last else "")
        self._write(text)
        self._drawn_at = now
        self._open = not last

    def close(self) -> None:
        """End a line left open by an acquisition that stopped within a run."""
        if self._open:
            self._write("\n")
            self._open = False


class PlainRenderer:
    """Timestamped lines (UTC, ISO 8601) of the same facts: at a run's first and last position,
    and in between after a tenth of the run's positions or :data:`PLAIN_EVERY_S` of station
    time since the previous line, whichever comes first."""

    def __init__(self, write: Write,
                 utc: Callable[[], dt.datetime] = lambda: dt.datetime.now(dt.UTC)) -> None:
        self._write = write
        self._utc = utc
        self._last: tuple[int, float] | None = None  # position and station time of a line

    def show(self, p: Progress, remaining_s: float) -> None:
        every = max(1, math.ceil(PLAIN_FRACTION * p.positions))
        due = (p.position in (1, p.positions) or self._last is None
               or p.position - self._last[0] >= every
               or p.elapsed_s - self._last[1] >= PLAIN_EVERY_S)
        if not due:
            return
        stamp = self._utc().astimezone(dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ")
        self._write(f"{stamp} harness: {facts(p, remaining_s)}\n")
        self._last = (p.position, p.elapsed_s)

    def close(self) -> None:
        """Nothing to end: every line is complete."""


class ProgressDisplay:
    """The acquisition's progress callback: keeps the time-to-go and hands it to a renderer."""

    def __init__(self, renderer: TerminalRenderer | PlainRenderer) -> None:
        self._renderer = renderer
        self._estimate = TimeToGo()

    def __call__(self, p: Progress) -> None:
        self._estimate = self._estimate.update(p)
        self._renderer.show(p, self._estimate.remaining_s)

    def close(self) -> None:
        self._renderer.close()


def display_for(stream: Stream, write: Write, columns: int, environ: Mapping[str, str]
                ) -> ProgressDisplay:
    """The terminal line when ``stream`` is a terminal that understands ANSI erase (``TERM``
    not ``dumb``), timestamped lines otherwise; ``write`` writes to ``stream``."""
    if stream.isatty() and environ.get("TERM") != "dumb":
        return ProgressDisplay(TerminalRenderer(write, columns))
    return ProgressDisplay(PlainRenderer(write))
