"""The JSON digital twin (`scanner/twin.schema.json`): build it from a graph, merge twins.

A twin holds *evidence* (counts, running means, first/last sightings, raw geodetic fixes,
each relation's raw trust φ) and *derived* fields (effective relation trust, reciprocity,
node trust, flags, layout positions). `derive` recomputes every derived field from the
evidence alone, so

    merge_twins(a, b) = derive(combine(evidence(a), evidence(b)))

is associative: `combine` only sums counts, merges running means (Chan), takes minima and
maxima of sightings under a total order, and unions keyed records.

Rejected QR payloads are the one bounded part: evidence keeps every distinct (reason, text)
record in the order last seen (`combine` moves a record its second argument saw again to the
end), and `derive` writes only the last `MAX_REJECTED` of them, oldest first, each with its
count, plus ``rejected_total``, every rejected sighting ever counted (the dropped records'
too). The total is exact and associative; the kept records are exact as long as no more than
`MAX_REJECTED` distinct payloads are in play, since a twin read back has lost the others.
"""

from __future__ import annotations

import datetime as dt
import math
from typing import Any, Iterable, Mapping, Sequence

from scanner.errors import BadTwin
from scanner.graph import (
    GAIN,
    PENALTY_CONTRADICT,
    PHI_INIT,
    PHI_MAX,
    RECIPROCITY_PENALTY,
    TRUST_CONSTANTS,
    VERIFY_BELOW,
    TrustGraph,
    WaypointKey,
)
from scanner.layout import SIGMA_FLOOR_M, GeoAnchor, Layout, OffsetMeasurement, solve_layout
from scanner.model import Direction, Provenance
from yardcore.geodesy import latlon_to_offset, offset_to_latlon

SCHEMA = "yardscan.twin/1"
GEO_SIGMA_FLOOR_M = 0.05
GEO_SPREAD_STEP_M = 0.05
# Distinct rejected payloads a twin keeps (the most recent); `rejected_total` counts them all. A
# camera that sees a yard full of foreign labels must not grow the twin, and every snapshot
# with it, without bound.
MAX_REJECTED = 100
Twin = dict[str, Any]


# ---------------------------------------------------------------- small record helpers

def _seen(p: Provenance | None) -> dict[str, Any]:
    p = p or Provenance(0)
    return {"frame_index": p.frame_index, "t_s": p.t_s, "sortie": p.sortie, "waypoint": p.waypoint}


def _seen_key(s: Mapping[str, Any]) -> tuple:
    return Provenance(int(s["frame_index"]), s.get("t_s"), s.get("sortie"), s.get("waypoint")).sort_key()


def _waypoint_list(counter: Mapping[WaypointKey, int]) -> list[dict[str, Any]]:
    return [{"sortie": s, "waypoint": w, "observations": int(n)}
            for (s, w), n in sorted(counter.items(), key=lambda kv: _wp_sort(kv[0])) if n > 0]


def _wp_sort(key: WaypointKey) -> tuple:
    s, w = key
    return (-1 if s is None else s, -1 if w is None else w)


def _round(v: float | None, nd: int = 6) -> float | None:
    return None if v is None else round(float(v), nd)


def now_utc() -> str:
    return dt.datetime.now(dt.timezone.utc).strftime("%Y-%m-%dT%H:%M:%S.%fZ")


# ---------------------------------------------------------------- graph → evidence

