"""Evaluation: 100 % on a twin built from the truth, the expected drop on a perturbed one."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from shapely.geometry import box

from sitl.cli import main
from sitl.evaluate import evaluate, rigid_fit, to_markdown, truth_direction
from sitl.scenario import place_products
from sitl.scenario_io import frame_of, write_scenario

TAU_M = 0.4
OPPOSITE = {"UP": "DOWN", "DOWN": "UP", "LEFT": "RIGHT", "RIGHT": "LEFT", "UP-RIGHT": "DOWN-LEFT",
            "DOWN-LEFT": "UP-RIGHT", "UP-LEFT": "DOWN-RIGHT", "DOWN-RIGHT": "UP-LEFT", "SAME": "SAME"}


@pytest.fixture(scope="module")
def scenario():
    return place_products(box(0, 0, 80, 50), 40, 9, environment="outdoor").with_origin(51.43, 6.76)


def truth_twin(scenario, rotation_deg: float = 23.0, shift=(-12.0, 40.0), georeferenced: bool = True) -> dict:
    """A twin whose layout is the truth in an arbitrary rigid frame, with true relations."""
    a = math.radians(rotation_deg)
    r = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    frame = frame_of(scenario)
    products = []
    for p in scenario.products:
        x, y = r @ np.array([p.x_m, p.y_m]) + shift
        lon, lat = frame.to_wgs84(p.x_m, p.y_m)
        products.append({"id": p.id, "trust": 4.0, "observations": 3, "flag": "ok",
                         "position": {"x_m": float(x), "y_m": float(y), "sigma_m": 0.01,
                                      "lat": float(lat) if georeferenced else None,
                                      "lon": float(lon) if georeferenced else None}})
    relations = []
    ps = scenario.products
    for i, a_ in enumerate(ps):
        for b in ps[i + 1:]:
            if math.hypot(b.x_m - a_.x_m, b.y_m - a_.y_m) < 8.0:
                relations.append({"from": a_.id, "to": b.id, "frame": "north-up", "trust": 4.0, "observations": 2,
                                  "offset_m": None,
                                  "direction": truth_direction(b.x_m - a_.x_m, b.y_m - a_.y_m, TAU_M)})
    return {"schema": "yardscan.twin/1", "frame": "north-up",
            "parameters": {"tau_px": 15.0, "tau_m": TAU_M, "tag_size_m": 0.2},
            "layout": {"anchor_id": scenario.products[0].id, "georeferenced": georeferenced},
            "products": products, "relations": relations}


def test_kabsch_recovers_a_rotation() -> None:
    rng = np.random.default_rng(0)
    src = rng.uniform(-10, 10, (20, 2))
    a = 0.7
    r = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    rr, t = rigid_fit(src, src @ r.T + (3, -4))
    assert np.allclose(rr, r) and np.allclose(t, (3, -4))


def test_truth_twin_scores_100(scenario) -> None:
    twin = truth_twin(scenario)
    e = evaluate(twin, scenario)
    assert e.detected == e.products == 40
    assert e.accuracy_pct == 100.0
    assert e.median_error_cm < 1e-6 and e.p95_error_cm < 1e-6
    assert e.abs_within_margin_pct == 100.0 and e.abs_p95_error_cm < 0.01
    assert e.relations_judged == len(twin["relations"]) > 30 and e.relation_accuracy_pct == 100.0
    assert e.mean_trust == 4.0 and e.flagged == 0 and e.unflagged_wrong == 0
    assert math.isclose(e.alignment["rotation_deg"], -23.0, abs_tol=1e-6)


def test_perturbed_twin_drops_as_expected(scenario) -> None:
    twin = truth_twin(scenario)
    rng = np.random.default_rng(1)
    twin["products"] = twin["products"][:32]                   # 8 of 40 missed: 80 % detected
    for p in twin["products"][:8]:                               # 8 of 32 off by 10 cm: 75 % accurate
        p["position"]["x_m"] += 0.10
        p["flag"] = "verify"
    for p in twin["products"][8:10]:                             # two flagged although fine
        p["flag"] = "verify"
    rels = twin["relations"]
    flip = rng.choice(len(rels), size=int(0.3 * len(rels)), replace=False)
    for k in flip:
        rels[k]["direction"] = OPPOSITE[rels[k]["direction"]] if rels[k]["direction"] != "SAME" else "UP"
    twin["products"].append({"id": "SB-999999", "trust": 1.0, "observations": 1, "flag": "verify", "position": None})
    e = evaluate(twin, scenario)
    assert e.detected == 32 and e.unknown_ids == ("SB-999999",)
    assert e.accuracy_pct == pytest.approx(75.0)
    assert e.p95_error_cm == pytest.approx(10.0, abs=0.5)
    assert e.median_error_cm < 0.5
    assert e.relation_accuracy_pct == pytest.approx(100.0 * (1 - len(flip) / len(rels)))
    assert e.flagged == 11 and e.flagged_wrong == 9 and e.flagged_fine == 2 and e.unflagged_wrong == 0


def test_relative_only_twin_and_image_frame(scenario) -> None:
    twin = truth_twin(scenario, georeferenced=False)
    for r in twin["relations"]:
        r["frame"] = "image"
    e = evaluate(twin, scenario)
    assert e.georeferenced == 0 and e.abs_median_error_cm is None
    assert e.relations_judged == 0 and e.relation_accuracy_pct is None
    assert e.accuracy_pct == 100.0


def test_markdown_has_the_papers_columns(scenario) -> None:
    md = to_markdown([evaluate(truth_twin(scenario), scenario, label="outdoor-40")])
    header = md.splitlines()[0]
    assert header.startswith("| Products | Detected | Accuracy (%) | Trustability")
    assert "| 40 | 40 | 100 | 4.0 |" in md


def test_cli_eval_writes_json_and_markdown(tmp_path: Path, scenario, capsys) -> None:
    spath, _ = write_scenario(tmp_path / "scenario.json", scenario)
    tpath = tmp_path / "twin.json"
    tpath.write_text(json.dumps(truth_twin(scenario)))
    assert main(["eval", str(tpath), str(spath)]) == 0
    out = capsys.readouterr().out
    assert "| 40 | 40 | 100 |" in out
    doc = json.loads((tmp_path / "twin.eval.json").read_text())
    assert doc["accuracy_pct"] == 100.0 and len(doc["per_product"]) == 40
    assert (tmp_path / "twin.eval.md").read_text() == out
    tpath.write_text('{"schema": "yardscan.twin/1", "products": 3}')
    assert main(["eval", str(tpath), str(spath)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "products" in err[0]


def test_a_twin_without_positions_has_no_accuracy(scenario) -> None:
    twin = truth_twin(scenario)
    for p in twin["products"]:
        p["position"] = None
    e = evaluate(twin, scenario)
    assert e.detected == 40 and e.positioned == 0 and e.accuracy_pct is None
    assert e.relation_accuracy_pct == 100.0
    assert "| 40 | 40 | – |" in to_markdown([e])


def test_relations_are_judged_under_the_tau_the_scanner_applied(scenario) -> None:
    # Algorithm 3's τ is 15 px: its metric size is the flown scale, not the planner's
    # readable-altitude GSD. A pair a little off one axis (|Δy| just above the twin-wide τ)
    # is LEFT/RIGHT under the relation's own, larger, metric τ.
    ps = scenario.products
    a, b = next((p, q) for p in ps for q in ps
                if p is not q and 0.01 < abs(q.y_m - p.y_m) < 0.5 and abs(q.x_m - p.x_m) > 2.0)
    dx, dy = b.x_m - a.x_m, b.y_m - a.y_m
    rel_tau = abs(dy) * 1.1
    twin = truth_twin(scenario)
    twin["parameters"]["tau_m"] = abs(dy) * 0.5          # twin-wide τ: would say diagonal
    want = truth_direction(dx, dy, rel_tau)
    assert want in ("LEFT", "RIGHT") and want != truth_direction(dx, dy, abs(dy) * 0.5)
    twin["relations"] = [{"from": a.id, "to": b.id, "frame": "north-up", "trust": 4.0, "observations": 2,
                          "offset_m": [dx, dy], "tau_m": rel_tau, "direction": want}]
    e = evaluate(twin, scenario)
    assert (e.relations_judged, e.relations_correct) == (1, 1)
    forced = evaluate(twin, scenario, tau_m=abs(dy) * 0.5)  # an explicit τ overrides the relation's
    assert (forced.relations_judged, forced.relations_correct) == (1, 0)


def test_with_rings_beside_the_tags_the_truth_is_the_ring_centre() -> None:
    """The marker marks the product: a twin at the ring centres scores 100 %, one at the tag
    centres (a third of a metre away, the scanner without Algorithm 2's markers) fails."""
    from dataclasses import replace

    from sitl.scenario import LayoutSpec

    beside = place_products(box(0, 0, 80, 50), 40, 9, LayoutSpec(ring_placement="beside", ring_share=1.0),
                            environment="outdoor").with_origin(51.43, 6.76)
    at_rings = evaluate(truth_twin(beside), beside)
    assert at_rings.accuracy_pct == 100.0 and at_rings.abs_within_margin_pct == 100.0
    at_tags = replace(beside, products=tuple(replace(p, x_m=p.tag_xy_m[0], y_m=p.tag_xy_m[1], tag_x_m=None,
                                                     tag_y_m=None) for p in beside.products))
    e = evaluate(truth_twin(at_tags), beside)
    assert e.abs_within_margin_pct == 0.0 and e.abs_median_error_cm > 25.0
    assert e.accuracy_pct < 20.0
