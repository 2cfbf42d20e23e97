"""The operator station's browser page, checked without a browser: every text it shows has a
key in both languages of ``i18n.json``, the elements the station's tests drive are there, and
the page loads its own files from ``/static/`` only (the station has no internet)."""

from __future__ import annotations

import json
import re
from html.parser import HTMLParser
from pathlib import Path

import pytest

STATIC = Path(__file__).resolve().parent.parent / "harness" / "web" / "static"
LANGS = ("en", "ru")

#: the data-testid values the page promises (ids that end in a slot number or a serial are
#: made by app.js from a prefix)
TESTIDS = ("operator-name", "sign-in", "start-lot", "resume-lot", "recent-lots", "lot-name",
           "progress", "abort-lot", "abort-confirm", "events", "unit-plot", "prompt",
           "prompt-answer", "prompt-confirm", "prompt-abort", "lot-verdicts", "new-lot",
           "lang-en", "lang-ru", "error")
TESTID_PREFIXES = ("slot-serial-", "unit-tile-")

#: the attributes whose value is a translation key
I18N_ATTRS = ("data-i18n", "data-i18n-label")


class _Page(HTMLParser):
    """Collects the translation keys, test ids and linked resources of an HTML page."""

    def __init__(self) -> None:
        super().__init__()
        self.keys: set[str] = set()
        self.testids: set[str] = set()
        self.refs: list[str] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        for name, value in attrs:
            if value is None:
                continue
            if name in I18N_ATTRS:
                self.keys.add(value)
            elif name == "data-testid":
                self.testids.add(value)
            elif name in ("src", "href"):
                self.refs.append(value)


def _texts() -> dict[str, dict[str, str]]:
    data = json.loads((STATIC / "i18n.json").read_text("utf-8"))
    assert isinstance(data, dict)
    return data


def _page() -> _Page:
    page = _Page()
    page.feed((STATIC / "index.html").read_text("utf-8"))
    return page


def _js() -> str:
    return (STATIC / "app.js").read_text("utf-8")


def _js_keys(js: str) -> set[str]:
    """The keys app.js asks its translate function ``t`` for."""
    return set(re.findall(r"\bt\(\s*\"([^\"]+)\"", js))


def test_both_languages_have_the_same_keys_and_placeholders() -> None:
    texts = _texts()
    assert set(texts) == set(LANGS)
    assert set(texts["en"]) == set(texts["ru"])
    for key, en in texts["en"].items():
        ru = texts["ru"][key]
        assert isinstance(en, str) and en.strip(), key
        assert isinstance(ru, str) and ru.strip(), key
        # a translation that drops or renames a placeholder would show "{deg}" to the operator
        assert set(re.findall(r"\{(\w+)\}", en)) == set(re.findall(r"\{(\w+)\}", ru)), key


def test_every_key_of_the_page_exists_in_both_languages() -> None:
    texts = _texts()
    keys = _page().keys
    assert len(keys) > 20  # the parser found the page's static texts
    for lang in LANGS:
        assert sorted(keys - set(texts[lang])) == [], lang


def test_every_key_of_the_script_exists_in_both_languages() -> None:
    js = _js()
    keys = _js_keys(js)
    # every call of t() names its key literally, so the search above sees all of them; the
    # only others are its definition and the lookups of the page's data-i18n keys
    code = re.sub(r"/\*.*?\*/", "", js, flags=re.S)
    computed = re.findall(r"\bt\((?!\s*\")([^)]*)\)", code)
    assert sorted(computed) == ["el.dataset.i18n", "el.dataset.i18nLabel", "key, params"]
    assert len(keys) > 40
    texts = _texts()
    for lang in LANGS:
        assert sorted(keys - set(texts[lang])) == [], lang


def test_no_unused_translations() -> None:
    used = _page().keys | _js_keys(_js())
    assert sorted(set(_texts()["en"]) - used) == []


@pytest.mark.parametrize("testid", TESTIDS)
def test_the_promised_test_ids_are_there(testid: str) -> None:
    in_html = testid in _page().testids
    in_js = re.search(r"\"data-testid\":\s*\"" + re.escape(testid) + "\"", _js()) is not None
    assert in_html or in_js


@pytest.mark.parametrize("prefix", TESTID_PREFIXES)
def test_the_numbered_test_ids_are_made_by_the_script(prefix: str) -> None:
    # e.g. `slot-serial-${i}` in a template literal
    assert "`" + prefix + "${" in _js()


def test_the_page_loads_its_files_from_static_only() -> None:
    refs = [r for r in _page().refs if not r.startswith("data:")]
    assert sorted(refs) == ["/static/app.js", "/static/style.css"]
    js_files = re.findall(r"[\"'`]([^\"'`\s]*\.(?:json|js|css|html|svg|png))[\"'`]", _js())
    assert js_files == ["/static/i18n.json"]
    for ref in refs + js_files:
        assert (STATIC / ref.removeprefix("/static/")).is_file(), ref
    for name in ("index.html", "app.js", "style.css"):
        text = (STATIC / name).read_text("utf-8")
        assert "http://" not in text.replace("http://www.w3.org/2000/svg", ""), name
        assert "https://" not in text, name


def test_the_operator_wording() -> None:
    ru = _texts()["ru"]
    en = _texts()["en"]
    assert en["prompt_set_angle"] == "Set the tilt fixture to {deg}°"
    assert ru["prompt_set_angle"] == "Установите наклонный стол на {deg}°"
    assert ru["prompt_then_read"] == "затем введите угол по эталонному инклинометру"
    assert ru["prompt_remount"] == "Переустановите изделия в положение {mounting}"
    assert ru["prompt_home"] == "Установите наклонный стол в исходное положение {deg}° (горизонт)"
    states = ("PASS", "FAIL", "ERROR", "INCOMPLETE", "waiting", "running")
    assert [ru[f"state_{s}"] for s in states] == [
        "ГОДЕН", "НЕ ГОДЕН", "ОШИБКА", "НЕ ЗАВЕРШЕНО", "ожидание", "измерение"]
    assert ru["offline"].lower().startswith("станция недоступна")
    assert "верификац" not in json.dumps(ru, ensure_ascii=False).lower()
