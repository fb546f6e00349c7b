"""Twin building against the schema, georeferenced layout on a sweep, merge associativity, IO."""

from __future__ import annotations

import json
import math
import os
from dataclasses import replace

import pytest

from scanner.errors import BadTwin
from scanner.graph import TrustGraph
from scanner.model import Pose
from scanner.pipeline import Pipeline, PipelineConfig
from scanner.twin import MAX_REJECTED, build_twin, merge_twins, twin_parameters
from scanner.twin_io import read_twin, validate_twin, write_twin
from tests.scanner.synth import sweep, yard
from yardcore.camera import CameraModel
from yardcore.geodesy import latlon_to_offset

M_PER_PX = 0.2 / 105.0  # tags are 21 modules × 5 px = 105 px for 0.2 m
CONFIG = PipelineConfig(tag_size_m=0.2, camera=CameraModel())


@pytest.fixture(scope="module")
def scene():
    img, drawn = yard()
    frames = sweep(img, m_per_px=M_PER_PX)
    pipe = Pipeline(CONFIG)
    results = [pipe.process_frame(f.image, Pose(f.lat, f.lon, 10.0, f.heading_deg, sortie=1, waypoint=f.waypoint),
                                  i, f.t_s) for i, f in enumerate(frames)]
    return drawn, results


def _twin(results, **kw):
    g = TrustGraph()
    for r in results:
        g.update(r)
    return build_twin(g, None, twin_parameters(CONFIG), source={"kind": "frames", "uri": "test"}, **kw)


def test_twin_matches_schema_and_truth(scene) -> None:
    drawn, results = scene
    twin = _twin(results)
    validate_twin(twin)
    assert twin["frame"] == "north-up" and twin["layout"]["georeferenced"]
    truth = {d.payload: d.center_px for d in drawn}
    assert {p["id"] for p in twin["products"]} == set(truth)
    anchor = twin["layout"]["anchor_id"]
    ax, ay = truth[anchor]
    for p in twin["products"]:
        pos = p["position"]
        tx, ty = truth[p["id"]]
        # Layout axes: x east (= yard image +x), y north (= yard image −y).
        assert math.dist((pos["x_m"], pos["y_m"]), ((tx - ax) * M_PER_PX, -(ty - ay) * M_PER_PX)) < 0.02  # scale from tag sides: ~0.1–0.2 % per frame
        e, n = latlon_to_offset(47.0, 8.0, pos["lat"], pos["lon"])
        assert math.dist((e, n), (tx * M_PER_PX, -ty * M_PER_PX)) < 0.02  # scale from tag sides: ~0.1–0.2 % per frame
        assert p["waypoints"] and all(w["sortie"] == 1 for w in p["waypoints"])
        assert p["flag"] == "ok" and p["trust"] > 3.0
    for r in twin["relations"]:
        assert r["reciprocal"] and r["frame"] == "north-up" and r["waypoints"]


def test_products_no_frame_relates_are_still_placed_by_their_fixes(scene) -> None:
    """Stacks too far apart to share a frame give no relation at all: each product is then a
    component of its own, and its geodetic fixes alone place it (not just the anchor)."""
    drawn, results = scene
    twin = _twin([replace(r, relations=()) for r in results])
    validate_twin(twin)
    assert twin["relations"] == [] and twin["layout"]["components"] == len(drawn)
    truth = {d.payload: d.center_px for d in drawn}
    ax, ay = truth[twin["layout"]["anchor_id"]]
    for p in twin["products"]:
        pos, (tx, ty) = p["position"], truth[p["id"]]
        assert math.dist((pos["x_m"], pos["y_m"]), ((tx - ax) * M_PER_PX, -(ty - ay) * M_PER_PX)) < 0.02, p["id"]
        e, n = latlon_to_offset(47.0, 8.0, pos["lat"], pos["lon"])
        assert math.dist((e, n), (tx * M_PER_PX, -ty * M_PER_PX)) < 0.02


def test_relations_follow_the_ground_truth_north_up(scene) -> None:
    """Lanes flown east and west (headings 90 and 270) must agree once rotated north-up."""
    drawn, results = scene
    from scanner.direction import classify

    truth = {d.payload: d.center_px for d in drawn}
    twin = _twin(results)
    wrong = []
    for r in twin["relations"]:
        (x1, y1), (x2, y2) = truth[r["from"]], truth[r["to"]]
        # ground truth in yard pixels (already north-up, y down); frames are 1:1 in scale
        if classify(x2 - x1, y2 - y1, 15.0).value != r["direction"]:
            wrong.append(r)
    assert not wrong
    assert all(r["contradictions"] == 0 for r in twin["relations"])


def _strip(t):
    t = json.loads(json.dumps(t))
    t.pop("generated_at")
    return t


def _close(a, b, path="") -> None:
    if isinstance(a, dict):
        assert set(a) == set(b), path
        for k in a:
            _close(a[k], b[k], f"{path}/{k}")
    elif isinstance(a, list):
        assert len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b)):
            _close(x, y, f"{path}[{i}]")
    elif isinstance(a, float) or isinstance(b, float):
        assert a == pytest.approx(b, rel=1e-6, abs=1e-6), path
    else:
        assert a == b, path


