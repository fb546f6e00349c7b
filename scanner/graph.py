"""The trust graph G = (V, E, R, φ): products, directed relations, their directions and trust.

Update rule (per directed edge A→B in one relation frame, "north-up" or "image"; φ ∈ [0, 5]).
Every frame in which both A and B are detected yields one observed direction d for A→B
(and the opposite one for B→A). With the edge's current direction D and trust φ:

=====================  =================================================================
event                  effect
=====================  =================================================================
first sighting         D ← d, φ ← PHI_INIT (2.0): one frame is not yet trustworthy
confirm (d = D)        φ ← φ + GAIN·(PHI_MAX − φ), GAIN = 0.4; saturates towards 5, never above
contradict, adjacent   φ ← max(0, φ − PENALTY_ADJACENT), 0.5: d is 45° from D, or one is SAME
  (near a τ boundary)
contradict, otherwise  φ ← max(0, φ − PENALTY_CONTRADICT), 1.5
re-form                when a contradiction drives φ to 0 the relation has changed (a
                       forklift moved a stack): D ← d, φ ← PHI_INIT, confirmations and
                       offsets restart; contradictions are kept
miss (decay)           A is detected, B is not, although B's expected position lies inside
                       the frame by at least one tag side: φ ← DECAY_MISS·φ, 0.85. The
                       expected position is A's metric position plus the mean metric offset,
                       projected at B's own depth (the mean ratio of B's to A's apparent
                       tag side): stacks of other heights sit at other depths, so at the
                       frame edge a flat projection misplaces B by 100–200 px and would
                       count products that are out of frame as misses
=====================  =================================================================

Consistent observations therefore raise φ as 2.0, 3.2, 3.92, 4.35, 4.61, …; a saturated
relation survives three outright contradictions and re-forms on the fourth.

Two rules are applied when the twin is derived (`scanner.twin`), because they compare
edges with each other and must also hold for merged twins:

* reciprocity (the paper's Fig. 3): if A→B says D but no B→A says opposite(D), the
  relation's effective trust is φ − RECIPROCITY_PENALTY (1.0);
* conflict: if several directions are recorded for the same A→B (only after merging),
  each keeps φ scaled by its share of the sightings.

Node trust is the sighting-weighted mean of the effective trust of the node's relations.
A product never seen with a neighbour has no relation evidence; if it has geodetic fixes,
they count as sightings under the confirmation rule (every 5 cm of their spread beyond
the first 5 cm as one contradiction, `scanner.twin.geo_trust`), else its trust is 0. A
product below VERIFY_BELOW (2.5) is flagged "verify".
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field
from enum import Enum
from statistics import median

from scanner.direction import layout_to_image
from scanner.model import Direction, FrameKind, FrameResult, Provenance
from yardcore.geodesy import latlon_to_offset

PHI_MAX = 5.0
PHI_INIT = 2.0
GAIN = 0.4
PENALTY_ADJACENT = 0.5
PENALTY_CONTRADICT = 1.5
DECAY_MISS = 0.85
RECIPROCITY_PENALTY = 1.0
VERIFY_BELOW = 2.5

TRUST_CONSTANTS = {
    "phi_max": PHI_MAX, "phi_init": PHI_INIT, "gain": GAIN, "penalty_adjacent": PENALTY_ADJACENT,
    "penalty_contradict": PENALTY_CONTRADICT, "decay_miss": DECAY_MISS,
    "reciprocity_penalty": RECIPROCITY_PENALTY,
}


class Event(str, Enum):
    CONFIRM = "confirm"
    CONTRADICT_ADJACENT = "contradict-adjacent"
    CONTRADICT = "contradict"
    MISS = "miss"


@dataclass(frozen=True)
class EdgeTrust:
    """The part of an edge the update rule acts on."""

    direction: Direction
    phi: float
    observations: int = 1
    contradictions: int = 0
    misses: int = 0


def adjacent(a: Direction, b: Direction) -> bool:
    """True when a and b are 45° apart, or one of them is SAME (both near a τ boundary)."""
    if a is Direction.SAME or b is Direction.SAME:
        return a is not b
    ba, bb = a.bearing_deg, b.bearing_deg
    assert ba is not None and bb is not None
    diff = abs(ba - bb) % 360.0
    return min(diff, 360.0 - diff) == 45.0


def classify_event(current: Direction, observed: Direction) -> Event:
    if observed is current:
        return Event.CONFIRM
    return Event.CONTRADICT_ADJACENT if adjacent(current, observed) else Event.CONTRADICT


def observe(edge: EdgeTrust | None, observed: Direction) -> tuple[EdgeTrust, bool]:
    """Apply one sighting to `edge` (None = first sighting). Returns (new edge, re-formed?)."""
    if edge is None:
        return EdgeTrust(observed, PHI_INIT), True
    if observed is edge.direction:  # confirm (the hot path: no Event lookup)
        return EdgeTrust(edge.direction, min(PHI_MAX, edge.phi + GAIN * (PHI_MAX - edge.phi)),
                         edge.observations + 1, edge.contradictions, edge.misses), False
    event = classify_event(edge.direction, observed)
    penalty = PENALTY_ADJACENT if event is Event.CONTRADICT_ADJACENT else PENALTY_CONTRADICT
    phi = max(0.0, edge.phi - penalty)
    if phi <= 0.0:
        return EdgeTrust(observed, PHI_INIT, 1, edge.contradictions + 1, edge.misses), True
    return EdgeTrust(edge.direction, phi, edge.observations, edge.contradictions + 1, edge.misses), False


def miss(edge: EdgeTrust) -> EdgeTrust:
    """Decay for a missing confirmation."""
    return EdgeTrust(edge.direction, edge.phi * DECAY_MISS, edge.observations, edge.contradictions, edge.misses + 1)


@dataclass
class Running:
    """Running mean and spread of 2-D samples (Welford), mergeable (Chan)."""

    n: int = 0
    mean_x: float = 0.0
    mean_y: float = 0.0
    m2: float = 0.0  # sum of squared distances to the mean

    def add(self, x: float, y: float) -> None:
        self.n += 1
        dx, dy = x - self.mean_x, y - self.mean_y
        self.mean_x += dx / self.n
        self.mean_y += dy / self.n
        self.m2 += dx * (x - self.mean_x) + dy * (y - self.mean_y)

    @property
    def spread(self) -> float:
        """Root-mean-square distance of the samples from their mean."""
        return math.sqrt(max(self.m2, 0.0) / self.n) if self.n else 0.0


WaypointKey = tuple[int | None, int | None]


@dataclass
class Edge:
    trust: EdgeTrust
    offset_m: Running = field(default_factory=Running)
    first_seen: Provenance | None = None
    last_seen: Provenance | None = None
    waypoints: Counter = field(default_factory=Counter)
    # Σ and count of the τ in metres (τ_px × the frame's scale) each sighting was classified
    # under: Algorithm 3's τ is in pixels, so its metric size changes with the stack height
    # and altitude, and judging a relation against the truth needs the τ actually applied.
    tau_m_sum: float = 0.0
    tau_m_n: int = 0
    # Σ and count of side(B) / side(A) over joint sightings: B's depth relative to A's.
    side_ratio_sum: float = 0.0
    side_ratio_n: int = 0


@dataclass
class Node:
    observations: int = 0
    ring_observations: int = 0
    first_seen: Provenance | None = None
    last_seen: Provenance | None = None
    waypoints: Counter = field(default_factory=Counter)
    geo_lat: Running = field(default_factory=Running)  # mean of (lat, lon) in degrees
    geo_m: Running = field(default_factory=Running)  # spread of the fixes in metres about the first fix
    geo_ref: tuple[float, float] | None = None


@dataclass
class WaypointStats:
    frames_processed: int = 0
    tags_seen: int = 0
    products: set = field(default_factory=set)


EdgeKey = tuple[str, str, FrameKind]


def _wp(p: Provenance) -> WaypointKey:
    return (p.sortie, p.waypoint)


class TrustGraph:
    """G = (V, E, R, φ) accumulated over frames. `update` costs O(detections · neighbours)."""

    def __init__(self) -> None:
        self.nodes: dict[str, Node] = {}
        self.edges: dict[EdgeKey, Edge] = {}
        self.out: dict[str, set[EdgeKey]] = {}
        self.frames_processed = 0
        self.frames_with_tags = 0
        self.detections = 0
        self.rejected: Counter = Counter()
        self.waypoint_stats: dict[WaypointKey, WaypointStats] = {}

    def update(self, result: FrameResult) -> None:
        """Fold one frame's detections and relation observations into the graph."""
        prov = result.provenance
        wp = _wp(prov)
        self.frames_processed += 1
        stats = self.waypoint_stats.get(wp)
        if stats is None:
            stats = self.waypoint_stats[wp] = WaypointStats()
        stats.frames_processed += 1
        for r in result.rejected:
            self.rejected[(r.reason, r.text)] += 1
        if not result.detections:
            return
        self.frames_with_tags += 1
        self.detections += len(result.detections)
        stats.tags_seen += len(result.detections)
        for det in result.detections:
            node = self.nodes.get(det.id)
            if node is None:
                node = self.nodes[det.id] = Node(first_seen=prov)
                self.out[det.id] = set()
            node.observations += 1
            node.ring_observations += det.ring is not None
            node.last_seen = prov
            node.waypoints[wp] += 1
            stats.products.add(det.id)
        for fix in result.geo:
            self._add_geo(self.nodes[fix.id], fix.lat, fix.lon)
        sides = {d.id: d.tag.side_px for d in result.detections}
        for rel in result.relations:
            key = (rel.src, rel.dst, rel.frame)
            edge = self.edges.get(key)
            trust, reformed = observe(edge.trust if edge else None, rel.direction)
            if edge is None:
                edge = self.edges[key] = Edge(trust, first_seen=prov)
                self.out[rel.src].add(key)
            elif reformed:
                edge.offset_m = Running()
            edge.trust = trust
            edge.last_seen = prov
            edge.waypoints[wp] += 1
            if rel.offset_m is not None and trust.direction is rel.direction:
                edge.offset_m.add(*rel.offset_m)
            if result.scale_m_px:
                edge.tau_m_sum += result.tau_px * result.scale_m_px
                edge.tau_m_n += 1
            side_a, side_b = sides.get(rel.src), sides.get(rel.dst)
            if side_a and side_b:
                edge.side_ratio_sum += side_b / side_a
                edge.side_ratio_n += 1
        self._decay_missing(result)

    def _add_geo(self, node: Node, lat: float, lon: float) -> None:
        node.geo_lat.add(lat, lon)
        if node.geo_ref is None:
            node.geo_ref = (lat, lon)
        node.geo_m.add(*latlon_to_offset(node.geo_ref[0], node.geo_ref[1], lat, lon))

    def _decay_missing(self, result: FrameResult) -> None:
        if result.scale_m_px is None:
            return
        seen = {d.id: d for d in result.detections}
        median_side = median(d.tag.side_px for d in result.detections)
        cx, cy = result.width_px / 2.0, result.height_px / 2.0
        for det in result.detections:
            margin = det.tag.side_px
            # A's own scale (m/px at its plane); the frame's scale is the median tag's.
            scale_a = result.scale_m_px * median_side / det.tag.side_px
            for key in self.out.get(det.id, ()):
                src, dst, frame = key
                if frame != result.frame or dst in seen:
                    continue
                edge = self.edges[key]
                if edge.offset_m.n == 0:
                    continue
                du, dv = layout_to_image(edge.offset_m.mean_x / scale_a, edge.offset_m.mean_y / scale_a,
                                         result.heading_deg if frame == "north-up" else None)
                ratio = edge.side_ratio_sum / edge.side_ratio_n if edge.side_ratio_n else 1.0
                u = cx + ratio * (det.position_px[0] - cx + du)
                v = cy + ratio * (det.position_px[1] - cy + dv)
                if margin <= u <= result.width_px - margin and margin <= v <= result.height_px - margin:
                    edge.trust = miss(edge.trust)
