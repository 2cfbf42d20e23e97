"""TerminalOperator (injected streams, a real pty as the terminal, pytest's capture manager) and
ScriptedOperator (script files, lookup, the file parser under fuzzing)."""

from __future__ import annotations

import io
import json
import os
import select
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path
from typing import Any

import pytest
from hypothesis import event, given
from hypothesis import strategies as st

from drivers.base import Prompt
from drivers.errors import OperatorAbort
from drivers.operators import (
    ScriptedOperator,
    TerminalOperator,
    UnscriptedPromptError,
    load_script,
    normalize_key,
    parse_script,
    prompt_lookup_key,
)
from harness.core.errors import HarnessError, InputError

pytest_plugins = ["pytester"]

SET45 = Prompt("set_angle", "set the fixture to +45.000°", {"deg": 45.0}, expect="float")
HOME = Prompt("home", "set the fixture to 0°")


def _terminal(answers: str) -> tuple[TerminalOperator, io.StringIO]:
    out = io.StringIO()
    return TerminalOperator(stdin=io.StringIO(answers), stdout=out, tty_path=None), out


# --------------------------------------------------------------------------- TerminalOperator


def test_terminal_returns_typed_answers_and_shows_the_prompt() -> None:
    op, out = _terminal("  45.02 \nok\r\n")
    assert op.ask(SET45) == "45.02"
    assert op.ask(HOME) == "ok"
    shown = out.getvalue()
    assert "set the fixture to +45.000° [number, or abort] > " in shown
    assert "set the fixture to 0° [type ok, or abort] > " in shown


def test_terminal_end_of_input_is_an_abort_not_a_default() -> None:
    op, _ = _terminal("45\n")
    assert op.ask(SET45) == "45"
    with pytest.raises(OperatorAbort, match=r"end of operator input at 'set_angle deg=45\.0'"):
        op.ask(SET45)


def test_terminal_empty_line_is_an_answer_not_an_end() -> None:
    op, _ = _terminal("\n")
    assert op.ask(HOME) == ""  # the caller decides an empty answer confirms nothing


@pytest.mark.parametrize("word", ["abort", "q", "  Q ", "ABORT", "quit"])
def test_terminal_abort_words(word: str) -> None:
    op, _ = _terminal(word + "\n")
    with pytest.raises(OperatorAbort, match="operator aborted"):
        op.ask(SET45)


class _CapturedStdin(io.StringIO):
    """What stdin looks like under pytest's capture: reading raises OSError."""

    def readline(self, size: int | None = -1, /) -> str:  # type: ignore[override]
        raise OSError("pytest: reading from stdin while output is captured!  Consider using -s.")


def test_terminal_unreadable_stdin_is_an_abort_naming_the_cause() -> None:
    op = TerminalOperator(stdin=_CapturedStdin(), stdout=io.StringIO(), tty_path=None)
    with pytest.raises(OperatorAbort, match=r"operator input unavailable .*reading from stdin"):
        op.ask(SET45)


def test_terminal_tell_writes_a_line() -> None:
    op, out = _terminal("")
    op.tell("unit SN0001: mount it on face A")
    assert out.getvalue() == "unit SN0001: mount it on face A\n"


class _FakeCapman:
    """Records the capture manager calls; the stdin below checks reads happen while suspended."""

    def __init__(self) -> None:
        self.calls: list[tuple[str, bool | None]] = []
        self.suspended_in = False

    def suspend_global_capture(self, in_: bool = False) -> None:
        self.calls.append(("suspend", in_))
        self.suspended_in = in_

    def resume_global_capture(self) -> None:
        self.calls.append(("resume", None))
        self.suspended_in = False


class _GuardedStdin(io.StringIO):
    def __init__(self, text: str, capman: _FakeCapman) -> None:
        super().__init__(text)
        self._capman = capman

    def readline(self, size: int | None = -1, /) -> str:  # type: ignore[override]
        assert self._capman.suspended_in, "stdin read while pytest still captures it"
        return super().readline()


