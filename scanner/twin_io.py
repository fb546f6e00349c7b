"""Reading and writing twin.json: atomic writes, schema-checked reads."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Mapping

from planner.atomic_io import write_json_atomic

from .errors import BadTwin

SCHEMA_PATH = Path(__file__).resolve().parent.parent / "docs" / "twin.schema.json"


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
    """Check `twin` against docs/twin.schema.json (needs jsonschema; a basic check without it)."""
    try:
        import jsonschema
    except ImportError:
        if not isinstance(twin, dict) or twin.get("schema") != "yardscan.twin/1":
            raise BadTwin(f"{name} is not a yardscan.twin/1 document") from None
        return
    schema = json.loads(SCHEMA_PATH.read_text(encoding="utf-8"))
    errors = sorted(jsonschema.Draft202012Validator(schema).iter_errors(twin), key=lambda e: list(e.path))
    if errors:
        e = errors[0]
        where = "/".join(str(p) for p in e.path) or "(root)"
        raise BadTwin(f"{name} fails the twin schema at {where}: {e.message}")
