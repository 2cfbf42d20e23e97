"""The JUnit XML of ``harness accept --junitxml``: valid under pytest's own schema (its default
family, xunit2) and under the Jenkins JUnit schema, each unit's verdict and passport path as
test-suite properties, and the unit in every test id."""

from __future__ import annotations

import contextlib
import io
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import pytest
import xmlschema

from harness.cli import main

DATA = Path(__file__).resolve().parent / "data"
#: pytest's testing/example_scripts/junit-10.xsd; the Jenkins xUnit plugin's JUnit schema
SCHEMAS = {"pytest": DATA / "junit-10.xsd", "jenkins": DATA / "jenkins-junit.xsd"}


@dataclass(frozen=True)
class Accepted:
    """One ``harness accept --sim --sim-faulty-unit SIM-0002 --junitxml FILE`` run."""

    code: int
    output: str
    xml: Path
    reports: Path


@pytest.fixture(scope="module")
def accepted(tmp_path_factory: pytest.TempPathFactory) -> Accepted:
    root = tmp_path_factory.mktemp("junit")
    xml = root / "out" / "j.xml"  # a folder that does not exist yet: pytest makes it
    out = io.StringIO()
    # two runs (the fewest the repeatability checks compare) and no pages: the XML is the same
    # shape as with the station's four, in half the time
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(out):
        code = main(["accept", "--sim", "--sim-faulty-unit", "SIM-0002", "--runs", "2",
                     "--no-html", "--reports-dir", str(root), "--lot", "J1",
                     "--junitxml", str(xml)])
    return Accepted(code, out.getvalue(), xml, root)


def _properties(xml: Path) -> list[tuple[str, str]]:
    suite = ET.parse(xml).getroot().find("testsuite")
    assert suite is not None
    return [(p.get("name", ""), p.get("value", "")) for p in suite.iterfind("properties/property")]


@pytest.mark.parametrize("schema", sorted(SCHEMAS))
def test_the_junit_xml_of_harness_accept_validates(accepted: Accepted, schema: str) -> None:
    assert accepted.code == 1, accepted.output  # SIM-0002 fails: exit 1
    errors = [str(e.reason) for e in xmlschema.XMLSchema(SCHEMAS[schema])
              .iter_errors(str(accepted.xml))]
    assert errors == [], f"{schema}: {errors}"


def test_the_junit_xml_names_each_units_verdict_and_passport(accepted: Accepted) -> None:
    props = dict(_properties(accepted.xml))
    assert props["unit.SIM-0002.verdict"] == "FAIL"
    assert props["unit.SIM-0001.verdict"] == "PASS"
    assert "scale_error_ppm" in props["unit.SIM-0002.reason"]
    for unit in ("SIM-0001", "SIM-0002"):
        passport = Path(props[f"unit.{unit}.passport"])
        assert passport == accepted.reports / "J1" / f"{unit}.passport.json"
        assert passport.is_file()
    assert [v for n, v in _properties(accepted.xml) if n == "unit"] == ["SIM-0001", "SIM-0002"]


def test_every_test_case_carries_its_unit_and_no_test_case_has_properties(
        accepted: Accepted) -> None:
    cases = list(ET.parse(accepted.xml).getroot().iter("testcase"))
    names = [c.get("name", "") for c in cases]
    assert len(cases) == 12 and all(n.endswith(("[SIM-0001]", "[SIM-0002]")) for n in names)
    failed = [c.get("name") for c in cases if c.find("failure") is not None]
    assert failed == ["test_parameters_within_limits[SIM-0002]"]
    assert all(c.find("properties") is None for c in cases)


def test_the_acceptance_warns_of_nothing(accepted: Accepted) -> None:
    # record_property under xunit2 warned once per test ("incompatible with junit_family")
    assert "warning" not in accepted.output.lower(), accepted.output
    assert "1 failed, 11 passed" in accepted.output


def test_pytests_schema_refuses_properties_inside_a_test_case(tmp_path: Path) -> None:
    # what record_property wrote: the schema test above would catch it coming back
    bad = tmp_path / "bad.xml"
    bad.write_text('<testsuites><testsuite name="pytest" errors="0" failures="0" tests="1">'
                   '<testcase classname="c" name="t[SIM-0001]"><properties>'
                   '<property name="unit" value="SIM-0001"/></properties></testcase>'
                   '</testsuite></testsuites>', encoding="utf-8")
    errors = list(xmlschema.XMLSchema(SCHEMAS["pytest"]).iter_errors(str(bad)))
    assert errors and "properties" in str(errors[0])


def test_a_folder_as_junitxml_is_a_usage_error_before_anything_runs(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["accept", "--sim", "--reports-dir", str(tmp_path), "--lot", "J2",
                 "--junitxml", str(tmp_path)])
    err = capsys.readouterr().err
    assert code == 2
    assert err.count("\n") == 1 and f"--junitxml {tmp_path}: a folder" in err
    assert not (tmp_path / "J2").exists()


def test_a_junitxml_under_a_file_is_a_usage_error(tmp_path: Path,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "plain").write_text("", encoding="utf-8")
    code = main(["accept", "--sim", "--reports-dir", str(tmp_path), "--lot", "J3",
                 "--junitxml", str(tmp_path / "plain" / "j.xml")])
    err = capsys.readouterr().err
    assert code == 2 and "is not a folder" in err and err.count("\n") == 1
    assert not (tmp_path / "J3").exists()
