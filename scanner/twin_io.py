"""Reading and writing twin.json: atomic writes, schema-checked reads."""

from __future__ import annotations

import functools
import importlib.resources
import json
import os
from collections.abc import Callable
from typing import Any, Mapping

import fastjsonschema

from scanner.errors import BadTwin
from yardcore.atomic_io import write_json_atomic

# Package data, so an installed wheel checks twins as a source checkout does.
SCHEMA_RESOURCE = importlib.resources.files("scanner").joinpath("twin.schema.json")


def write_twin(path: str | os.PathLike[str], twin: Mapping[str, Any]) -> None:
    """Write `twin` atomically as compact JSON.

    Compact on purpose: only `indent=None` takes the json module's C encoder, which builds one
    string; an indented dump of a 1,000-product twin goes through the pure-Python encoder and
    its million small chunks, which a daemon snapshotting every few seconds pays for in heap.
    """
    write_json_atomic(path, twin, indent=None)


def read_twin(path: str | os.PathLike[str], validate: bool = True) -> dict[str, Any]:
    """Load a twin; `BadTwin` if it is unreadable, not JSON, or (with `validate`) off-schema."""
    try:
        with open(path, encoding="utf-8") as fh:
            twin = json.load(fh)
    except OSError as exc:
        raise BadTwin(f"cannot read twin {path}: {exc.strerror or exc}") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise BadTwin(f"twin {path} is not valid JSON: {exc}") from None
    if validate:
        validate_twin(twin, str(path))
    return twin


def validate_twin(twin: Any, name: str = "twin") -> None:
    """Check `twin` against the twin schema (scanner/twin.schema.json); `BadTwin` naming the first violation.

    The error's `pointer` is the JSON Pointer of the offending member ("" for the root).
    The schema uses only keywords that mean the same in JSON Schema draft 7 and 2020-12, so it
    is compiled once with fastjsonschema (draft 7): a 1,000-product twin checks in ~0.15 s
    instead of ~1 s, which matters to a warehouse receiving twins from several drones.
    """
    try:
        compiled_twin_schema()(twin)
    except fastjsonschema.JsonSchemaValueException as exc:
        parts = [str(p) for p in (exc.path or [])][1:]  # the first element is the root, "data"
        where = "/".join(parts) or "(root)"
        message = exc.message.removeprefix(f"{exc.name} ").removeprefix("data ")
        raise BadTwin(f"{name} fails the twin schema at {where}: {message}",
                      pointer="/" + "/".join(parts) if parts else "") from None


def load_twin_schema() -> dict[str, Any]:
    """The twin's JSON Schema (draft 2020-12), as shipped with the package."""
    return json.loads(SCHEMA_RESOURCE.read_text(encoding="utf-8"))


@functools.cache
def compiled_twin_schema() -> Callable[[Any], Any]:
    schema = load_twin_schema()
    schema["$schema"] = "http://json-schema.org/draft-07/schema#"
    return fastjsonschema.compile(schema)
