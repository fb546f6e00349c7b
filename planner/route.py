"""Obstacle-free shortest paths and the greedy boustrophedon order of the swaths.

Shortest paths use a visibility graph over the flyable area's *bend* vertices (reflex
corners of the outline, convex corners of the holes: the only places a shortest path can
turn). Visibility is a vectorised `shapely.covers` test of every candidate edge against the
area grown by `COVER_TOL_M`, so legs that graze the boundary count as inside, and all-pairs
distances come from scipy's Dijkstra once per area. A query between two arbitrary points
then joins them to the graph, so a straight line across a hole can never appear.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import shapely
import shapely.ops
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import shortest_path as _csgraph_shortest_path
from shapely.geometry import Point

from planner.errors import InfeasiblePlan
from planner.model import XY, Area, Route, Swath, Waypoint, area_parts

COVER_TOL_M = 1e-4
SIMPLIFY_ABOVE_BEND_VERTICES = 400
MAX_BEND_VERTICES = 3000
_PAIRS_PER_CALL = 250_000
_TOWARDS_CACHE = 4096
_NEAREST_CANDIDATES = 8
_FIRST_TRY = 8
_CHUNK_CELLS = 2_000_000


def flyable_area(free_area: Area, margin_m: float) -> Area:
    """The free area shrunk by the safety margin (mitred, so corners keep few vertices).

    A very wiggly outline (over SIMPLIFY_ABOVE_BEND_VERTICES bend vertices) is simplified for
    path planning without giving up any of the margin: shrink by margin + tol, then simplify
    by tol, which moves no edge outwards by more than tol; tol doubles from 5 cm to margin/2.
    Returns an empty Polygon when nothing is left.
    """
    if margin_m < 0:
        raise ValueError("margin_m must be >= 0")
    area = _shrink(free_area, margin_m)
    tol = 0.05
    while len(bend_vertices(area)) > SIMPLIFY_ABOVE_BEND_VERTICES and tol <= margin_m / 2:
        area = _clean(shapely.simplify(_shrink(free_area, margin_m + tol), tol, preserve_topology=True))
        tol *= 2
    return area


def _shrink(free_area: Area, margin_m: float) -> Area:
    if margin_m == 0:
        return _clean(free_area)
    return _clean(free_area.buffer(-margin_m, join_style="mitre", mitre_limit=4.0))


def _clean(geom: shapely.Geometry) -> Area:
    geom = geom if geom.is_valid else shapely.make_valid(geom)
    parts = [p for p in area_parts(geom) if p.area > 0]
    return shapely.MultiPolygon(parts) if len(parts) > 1 else (parts[0] if parts else shapely.Polygon())


class PathFinder:
    """Shortest obstacle-free paths inside one area. Build once, query many times."""

    def __init__(self, area: Area) -> None:
        if area.is_empty:
            raise InfeasiblePlan("the flyable area is empty")
        self.area = area
        self._cover = area.buffer(COVER_TOL_M, join_style="mitre")
        shapely.prepare(self._cover)
        self.nodes = bend_vertices(area)
        self._towards_cache: dict[XY, tuple[np.ndarray, np.ndarray]] = {}
        self._dist, self._pred = self._all_pairs()

    def _all_pairs(self) -> tuple[np.ndarray, np.ndarray]:
        n = len(self.nodes)
        if n == 0:
            return np.zeros((0, 0)), np.zeros((0, 0), dtype=np.int32)
        i, j = np.triu_indices(n, k=1)
        chunks = [slice(k, k + _PAIRS_PER_CALL) for k in range(0, len(i), _PAIRS_PER_CALL)]
        vis = np.concatenate([self.visible_many(self.nodes[i[c]], self.nodes[j[c]]) for c in chunks] or
                             [np.zeros(0, dtype=bool)])
        i, j = i[vis], j[vis]
        w = np.hypot(*(self.nodes[i] - self.nodes[j]).T)
        graph = csr_matrix((np.r_[w, w], (np.r_[i, j], np.r_[j, i])), shape=(n, n))
        dist, pred = _csgraph_shortest_path(graph, method="D", directed=False, return_predecessors=True)
        return dist, pred

    def visible_many(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Vectorised: whether each straight leg a[k] → b[k] stays inside the area."""
        a, b = np.atleast_2d(a), np.atleast_2d(b)
        if len(a) == 0:
            return np.zeros(0, dtype=bool)
        lines = shapely.linestrings(np.stack([a, b], axis=1))
        return shapely.covers(self._cover, lines)

    def visible(self, a: XY, b: XY) -> bool:
        if a[0] == b[0] and a[1] == b[1]:
            return bool(self._cover.covers(Point(a)))
        return bool(self._cover.covers(shapely.LineString([a, b])))

    def path(self, a: XY, b: XY) -> list[XY]:
        """The shortest path a → b as a vertex list [a, ..., b]. Raises InfeasiblePlan if none."""
        if self.visible(a, b):
            return [tuple(a), tuple(b)]
        return self.paths_to(np.asarray([a], dtype=float), b)[0]

    def paths_to(self, points: np.ndarray, target: XY) -> list[list[XY]]:
        """Shortest paths from each of `points` to one `target`, vectorised.

        Equal to ``[self.path(p, target) for p in points]`` in length; raises InfeasiblePlan if
        some point has no path.
        """
        pts = np.asarray(points, dtype=float).reshape(-1, 2)
        t = np.asarray(target, dtype=float)
        out: list[list[XY] | None] = [None] * len(pts)
        direct = self.visible_many(pts, np.tile(t, (len(pts), 1))) if len(pts) else np.zeros(0, bool)
        for k in np.flatnonzero(direct):
            out[k] = [tuple(map(float, pts[k])), tuple(map(float, t))]
        rest = np.flatnonzero(~direct)
        n = len(self.nodes)
        if len(rest) and n:
            g, gj = self._towards(t)
            if np.isfinite(g).any():
                best = np.concatenate([self._first_visible(pts[chunk], g) for chunk in
                                       np.array_split(rest, max(1, len(rest) * n // _CHUNK_CELLS))])
                for r, k in enumerate(rest):
                    i = int(best[r])
                    if i >= 0:
                        chain = self._chain(i, int(gj[i]))
                        out[k] = [tuple(map(float, pts[k])), *[tuple(map(float, self.nodes[c])) for c in chain],
                                  tuple(map(float, t))]
        for k, path in enumerate(out):
            if path is None:
                raise InfeasiblePlan(
                    f"no obstacle-free path from ({pts[k][0]:.1f}, {pts[k][1]:.1f}) to ({t[0]:.1f}, {t[1]:.1f}) m "
                    "inside the flyable area")
        return out  # type: ignore[return-value]

    def _towards(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """For target t: g[i] = shortest length from node i to t, and the last node on that path.

        Cached per target: the greedy ordering asks about the same swath ends many times.
        """
        key = (float(t[0]), float(t[1]))
        hit = self._towards_cache.get(key)
        if hit is None:
            n = len(self.nodes)
            jt = np.flatnonzero(self.visible_many(np.tile(t, (n, 1)), self.nodes))
            if len(jt):
                via = self._dist[:, jt] + np.hypot(*(self.nodes[jt] - t).T)[None, :]
                hit = (via.min(axis=1), jt[np.argmin(via, axis=1)])
            else:
                hit = (np.full(n, np.inf), np.zeros(n, dtype=np.int64))
            if len(self._towards_cache) >= _TOWARDS_CACHE:
                self._towards_cache.clear()
            self._towards_cache[key] = hit
        return hit

    def _first_visible(self, pts: np.ndarray, g: np.ndarray) -> np.ndarray:
        """For each point, the node i it sees that minimises |p − node_i| + g[i] (−1 if none).

        That cost is exact once p sees node i, so the cheapest visible node is optimal: test the
        few cheapest first, all of them only for points that see none of those.
        """
        n = len(self.nodes)
        cost = np.hypot(pts[:, None, 0] - self.nodes[None, :, 0], pts[:, None, 1] - self.nodes[None, :, 1]) + g
        order = np.argsort(cost, axis=1)
        best = np.full(len(pts), -1)
        for lo, hi in ((0, min(_FIRST_TRY, n)), (min(_FIRST_TRY, n), n)):
            todo = np.flatnonzero(best < 0)
            if not len(todo) or lo >= hi:
                continue
            cand = order[todo, lo:hi]
            vis = self.visible_many(np.repeat(pts[todo], hi - lo, axis=0),
                                    self.nodes[cand.ravel()]).reshape(len(todo), hi - lo)
            vis &= np.isfinite(np.take_along_axis(cost[todo], cand, axis=1))
            hit = vis.any(axis=1)
            best[todo[hit]] = cand[hit, np.argmax(vis[hit], axis=1)]
        return best

    def distance(self, a: XY, b: XY) -> float:
        return path_length_m(self.path(a, b))

    def _chain(self, i: int, j: int) -> list[int]:
        out = [j]
        while out[-1] != i:
            out.append(int(self._pred[i, out[-1]]))
        return out[::-1]


def bend_vertices(area: Area) -> np.ndarray:
    """Vertices where the free side turns right: where shortest paths may bend."""
    pts = []
    for poly in area_parts(shapely.orient_polygons(area)):
        for ring in (poly.exterior, *poly.interiors):
            c = shapely.get_coordinates(ring)[:-1]
            if len(c) < 3:
                continue
            prev, nxt = np.roll(c, 1, axis=0), np.roll(c, -1, axis=0)
            cross = (c[:, 0] - prev[:, 0]) * (nxt[:, 1] - c[:, 1]) - (c[:, 1] - prev[:, 1]) * (nxt[:, 0] - c[:, 0])
            pts.append(c[cross < 0])
    return np.vstack(pts) if pts else np.zeros((0, 2))


def entry_point(area: Area, dock_xy: XY) -> XY:
    """Where a sortie enters `area` from the dock: the dock itself, or the nearest point of `area`."""
    pt = Point(dock_xy)
    if area.covers(pt):
        return (float(dock_xy[0]), float(dock_xy[1]))
    q = shapely.ops.nearest_points(area, pt)[0]
    return (float(q.x), float(q.y))


def shortest_path(free_area: Area, a_xy: XY, b_xy: XY) -> list[XY]:
    """The shortest path from a to b that stays inside `free_area` (holes are obstacles).

    Convenience for one-off queries; build a `PathFinder` to query one area many times.
    """
    return PathFinder(free_area).path(a_xy, b_xy)


def path_length_m(path: Sequence[XY] | np.ndarray) -> float:
    """Length of a polyline given as a sequence of points."""
    if len(path) < 16:  # the common short path: plain floats beat numpy's call overhead
        return float(sum(math.dist(a, b) for a, b in zip(path, path[1:])))
    p = np.asarray(path, dtype=float).reshape(-1, 2)
    return float(np.hypot(*np.diff(p, axis=0).T).sum())


class SwathEnds:
    """Working state of a greedy ordering: the swath ends not yet flown. Private to one run.

    Flat end index e = 2·k + side addresses end `side` (0 = a, 1 = b) of the k-th swath given.
    """

    def __init__(self, swaths: Sequence[Swath]) -> None:
        self.ids = [s.index for s in swaths]
        self.ends = np.array([[s.a_xy, s.b_xy] for s in swaths], dtype=float).reshape(len(swaths), 2, 2)
        self.alive = np.ones(2 * len(swaths), dtype=bool)

    def __bool__(self) -> bool:
        return bool(self.alive.any())

    def nearest(self, here: XY, finder: PathFinder) -> tuple[int, list[XY]]:
        """The unflown end nearest to `here` by obstacle-free path length, and that path.

        Candidates are tried in order of straight-line distance (a lower bound) until that
        bound exceeds the best path found.
        """
        flat = self.ends.reshape(-1, 2)
        cand = np.flatnonzero(self.alive)
        eu = np.hypot(flat[cand, 0] - here[0], flat[cand, 1] - here[1])
        k = min(_NEAREST_CANDIDATES, len(cand))
        near = np.argpartition(eu, k - 1)[:k] if k < len(cand) else np.arange(len(cand))
        best, best_len = None, math.inf
        for j in near[np.argsort(eu[near])]:
            if eu[j] >= best_len:
                break
            p = finder.path(tuple(here), tuple(map(float, flat[cand[j]])))
            length = path_length_m(p)
            if length < best_len:
                best, best_len = (int(cand[j]), p), length
        if best is None:
            raise ValueError("no swath end is left")
        return best

    def sweep(self, end: int) -> tuple[Waypoint, Waypoint]:
        """The swath entered at `end`, as its (entry, exit) sweep waypoints."""
        k, side = divmod(end, 2)
        a, b = self.ends[k, side], self.ends[k, 1 - side]
        return (Waypoint(float(a[0]), float(a[1]), "sweep", self.ids[k]),
                Waypoint(float(b[0]), float(b[1]), "sweep", self.ids[k]))

    def take(self, end: int) -> None:
        k = end // 2
        self.alive[2 * k] = self.alive[2 * k + 1] = False

    def resume(self, end: int, xy: XY) -> None:
        """The swath entered at `end` was flown part-way: from now on enter it only at `xy`."""
        k, side = divmod(end, 2)
        self.ends[k, side] = xy
        self.alive[2 * k + 1 - side] = False


def order_swaths(swaths: Sequence[Swath], start_xy: XY, finder: PathFinder) -> Route:
    """Greedy boustrophedon order: from where the drone is, fly to the nearest unvisited
    swath end (shortest obstacle-free path), fly that swath to its other end, repeat.
    """
    ends = SwathEnds(swaths)
    here = (float(start_xy[0]), float(start_xy[1]))
    wps: list[Waypoint] = []
    while ends:
        end, p = ends.nearest(here, finder)
        if wps:
            wps.extend(Waypoint(float(x), float(y), "transit") for x, y in p[1:-1])
        entry, exit_ = ends.sweep(end)
        wps += [entry, exit_]
        ends.take(end)
        here = exit_.xy
    return Route(tuple(Waypoint(w.x_m, w.y_m, w.kind, w.swath, i) for i, w in enumerate(wps)))
