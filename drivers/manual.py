"""A manual tilt fixture: the operator sets each angle and confirms it, or reads it back.

:class:`ManualStage` implements :class:`~drivers.base.Positioner` through an
:class:`~drivers.base.Operator` (a person at the terminal, a script, or the simulated operator).

Prompts (ids and params are stable: operator scripts and the simulated operator key on them):

=============  ==================  ===========================================================
id             params              expect / answer
=============  ==================  ===========================================================
``home``       (none)              set the fixture to the reference, 0° (level). ``confirm``
                                   mode: ``"confirm"`` (answer ``ok``); ``read-back`` mode:
                                   ``"float"``, the reference inclinometer's reading in degrees
``set_angle``  ``deg``: float, °   set the fixture to ``deg``; answered as for ``home``
=============  ==================  ===========================================================

Keys for scripts: ``home`` and e.g. ``set_angle deg=45.0`` (:meth:`Prompt.key`). Confirmations
accepted: ``ok``, ``y``, ``yes``, ``done``. ``abort``/``q``/``quit`` (or end of input) stops the
run with :class:`~drivers.errors.OperatorAbort`. A rejected answer (not a number, out of
tolerance, not a confirmation) is asked again, with the reason in the prompt text, up to
``max_attempts`` times in all; then :class:`~drivers.errors.DeviceFault`.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, Literal

from drivers.base import Identity, Operator, Positioner, Prompt, StageStatus
from drivers.errors import DeviceFault, OperatorAbort
from drivers.operators import is_abort
from harness.core.errors import InputError

Mode = Literal["confirm", "read-back"]
MODES: tuple[Mode, ...] = ("confirm", "read-back")

#: Answers (case-insensitive) that confirm a position in ``confirm`` mode.
CONFIRM_ANSWERS = frozenset({"ok", "y", "yes", "done"})

PROMPT_HOME = "home"
PROMPT_SET_ANGLE = "set_angle"

# Plain decimal numbers only: float() alone would also take "1_0", "nan", "infinity" and
# non-ASCII digits, none of which an inclinometer display shows.
_NUMBER = re.compile(r"[+-]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)(?:[eE][+-]?[0-9]+)?")
_UNIT_SUFFIXES = ("°", "degrees", "deg")


def parse_angle(text: str) -> float | None:
    """The angle in degrees an operator typed, or None when it is not a finite number.

    Blanks, a trailing ``°``/``deg`` and a Unicode minus sign (pasted from a display) are
    allowed; anything else makes it not a number."""
    s = text.strip().replace("\u2212", "-")
    low = s.lower()
    for suffix in _UNIT_SUFFIXES:
        if low.endswith(suffix):
            s = s[: -len(suffix)].rstrip()
            break
    if not _NUMBER.fullmatch(s):
        return None
    value = float(s)
    return value if math.isfinite(value) else None


@dataclass(frozen=True)
class ManualStageConfig:
    """Settings of a manual fixture (station config ``stage`` table, see :meth:`from_mapping`).

    - ``mode``: ``"confirm"`` — the operator confirms each angle, position() is the commanded
      angle; ``"read-back"`` — the operator types the reference inclinometer's reading, which
      becomes position() (so the journal records the angle actually set).
    - ``tolerance_deg``: read-back only; a reading further than this from the commanded angle,
      degrees, is rejected and asked again (the fixture is not where it should be, or a typo).
    - ``min_deg``/``max_deg``: travel limits, degrees; a target outside is refused unasked.
    - ``max_attempts``: questions per position before giving up (≥ 1).
    - ``name``: names the stage in prompts and errors; ``model``/``serial``: for the passport.
    """

    mode: Mode = "confirm"
    tolerance_deg: float = 0.5
    min_deg: float = -360.0
    max_deg: float = 360.0
    max_attempts: int = 3
    name: str = "manual stage"
    model: str = "manual tilt fixture"
    serial: str = ""

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise InputError(f"manual stage: mode {self.mode!r}: expected 'confirm' or "
                             f"'read-back'")
        if not (math.isfinite(self.tolerance_deg) and self.tolerance_deg > 0):
            raise InputError(f"manual stage: tolerance_deg {self.tolerance_deg!r}: expected a "
                             f"positive number of degrees")
        if not (math.isfinite(self.min_deg) and math.isfinite(self.max_deg)
                and self.min_deg < self.max_deg):
            raise InputError(f"manual stage: limits [{self.min_deg!r}, {self.max_deg!r}] deg: "
                             f"expected finite min_deg < max_deg")
        if isinstance(self.max_attempts, bool) or not (
                isinstance(self.max_attempts, int) and self.max_attempts >= 1):
            raise InputError(f"manual stage: max_attempts {self.max_attempts!r}: expected an "
                             f"integer >= 1")

    @classmethod
    def from_mapping(cls, table: Mapping[str, Any], *, source: str = "stage"
                     ) -> ManualStageConfig:
        """Build from a station-config table (keys as the fields; a ``driver`` key is
        ignored). Unknown keys and wrong types raise :class:`InputError` naming the key."""
        floats = ("tolerance_deg", "min_deg", "max_deg")
        strings = ("mode", "name", "model", "serial")
        kwargs: dict[str, Any] = {}
        for key, value in table.items():
            if key == "driver":
                continue
            if key in floats:
                if isinstance(value, bool) or not isinstance(value, int | float):
                    raise InputError(f"{source}: key {key!r}: expected a number, got {value!r}")
                kwargs[key] = float(value)
            elif key in strings:
                if not isinstance(value, str):
                    raise InputError(f"{source}: key {key!r}: expected a string, got {value!r}")
                kwargs[key] = value
            elif key == "max_attempts":
                if isinstance(value, bool) or not isinstance(value, int):
                    raise InputError(f"{source}: key {key!r}: expected an integer, "
                                     f"got {value!r}")
                kwargs[key] = value
            else:
                raise InputError(f"{source}: unknown key {key!r} for the manual stage")
        try:
            return cls(**kwargs)
        except InputError as e:
            raise InputError(f"{source}: {e}") from None


class ManualStage(Positioner):
    """A :class:`Positioner` run by a person through ``operator`` (see the module docstring
    for the prompts).

    ``context``, when given, is called before each prompt and its text prefixed to the prompt
    (e.g. ``lambda: "SN0001 run 2"``), so the operator sees which unit and run the angle is for;
    it never enters the prompt's id or params. ``timeout_s`` arguments are accepted for the
    interface but not enforced: a question to a person cannot be interrupted portably (use
    pytest-timeout against a forgotten prompt).
    """

    def __init__(self, operator: Operator, config: ManualStageConfig | None = None, *,
                 context: Callable[[], str] | None = None) -> None:
        self._operator = operator
        self._config = config if config is not None else ManualStageConfig()
        self._context = context
        self._position: float | None = None
        self._homed = False
        self._busy = False
        self._fault: str | None = None
        self._moves = 0

    @property
    def config(self) -> ManualStageConfig:
        return self._config

    # -- Positioner

    def home(self, timeout_s: float = 60.0) -> None:
        """Ask the operator to set the reference (0°, level) and confirm or read it back."""
        self._homed = False
        text = "set the tilt fixture to the reference position, 0.000° (level)"
        self._position = self._ask_position(PROMPT_HOME, {}, 0.0, text)
        self._homed = True

    def move_to(self, deg: float, timeout_s: float = 60.0) -> None:
        """Ask the operator to set ``deg`` (degrees) and confirm or read it back; a target
        outside :meth:`limits` raises :class:`DeviceFault` without asking."""
        lo, hi = self.limits()
        if not lo <= deg <= hi:  # also refuses NaN
            raise DeviceFault(self._config.name,
                              f"target {deg!r} deg outside the limits [{lo:g}, {hi:g}] deg")
        target = float(deg)
        self._moves += 1
        text = f"set the tilt fixture to {target:+.3f}° (move {self._moves})"
        self._position = self._ask_position(PROMPT_SET_ANGLE, {"deg": target}, target, text)

    def position(self) -> float:
        """The last angle set: the reading typed in read-back mode, the commanded angle in
        confirm mode, degrees. Before any home/move (or after a failed one) the fixture's
        angle is unknown and :class:`DeviceFault` is raised rather than a guess."""
        if self._position is None:
            raise DeviceFault(self._config.name,
                              "position unknown: not homed or moved yet, or the last setting "
                              "failed")
        return self._position

    def status(self) -> StageStatus:
        return StageStatus(busy=self._busy, homed=self._homed, fault=self._fault)

    def limits(self) -> tuple[float, float]:
        return (self._config.min_deg, self._config.max_deg)

    def stop(self) -> None:
        """Nothing moves under software control: there is nothing to stop."""

    def identity(self) -> Identity:
        return Identity(kind="manual", model=self._config.model, serial=self._config.serial)

    def close(self) -> None:
        """The operator belongs to the caller; nothing to release."""

    # -- the questions

    def _ask_position(self, prompt_id: str, params: dict[str, Any], target: float,
                      what: str) -> float:
        cfg = self._config
        if cfg.mode == "read-back":
            expect = "float"
            ask = (f"{what}, then type the angle read on the reference inclinometer, in degrees "
                   f"(within ±{cfg.tolerance_deg:g}°)")
        else:
            expect = "confirm"
            ask = f"{what}, then confirm"
        self._position = None  # from the first question on, the fixture may be anywhere
        last = ""
        reason = ""
        for attempt in range(1, cfg.max_attempts + 1):
            prefix = f"{self._context()}: " if self._context is not None else ""
            text = f"{prefix}{cfg.name}: {ask}"
            if attempt > 1:
                text += (f" [answer {_shorten(last)} rejected: {reason}; "
                         f"attempt {attempt} of {cfg.max_attempts}]")
            prompt = Prompt(id=prompt_id, text=text, params=dict(params), expect=expect)
            self._busy = True
            try:
                answer = self._operator.ask(prompt)
            except OperatorAbort as e:
                self._fault = None
                raise OperatorAbort(f"{cfg.name}: {e}") from e
            finally:
                self._busy = False
            if is_abort(answer):
                raise OperatorAbort(f"{cfg.name}: operator aborted at {prompt.key()!r}")
            value, why = self._judge(answer, target)
            if value is not None:
                self._fault = None
                return value
            last, reason = answer, why
        self._fault = (f"no acceptable answer to {Prompt(prompt_id, '', params).key()!r} after "
                       f"{cfg.max_attempts} attempts; last answer {_shorten(last)}: {reason}")
        raise DeviceFault(cfg.name, self._fault)

    def _judge(self, answer: str, target: float) -> tuple[float | None, str]:
        """(accepted position in degrees, or None with the reason it was rejected)."""
        if self._config.mode == "confirm":
            if answer.strip().lower() in CONFIRM_ANSWERS:
                return target, ""
            return None, "expected ok to confirm (or abort)"
        value = parse_angle(answer)
        if value is None:
            return None, "not a number of degrees"
        off = value - target
        if abs(off) > self._config.tolerance_deg:
            return None, (f"{value:g}° is {off:+.3g}° from the commanded {target:g}°, beyond "
                          f"±{self._config.tolerance_deg:g}°")
        return value, ""


def _shorten(answer: str, limit: int = 40) -> str:
    """repr() keeps an answer on one line; long ones are cut so the message stays one line."""
    text = repr(answer)
    return text if len(text) <= limit else text[: limit - 4] + "...'"
