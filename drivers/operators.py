"""Operators that answer structured :class:`~drivers.base.Prompt` questions.

- :class:`TerminalOperator` — a person at the station terminal, also from inside a pytest run
  (``/dev/tty`` first, then pytest's capture manager with stdin suspended, then plain stdin).
- :class:`ScriptedOperator` — answers from a JSON or TOML script (``--operator-script FILE``),
  keyed by :meth:`Prompt.key` with the plain prompt id as a fallback; one instance per session.

Every operator raises :class:`~drivers.errors.OperatorAbort` when the answer is an abort word
(:data:`ABORT_ANSWERS`) or input ends: an operator never invents a default answer. A prompt a
script does not cover raises :class:`UnscriptedPromptError`.

Script file format (``.json`` or ``.toml``, chosen by the file suffix). A top-level table with
``answers`` (required: prompt key → answer) and ``description`` (optional free text); any other
top-level key is an error, to catch typos::

    {"description": "line 3, manual fixture, read-back",
     "answers": {
        "home": "0.01",
        "set_angle deg=45.0": ["44.97", "45.01"],
        "set_angle": "ok"}}

Here ``home`` is answered ``0.01`` every time it is asked; ``set_angle deg=45.0`` gets
``44.97``, then ``45.01``; any other ``set_angle`` (and 45° once its list is used up) ``ok``.

The same in TOML (keys with spaces or ``=`` must be quoted)::

    description = "line 3"
    [answers]
    home = "0.01"
    "set_angle deg=45.0" = ["44.97", "45.01"]
    set_angle = "ok"

An answer is a string or a number (written as text: ``45`` → ``"45"``); a list is consumed in
order, and once it is used up the lookup falls through to the plain id, then fails. Keys are an
id followed by ``NAME=VALUE`` parameters in any order; numeric values compare as floats, so
``deg=45`` and ``deg=45.0`` are the same key. The answer ``"abort"`` (or ``"q"``) scripts an
operator abort.
"""

from __future__ import annotations

import contextlib
import json
import math
import re
import sys
import threading
import tomllib
from collections import deque
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from os import PathLike
from pathlib import Path
from typing import Any, Protocol, TextIO

from drivers.base import Operator, Prompt
from drivers.errors import OperatorAbort
from harness.core.errors import HarnessError, InputError

#: Answers (case-insensitive, surrounding blanks ignored) that mean "stop the run now".
ABORT_ANSWERS = frozenset({"abort", "q", "quit"})

DEFAULT_TTY = "/dev/tty"

_HINTS = {
    "confirm": "[type ok, or abort] > ",
    "float": "[number, or abort] > ",
    "text": "[answer, or abort] > ",
}


def is_abort(answer: str) -> bool:
    """True when ``answer`` is one of :data:`ABORT_ANSWERS`."""
    return answer.strip().lower() in ABORT_ANSWERS


class UnscriptedPromptError(HarnessError):
    """A prompt the operator script (or simulated operator) has no answer for; ``key`` is the
    prompt's :meth:`~drivers.base.Prompt.key`. Deliberately not an :class:`OperatorAbort`: the
    script is wrong, nobody aborted, and a default answer would record an angle nobody set."""

    def __init__(self, key: str, source: str, detail: str = "") -> None:
        tail = f"; {detail}" if detail else ""
        super().__init__(f"unscripted operator prompt {key!r} ({source}{tail})")
        self.key = key
        self.source = source


# --------------------------------------------------------------------------- terminal operator


class CaptureManager(Protocol):
    """The part of pytest's ``capturemanager`` plugin a :class:`TerminalOperator` uses
    (``config.pluginmanager.getplugin("capturemanager")``)."""

    def suspend_global_capture(self, in_: bool = False) -> None: ...

    def resume_global_capture(self) -> None: ...