def evidence_from_graph(graph: TrustGraph) -> dict[str, Any]:
    """The graph's evidence in twin form (no derived fields yet)."""
    products = []
    for pid, node in graph.nodes.items():
        geo = None
        if node.geo_lat.n:
            geo = {"lat": node.geo_lat.mean_x, "lon": node.geo_lat.mean_y, "observations": node.geo_lat.n,
                   "spread_m": node.geo_m.spread}
        products.append({"id": pid, "observations": node.observations, "ring_observations": node.ring_observations,
                         "first_seen": _seen(node.first_seen), "last_seen": _seen(node.last_seen),
                         "waypoints": _waypoint_list(node.waypoints), "geo": geo})
    relations = []
    for (src, dst, frame), edge in graph.edges.items():
        t = edge.trust
        off = edge.offset_m
        relations.append({
            "from": src, "to": dst, "direction": t.direction.value, "frame": frame, "trust_raw": t.phi,
            "observations": t.observations, "contradictions": t.contradictions, "misses": t.misses,
            "offset_m": [off.mean_x, off.mean_y] if off.n else None, "offset_observations": off.n,
            "offset_spread_m": off.spread if off.n else None,
            "tau_m": edge.tau_m_sum / edge.tau_m_n if edge.tau_m_n else None, "tau_observations": edge.tau_m_n,
            "first_seen": _seen(edge.first_seen), "last_seen": _seen(edge.last_seen),
            "waypoints": _waypoint_list(edge.waypoints)})
    waypoints = [{"sortie": s, "waypoint": w, "frames_processed": st.frames_processed, "tags_seen": st.tags_seen,
                  "products_seen": len(st.products)}
                 for (s, w), st in sorted(graph.waypoint_stats.items(), key=lambda kv: _wp_sort(kv[0]))
                 if s is not None or w is not None]
    rejected = [{"reason": r, "text": t, "count": n} for (r, t), n in graph.rejected.items()]  # first-seen order
    return {"products": products, "relations": relations, "waypoints": waypoints,
            "rejected": rejected, "rejected_total": sum(graph.rejected.values()),
            "frames_processed": graph.frames_processed, "frames_with_tags": graph.frames_with_tags,
            "detections": graph.detections}


# ---------------------------------------------------------------- derive

def _sightings(r: Mapping[str, Any]) -> int:
    return max(1, int(r["observations"]) + int(r.get("contradictions", 0)) + int(r.get("misses", 0)))


