"""What the operator station shows, built from the plate run's live stream
(:mod:`harness.station.live`): pure, no I/O, so every screen's state can be tested from a list
of messages. :class:`StationView` applies the stream's messages and renders ``GET /api/state``
(the JSON the page is built on, documented in ``docs/operator-station.md``).
"""

from __future__ import annotations

import datetime as dt
import math
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

#: Unit states before the verdict (then the verdict itself).
WAITING, RUNNING = "waiting", "running"
VERDICTS = ("PASS", "FAIL", "ERROR", "INCOMPLETE")
#: Events kept for the page (the journals keep all of them).
EVENTS_KEPT = 50
#: Journal event kinds shown as they are (others are "info").
EVENT_KINDS = frozenset({"retry", "fault", "abort", "resume", "remount"})


def utc_text(t: float) -> str:
    """ISO 8601 UTC to the second of a POSIX time (s)."""
    return dt.datetime.fromtimestamp(t, dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ")


@dataclass
class UnitLive:
    """One unit of the lot: its slot, serial, state and what the live plot needs."""

    slot: int
    serial: str
    state: str = WAITING
    reason: str | None = None
    passport: str | None = None
    page: str | None = None
    #: axis → [(run, mounting, [(angle_deg, mean_code, std_code, n)])], runs in order
    runs: dict[str, list[tuple[int, str, list[tuple[float, float, float, int]]]]] = field(
        default_factory=dict)
    completed: set[int] = field(default_factory=set)

    def to_dict(self) -> dict[str, Any]:
        return {"slot": self.slot, "serial": self.serial, "state": self.state,
                "reason": self.reason, "passport": self.passport, "page": self.page}


@dataclass
class StationView:
    """The station's state: who is signed in, the lot and its units, progress, the prompt."""

    station: dict[str, Any]
    operator: str | None = None
    version: int = 0
    lot: dict[str, Any] | None = None
    progress: dict[str, Any] | None = None
    units: list[UnitLive] = field(default_factory=list)
    prompt: dict[str, Any] | None = None
    events: deque[dict[str, Any]] = field(default_factory=lambda: deque(maxlen=EVENTS_KEPT))
    resumable: list[dict[str, Any]] = field(default_factory=list)
    recent_lots: list[dict[str, Any]] = field(default_factory=list)
    #: from the lot message: g and each unit's axes (k0, phase per mounting) for the live fits
    g_mps2: float = 9.80665
    axes: dict[str, dict[str, Any]] = field(default_factory=dict)

    def changed(self) -> None:
        self.version += 1

    # --- the lot's life -------------------------------------------------------------------

    def start_lot(self, lot: str, serials: Sequence[str], *, resume: bool, now: float) -> None:
        """A lot was started from the page (before the acceptance process says anything)."""
        self.lot = {"name": lot, "state": "starting", "resume": resume, "exit_code": None,
                    "message": None, "started_utc": utc_text(now)}
        self.units = [UnitLive(i + 1, s) for i, s in enumerate(serials)]
        self.progress = None
        self.prompt = None
        self.events.clear()
        self.changed()

    def event(self, kind: str, text: str, now: float, unit: str | None = None) -> None:
        self.events.append({"t_utc": utc_text(now), "kind": kind if kind in EVENT_KINDS
                            else "info", "unit": unit, "text": text})
        self.changed()

    def apply(self, msg: Mapping[str, Any], now: float) -> None:
        """One message of the live stream."""
        kind = msg.get("type")
        if kind == "lot":
            self._on_lot(msg)
        elif kind == "progress":
            self._on_progress(msg)
        elif kind == "journal":
            self._on_journal(msg, now)
        elif kind == "ask":
            prompt = msg.get("prompt") or {}
            self.prompt = {"n": int(msg["n"]), "id": str(prompt.get("id", "")),
                           "text": str(prompt.get("text", "")),
                           "params": dict(prompt.get("params") or {}),
                           "expect": str(prompt.get("expect", "confirm"))}
        elif kind == "tell":
            self.event("info", str(msg.get("text", "")), now)
        elif kind == "sealed":
            self._on_sealed(msg)
        else:
            return
        self.changed()

    def answered(self, n: int) -> None:
        if self.prompt is not None and self.prompt["n"] == n:
            self.prompt = None
            self.changed()

    def finish(self, exit_code: int | None, message: str | None) -> None:
        """The acceptance process ended (``exit_code`` None: it could not be started)."""
        if self.lot is None:
            return
        self.lot["state"] = "done"
        self.lot["exit_code"] = exit_code
        self.lot["message"] = message
        self.prompt = None
        for u in self.units:  # a process that died before sealing: nothing was sealed
            if u.state not in VERDICTS:
                u.state = "ERROR" if exit_code is None or exit_code not in (0, 1, 2) \
                    else "INCOMPLETE"
                u.reason = u.reason or message or "the acceptance ended before its verdict"
        self.changed()

    @property
    def running(self) -> bool:
        return self.lot is not None and self.lot["state"] != "done"

    def _unit(self, serial: str) -> UnitLive | None:
        return next((u for u in self.units if u.serial == serial), None)

    def _on_lot(self, msg: Mapping[str, Any]) -> None:
        if self.lot is not None:
            self.lot["state"] = "running" if self.lot["state"] == "starting" else \
                self.lot["state"]
            self.lot["name"] = str(msg.get("lot", self.lot["name"]))
        self.g_mps2 = float(msg.get("g_mps2", self.g_mps2))
        self.axes = dict(msg.get("axes") or {})
        for u in self.units:
            u.state = RUNNING

    def _on_progress(self, msg: Mapping[str, Any]) -> None:
        run, runs = int(msg["run"]), int(msg["runs"])
        position, positions = int(msg["position"]), int(msg["positions"])
        remaining = msg.get("remaining_s")
        done = (run - 1 + position / positions) / runs if positions and runs else 0.0
        self.progress = {"run": run, "runs": runs, "position": position,
                         "positions": positions, "angle_deg": float(msg["angle_deg"]),
                         "mounting": str(msg.get("mounting", "")),
                         "remaining_s": None if remaining is None else float(remaining),
                         "fraction": min(1.0, max(0.0, done))}

    def _on_journal(self, msg: Mapping[str, Any], now: float) -> None:
        unit = self._unit(str(msg.get("unit")))
        if unit is None:
            return
        rec = msg.get("record")
        if rec == "run_start":
            for axis in self.axes.get(unit.serial, {}):
                unit.runs.setdefault(axis, []).append(
                    (int(msg["run"]), str(msg.get("mounting", "A")), []))
        elif rec == "position":
            for axis, ch in (msg.get("channels") or {}).items():
                runs = unit.runs.get(axis)
                if runs and runs[-1][0] == int(msg["run"]) and ch.get("mean") is not None:
                    runs[-1][2].append((float(msg["commanded_deg"]), float(ch["mean"]),
                                        float(ch.get("std") or 0.0), int(ch.get("n") or 0)))
        elif rec == "run_end":
            unit.completed.add(int(msg["run"]))
        elif rec == "event":
            # the plate's events reach every journal: shown once, not once per unit
            text = str(msg.get("message", ""))
            if not any(e["text"] == text and e["kind"] == msg.get("kind")
                       and e["t_utc"] == utc_text(now) for e in self.events):
                self.events.append({"t_utc": utc_text(now),
                                    "kind": msg.get("kind") if msg.get("kind") in EVENT_KINDS
                                    else "info", "unit": None, "text": text})

    def _on_sealed(self, msg: Mapping[str, Any]) -> None:
        lot = None if self.lot is None else self.lot["name"]
        for v in msg.get("units") or ():
            unit = self._unit(str(v.get("unit")))
            if unit is None:
                continue
            verdict = str(v.get("verdict"))
            unit.state = verdict if verdict in VERDICTS else "ERROR"
            unit.reason = v.get("reason") or None
            name = v.get("passport")
            if name and lot is not None:
                unit.passport = f"/reports/{lot}/{name}"
                html = str(name).removesuffix(".passport.json") + ".html"
                unit.page = f"/reports/{lot}/{html}"

    # --- rendering -------------------------------------------------------------------------

    def to_dict(self) -> dict[str, Any]:
        return {"version": self.version, "station": self.station, "operator": self.operator,
                "lot": None if self.lot is None else dict(self.lot),
                "progress": self.progress, "units": [u.to_dict() for u in self.units],
                "prompt": self.prompt, "events": list(self.events),
                "resumable": list(self.resumable), "recent_lots": list(self.recent_lots)}

    def unit_live(self, serial: str) -> dict[str, Any] | None:
        """The live numbers of one unit (``GET /api/unit/<serial>/live``), or None."""
        unit = self._unit(serial)
        if unit is None:
            return None
        axes_cfg = self.axes.get(serial, {})
        out: dict[str, Any] = {}
        for axis, runs in unit.runs.items():
            cfg = axes_cfg.get(axis) or {}
            out[axis] = live_axis(runs, unit.completed, float(cfg.get("k0_mps2_per_code", 0.0)),
                                  dict(cfg.get("phase_deg") or {}), self.g_mps2)
        return {"serial": serial, "axes": out}


def _fit(points: Sequence[tuple[float, float, float, int]], mountings: Sequence[str],
         k0: float, phase: Mapping[str, float], g: float) -> Any:
    from harness.core.fit import fit

    return fit([p[0] for p in points], [p[1] for p in points], k0_mps2_per_code=k0, g_mps2=g,
               phase_deg=[float(phase.get(m, 0.0)) for m in mountings], mounting=list(mountings))


def live_axis(runs: Sequence[tuple[int, str, list[tuple[float, float, float, int]]]],
              completed: set[int], k0: float, phase: Mapping[str, float],
              g: float) -> dict[str, Any]:
    """Per completed run the fit of the runs completed so far (the convergence of the pooled
    estimate, each with its standard uncertainty), and the current run's residuals against its
    own fit so far (m/s²). A fit the data cannot support yet (too few points, a mounting the
    one-axis model does not know) is left out, never guessed."""
    from harness.core.errors import HarnessError

    conv: list[dict[str, Any]] = []
    pooled: list[tuple[float, float, float, int]] = []
    labels: list[str] = []
    current = None
    if k0 <= 0:
        return {"runs": conv, "current": None}
    for run, mounting, points in runs:
        if run not in completed:
            if len(points) >= 5:
                try:
                    r = _fit(points, [mounting] * len(points), k0, phase, g)
                    current = {"run": run + 1, "points": [
                        {"angle_deg": p[0], "residual_mps2": float(e) * k0}
                        for p, e in zip(points, r.residuals_code, strict=True)]}
                except (HarnessError, ValueError, ArithmeticError):
                    current = None
            continue
        pooled += points
        labels += [mounting] * len(points)
        try:
            r = _fit(pooled, labels, k0, phase, g)
        except (HarnessError, ValueError, ArithmeticError):
            continue
        entry: dict[str, Any] = {"run": run + 1, "residual_rms_mps2": r.residual_rms_mps2}
        for name in ("bias_mps2", "scale_error_ppm", "misalignment_deg"):
            try:
                v, u = r.value(name), r.uncertainty(name)
            except (KeyError, ValueError, HarnessError):
                continue
            if math.isfinite(v) and math.isfinite(u):
                entry[name], entry[f"{name}_u"] = v, u
        conv.append(entry)
    return {"runs": conv, "current": current}
