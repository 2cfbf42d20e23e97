"""The simulated operator of a manual stage: answers its prompts *and* moves the world.

For ``home``/``set_angle`` (see :mod:`drivers.manual`) the simulated person sets the fixture —
the :class:`~drivers.sim.world.World`'s table angle becomes the target plus a setting error —
takes ``settle_s`` station seconds doing it, then answers ``ok`` (expect ``"confirm"``) or the
reference inclinometer's reading of the true angle (expect ``"float"``). So ManualStage runs its
production code, and the simulated sensors see the tilt the person actually set.

For ``remount`` (the acquisition's prompt between runs of different mountings) the person turns
the units into the mounting asked for — the World's mounting becomes it — taking ``remount_s``
station seconds, and answers ``ok``.
"""

from __future__ import annotations

import math
from decimal import Decimal

from drivers.base import PROMPT_REMOUNT, Operator, Prompt
from drivers.errors import OperatorAbort
from drivers.manual import PROMPT_HOME, PROMPT_SET_ANGLE
from drivers.operators import UnscriptedPromptError
from drivers.sim.noise import stream
from drivers.sim.world import World
from harness.core.errors import InputError

SOURCE = "simulated operator"


class SimOperator(Operator):
    """A simulated person at a manual tilt fixture.

    - ``setting_error_deg``: 1σ of the person's setting error, degrees (normal; the fixture
      then stays at target + error until the next setting);
    - ``inclinometer_resolution_deg``: display resolution of the reference inclinometer,
      degrees (readings are rounded to it; 0 = unrounded);
    - ``inclinometer_noise_deg``: 1σ of the inclinometer's reading noise, degrees;
    - ``settle_s``: station seconds the person takes to set the fixture (``clock.sleep``);
    - ``remount_s``: station seconds the person takes to remount the units;
    - ``abort_at_prompt``: fault injection — at this prompt (1-based count over the operator's
      life) the person aborts: :class:`OperatorAbort` is raised.

    Random draws come from counter-based streams keyed by (world seed, world context, prompt
    key, how often that key was asked in that context), never a shared generator, so a run
    replays identically. A prompt it does not know raises :class:`UnscriptedPromptError`.
    """

    def __init__(self, world: World, *, setting_error_deg: float = 0.0,
                 inclinometer_resolution_deg: float = 0.01, inclinometer_noise_deg: float = 0.0,
                 settle_s: float = 0.0, abort_at_prompt: int | None = None,
                 remount_s: float = 0.0) -> None:
        for name, value in (("setting_error_deg", setting_error_deg),
                            ("inclinometer_resolution_deg", inclinometer_resolution_deg),
                            ("inclinometer_noise_deg", inclinometer_noise_deg),
                            ("settle_s", settle_s), ("remount_s", remount_s)):
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} {value!r}: expected a non-negative number")
        if abort_at_prompt is not None and abort_at_prompt < 1:
            raise ValueError(f"abort_at_prompt {abort_at_prompt!r}: expected >= 1 or None")
        self._world = world
        self._setting_sigma = float(setting_error_deg)
        self._resolution = float(inclinometer_resolution_deg)
        self._noise_sigma = float(inclinometer_noise_deg)
        self._settle_s = float(settle_s)
        self.remount_s = float(remount_s)
        self._abort_at = abort_at_prompt
        # Decimals a reading shows: those of the resolution (0.01 -> 2, 0.25 -> 2, 1 -> 0).
        exponent = Decimal(repr(self._resolution)).normalize().as_tuple().exponent
        self._decimals = max(0, -exponent) if isinstance(exponent, int) else 0
        self._prompts = 0
        self._occurrences: dict[tuple[tuple[int, ...], str], int] = {}
        self._asked: list[Prompt] = []
        self._told: list[str] = []

    @property
    def asked(self) -> tuple[Prompt, ...]:
        """Every prompt received, in order (including a rejected or aborted one)."""
        return tuple(self._asked)

    @property
    def told(self) -> tuple[str, ...]:
        return tuple(self._told)

    def ask(self, prompt: Prompt) -> str:
        self._prompts += 1
        self._asked.append(prompt)
        key = prompt.key()
        if self._abort_at is not None and self._prompts == self._abort_at:
            raise OperatorAbort(f"{SOURCE}: abort injected at prompt {self._prompts} ({key!r})")
        if prompt.id == PROMPT_REMOUNT:
            return self._remount(prompt)
        if prompt.id == PROMPT_HOME:
            target = 0.0
        elif prompt.id == PROMPT_SET_ANGLE:
            target = _target(prompt)
        else:
            raise UnscriptedPromptError(key, SOURCE,
                                        "it only sets angles and remounts (home, set_angle, "
                                        "remount)")
        if prompt.expect not in ("confirm", "float"):
            raise UnscriptedPromptError(key, SOURCE, f"cannot answer expect={prompt.expect!r}")
        context = self._world.context
        n = self._occurrences.get((context, key), 0)
        self._occurrences[(context, key)] = n + 1
        seed_key = (repr(context), key, n)  # a repeated question is a new attempt: new draws

        error = self._setting_sigma * float(
            stream(self._world.seed, "operator-setting", *seed_key).standard_normal())
        angle = target + error
        self._world.attach_table(lambda _t_s: angle)
        self._world.clock.sleep(self._settle_s)
        if prompt.expect == "confirm":
            return "ok"
        noise = self._noise_sigma * float(
            stream(self._world.seed, "operator-reading", *seed_key).standard_normal())
        return self._display(self._world.table_angle_deg() + noise)

    def tell(self, text: str) -> None:
        self._told.append(text)

    def _remount(self, prompt: Prompt) -> str:
        name = prompt.params.get("mounting")
        try:
            self._world.set_mounting(str(name))
        except InputError as exc:  # a mounting this world does not know
            raise UnscriptedPromptError(prompt.key(), SOURCE, str(exc)) from None
        self._world.clock.sleep(self.remount_s)
        return "ok"

    def _display(self, deg: float) -> str:
        """What the inclinometer display shows for ``deg``: rounded to the resolution."""
        if self._resolution == 0:
            return repr(deg)
        shown = round(deg / self._resolution) * self._resolution
        return f"{shown:.{self._decimals}f}"


def _target(prompt: Prompt) -> float:
    value = prompt.params.get("deg")
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise UnscriptedPromptError(prompt.key(), SOURCE, "set_angle needs a finite 'deg'")
    return float(value)
