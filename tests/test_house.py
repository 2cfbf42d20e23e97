"""The house rule: the project's packages import one way (docs/design.md, "The house").

Every module of ``harness``, ``drivers``, ``fixtures`` and ``suites`` is read with ``ast`` and
each of its imports — at the top, inside functions, under ``TYPE_CHECKING``, and
``importlib.import_module("...")`` with a literal name — is held to the table below. A
violation names the file, the line, what was imported and what the package may import. The
checker is run on deliberately wrong imports too, so a checker that sees nothing cannot pass.
"""

from __future__ import annotations

import ast
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
#: Top-level names of the project's own code; imports of anything else (the standard library,
#: numpy, pytest...) are not the house's business.
PROJECT = ("harness", "drivers", "fixtures", "suites", "benchmarks", "tests", "examples")
#: The packages the rule holds (the distribution's; benchmarks, tests and examples may import
#: anything).
CHECKED = ("harness", "drivers", "fixtures", "suites")


@dataclass(frozen=True)
class Rule:
    """What the modules of ``package`` (and its subpackages) may import from the project.

    ``allowed`` entries name a module and everything below it; an entry starting with ``=``
    names that module alone (the bare ``harness`` package, which holds only the version)."""

    package: str
    allowed: tuple[str, ...]
    says: str


RULES = (
    Rule("harness", (), "harness/__init__.py holds the version and imports nothing"),
    Rule("harness.core", ("harness.core",), "harness.core imports nothing outside harness.core"),
    Rule("harness.station",
         ("=harness", "harness.core", "harness.station", "drivers.base", "drivers.errors",
          "drivers.registry"),
         "harness.station may import harness.core, and drivers only through drivers.base, "
         "drivers.errors and drivers.registry"),
    # benchmarks, tests and examples are not part of the installed distribution
    Rule("harness.cli", ("harness", "drivers"),
         "harness.cli may import harness and drivers, never fixtures or suites"),
    Rule("harness.web", ("=harness", "harness.core", "harness.station", "harness.web",
                         "drivers.base", "drivers.errors"),
         "harness.web may import harness.core and harness.station, and drivers only through "
         "drivers.base and drivers.errors, never harness.cli"),
    Rule("drivers", ("drivers", "harness.core"),
         "drivers may import harness.core only"),
    Rule("fixtures", ("fixtures", "harness", "drivers"),
         "fixtures may import harness and drivers"),
    Rule("suites", ("suites", "fixtures", "harness"),
         "suites may import fixtures and harness"),
)


def _within(name: str, package: str) -> bool:
    return name == package or name.startswith(package + ".")


def rule_for(module: str) -> Rule | None:
    """The most specific rule whose package holds ``module`` (the bare ``harness`` rule holds
    only ``harness`` itself: a module elsewhere in ``harness`` belongs in a subpackage)."""
    best: Rule | None = None
    for rule in RULES:
        holds = module == rule.package if rule.package == "harness" else \
            _within(module, rule.package)
        if holds and (best is None or len(rule.package) > len(best.package)):
            best = rule
    return best


def allows(rule: Rule, target: str) -> bool:
    for entry in rule.allowed:
        if entry.startswith("="):
            if target == entry[1:]:
                return True
        elif _within(target, entry):
            return True
    return False


def module_name(path: Path, root: Path = ROOT) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def project_modules(root: Path = ROOT) -> dict[str, Path]:
    """Every module and package of the project by dotted name."""
    out: dict[str, Path] = {}
    for top in PROJECT:
        for path in sorted((root / top).rglob("*.py")):
            out[module_name(path, root)] = path
    return out


def _is_package(path: Path) -> bool:
    return path.name == "__init__.py"


def imports_of(module: str, is_package: bool, source: str, known: Iterable[str]
               ) -> Iterator[tuple[int, str]]:
    """(line, imported module) for every import in ``source`` (of ``module``); ``from a import
    b`` imports ``a.b`` when that is a module of the project, else ``a``."""
    modules = set(known)
    package = module if is_package else module.rpartition(".")[0]
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield node.lineno, alias.name
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")
                anchor = anchor[:len(anchor) - (node.level - 1)]
                base = ".".join([*anchor, base] if base else anchor)
            for alias in node.names:
                sub = f"{base}.{alias.name}"
                yield node.lineno, sub if sub in modules else base
        elif isinstance(node, ast.Call) and _names_import_module(node.func) and node.args \
                and isinstance(node.args[0], ast.Constant) \
                and isinstance(node.args[0].value, str):
            yield node.lineno, node.args[0].value


def _names_import_module(func: ast.expr) -> bool:
    if isinstance(func, ast.Attribute):
        return func.attr == "import_module"
    return isinstance(func, ast.Name) and func.id in ("import_module", "__import__")


def violations(module: str, label: str, source: str, known: Iterable[str],
               is_package: bool = False) -> list[str]:
    """One line per import of ``module`` (shown as ``label``) against the table."""
    rule = rule_for(module)
    if rule is None:
        return [f"{label}: {module} is in no package of the house table (docs/design.md)"]
    out = []
    for line, target in imports_of(module, is_package, source, known):
        if target.split(".")[0] in PROJECT and not allows(rule, target):
            out.append(f"{label}:{line}: imports {target}: {rule.says}")
    return out