def test_capture_manager_fallback_suspends_stdin_capture_around_each_question(
        tmp_path: Path) -> None:
    capman = _FakeCapman()
    op = TerminalOperator(capture_manager=capman, stdin=_GuardedStdin("45.1\n", capman),
                          stdout=io.StringIO(), tty_path=tmp_path / "no-such-tty")
    assert op.ask(SET45) == "45.1"
    assert capman.calls == [("suspend", True), ("resume", None)]
    with pytest.raises(OperatorAbort):  # EOF: capture must be resumed on the way out too
        op.ask(SET45)
    assert capman.calls[2:] == [("suspend", True), ("resume", None)]
    op.tell("done")  # a message needs stdout only: stdin stays captured
    assert capman.calls[4:] == [("suspend", False), ("resume", None)]


# A pty stands in for the operator's terminal: the slave is what /dev/tty would be.

def _openpty() -> tuple[int, int]:
    if sys.platform == "win32":
        pytest.skip("no pty on Windows")
    try:
        return os.openpty()
    except OSError as e:
        pytest.skip(f"cannot open a pty here: {e}")


def _read_until(master: int, needle: bytes, timeout_s: float = 5.0) -> bytes:
    seen = b""
    deadline = time.monotonic() + timeout_s
    while needle not in seen:
        left = deadline - time.monotonic()
        if left <= 0:
            raise AssertionError(f"prompt {needle!r} not seen on the terminal; got {seen!r}")
        ready, _, _ = select.select([master], [], [], left)
        if ready:
            try:
                seen += os.read(master, 4096)
            except OSError:  # EIO: the other side closed
                raise AssertionError(f"terminal closed; got {seen!r}") from None
    return seen


def test_tty_path_is_read_while_capture_is_on_and_typeahead_is_discarded() -> None:
    master, slave = _openpty()
    try:
        os.write(master, b"stale\n")  # typed before the question: must not be the answer
        time.sleep(0.2)  # let the pty deliver it into the line discipline before the flush
        capman = _FakeCapman()
        op = TerminalOperator(capture_manager=capman, tty_path=os.ttyname(slave))

        def person() -> None:
            _read_until(master, b"[number, or abort] > ")
            os.write(master, b"44.98\n")

        t = threading.Thread(target=person, daemon=True)
        t.start()
        assert op.ask(SET45) == "44.98"
        t.join(5)
        assert capman.calls == []  # the terminal was used; capture was never touched
    finally:
        os.close(master)
        os.close(slave)


def test_real_dev_tty_of_a_process_whose_controlling_terminal_is_a_pty(tmp_path: Path) -> None:
    """The default path, ``/dev/tty``, in a child process that has a controlling terminal (a
    pty made its ctty), with stdin/stdout redirected away from it as under pytest capture."""
    termios = pytest.importorskip("termios")
    if not hasattr(termios, "TIOCSCTTY"):
        pytest.skip("no TIOCSCTTY: cannot give the child a controlling terminal")
    master, slave = _openpty()
    result = tmp_path / "answer.txt"
    child = textwrap.dedent(f"""
        import fcntl, os, sys, termios
        fd = os.open({os.ttyname(slave)!r}, os.O_RDWR | os.O_NOCTTY)
        fcntl.ioctl(fd, termios.TIOCSCTTY, 0)
        from drivers.base import Prompt
        from drivers.operators import TerminalOperator
        op = TerminalOperator()
        answer = op.ask(Prompt("set_angle", "tty prompt", {{"deg": 45.0}}, expect="float"))
        open({str(result)!r}, "w").write(answer)
    """)
    try:
        proc = subprocess.Popen([sys.executable, "-c", child], start_new_session=True,
                                stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                stderr=subprocess.PIPE, cwd=Path(__file__).parent.parent)
        try:
            _read_until(master, b"tty prompt [number, or abort] > ", timeout_s=20)
            os.write(master, b"45.03\n")
            _, err = proc.communicate(timeout=20)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        if proc.returncode != 0 and b"Operation not permitted" in err:
            pytest.skip("this sandbox does not allow acquiring a controlling terminal")
        assert proc.returncode == 0, err.decode()
        assert result.read_text() == "45.03"
    finally:
        os.close(master)
        os.close(slave)


