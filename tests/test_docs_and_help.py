"""One story in the docs and the help: README synopses list exactly the options that ``--help``
lists, every sub-command and argument has help text, one name per option across commands, and
every relative link in the README and ``docs/`` resolves."""

from __future__ import annotations

import argparse
import re
from collections.abc import Iterator
from pathlib import Path

import pytest

from harness.cli import build_parser

ROOT = Path(__file__).resolve().parent.parent
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
_OPTION = re.compile(r"(?<![\w-])(--?[a-zA-Z][\w-]*)")


def _subparsers(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return dict(action.choices)
    return {}


def _commands(parser: argparse.ArgumentParser, path: tuple[str, ...] = ()
              ) -> Iterator[tuple[tuple[str, ...], argparse.ArgumentParser]]:
    """Every (sub-)command as its words after ``harness`` and its parser."""
    subs = _subparsers(parser)
    if path:
        yield path, parser
    for name, sub in subs.items():
        yield from _commands(sub, (*path, name))


def _options(parser: argparse.ArgumentParser) -> set[str]:
    """The option strings of a parser, one per option (its long form when it has one)."""
    out = set()
    for action in parser._actions:
        if isinstance(action, argparse._HelpAction) or not action.option_strings:
            continue
        longs = [s for s in action.option_strings if s.startswith("--")]
        out.add(longs[0] if longs else action.option_strings[0])
    return out


def _code_blocks(text: str) -> Iterator[list[str]]:
    block: list[str] | None = None
    for line in text.splitlines():
        if line.startswith("```"):
            if block is not None:
                yield block
            block = None if block is not None else []
        elif block is not None:
            block.append(line)


def _synopses() -> dict[tuple[str, ...], set[str]]:
    """Per command, the options its README synopsis lines name (short forms mapped to long)."""
    parser = build_parser()
    commands = dict(_commands(parser))
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    found: dict[tuple[str, ...], set[str]] = {}
    for block in _code_blocks(text):
        current: tuple[str, ...] | None = None
        for line in block:
            if line.startswith("harness "):
                words = line.split()[1:]
                current = None
                for n in range(len(words), 0, -1):
                    if tuple(words[:n]) in commands:
                        current = tuple(words[:n])
                        break
                if current is None:
                    continue
                line = " ".join(words[len(current):])
            elif not line.startswith(" ") or current is None:
                current = None
                continue
            sub = commands[current]
            names = found.setdefault(current, set())
            for token in _OPTION.findall(line):
                action = sub._option_string_actions.get(token)
                if action is None:
                    names.add(token)  # unknown: the comparison names it
                    continue
                longs = [s for s in action.option_strings if s.startswith("--")]
                names.add(longs[0] if longs else token)
    return found


def test_the_readme_has_a_synopsis_of_every_command_that_takes_options() -> None:
    synopses = _synopses()
    missing = [" ".join(path) for path, sub in _commands(build_parser())
               if _options(sub) and not _subparsers(sub) and path not in synopses]
    assert not missing, f"README has no synopsis for: {', '.join(missing)}"


@pytest.mark.parametrize("path", sorted(_synopses()), ids=" ".join)
def test_readme_synopsis_lists_exactly_the_options_of_help(path: tuple[str, ...]) -> None:
    commands = dict(_commands(build_parser()))
    want = _options(commands[path])
    got = _synopses()[path]
    assert got == want, (f"harness {' '.join(path)}: README lacks {sorted(want - got)}, "
                         f"names options --help does not have: {sorted(got - want)}")


def test_every_command_and_argument_has_help_text() -> None:
    bare = []
    for path, sub in _commands(build_parser()):
        if not sub.description:
            bare.append(f"harness {' '.join(path)} (description)")
        for action in sub._actions:
            if isinstance(action, argparse._SubParsersAction):
                bare += [f"harness {' '.join(path)} {c.dest} (help)"
                         for c in action._choices_actions if not c.help]
            elif not action.help:
                bare.append(f"harness {' '.join(path)} {action.dest}")
    assert not bare, f"no help text: {', '.join(bare)}"


def test_the_top_level_help_reads_as_text() -> None:
    text = build_parser().format_help()
    assert "``" not in text and "docs/design.md" not in text


def test_one_name_per_option_across_commands() -> None:
    """An option of the simulated station is ``--sim-*`` in every command that also runs a real
    one (a simulation seed is --sim-seed in accept and in plan, never --seed in one of them)."""
    odd = []
    for path, sub in _commands(build_parser()):
        if path[0] == "simulate":  # everything there is a simulator's
            continue
        for action in sub._actions:
            names = [s for s in action.option_strings if s.startswith("--")]
            if names and names[0] != "--sim" and (action.help or "").startswith("simulat") \
                    and not names[0].startswith("--sim-"):
                odd.append(f"harness {' '.join(path)} {names[0]}")
    assert not odd, f"simulation options not named --sim-*: {', '.join(odd)}"


def _links(path: Path) -> Iterator[tuple[int, str]]:
    in_code = False
    for n, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
        if line.startswith("```"):
            in_code = not in_code
        if in_code:
            continue
        for target in re.findall(r"\]\(([^)\s]+)\)", line):
            yield n, target


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_relative_link_resolves(doc: Path) -> None:
    broken = []
    for line, target in _links(doc):
        if re.match(r"[a-z]+:", target) or target.startswith("#"):
            continue  # a URL or an anchor on the same page
        file = target.split("#", 1)[0]
        if not (doc.parent / file).exists():
            broken.append(f"line {line}: {target}")
    assert not broken, f"{doc.name}: {'; '.join(broken)}"


def test_docs_name_only_files_the_project_has() -> None:
    """Backticked paths such as `docs/x.md` or `harness/y.py` exist in the tree."""
    ignored = set((ROOT / ".gitignore").read_text(encoding="utf-8").split())
    missing = []
    for doc in DOCS:
        text = doc.read_text(encoding="utf-8")
        for ref in sorted(set(re.findall(r"`((?:docs|harness|drivers|fixtures|suites|tests|"
                                         r"benchmarks|examples)/[\w./-]+\.\w+)`", text))):
            if ref not in ignored and not (ROOT / ref).exists():
                missing.append(f"{doc.name}: {ref}")
    assert not missing, "; ".join(missing)
