"""The trust rule, table-driven, and the graph's bookkeeping."""

from __future__ import annotations

import pytest

from scanner import graph as G
from scanner.graph import EdgeTrust, TrustGraph, miss, observe
from scanner.model import Detection, FrameResult, GeoFix, Provenance, Rejected, RelationObservation, Tag
from scanner.model import Direction as D
from scanner.twin import build_twin, derive_relations

R, L, UR, U, S = D.RIGHT, D.LEFT, D.UP_RIGHT, D.UP, D.SAME


def _seq(*dirs: D) -> EdgeTrust:
    e = None
    for d in dirs:
        e, _ = observe(e, d)
    return e


@pytest.mark.parametrize("dirs,direction,phi,obs,contra", [
    ((R,), R, 2.0, 1, 0),                       # first sighting
    ((R, R), R, 3.2, 2, 0),                     # confirm: 2 + 0.4·3
    ((R, R, R), R, 3.92, 3, 0),
    ((R,) * 4, R, 4.352, 4, 0),
    ((R,) * 40, R, 5.0, 40, 0),                 # saturation: never above 5
    ((R, R, UR), R, 2.7, 2, 1),                 # adjacent contradiction: −0.5
    ((R, R, S), R, 2.7, 2, 1),                  # SAME counts as adjacent
    ((R, R, L), R, 1.7, 2, 1),                  # opposite: −1.5
    ((R, R, U), R, 1.7, 2, 1),                  # 90° off: −1.5
    ((R, L), R, 0.5, 1, 1),
    ((R, L, L), L, 2.0, 1, 2),                  # driven to 0: re-forms as LEFT
    ((R,) * 40 + (L, L, L), R, 0.5, 40, 3),     # saturated survives three contradictions
    ((R,) * 40 + (L, L, L, L), L, 2.0, 1, 4),   # ... and re-forms on the fourth
    ((R, R, L, R), R, 1.7 + 0.4 * 3.3, 3, 1),   # recovers
])
def test_update_rule(dirs, direction, phi, obs, contra) -> None:
    e = _seq(*dirs)
    assert e.direction is direction
    assert e.phi == pytest.approx(phi)
    assert (e.observations, e.contradictions) == (obs, contra)
    assert 0.0 <= e.phi <= G.PHI_MAX


@pytest.mark.parametrize("phi,misses,expected", [(5.0, 1, 4.25), (5.0, 2, 3.6125), (2.0, 1, 1.7), (0.0, 3, 0.0)])
def test_decay(phi: float, misses: int, expected: float) -> None:
    e = EdgeTrust(R, phi)
    for _ in range(misses):
        e = miss(e)
    assert e.phi == pytest.approx(expected) and e.misses == misses


@pytest.mark.parametrize("a,b,adj", [(R, UR, True), (U, D.UP_LEFT, True), (D.UP_LEFT, D.LEFT, True),
                                     (R, U, False), (R, L, False), (S, R, True), (S, S, False)])
def test_adjacency(a: D, b: D, adj: bool) -> None:
    assert G.adjacent(a, b) is adj


def _rel(a, b, d, trust_raw=4.0, frame="north-up", obs=5):
    return {"from": a, "to": b, "direction": d.value, "frame": frame, "trust_raw": trust_raw, "observations": obs,
            "contradictions": 0, "misses": 0, "offset_m": None, "offset_observations": 0, "offset_spread_m": None}


@pytest.mark.parametrize("relations,expected", [
    ([_rel("A", "B", R), _rel("B", "A", L)], [4.0, 4.0]),                          # reciprocal
    ([_rel("A", "B", R)], [3.0]),                                                  # B never says A is LEFT
    ([_rel("A", "B", R), _rel("B", "A", U)], [3.0, 3.0]),                          # B says something else
    ([_rel("A", "B", R, obs=3), _rel("A", "B", UR, obs=1), _rel("B", "A", L, obs=4)], [3.0, 0.0, 4.0]),  # conflict
    ([_rel("A", "B", R, 0.5)], [0.0]),                                             # clamped at 0
])
def test_reciprocity_and_conflict(relations, expected) -> None:
    out = derive_relations(relations)
    assert [r["trust"] for r in out] == pytest.approx(expected)