def test_dev_tty_absent_falls_back_to_the_capture_manager(tmp_path: Path) -> None:
    capman = _FakeCapman()
    op = TerminalOperator(capture_manager=capman, stdin=_GuardedStdin("ok\n", capman),
                          stdout=io.StringIO(), tty_path=tmp_path / "missing")
    assert op.ask(HOME) == "ok"
    assert capman.calls[0] == ("suspend", True)


INNER_TEST = """
import pytest
from drivers.base import Prompt
from drivers.errors import OperatorAbort
from drivers.operators import TerminalOperator

@pytest.fixture(scope="session")
def operator(pytestconfig):
    capman = pytestconfig.pluginmanager.getplugin("capturemanager")
    # tty_path=None: the capture-manager path even where a terminal exists
    return TerminalOperator(capture_manager=capman, tty_path=None)

def test_answers_from_piped_stdin(operator):
    print("captured output stays captured")
    assert operator.ask(Prompt("set_angle", "INNER set 45", {"deg": 45.0}, "float")) == "45.02"
    assert operator.ask(Prompt("home", "INNER level")) == "ok"

def test_end_of_piped_stdin_aborts(operator):
    with pytest.raises(OperatorAbort, match="end of operator input"):
        operator.ask(Prompt("set_angle", "INNER set 90", {"deg": 90.0}, "float"))
"""


def test_inside_a_real_pytest_run_via_the_capture_manager(pytester: pytest.Pytester) -> None:
    """An inner pytest session with the default fd capture: the operator reads piped stdin
    through the capture manager, and the prompt reaches the real stdout."""
    path = pytester.makepyfile(test_inner=INNER_TEST)
    result = pytester.run(sys.executable, "-m", "pytest", "-p", "no:cacheprovider", str(path),
                          stdin=b"45.02\nok\n", timeout=60)
    result.assert_outcomes(passed=2)
    result.stdout.fnmatch_lines(["*INNER set 45 [[]number, or abort[]] > *"])
    assert "captured output stays captured" not in result.stdout.str()


# --------------------------------------------------------------------------- ScriptedOperator


def _write(tmp_path: Path, name: str, text: str) -> Path:
    p = tmp_path / name
    p.write_text(text, encoding="utf-8")
    return p


def test_json_script_full_key_then_plain_id_and_lists_in_order(tmp_path: Path) -> None:
    path = _write(tmp_path, "op.json", json.dumps({
        "description": "read-back sweep",
        "answers": {"home": "0.01", "set_angle deg=45.0": ["44.97", 45.01],
                    "set_angle": "ok"}}))
    op = ScriptedOperator.from_file(path)
    assert op.ask(HOME) == "0.01"
    assert op.ask(HOME) == "0.01"  # a single answer is reused
    assert op.ask(SET45) == "44.97"
    assert op.ask(SET45) == "45.01"  # numbers are answers too, written as text
    assert op.ask(SET45) == "ok"  # list used up: falls through to the plain id
    assert op.ask(Prompt("set_angle", "x", {"deg": 10.0})) == "ok"
    assert op.remaining() == {}
    assert op.transcript[2] == ("set_angle deg=45.0", "44.97")


def test_toml_script(tmp_path: Path) -> None:
    path = _write(tmp_path, "op.toml", textwrap.dedent("""
        description = "line 3"
        [answers]
        home = "ok"
        "set_angle deg=45.0" = ["45.0", "45.1"]
        "set_angle deg=90" = 89.99
    """))
    op = ScriptedOperator.from_file(path)
    assert op.ask(HOME) == "ok"
    assert op.ask(SET45) == "45.0"
    assert op.remaining() == {"set_angle deg=45.0": 1}
    # deg=90 in the script and deg=90.0 in the prompt are the same key
    assert op.ask(Prompt("set_angle", "x", {"deg": 90.0})) == "89.99"