class TerminalOperator(Operator):
    """A person at a terminal; works inside a pytest run with capture on.

    Each question goes, in this order, to:

    1. ``tty_path`` (default ``/dev/tty``), opened twice — for reading and for writing, because
       ``open(tty, "r+")`` is not seekable. It works while pytest captures, and in xdist
       workers, whenever the process has a controlling terminal. Type-ahead is discarded first,
       so a stray earlier keystroke cannot confirm a position nobody set. ``None`` skips it.
    2. ``capture_manager`` (pytest's): global capture, stdin included, is suspended for the
       question (``suspend_global_capture(in_=True)``) and resumed afterwards, so the real
       fd 0 — a keyboard or piped answers — is read. ``capsys.disabled()`` would not do: it
       leaves stdin captured.
    3. plain ``stdin``/``stdout``.

    ``stdin``/``stdout`` replace ``sys.stdin``/``sys.stdout`` for 2 and 3 (for tests); when
    None, they are looked up at each question, since pytest swaps them while it captures.
    End of input, unreadable input or an abort word raises :class:`OperatorAbort`.
    """

    def __init__(
        self,
        *,
        capture_manager: CaptureManager | None = None,
        stdin: TextIO | None = None,
        stdout: TextIO | None = None,
        tty_path: str | PathLike[str] | None = DEFAULT_TTY,
        flush_typeahead: bool = True,
    ) -> None:
        self._capman = capture_manager
        self._stdin = stdin
        self._stdout = stdout
        self._tty_path = tty_path
        self._flush = flush_typeahead

    def ask(self, prompt: Prompt) -> str:
        hint = _HINTS.get(prompt.expect, _HINTS["text"])
        text = f"{prompt.text} {hint}"
        with self._channel(reading=True) as (rd, wr):
            try:
                wr.write(text)
                wr.flush()
                line = rd.readline()
            except (OSError, ValueError) as e:
                # pytest's captured stdin raises OSError, a closed stream ValueError: there is
                # no operator to ask, which ends the run like an abort, never with a default.
                raise OperatorAbort(f"operator input unavailable ({_one_line(e)}) at "
                                    f"{prompt.key()!r}: use a terminal or an operator script"
                                    ) from e
        if line == "":
            raise OperatorAbort(f"end of operator input at {prompt.key()!r}")
        answer = line.rstrip("\r\n").strip()
        if is_abort(answer):
            raise OperatorAbort(f"operator aborted at {prompt.key()!r}")
        return answer

    def tell(self, text: str) -> None:
        # a message is best effort: nobody reading it is no reason to stop the run
        with self._channel(reading=False) as (_rd, wr), contextlib.suppress(OSError, ValueError):
            wr.write(text + "\n")
            wr.flush()

    @contextlib.contextmanager
    def _channel(self, *, reading: bool) -> Iterator[tuple[TextIO, TextIO]]:
        tty = self._open_tty()
        if tty is not None:
            rd, wr = tty
            with rd, wr:
                if reading and self._flush:
                    _discard_typeahead(rd)
                yield rd, wr
            return
        if self._capman is not None:
            self._capman.suspend_global_capture(in_=reading)
            try:
                yield self._plain()
            finally:
                self._capman.resume_global_capture()
            return
        yield self._plain()

    def _plain(self) -> tuple[TextIO, TextIO]:
        return (self._stdin if self._stdin is not None else sys.stdin,
                self._stdout if self._stdout is not None else sys.stdout)

    def _open_tty(self) -> tuple[TextIO, TextIO] | None:
        if self._tty_path is None:
            return None
        try:
            rd = open(self._tty_path, encoding="utf-8", errors="replace")  # noqa: SIM115
        except OSError:  # ENXIO: no controlling terminal (CI, services); ENOENT: no such path
            return None
        try:
            wr = open(self._tty_path, "w", encoding="utf-8")  # noqa: SIM115
        except OSError:
            rd.close()
            return None
        return rd, wr


def _discard_typeahead(rd: TextIO) -> None:
    try:
        import termios

        termios.tcflush(rd.fileno(), termios.TCIFLUSH)
    except (ImportError, OSError, ValueError):  # not a tty, or no termios (Windows)
        pass


# --------------------------------------------------------------------------- scripted operator

#: What a script key maps to: a str is reused every time, a tuple is consumed in order.
ScriptAnswer = str | tuple[str, ...]

_TOP_KEYS = frozenset({"answers", "description"})
_NUMBER = re.compile(r"[+-]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)(?:[eE][+-]?[0-9]+)?")
_ID = re.compile(r"[A-Za-z_][A-Za-z0-9_.\-]*")


def _canon_value(text: str) -> str:
    """Parameter values compare as floats when they are numbers (``45`` ≡ ``45.0``)."""
    if _NUMBER.fullmatch(text):
        v = float(text)
        if math.isfinite(v):
            return repr(v)
    return text