def test_merge_is_associative_and_schema_valid(scene) -> None:
    _, results = scene
    a, b, c = _twin(results[:9]), _twin(results[9:17]), _twin(results[17:])
    left = merge_twins(merge_twins(a, b), c)
    right = merge_twins(a, merge_twins(b, c))
    validate_twin(left)
    _close(_strip(left), _strip(right))
    whole = _twin(results)
    assert {p["id"] for p in left["products"]} == {p["id"] for p in whole["products"]}
    assert left["source"]["frames_processed"] == len(results)
    assert sum(p["observations"] for p in left["products"]) == sum(p["observations"] for p in whole["products"])
    assert [s["uri"] for s in left["source"]["sources"]] == ["test"] * 3


def test_merge_with_itself_keeps_directions_and_doubles_counts(scene) -> None:
    _, results = scene
    a = _twin(results)
    m = merge_twins(a, a)
    ra = {(r["from"], r["to"]): r for r in a["relations"]}
    for r in m["relations"]:
        assert r["direction"] == ra[(r["from"], r["to"])]["direction"]
        assert r["observations"] == 2 * ra[(r["from"], r["to"])]["observations"]
        assert r["trust"] == pytest.approx(ra[(r["from"], r["to"])]["trust"])


def test_merge_rejects_different_tau(scene) -> None:
    _, results = scene
    a = _twin(results[:5])
    b = json.loads(json.dumps(a))
    b["parameters"]["tau_px"] = 20.0
    with pytest.raises(BadTwin, match="tau_px"):
        merge_twins(a, b)


def test_write_is_atomic_and_read_validates(tmp_path, scene) -> None:
    _, results = scene
    twin = _twin(results[:4], waypoints=[{"sortie": 1, "waypoint": 3, "frames_processed": 4, "tags_seen": 9}])
    path = tmp_path / "out" / "twin.json"
    write_twin(path, twin)
    write_twin(path, twin)
    assert os.listdir(path.parent) == ["twin.json"]
    back = read_twin(path)
    assert back["waypoints"] == [{"sortie": 1, "waypoint": 3, "frames_processed": 4, "tags_seen": 9}]
    path.write_text("{not json")
    with pytest.raises(BadTwin, match="not valid JSON"):
        read_twin(path)
    path.write_text(json.dumps({**twin, "products": [{"id": 3}]}))
    with pytest.raises(BadTwin, match="schema"):
        read_twin(path)
    with pytest.raises(BadTwin, match="cannot read"):
        read_twin(tmp_path / "missing.json")


def test_failed_write_leaves_old_file(tmp_path) -> None:
    path = tmp_path / "twin.json"
    path.write_text('{"old": true}')
    with pytest.raises(ValueError):
        write_twin(path, {"bad": float("nan")})
    assert json.loads(path.read_text()) == {"old": True}
    assert os.listdir(tmp_path) == ["twin.json"]


def _rejecting_graph(texts: list[str]) -> TrustGraph:
    """A graph that saw nothing but the rejected payloads `texts`, in that order."""
    g = TrustGraph()
    for t in texts:
        g.rejected[("id pattern", t)] += 1
    return g


def test_rejected_payloads_keep_the_last_n_and_a_total(scene) -> None:
    texts = [f"odd-{i:03d}" for i in range(MAX_REJECTED + 50)] + ["odd-120"] * 4  # 150 distinct, one seen 5×
    twin = build_twin(_rejecting_graph(texts), None, twin_parameters(CONFIG), source={"kind": "frames", "uri": "t"})
    validate_twin(twin)
    assert MAX_REJECTED == 100
    assert [r["text"] for r in twin["rejected"]] == [f"odd-{i:03d}" for i in range(50, 150)]  # the last 100
    assert twin["rejected_total"] == len(texts) == 154
    assert next(r["count"] for r in twin["rejected"] if r["text"] == "odd-120") == 5

    # a merge keeps the bound, counts every sighting, and a payload seen again counts as the latest
    later = build_twin(_rejecting_graph(["odd-050", "new-1"]), None, twin_parameters(CONFIG),
                       source={"kind": "frames", "uri": "t"})
    merged = merge_twins(twin, later)
    validate_twin(merged)
    assert len(merged["rejected"]) == MAX_REJECTED and merged["rejected_total"] == 156
    assert [r["text"] for r in merged["rejected"][-2:]] == ["odd-050", "new-1"]
    assert merged["rejected"][-2]["count"] == 2 and merged["rejected"][0]["text"] == "odd-052"


def test_a_twin_written_before_the_cap_still_reads_and_merges(tmp_path, scene) -> None:
    _, results = scene
    old = _twin(results[:4])
    old.pop("rejected_total")
    old["rejected"] = [{"reason": "id pattern", "text": f"x{i}", "count": 2} for i in range(3)]
    path = tmp_path / "old.json"
    path.write_text(json.dumps(old))
    back = read_twin(path)
    merged = merge_twins(back, back)
    assert merged["rejected_total"] == 12 and [r["count"] for r in merged["rejected"]] == [4, 4, 4]


@pytest.mark.parametrize("bad", [-1, 1.5, "3"])
def test_the_schema_checks_rejected_total(scene, bad) -> None:
    _, results = scene
    twin = _twin(results[:4])
    validate_twin(twin)
    with pytest.raises(BadTwin, match="rejected_total"):
        validate_twin({**twin, "rejected_total": bad})
