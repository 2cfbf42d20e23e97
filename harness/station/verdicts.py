"""What an acceptance run leaves for ``harness accept`` to read: each unit's verdict, and the
one line that says why the exit code is 2.

The pytest plugin (``fixtures.plugin``) runs the acceptance and keeps its run in pytest's
stash under :data:`RESULT_KEY`; ``harness accept`` runs pytest in process and reads the run
there through this key, so the command line never imports the plugin.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import pytest


@dataclass
class UnitVerdict:
    """One unit's final verdict, why, and its sealed passport (None: none was written)."""

    unit: str
    verdict: str
    reason: str
    passport: Path | None


class AcceptanceResult(Protocol):
    """The run as ``harness accept`` reads it once pytest is done."""

    @property
    def verdicts(self) -> list[UnitVerdict]: ...

    #: why the station was not built or the acquisition not begun (None: it was)
    @property
    def setup_error(self) -> str | None: ...

    #: the one-line message of a storage fault, an interrupt... (None: nothing to add)
    @property
    def problem(self) -> str | None: ...


RESULT_KEY = pytest.StashKey[AcceptanceResult]()