def prompt_lookup_key(prompt: Prompt) -> str:
    """The normalized :meth:`Prompt.key` a script is matched against."""
    args = sorted(f"{k}={_canon_value(str(prompt.params[k]))}" for k in prompt.params)
    return " ".join([prompt.id, *args])


def normalize_key(key: str) -> str:
    """Normalize a script key: blanks collapsed, parameters sorted, numbers canonical.

    Raises ValueError with a short reason for a key that is not ``ID [NAME=VALUE ...]``."""
    parts = key.split()
    if not parts:
        raise ValueError("empty key")
    pid, *tokens = parts
    if not _ID.fullmatch(pid):
        raise ValueError(f"prompt id {pid!r} is not a name")
    args: dict[str, str] = {}
    for tok in tokens:
        name, eq, value = tok.partition("=")
        if not eq or not _ID.fullmatch(name) or not value:
            raise ValueError(f"parameter {tok!r} is not NAME=VALUE")
        if name in args:
            raise ValueError(f"parameter {name!r} given twice")
        args[name] = _canon_value(value)
    return " ".join([pid, *sorted(f"{k}={v}" for k, v in args.items())])


def parse_script(text: str, *, fmt: str, source: str) -> dict[str, ScriptAnswer]:
    """Parse an operator script (``fmt`` ``"json"`` or ``"toml"``) into normalized key →
    answer. Any defect raises :class:`InputError` with one line naming ``source`` and the key."""
    if fmt == "json":
        try:
            doc: Any = json.loads(text, object_pairs_hook=_no_duplicates)
        except _DuplicateKey as e:
            raise InputError(f"{source}: key {e.key!r} appears twice") from None
        except ValueError as e:  # JSONDecodeError, or an integer too long to convert
            raise InputError(f"{source}: not valid JSON: {_one_line(e)}") from None
        except RecursionError:
            raise InputError(f"{source}: not valid JSON: nested too deeply") from None
    elif fmt == "toml":
        try:
            doc = tomllib.loads(text)
        except ValueError as e:  # TOMLDecodeError, or an integer too long to convert
            raise InputError(f"{source}: not valid TOML: {_one_line(e)}") from None
        except RecursionError:
            raise InputError(f"{source}: not valid TOML: nested too deeply") from None
    else:
        raise InputError(f"{source}: unknown operator script format {fmt!r}; "
                         f"expected json or toml")
    return validate_script(doc, source=source)


def validate_script(doc: object, *, source: str) -> dict[str, ScriptAnswer]:
    """Check a decoded script document (see the module docstring) and normalize its keys."""
    if not isinstance(doc, dict):
        raise InputError(f"{source}: expected a table with an 'answers' table at the top, "
                         f"got {_kind(doc)}")
    unknown = sorted(str(k) for k in doc if k not in _TOP_KEYS)
    if unknown:
        raise InputError(f"{source}: unknown top-level key {unknown[0]!r}; "
                         f"expected 'answers' and optionally 'description'")
    if "description" in doc and not isinstance(doc["description"], str):
        raise InputError(f"{source}: key 'description': expected a string, "
                         f"got {_kind(doc['description'])}")
    answers = doc.get("answers")
    if not isinstance(answers, dict):
        what = "missing" if answers is None else f"expected a table, got {_kind(answers)}"
        raise InputError(f"{source}: key 'answers': {what}")
    out: dict[str, ScriptAnswer] = {}
    for raw_key, value in answers.items():
        where = f"{source}: answers[{_short(raw_key)}]"
        try:
            key = normalize_key(str(raw_key))
        except ValueError as e:
            raise InputError(f"{where}: bad prompt key: {e}") from None
        if key in out:
            raise InputError(f"{where}: same prompt key as another entry ({key!r})")
        out[key] = _answer(value, where)
    return out


def load_script(path: str | PathLike[str]) -> dict[str, ScriptAnswer]:
    """Read and parse an operator script file; the suffix (``.json``/``.toml``) picks the
    format."""
    p = Path(path)
    fmt = p.suffix.lower().lstrip(".")
    if fmt not in ("json", "toml"):
        raise InputError(f"{p}: operator script must be a .json or .toml file")
    try:
        text = p.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise InputError(f"{p}: operator script is not UTF-8 text") from None
    except OSError as e:
        raise InputError(f"{p}: cannot read operator script: {e.strerror or e}") from None
    return parse_script(text, fmt=fmt, source=str(p))


