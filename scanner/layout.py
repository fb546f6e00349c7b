"""Metric layout: one consistent set of product positions from all pairwise offsets.

Each relation with metric offsets is a measurement p_to − p_from = (dx, dy) with standard
deviation σ = sqrt(spread²/n + SIGMA_FLOOR_M²) (spread and n of its per-frame offsets).
Per connected component, the first product (earliest seen) is pinned at the origin and
the rest solved by robust weighted least squares: iteratively reweighted with Huber
weights (k = 1.345 σ) on a sparse design matrix (scipy.sparse), x and y sharing one normal
matrix. Per-product σ is sqrt(var_x + var_y) from the diagonal of the inverse normal matrix
(solved from its sparse LU factor a block of columns at a time, so a snapshot never holds the
dense n × n inverse), scaled by the a-posteriori variance factor when it exceeds 1.

Components are tied together, and georeferenced, only through geodetic fixes: each
component's translation is the weighted mean of (fix − relative position) over its
products that have fixes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np
import scipy.sparse as sp
import scipy.sparse.csgraph as csgraph
import scipy.sparse.linalg as spla

SIGMA_FLOOR_M = 0.005
HUBER_K = 1.345
IRLS_ITERATIONS = 10
INVERSE_BLOCK_COLUMNS = 128


@dataclass(frozen=True)
class OffsetMeasurement:
    """p[dst] − p[src] = (dx_m, dy_m) ± sigma_m."""

    src: str
    dst: str
    dx_m: float
    dy_m: float
    sigma_m: float


@dataclass(frozen=True)
class GeoAnchor:
    """A product's mean geodetic fix expressed as (east, north) metres from a common origin."""

    id: str
    east_m: float
    north_m: float
    sigma_m: float


@dataclass(frozen=True)
class Placed:
    x_m: float
    y_m: float
    sigma_m: float
    component: int


@dataclass(frozen=True)
class Layout:
    """Solved positions (layout axes, anchor at the origin) for the products that have one."""

    anchor_id: str | None
    positions: dict[str, Placed]
    residual_rms_m: float | None
    components: int
    translation_m: dict[int, tuple[float, float]]  # component → (east, north) of its relative origin

    def position(self, product_id: str) -> Placed | None:
        return self.positions.get(product_id)


def _inverse_diagonal(normal: sp.csc_matrix) -> np.ndarray:
    """diag(normal⁻¹) from one sparse LU factor, INVERSE_BLOCK_COLUMNS unit columns per solve."""
    lu = spla.splu(normal)
    n = normal.shape[0]
    out = np.empty(n)
    for start in range(0, n, INVERSE_BLOCK_COLUMNS):
        cols = np.arange(start, min(n, start + INVERSE_BLOCK_COLUMNS))
        unit = np.zeros((n, len(cols)))
        unit[cols, np.arange(len(cols))] = 1.0
        out[cols] = lu.solve(unit)[cols, np.arange(len(cols))]
    return out


