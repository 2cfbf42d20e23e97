"""The shipped JSON Schema of passports (``harness/data/passport.schema.json``)."""

from __future__ import annotations

import json
from functools import cache
from importlib import resources
from typing import Any

import jsonschema

SCHEMA_RESOURCE = "passport.schema.json"


@cache
def passport_schema() -> dict[str, Any]:
    text = resources.files("harness").joinpath("data", SCHEMA_RESOURCE).read_text("utf-8")
    schema: dict[str, Any] = json.loads(text)
    return schema


def validate_passport(doc: Any) -> str | None:
    """None when ``doc`` validates, else a one-line description of the first problem."""
    validator = jsonschema.Draft202012Validator(passport_schema())
    error = jsonschema.exceptions.best_match(validator.iter_errors(doc))
    if error is None:
        return None
    # a key may hold a newline: show such parts quoted, so the message stays one line
    parts = (str(p) if str(p).isprintable() else repr(p) for p in error.absolute_path)
    where = "/".join(parts) or "top level"
    return f"{where}: {error.message[:200]}"