class ScriptedOperator(Operator):
    """Answers prompts from a script: key (see :func:`normalize_key`) → answer(s).

    Make one per session and share it: list answers are consumed across tests, which is what a
    parametrized sweep needs (a per-test instance would restart every list). Lookup: the full
    key (``set_angle deg=45.0``), then the plain id (``set_angle``); a list that is used up
    falls through to the next. No match raises :class:`UnscriptedPromptError`; an abort word
    raises :class:`OperatorAbort`. Thread-safe.
    """

    def __init__(self, answers: Mapping[str, str | Sequence[str]], *,
                 source: str = "<operator script>") -> None:
        checked = validate_script({"answers": dict(answers)}, source=source)
        self._source = source
        self._fixed: dict[str, str] = {}
        self._queues: dict[str, deque[str]] = {}
        for key, value in checked.items():
            if isinstance(value, str):
                self._fixed[key] = value
            else:
                self._queues[key] = deque(value)
        self._lock = threading.Lock()
        self._transcript: list[tuple[str, str]] = []
        self._told: list[str] = []

    @classmethod
    def from_file(cls, path: str | PathLike[str]) -> ScriptedOperator:
        """Load a ``.json``/``.toml`` script; a defect raises :class:`InputError`."""
        return cls(load_script(path), source=str(path))

    def ask(self, prompt: Prompt) -> str:
        key = prompt_lookup_key(prompt)
        candidates = [key] if key == prompt.id else [key, prompt.id]
        with self._lock:
            answer: str | None = None
            used_up = False
            for cand in candidates:
                queue = self._queues.get(cand)
                if queue is not None:
                    if queue:
                        answer = queue.popleft()
                        break
                    used_up = True
                if cand in self._fixed:
                    answer = self._fixed[cand]
                    break
            if answer is None:
                detail = "its answers are used up" if used_up else "no answer for the key or id"
                raise UnscriptedPromptError(key, f"script {self._source}", detail)
            self._transcript.append((key, answer))
        if is_abort(answer):
            raise OperatorAbort(f"scripted operator abort at {key!r}")
        return answer

    def tell(self, text: str) -> None:
        with self._lock:
            self._told.append(text)

    @property
    def transcript(self) -> tuple[tuple[str, str], ...]:
        """(key, answer) of every prompt answered so far, in order."""
        with self._lock:
            return tuple(self._transcript)

    def remaining(self) -> dict[str, int]:
        """Unconsumed list answers per key (non-zero only): a session that ends with some left
        over probably ran a different plan than the script was written for."""
        with self._lock:
            return {k: len(q) for k, q in self._queues.items() if q}


class _DuplicateKey(Exception):
    def __init__(self, key: str) -> None:
        self.key = key


def _no_duplicates(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in pairs:
        if k in out:
            raise _DuplicateKey(k)  # json would silently keep the last one
        out[k] = v
    return out


@dataclass(frozen=True)
class _Bad:
    reason: str


def _scalar(value: object) -> str | _Bad:
    if isinstance(value, bool):  # before int: True is an int, and "True" is no answer
        return _Bad("a boolean is not an answer; write a string such as \"ok\"")
    if isinstance(value, str):
        return value
    if isinstance(value, int | float):
        try:
            return str(value)
        except ValueError:  # an int beyond Python's digit limit for str()
            return _Bad("number too long")
    return _Bad(f"expected a string or a number, got {_kind(value)}")


def _answer(value: object, where: str) -> ScriptAnswer:
    if isinstance(value, list | tuple):
        if not value:
            raise InputError(f"{where}: empty list of answers")
        items: list[str] = []
        for i, item in enumerate(value):
            got = _scalar(item)
            if isinstance(got, _Bad):
                raise InputError(f"{where}[{i}]: {got.reason}")
            items.append(got)
        return tuple(items)
    got = _scalar(value)
    if isinstance(got, _Bad):
        raise InputError(f"{where}: {got.reason}, or a list of them")
    return got


def _kind(value: object) -> str:
    names = {dict: "a table", list: "a list", str: "a string", bool: "a boolean",
             int: "a number", float: "a number", type(None): "null"}
    return names.get(type(value), type(value).__name__)


def _short(key: object, limit: int = 60) -> str:
    text = repr(str(key))
    return text if len(text) <= limit else text[: limit - 4] + "...'"


def _one_line(e: BaseException) -> str:
    return " ".join(str(e).split())
