"""The twin schema is checked with fastjsonschema (draft 7) for speed; it must judge every twin as
the reference validator (jsonschema, draft 2020-12 as the schema declares) does."""

from __future__ import annotations

import copy

import jsonschema
import pytest

from scanner.errors import BadTwin
from scanner.twin_io import load_twin_schema, validate_twin
from tests.warehouse.twins import Flight, grid_positions, make_twin

REFERENCE = jsonschema.Draft202012Validator(load_twin_schema())


def mutations(twin: dict) -> list[tuple[str, dict]]:
    out = []

    def m(name, fn):
        t = copy.deepcopy(twin)
        fn(t)
        out.append((name, t))

    m("valid", lambda t: None)
    m("schema", lambda t: t.__setitem__("schema", "yardscan.twin/2"))
    m("trust>5", lambda t: t["products"][1].__setitem__("trust", 5.01))
    m("trust<0", lambda t: t["relations"][0].__setitem__("trust", -0.1))
    m("direction", lambda t: t["relations"][2].__setitem__("direction", "NORTH"))
    m("no products", lambda t: t.pop("products"))
    m("position oneOf", lambda t: t["products"][0].__setitem__("position", {"x_m": 1}))
    m("position null", lambda t: t["products"][0].__setitem__("position", None))
    m("observations 0", lambda t: t["products"][0].__setitem__("observations", 0))
    m("flag", lambda t: t["products"][0].__setitem__("flag", "maybe"))
    m("seen ref", lambda t: t["products"][0]["first_seen"].pop("frame_index"))
    m("offset 3", lambda t: t["relations"][0].__setitem__("offset_m", [1, 2, 3]))
    m("tau_px 0", lambda t: t["parameters"].__setitem__("tau_px", 0))
    m("frame", lambda t: t.__setitem__("frame", "sideways"))
    m("extra key", lambda t: t.__setitem__("something_else", {"a": 1}))
    m("seen_area null", lambda t: t.__setitem__("seen_area", None))
    m("seen_area point", lambda t: t.__setitem__("seen_area", {"type": "Point", "coordinates": [1, 2]}))
    m("id not string", lambda t: t["products"][0].__setitem__("id", 5))
    m("root list", lambda t: t.clear())
    return out


@pytest.mark.parametrize(("name", "twin"), mutations(make_twin(Flight(grid_positions(4)))))
def test_fast_validator_agrees_with_the_reference(name: str, twin: dict) -> None:
    reference_ok = REFERENCE.is_valid(twin)
    try:
        validate_twin(twin)
        fast_ok = True
    except BadTwin as exc:
        fast_ok = False
        assert exc.pointer is not None and (exc.pointer == "" or exc.pointer.startswith("/"))
    assert fast_ok == reference_ok, name