def test_session_wide_instance_consumes_answers_across_tests(pytester: pytest.Pytester) -> None:
    script = pytester.path / "op.json"
    script.write_text(json.dumps({"answers": {"set_angle deg=45.0": ["a1", "a2", "a3"]}}))
    pytester.makeconftest(f"""
import pytest
from drivers.operators import ScriptedOperator
@pytest.fixture(scope="session")
def operator():
    return ScriptedOperator.from_file({str(script)!r})
""")
    pytester.makepyfile(test_s="""
import pytest
from drivers.base import Prompt
@pytest.mark.parametrize("want", ["a1", "a2", "a3"])
def test_p(operator, want):
    assert operator.ask(Prompt("set_angle", "t", {"deg": 45.0}, "float")) == want
""")
    pytester.runpytest("-p", "no:cacheprovider").assert_outcomes(passed=3)


def test_unscripted_prompt_fails_loudly_naming_the_key() -> None:
    op = ScriptedOperator({"home": "ok"}, source="op.json")
    with pytest.raises(UnscriptedPromptError, match=r"'set_angle deg=45\.0' \(script op\.json"):
        op.ask(SET45)
    err = UnscriptedPromptError("k", "s")
    assert isinstance(err, HarnessError) and not isinstance(err, OperatorAbort)


def test_used_up_list_without_fallback_fails_loudly() -> None:
    op = ScriptedOperator({"set_angle deg=45.0": ["45.0"]})
    assert op.ask(SET45) == "45.0"
    with pytest.raises(UnscriptedPromptError, match="used up") as info:
        op.ask(SET45)
    assert info.value.key == "set_angle deg=45.0"


def test_scripted_abort() -> None:
    op = ScriptedOperator({"set_angle": ["45", "abort"]})
    assert op.ask(SET45) == "45"
    with pytest.raises(OperatorAbort, match=r"scripted operator abort at 'set_angle deg=45\.0'"):
        op.ask(SET45)


def test_key_normalization() -> None:
    assert normalize_key("  set_angle   deg=45 ") == "set_angle deg=45.0"
    assert normalize_key("p b=x a=1e1") == "p a=10.0 b=x"
    assert prompt_lookup_key(Prompt("p", "", {"b": "x", "a": 10})) == "p a=10.0 b=x"
    assert prompt_lookup_key(SET45) == SET45.key() == "set_angle deg=45.0"
    for bad in ("", "set_angle deg", "set_angle =4", "1abc", "p a=1 a=2"):
        with pytest.raises(ValueError):
            normalize_key(bad)


@pytest.mark.parametrize(("name", "text", "message"), [
    ("a.json", "{", r"a\.json: not valid JSON"),
    ("a.json", "[]", r"a\.json: expected a table with an 'answers' table"),
    ("a.json", '{"answer": {}}', r"a\.json: unknown top-level key 'answer'"),
    ("a.json", '{"answers": []}', r"a\.json: key 'answers': expected a table, got a list"),
    ("a.json", '{"description": "x"}', r"a\.json: key 'answers': missing"),
    ("a.json", '{"answers": {}, "description": 3}', r"key 'description': expected a string"),
    ("a.json", '{"answers": {"home": true}}', r"answers\['home'\]: a boolean is not an answer"),
    ("a.json", '{"answers": {"home": {"x": 1}}}', r"answers\['home'\]: expected a string or"),
    ("a.json", '{"answers": {"home": []}}', r"answers\['home'\]: empty list"),
    ("a.json", '{"answers": {"home": ["ok", null]}}', r"answers\['home'\]\[1\]: expected a"),
    ("a.json", '{"answers": {"set_angle deg": "1"}}', r"answers\['set_angle deg'\]: bad prompt"),
    ("a.json", '{"answers": {"home": "1", "home": "2"}}', r"a\.json: key 'home' appears twice"),
    ("a.json", '{"answers": {"p x=45": "1", "p  x=45.0": "2"}}', r"same prompt key as another"),
    ("a.toml", "answers = [", r"a\.toml: not valid TOML"),
    ("a.toml", "[answers]\nset_angle.deg = 1", r"answers\['set_angle'\]: expected a string"),
    ("a.yaml", "answers: {}", r"a\.yaml: operator script must be a \.json or \.toml file"),
])
def test_malformed_script_is_a_one_line_input_error_naming_file_and_key(
        tmp_path: Path, name: str, text: str, message: str) -> None:
    path = _write(tmp_path, name, text)
    with pytest.raises(InputError, match=message) as info:
        ScriptedOperator.from_file(path)
    assert "\n" not in str(info.value)
    assert str(path) in str(info.value)