def checked_modules() -> list[tuple[str, Path]]:
    return [(name, path) for name, path in project_modules().items()
            if name.split(".")[0] in CHECKED]


def test_every_import_follows_the_house_rule() -> None:
    known = project_modules()
    found = []
    for name, path in checked_modules():
        found += violations(name, str(path.relative_to(ROOT)), path.read_text("utf-8"), known,
                            _is_package(path))
    assert not found, "imports against the house rule:\n" + "\n".join(found)


def test_the_checker_reads_every_package() -> None:
    """The walk found the packages (a checker that reads no file passes everything)."""
    names = {name for name, _ in checked_modules()}
    for expected in ("harness", "harness.core.fit", "harness.station.accept", "harness.cli",
                     "harness.cli.accept", "drivers.registry", "drivers.sim.station",
                     "fixtures.plugin", "suites.test_acceptance"):
        assert expected in names


WRONG = [
    # (module, source, the import reported on line 2 or 3)
    ("drivers.fake", "import math\nfrom harness.station.config import StationConfig\n",
     "harness.station.config"),
    ("drivers.sim.fake", '"""A simulator."""\nfrom harness import station\n', "harness.station"),
    ("harness.core.fake",
     "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from drivers.base import Clock\n",
     "drivers.base"),
    ("harness.core.fake", "def f():\n    from harness.station import journal\n",
     "harness.station.journal"),
    ("harness.core.fake", "from . import fit\nfrom ..station import seal\n",
     "harness.station.seal"),
    ("harness.station.fake", "import drivers.registry\nfrom drivers.sim.station import X\n",
     "drivers.sim.station"),
    ("harness.station.fake", "from drivers.base import Clock\nfrom drivers import zaber\n",
     "drivers.zaber"),
    ("harness.station.fake", "from harness.core import fit\nfrom harness.cli import main\n",
     "harness.cli"),
    ("harness.cli.fake", "def run():\n    from fixtures.plugin import RUN_KEY\n",
     "fixtures.plugin"),
    ("harness.cli.fake", "import importlib\nimportlib.import_module('suites.test_acceptance')\n",
     "suites.test_acceptance"),
    ("fixtures.fake", "import harness.station.accept\nfrom suites import test_acceptance\n",
     "suites.test_acceptance"),
    ("suites.fake", "from fixtures.plugin import UnitOutcome\nimport drivers.base\n",
     "drivers.base"),
]


@pytest.mark.parametrize(("module", "source", "target"), WRONG,
                         ids=[f"{m}-{t}" for m, _, t in WRONG])
def test_the_checker_reports_a_wrong_import(module: str, source: str, target: str) -> None:
    """Self-check: a deliberately wrong import is reported, with file and line; the right
    imports beside it are not."""
    label = module.replace(".", "/") + ".py"
    line = next(i for i, text in enumerate(source.splitlines(), 1)
                if target.rpartition(".")[2] in text)
    found = violations(module, label, source, project_modules())
    assert len(found) == 1, found
    assert found[0].startswith(f"{label}:{line}: imports {target}: "), found


def test_the_checker_passes_the_allowed_imports() -> None:
    known = project_modules()
    allowed = [
        ("harness.core.fake", "from harness.core.errors import InputError\nimport numpy\n"),
        ("drivers.fake", "from harness.core.model import ADS1100_PGA\nfrom drivers.sim import x\n"),
        ("harness.station.fake", "from harness import __version__\n"
                                 "from drivers.registry import build_stage\n"
                                 "from drivers.errors import DeviceError\n"),
        ("harness.cli.fake", "from drivers.sim.station import build_sim_station\n"
                             "args = ['-p', 'fixtures.plugin']\n"),
        ("fixtures.fake", "from drivers.operators import ScriptedOperator\n"),
        ("suites.fake", "from fixtures.plugin import UnitOutcome\nimport harness.station\n"),
    ]
    for module, source in allowed:
        assert violations(module, "x.py", source, known) == [], module


def test_a_module_outside_the_table_is_reported() -> None:
    assert violations("harness.loose", "harness/loose.py", "", project_modules()) == [
        "harness/loose.py: harness.loose is in no package of the house table (docs/design.md)"]


def test_no_module_sits_directly_in_harness() -> None:
    loose = sorted(p.name for p in (ROOT / "harness").glob("*.py") if p.name != "__init__.py")
    assert loose == [], f"modules directly in harness/ (put them in a subpackage): {loose}"


def test_every_package_says_what_it_may_import() -> None:
    """Each package's ``__init__.py`` has a docstring that says what it may import."""
    for _, path in checked_modules():
        if _is_package(path):
            doc = ast.get_docstring(ast.parse(path.read_text("utf-8")))
            assert doc and "import" in doc, f"{path.relative_to(ROOT)}: no docstring saying " \
                                            "what the package may import"