def _solve_component(ids: list[str], meas: list[OffsetMeasurement]) -> tuple[dict[str, tuple[float, float, float]], list[float]]:
    """Relative positions of `ids` (ids[0] pinned at 0) with σ, and the final residuals."""
    if len(ids) == 1:
        return {ids[0]: (0.0, 0.0, 0.0)}, []
    col = {pid: i - 1 for i, pid in enumerate(ids)}  # ids[0] has column −1 (pinned)
    m, n = len(meas), len(ids) - 1
    rows, cols, vals = [], [], []
    for r, me in enumerate(meas):
        if col[me.dst] >= 0:
            rows.append(r), cols.append(col[me.dst]), vals.append(1.0)
        if col[me.src] >= 0:
            rows.append(r), cols.append(col[me.src]), vals.append(-1.0)
    a = sp.csr_matrix((vals, (rows, cols)), shape=(m, n))
    b = np.array([[me.dx_m, me.dy_m] for me in meas])
    sigma = np.array([me.sigma_m for me in meas])
    robust = np.ones(m)
    x = np.zeros((n, 2))
    for _ in range(IRLS_ITERATIONS):
        w = robust / sigma ** 2
        normal = (a.T @ sp.diags(w) @ a).tocsc()
        rhs = a.T @ (w[:, None] * b)
        x_new = spla.splu(normal).solve(np.asarray(rhs))
        res = np.linalg.norm(a @ x_new - b, axis=1) / sigma
        robust_new = np.where(res <= HUBER_K, 1.0, HUBER_K / np.maximum(res, 1e-12))
        done = np.max(np.abs(x_new - x)) < 1e-7
        x, robust = x_new, robust_new
        if done:
            break
    w = robust / sigma ** 2
    normal = (a.T @ sp.diags(w) @ a).tocsc()
    resid = a @ x - b
    dof = 2 * (m - n)
    factor = max(1.0, float(np.sum(w[:, None] * resid ** 2)) / dof) if dof > 0 else 1.0
    var = _inverse_diagonal(normal)
    out = {ids[0]: (0.0, 0.0, 0.0)}
    for pid, c in col.items():
        if c >= 0:
            out[pid] = (float(x[c, 0]), float(x[c, 1]), math.sqrt(2.0 * factor * var[c]))
    return out, [float(v) for v in np.linalg.norm(resid, axis=1)]


def solve_layout(product_ids: Sequence[str], measurements: Sequence[OffsetMeasurement],
                 geo: Sequence[GeoAnchor] = ()) -> Layout:
    """Solve the layout. `product_ids` is in anchor-preference order (the first is the anchor)."""
    ids = list(dict.fromkeys(product_ids))
    if not ids:
        return Layout(None, {}, None, 0, {})
    index = {pid: i for i, pid in enumerate(ids)}
    meas = [me for me in measurements if me.src in index and me.dst in index and me.src != me.dst]
    adjacency = sp.csr_matrix((np.ones(len(meas)), ([index[me.src] for me in meas], [index[me.dst] for me in meas])),
                              shape=(len(ids), len(ids)))
    count, labels = csgraph.connected_components(adjacency, directed=False)
    members: dict[int, list[str]] = {}
    for pid in ids:  # keeps anchor-preference order inside each component
        members.setdefault(int(labels[index[pid]]), []).append(pid)
    by_comp: dict[int, list[OffsetMeasurement]] = {}
    for me in meas:
        by_comp.setdefault(int(labels[index[me.src]]), []).append(me)
    geo_by_id = {g.id: g for g in geo if g.id in index}
    anchor_comp = int(labels[0])
    relative: dict[int, dict[str, tuple[float, float, float]]] = {}
    residuals: list[float] = []
    translation: dict[int, tuple[float, float, float]] = {}
    for comp, pids in members.items():
        rel, res = _solve_component(pids, by_comp.get(comp, []))
        relative[comp] = rel
        residuals.extend(res)
        fixes = [geo_by_id[p] for p in pids if p in geo_by_id]
        if fixes:
            wts = np.array([1.0 / max(g.sigma_m, SIGMA_FLOOR_M) ** 2 for g in fixes])
            dx = np.array([g.east_m - rel[g.id][0] for g in fixes])
            dy = np.array([g.north_m - rel[g.id][1] for g in fixes])
            tx, ty = float(np.sum(wts * dx) / wts.sum()), float(np.sum(wts * dy) / wts.sum())
            translation[comp] = (tx, ty, math.sqrt(1.0 / wts.sum()))
    positions: dict[str, Placed] = {}
    base = translation.get(anchor_comp)
    for comp, rel in relative.items():
        if comp == anchor_comp:
            shift, extra = (0.0, 0.0), 0.0
        elif base is not None and comp in translation:
            t = translation[comp]
            shift, extra = (t[0] - base[0], t[1] - base[1]), math.hypot(t[2], base[2])
        else:
            continue  # no common frame with the anchor
        for pid, (x, y, s) in rel.items():
            positions[pid] = Placed(x + shift[0], y + shift[1], math.hypot(s, extra), comp)
    rms = math.sqrt(sum(r * r for r in residuals) / len(residuals)) if residuals else None
    return Layout(ids[0], positions, rms, count, {c: (t[0], t[1]) for c, t in translation.items()})