def _det(pid: str, x: float, y: float, side: float = 100.0) -> Detection:
    corners = ((x - 50, y - 50), (x + 50, y - 50), (x + 50, y + 50), (x - 50, y + 50))
    return Detection(Tag(pid, corners, (x, y), side, side / 21), None, (x, y))


def _frame(i: int, dets, relations, wp=None, scale=0.002, heading=0.0, geo=()) -> FrameResult:
    return FrameResult(Provenance(i, i / 30, 1 if wp is not None else None, wp), 1920, 1080, tuple(dets), (), tuple(relations),
                       "north-up", scale, heading, 15.0, tuple(geo))


def _pair(a, b, d, off):
    return [RelationObservation(a, b, d, "north-up", (0, 0), off),
            RelationObservation(b, a, d.opposite, "north-up", (0, 0), (-off[0], -off[1]))]


def test_graph_accumulates_provenance_and_offsets() -> None:
    g = TrustGraph()
    for i in range(3):
        g.update(_frame(i, [_det("A", 500, 500), _det("B", 800, 500)], _pair("A", "B", R, (0.6 + 0.01 * i, 0.0)),
                        wp=i // 2))
    e = g.edges[("A", "B", "north-up")]
    assert e.trust.phi == pytest.approx(3.92)
    assert e.offset_m.n == 3 and e.offset_m.mean_x == pytest.approx(0.61)
    assert e.first_seen.frame_index == 0 and e.last_seen.frame_index == 2
    assert dict(e.waypoints) == {(1, 0): 2, (1, 1): 1}
    assert g.nodes["A"].observations == 3
    assert g.waypoint_stats[(1, 0)].frames_processed == 2 and g.waypoint_stats[(1, 0)].tags_seen == 4


def test_missing_neighbour_decays_trust() -> None:
    g = TrustGraph()
    for i in range(2):
        g.update(_frame(i, [_det("A", 500, 500), _det("B", 800, 500)], _pair("A", "B", R, (0.6, 0.0))))
    before = g.edges[("A", "B", "north-up")].trust.phi
    g.update(_frame(2, [_det("A", 500, 500)], []))             # B expected at (800, 500): inside → miss
    assert g.edges[("A", "B", "north-up")].trust.phi == pytest.approx(before * G.DECAY_MISS)
    g.update(_frame(3, [_det("A", 1700, 500)], []))            # B expected at x = 2000: outside → no miss
    assert g.edges[("A", "B", "north-up")].trust.misses == 1


def test_reformed_relation_restarts_offsets() -> None:
    g = TrustGraph()
    g.update(_frame(0, [_det("A", 500, 500), _det("B", 800, 500)], _pair("A", "B", R, (0.6, 0.0))))
    for i in (1, 2):
        g.update(_frame(i, [_det("A", 500, 500), _det("B", 200, 500)], _pair("A", "B", L, (-0.6, 0.0))))
    e = g.edges[("A", "B", "north-up")]
    assert e.trust.direction is L and e.offset_m.n == 1 and e.offset_m.mean_x == pytest.approx(-0.6)


def test_node_trust_and_verify_flag() -> None:
    g = TrustGraph()
    for i in range(6):
        dets = [_det("A", 500, 500), _det("B", 800, 500)] + ([_det("C", 500, 800)] if i == 0 else [])
        rels = _pair("A", "B", R, (0.6, 0.0)) + (_pair("A", "C", D.DOWN, (0.0, -0.6)) if i == 0 else [])
        g.update(_frame(i, dets, rels))
    g.update(_frame(6, [_det("Z", 100, 100)], []))  # seen alone: no relation evidence
    g.rejected[("bad", "x")] += 1
    twin = build_twin(g)
    prod = {p["id"]: p for p in twin["products"]}
    assert prod["B"]["flag"] == "ok" and prod["B"]["trust"] > 4.5
    # A→C decayed by five misses (A seen, C not, where it should be); C→A was never checked.
    # Node trust weights each relation by its sightings: A→C 1 + 5 misses, C→A 1.
    assert prod["C"]["flag"] == "verify"
    assert prod["C"]["trust"] == pytest.approx((2.0 * 0.85 ** 5 * 6 + 2.0) / 7, abs=1e-4)
    assert prod["Z"]["flag"] == "verify" and prod["Z"]["trust"] == 0.0
    assert G.VERIFY_BELOW < prod["A"]["trust"] < prod["B"]["trust"]


def test_rejections_and_geo_are_counted() -> None:
    g = TrustGraph()
    r = _frame(0, [_det("A", 1, 1)], [], geo=[GeoFix("A", 47.0, 8.0)])
    r = FrameResult(r.provenance, r.width_px, r.height_px, r.detections, (Rejected("bad", "x"),), (), r.frame,
                    r.scale_m_px, r.heading_deg, r.tau_px, r.geo)
    g.update(r)
    g.update(r)
    assert g.rejected[("bad", "x")] == 2 and g.nodes["A"].geo_lat.n == 2


@pytest.mark.parametrize("geo,expected", [
    (None, 0.0),
    ({"observations": 1, "spread_m": 0.0}, 2.0),
    ({"observations": 3, "spread_m": 0.01}, 3.92),
    ({"observations": 50, "spread_m": 0.02}, 5.0),
    ({"observations": 50, "spread_m": 0.12}, 3.5),   # 12 cm spread: one contradiction
    ({"observations": 4, "spread_m": 0.40}, 0.0),    # clamped
])
def test_isolated_products_take_trust_from_their_fixes(geo, expected) -> None:
    from scanner.twin import geo_trust

    assert geo_trust(geo) == pytest.approx(expected, abs=1e-3)


def test_miss_prediction_projects_the_neighbour_at_its_own_depth() -> None:
    # B sits on a taller stack: its tag looks 1.2× larger (closer to the lens). Seen together
    # with A at x = 600 it lies 1 m east of A, at x = 960 + 1.2·(−360 + 500) = 1128.
    g = TrustGraph()
    for i in range(2):
        g.update(_frame(i, [_det("A", 600, 540), _det("B", 1128, 540, side=120.0)], _pair("A", "B", R, (1.0, 0.0))))
    # A at x = 1300: B projects to 960 + 1.2·(340 + 500) = 1968, outside the 1920 px frame.
    # A flat projection (1300 + 500 = 1800) would put it inside and count a miss.
    g.update(_frame(2, [_det("A", 1300, 540)], []))
    assert g.edges[("A", "B", "north-up")].trust.misses == 0
    g.update(_frame(3, [_det("A", 700, 540)], []))             # B at 960 + 1.2·(−260 + 500) = 1248: a miss
    assert g.edges[("A", "B", "north-up")].trust.misses == 1


def test_edges_record_the_metric_tau_they_were_classified_under() -> None:
    g = TrustGraph()
    g.update(_frame(0, [_det("A", 500, 500), _det("B", 800, 500)], _pair("A", "B", R, (0.6, 0.0)), scale=0.002))
    g.update(_frame(1, [_det("A", 500, 500), _det("B", 800, 500)], _pair("A", "B", R, (0.6, 0.0)), scale=0.003))
    twin = build_twin(g)
    rel = next(r for r in twin["relations"] if (r["from"], r["to"]) == ("A", "B"))
    assert rel["tau_m"] == pytest.approx(15.0 * 0.0025) and rel["tau_observations"] == 2