def derive_relations(relations: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Effective trust: conflict share × φ, minus the reciprocity penalty; clamped to [0, 5].

    Adds the derived fields to the records in place (a 1,000-product twin has ~17,000
    relations, and a daemon snapshotting every few seconds should not hold two copies) and
    returns them.
    """
    by_pair: dict[tuple[str, str, str], int] = {}
    present = set()
    for r in relations:
        key = (r["from"], r["to"], r["frame"])
        by_pair[key] = by_pair.get(key, 0) + _sightings(r)
        present.add((r["from"], r["to"], r["frame"], r["direction"]))
    for r in relations:
        share = _sightings(r) / by_pair[(r["from"], r["to"], r["frame"])]
        opposite = Direction(r["direction"]).opposite.value
        reciprocal = (r["to"], r["from"], r["frame"], opposite) in present
        trust = float(r["trust_raw"]) * share - (0.0 if reciprocal else RECIPROCITY_PENALTY)
        r["trust"] = round(min(PHI_MAX, max(0.0, trust)), 4)
        r["reciprocal"] = reciprocal
        n = int(r.get("offset_observations") or 0)
        spread = r.get("offset_spread_m")
        r["offset_sigma_m"] = (None if not n or spread is None
                               else round(math.sqrt(spread ** 2 / n + SIGMA_FLOOR_M ** 2), 6))
    return list(relations)


def _measurements(relations: Sequence[Mapping[str, Any]], frame: str) -> list[OffsetMeasurement]:
    """One measurement per unordered pair: the orientation with the most offset samples."""
    best: dict[tuple[str, str], Mapping[str, Any]] = {}
    for r in relations:
        if r["frame"] != frame or not r.get("offset_observations") or r.get("offset_m") is None:
            continue
        key = tuple(sorted((r["from"], r["to"])))
        cur = best.get(key)
        rank = (int(r["offset_observations"]), r["from"] < r["to"])
        if cur is None or rank > (int(cur["offset_observations"]), cur["from"] < cur["to"]):
            best[key] = r
    out = []
    for r in best.values():
        n = int(r["offset_observations"])
        sigma = math.sqrt((r.get("offset_spread_m") or 0.0) ** 2 / n + SIGMA_FLOOR_M ** 2)
        out.append(OffsetMeasurement(r["from"], r["to"], float(r["offset_m"][0]), float(r["offset_m"][1]), sigma))
    return sorted(out, key=lambda m: (m.src, m.dst))


def _frame_of(relations: Sequence[Mapping[str, Any]]) -> str:
    frames = {r["frame"] for r in relations}
    if frames == {"image"}:
        return "image"
    if frames == {"north-up"} or not frames:
        return "north-up" if frames else "image"
    return "mixed"


def geo_trust(geo: Mapping[str, Any] | None) -> float:
    """Trust of a product seen with no neighbour, from its geodetic fixes (0 without any).

    The fixes count as sightings under the confirmation rule (2.0, 3.2, 3.92, …); every
    GEO_SPREAD_STEP_M of spread beyond the first counts as one outright contradiction.
    """
    if not geo or not geo.get("observations"):
        return 0.0
    phi = PHI_INIT
    for _ in range(int(geo["observations"]) - 1):
        phi += GAIN * (PHI_MAX - phi)
        if PHI_MAX - phi < 1e-3:
            break
    spread = float(geo.get("spread_m") or 0.0)
    phi -= PENALTY_CONTRADICT * max(0, math.floor(spread / GEO_SPREAD_STEP_M) - 1)
    return min(PHI_MAX, max(0.0, phi))


def derive(evidence: Mapping[str, Any], parameters: Mapping[str, Any], source: Mapping[str, Any],
           layout: Layout | None = None, generated_at: str | None = None) -> Twin:
    """A complete twin from evidence: effective trust, flags, layout and geodetic positions.

    The twin takes over `evidence`'s relation records (see `derive_relations`): pass evidence
    made for it (`evidence_from_graph`, `evidence_of`, `combine` all make fresh records).
    """
    products_ev = sorted(evidence["products"], key=lambda p: (_seen_key(p["first_seen"]), p["id"]))
    relations = derive_relations(sorted(evidence["relations"],
                                        key=lambda r: (r["from"], r["to"], r["frame"], r["direction"])))
    frame = _frame_of(relations)
    ids = [p["id"] for p in products_ev]
    geo_products = [p for p in products_ev if p.get("geo")]
    # Geodetic fixes are north-up; with no relation at all there is no image frame to keep,
    # and the fixes alone place every product (each its own component).
    layout_frame = "image" if frame == "image" and (relations or not geo_products) else "north-up"
    origin = None
    anchors: list[GeoAnchor] = []
    if geo_products and layout_frame == "north-up":
        first = next((p for p in products_ev if p.get("geo")), None)
        assert first is not None
        origin = (first["geo"]["lat"], first["geo"]["lon"])
        for p in geo_products:
            e, n = latlon_to_offset(origin[0], origin[1], p["geo"]["lat"], p["geo"]["lon"])
            g = p["geo"]
            sig = math.sqrt((g.get("spread_m") or 0.0) ** 2 / max(1, g["observations"]) + GEO_SIGMA_FLOOR_M ** 2)
            anchors.append(GeoAnchor(p["id"], e, n, sig))
    if layout is None:
        layout = solve_layout(ids, _measurements(relations, layout_frame), anchors)
    anchor_t = None
    if layout.anchor_id is not None:
        anchor_pos = layout.position(layout.anchor_id)
        if anchor_pos is not None:
            anchor_t = layout.translation_m.get(anchor_pos.component)
    node_w: dict[str, float] = {}
    node_s: dict[str, float] = {}
    for r in relations:
        w = float(_sightings(r))
        for pid in (r["from"], r["to"]):
            node_w[pid] = node_w.get(pid, 0.0) + w
            node_s[pid] = node_s.get(pid, 0.0) + w * r["trust"]
    verify_below = float(parameters.get("verify_below", VERIFY_BELOW))
    products = []
    for p in products_ev:
        pid = p["id"]
        if node_w.get(pid):
            trust = round(node_s[pid] / node_w[pid], 4)
        else:
            trust = round(geo_trust(p.get("geo")), 4)
        placed = layout.position(pid)
        position = None
        if placed is not None:
            lat = lon = None
            if origin is not None and anchor_t is not None:
                lat, lon = offset_to_latlon(origin[0], origin[1], placed.x_m + anchor_t[0], placed.y_m + anchor_t[1])
            position = {"x_m": _round(placed.x_m), "y_m": _round(placed.y_m), "sigma_m": _round(placed.sigma_m),
                        "lat": _round(lat, 9), "lon": _round(lon, 9)}
        if p.get("geo"):
            g = p["geo"]
            geo_sigma = math.sqrt((g.get("spread_m") or 0.0) ** 2 / max(1, g["observations"]) + GEO_SIGMA_FLOOR_M ** 2)
            if position is None:
                position = {"x_m": None, "y_m": None, "sigma_m": None, "lat": _round(g["lat"], 9),
                            "lon": _round(g["lon"], 9)}
            position["geo_sigma_m"] = _round(geo_sigma)
            position["geo_observations"] = int(g["observations"])
        products.append({**p, "trust": trust, "flag": "ok" if trust >= verify_below else "verify",
                         "position": position})
    for r in relations:
        r["trust_raw"] = round(float(r["trust_raw"]), 6)
        if r.get("offset_m") is not None:
            r["offset_m"] = [round(float(v), 6) for v in r["offset_m"]]
        if r.get("offset_spread_m") is not None:
            r["offset_spread_m"] = round(float(r["offset_spread_m"]), 6)
        if r.get("tau_m") is not None:
            r["tau_m"] = round(float(r["tau_m"]), 6)
    src = dict(source)
    src.setdefault("frames_processed", int(evidence.get("frames_processed", 0)))
    src.setdefault("frames_with_tags", int(evidence.get("frames_with_tags", 0)))
    src.setdefault("detections", int(evidence.get("detections", 0)))
    twin: Twin = {
        "schema": SCHEMA,
        "generated_at": generated_at or now_utc(),
        "source": src,
        "parameters": dict(parameters),
        "frame": frame,
        "layout": {"anchor_id": layout.anchor_id, "georeferenced": origin is not None and anchor_t is not None,
                   "origin": ({"lat": origin[0], "lon": origin[1]} if origin is not None else None),
                   "residual_rms_m": _round(layout.residual_rms_m), "components": layout.components},
        "products": products,
        "relations": relations,
        "waypoints": list(evidence.get("waypoints", [])),
        "rejected": [dict(r) for r in list(evidence.get("rejected", []))[-MAX_REJECTED:]],
        "rejected_total": rejected_total(evidence),
    }
    return twin


def rejected_total(evidence: Mapping[str, Any]) -> int:
    """Rejected sightings ever counted: ``rejected_total``, or for a twin written before it
    existed (no cap yet, so nothing was dropped), the sum of its records' counts."""
    total = evidence.get("rejected_total")
    if isinstance(total, int) and not isinstance(total, bool):
        return total
    return sum(int(r["count"]) for r in evidence.get("rejected", []))


# ---------------------------------------------------------------- public API

def twin_parameters(config: Any, verify_below: float = VERIFY_BELOW) -> dict[str, Any]:
    """The `parameters` block for a `PipelineConfig`."""
    cam = config.camera
    camera: dict[str, Any] | None = None
    if cam is not None:
        camera = {"hfov_deg": cam.hfov_deg, "image_w_px": cam.image_w_px, "image_h_px": cam.image_h_px}
        if not cam.is_pinhole:  # a calibrated camera: what its points were undistorted with
            camera["camera_matrix"] = [[round(float(v), 6) for v in row] for row in cam.camera_matrix()]
            camera["distortion"] = [float(v) for v in cam.distortion]
    return {"tau_px": config.tau_px, "tau_m": config.tau_m, "tag_size_m": config.tag_size_m,
            "id_pattern": config.id_pattern, "verify_below": verify_below, "neighbours_k": config.neighbours_k,
            "camera": camera, "trust": dict(TRUST_CONSTANTS)}


def build_twin(graph: TrustGraph, layout: Layout | None = None, params: Mapping[str, Any] | None = None, *,
               source: Mapping[str, Any] | None = None, waypoints: Iterable[Mapping[str, Any]] | None = None,
               generated_at: str | None = None) -> Twin:
    """The twin of `graph`. `params` is the `parameters` block (see `twin_parameters`);
    `waypoints` replaces the graph's own per-waypoint summary when given; `layout` None = solve."""
    ev = evidence_from_graph(graph)
    if waypoints is not None:
        ev["waypoints"] = [dict(w) for w in waypoints]
    src = {"kind": "memory", "uri": None, **(source or {})}
    return derive(ev, params or {"tau_px": 15.0, "tau_m": None, "tag_size_m": None,
                                 "id_pattern": "", "verify_below": VERIFY_BELOW}, src, layout, generated_at)


_RAW_PRODUCT = ("id", "observations", "ring_observations", "first_seen", "last_seen", "waypoints", "geo")
_RAW_RELATION = ("from", "to", "direction", "frame", "trust_raw", "observations", "contradictions", "misses",
                 "offset_m", "offset_observations", "offset_spread_m", "tau_m", "tau_observations", "first_seen",
                 "last_seen", "waypoints")
_COMPARED_PARAMETERS = ("tau_px", "tau_m", "tag_size_m", "id_pattern", "neighbours_k")


def evidence_of(twin: Mapping[str, Any]) -> dict[str, Any]:
    """The evidence in a twin (what `derive` needs); derived fields are dropped."""
    if twin.get("schema") != SCHEMA:
        raise BadTwin(f"not a {SCHEMA} twin (schema = {twin.get('schema')!r})")
    try:
        products = [{k: p.get(k) for k in _RAW_PRODUCT} for p in twin["products"]]
        relations = []
        for r in twin["relations"]:
            d = {k: r.get(k) for k in _RAW_RELATION}
            d["trust_raw"] = r.get("trust_raw", r.get("trust"))
            d["contradictions"] = d["contradictions"] or 0
            d["misses"] = d["misses"] or 0
            d["offset_observations"] = d["offset_observations"] or (1 if d["offset_m"] is not None else 0)
            d["tau_observations"] = int(d["tau_observations"] or (1 if d["tau_m"] is not None else 0))
            relations.append(d)
        src = twin["source"]
    except (KeyError, TypeError, AttributeError) as exc:
        raise BadTwin(f"twin is missing a required field: {exc}") from None
    return {"products": products, "relations": relations, "waypoints": twin.get("waypoints", []),
            "rejected": twin.get("rejected", []), "rejected_total": rejected_total(twin),
            "frames_processed": src.get("frames_processed", 0),
            "frames_with_tags": src.get("frames_with_tags", 0), "detections": src.get("detections", 0)}


def _merge_running(a: tuple[int, float, float, float], b: tuple[int, float, float, float]) -> tuple[int, float, float, float]:
    """Chan's parallel merge of (n, mean_x, mean_y, M2)."""
    na, xa, ya, ma = a
    nb, xb, yb, mb = b
    n = na + nb
    if n == 0:
        return 0, 0.0, 0.0, 0.0
    dx, dy = xb - xa, yb - ya
    return n, xa + dx * nb / n, ya + dy * nb / n, ma + mb + (dx * dx + dy * dy) * na * nb / n


def _merge_waypoints(a: Sequence[Mapping[str, Any]], b: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    acc: dict[WaypointKey, int] = {}
    for w in list(a) + list(b):
        key = (w.get("sortie"), w.get("waypoint"))
        acc[key] = acc.get(key, 0) + int(w["observations"])
    return _waypoint_list(acc)


def _merge_seen(a: Mapping[str, Any], b: Mapping[str, Any], first: bool) -> Mapping[str, Any]:
    pick = min if first else max
    return pick((a, b), key=_seen_key)


def _merge_product(a: Mapping[str, Any], b: Mapping[str, Any]) -> dict[str, Any]:
    geo = a.get("geo") or b.get("geo")
    if a.get("geo") and b.get("geo"):
        ga, gb = a["geo"], b["geo"]
        # Spread in metres about each mean; combine in a local plane at a's mean.
        e, n = latlon_to_offset(ga["lat"], ga["lon"], gb["lat"], gb["lon"])
        na, nb = int(ga["observations"]), int(gb["observations"])
        cnt, me, mn, m2 = _merge_running((na, 0.0, 0.0, na * (ga.get("spread_m") or 0.0) ** 2),
                                         (nb, e, n, nb * (gb.get("spread_m") or 0.0) ** 2))
        lat, lon = offset_to_latlon(ga["lat"], ga["lon"], me, mn)
        geo = {"lat": lat, "lon": lon, "observations": cnt, "spread_m": math.sqrt(m2 / cnt)}
    return {"id": a["id"], "observations": int(a["observations"]) + int(b["observations"]),
            "ring_observations": int(a.get("ring_observations") or 0) + int(b.get("ring_observations") or 0),
            "first_seen": _merge_seen(a["first_seen"], b["first_seen"], True),
            "last_seen": _merge_seen(a["last_seen"], b["last_seen"], False),
            "waypoints": _merge_waypoints(a.get("waypoints") or [], b.get("waypoints") or []), "geo": geo}


def _merge_relation(a: Mapping[str, Any], b: Mapping[str, Any]) -> dict[str, Any]:
    wa, wb = _sightings(a), _sightings(b)
    na, nb = int(a["offset_observations"] or 0), int(b["offset_observations"] or 0)
    oa = a["offset_m"] or [0.0, 0.0]
    ob = b["offset_m"] or [0.0, 0.0]
    n, mx, my, m2 = _merge_running((na, oa[0], oa[1], na * (a["offset_spread_m"] or 0.0) ** 2),
                                   (nb, ob[0], ob[1], nb * (b["offset_spread_m"] or 0.0) ** 2))
    return {"from": a["from"], "to": a["to"], "direction": a["direction"], "frame": a["frame"],
            "trust_raw": (float(a["trust_raw"]) * wa + float(b["trust_raw"]) * wb) / (wa + wb),
            "observations": int(a["observations"]) + int(b["observations"]),
            "contradictions": int(a["contradictions"]) + int(b["contradictions"]),
            "misses": int(a["misses"]) + int(b["misses"]),
            "offset_m": [mx, my] if n else None, "offset_observations": n,
            "offset_spread_m": math.sqrt(m2 / n) if n else None, **_merge_tau(a, b),
            "first_seen": _merge_seen(a["first_seen"], b["first_seen"], True),
            "last_seen": _merge_seen(a["last_seen"], b["last_seen"], False),
            "waypoints": _merge_waypoints(a.get("waypoints") or [], b.get("waypoints") or [])}


def _merge_tau(a: Mapping[str, Any], b: Mapping[str, Any]) -> dict[str, Any]:
    """Sighting-weighted mean of the metric τ the two sides were classified under."""
    na, nb = int(a.get("tau_observations") or 0), int(b.get("tau_observations") or 0)
    if na + nb == 0:
        return {"tau_m": None, "tau_observations": 0}
    tau = ((float(a["tau_m"]) * na if na else 0.0) + (float(b["tau_m"]) * nb if nb else 0.0)) / (na + nb)
    return {"tau_m": tau, "tau_observations": na + nb}


def combine(a: Mapping[str, Any], b: Mapping[str, Any]) -> dict[str, Any]:
    """Merge two evidence blocks: associative, and commutative up to float rounding and the order
    of the rejected payloads (`b`'s count as the later sightings; see the module docstring)."""
    products = {p["id"]: dict(p) for p in a["products"]}
    for p in b["products"]:
        products[p["id"]] = _merge_product(products[p["id"]], p) if p["id"] in products else dict(p)
    rel_key = lambda r: (r["from"], r["to"], r["frame"], r["direction"])  # noqa: E731
    relations = {rel_key(r): dict(r) for r in a["relations"]}
    for r in b["relations"]:
        k = rel_key(r)
        relations[k] = _merge_relation(relations[k], r) if k in relations else dict(r)
    wps: dict[WaypointKey, dict[str, Any]] = {}
    for w in list(a.get("waypoints", [])) + list(b.get("waypoints", [])):
        key = (w.get("sortie"), w.get("waypoint"))
        cur = wps.setdefault(key, {"sortie": key[0], "waypoint": key[1], "frames_processed": 0, "tags_seen": 0,
                                   "products_seen": 0})
        cur["frames_processed"] += int(w["frames_processed"])
        cur["tags_seen"] += int(w["tags_seen"])
        cur["products_seen"] = max(cur["products_seen"], int(w.get("products_seen") or 0))
    rej: dict[tuple[str, str], int] = {}  # in order of last sighting: a record seen again moves to the end
    for r in list(a.get("rejected", [])) + list(b.get("rejected", [])):
        key = (r["reason"], r["text"])
        rej[key] = rej.pop(key, 0) + int(r["count"])
    return {"products": list(products.values()), "relations": list(relations.values()),
            "waypoints": [wps[k] for k in sorted(wps, key=_wp_sort)],
            "rejected": [{"reason": r, "text": t, "count": n} for (r, t), n in rej.items()],
            "rejected_total": rejected_total(a) + rejected_total(b),
            "frames_processed": int(a.get("frames_processed", 0)) + int(b.get("frames_processed", 0)),
            "frames_with_tags": int(a.get("frames_with_tags", 0)) + int(b.get("frames_with_tags", 0)),
            "detections": int(a.get("detections", 0)) + int(b.get("detections", 0))}


def _source_list(twin: Mapping[str, Any]) -> list[dict[str, Any]]:
    src = twin["source"]
    if src.get("kind") == "merge":
        return [dict(s) for s in src.get("sources", [])]
    return [{k: v for k, v in src.items() if k != "sources"}]


def merge_twins(a: Mapping[str, Any], b: Mapping[str, Any], generated_at: str | None = None) -> Twin:
    """One twin from two (two sorties, two drones). Associative; parameters must agree."""
    for key in _COMPARED_PARAMETERS:
        if a["parameters"].get(key) != b["parameters"].get(key):
            raise BadTwin(f"cannot merge twins with different {key}: {a['parameters'].get(key)!r} "
                          f"vs {b['parameters'].get(key)!r}")
    ev = combine(evidence_of(a), evidence_of(b))
    source = {"kind": "merge", "uri": None, "sources": _source_list(a) + _source_list(b)}
    return derive(ev, a["parameters"], source, generated_at=generated_at or max(a["generated_at"], b["generated_at"]))