def test_unreadable_script_files(tmp_path: Path) -> None:
    with pytest.raises(InputError, match=r"missing\.json: cannot read operator script"):
        load_script(tmp_path / "missing.json")
    bad = tmp_path / "latin1.json"
    bad.write_bytes(b'{"answers": {"home": "\xe9"}}')
    with pytest.raises(InputError, match="not UTF-8"):
        load_script(bad)


# Hypothesis: the parser either accepts a script or says why in one line, nothing else.

_json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False) | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner,
                                                                max_size=4),
    max_leaves=12)
_keys = st.one_of(
    st.text(max_size=12),
    st.builds(lambda pid, params: " ".join([pid, *params]),
              st.sampled_from(["home", "set_angle", "x", "9bad"]),
              st.lists(st.builds("{}={}".format, st.sampled_from(["deg", "a", ""]),
                                 st.sampled_from(["45", "45.0", "-1e2", "x", ""])), max_size=3)))
_good_keys = st.builds(
    lambda pid, params: " ".join([pid, *(f"{k}={v}" for k, v in params.items())]),
    st.sampled_from(["home", "set_angle", "read_inclinometer"]),
    st.dictionaries(st.sampled_from(["deg", "face", "unit"]),
                    st.sampled_from(["45", "-90.0", "1e1", "A", "SN0001"]), max_size=2))
_good_answers = st.text(max_size=6) | st.integers() | st.floats(allow_nan=False) | st.lists(
    st.text(max_size=6) | st.integers(), min_size=1, max_size=3)
_documents = st.one_of(
    st.fixed_dictionaries({"answers": st.dictionaries(_good_keys, _good_answers, max_size=5)}),
    _json_values,
    st.dictionaries(st.sampled_from(["answers", "description", "other"]),
                    st.one_of(_json_values, st.dictionaries(_keys, _json_values, max_size=5)),
                    max_size=3))


def _accepted_or_input_error(text: str, fmt: str) -> dict[str, Any] | None:
    try:
        return dict(parse_script(text, fmt=fmt, source="fuzz.script"))
    except InputError as e:
        msg = str(e)
        assert msg.startswith("fuzz.script: ") and "\n" not in msg
        return None


@given(_documents)
def test_fuzz_json_documents_are_accepted_or_input_error(doc: object) -> None:
    parsed = _accepted_or_input_error(json.dumps(doc), "json")
    event("accepted" if parsed is not None else "InputError")
    if parsed is not None:
        op = ScriptedOperator(parsed)
        for key, value in parsed.items():
            pid, *args = key.split()
            params = dict(a.split("=", 1) for a in args)
            first = value if isinstance(value, str) else value[0]
            try:
                assert op.ask(Prompt(pid, "fuzz", params)) == first
            except OperatorAbort:
                assert first.strip().lower() in ("abort", "q", "quit")


@given(st.text(max_size=80), st.sampled_from(["json", "toml"]))
def test_fuzz_script_text_is_accepted_or_input_error(text: str, fmt: str) -> None:
    _accepted_or_input_error(text, fmt)


@given(st.dictionaries(st.sampled_from(["answers", "description", "x"]),
                       st.dictionaries(_keys, st.text(max_size=5) | st.lists(
                           st.text(max_size=5), max_size=3), max_size=4), max_size=2))
def test_fuzz_toml_documents_are_accepted_or_input_error(doc: dict[str, Any]) -> None:
    lines: list[str] = []
    for table, entries in doc.items():
        lines.append(f"[{table}]")
        lines.extend(f"{json.dumps(k)} = {json.dumps(v)}" for k, v in entries.items())
    _accepted_or_input_error("\n".join(lines), "toml")
