from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.sparse as sp

from scanner.layout import INVERSE_BLOCK_COLUMNS, GeoAnchor, OffsetMeasurement, _inverse_diagonal, solve_layout


def _truth(n: int, seed: int) -> dict[str, tuple[float, float]]:
    rng = np.random.default_rng(seed)
    return {f"P{i:03d}": (float((i % 8) * 7.0 + rng.uniform(-1, 1)), float((i // 8) * 2.5 + rng.uniform(-0.3, 0.3)))
            for i in range(n)}


def _measure(truth, pairs, noise_m, rng, outliers=()):
    out = []
    for k, (a, b) in enumerate(pairs):
        dx = truth[b][0] - truth[a][0] + rng.normal(0, noise_m)
        dy = truth[b][1] - truth[a][1] + rng.normal(0, noise_m)
        if k in outliers:
            dx += 1.5
        out.append(OffsetMeasurement(a, b, dx, dy, noise_m))
    return out


def _neighbour_pairs(truth, radius):
    ids = list(truth)
    return [(a, b) for i, a in enumerate(ids) for b in ids[i + 1:] if math.dist(truth[a], truth[b]) < radius]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_recovers_positions_from_noisy_offsets(seed: int) -> None:
    rng = np.random.default_rng(seed)
    truth = _truth(40, seed)
    pairs = _neighbour_pairs(truth, 8.0)
    lay = solve_layout(list(truth), _measure(truth, pairs, 0.01, rng))
    assert lay.anchor_id == "P000" and lay.components == 1
    ax, ay = truth["P000"]
    errs = [math.dist((lay.positions[p].x_m, lay.positions[p].y_m), (x - ax, y - ay)) for p, (x, y) in truth.items()]
    assert max(errs) < 0.05 and np.median(errs) < 0.02
    sig = [lay.positions[p].sigma_m for p in truth if p != "P000"]
    assert 0.001 < np.median(sig) < 0.05
    assert lay.positions["P000"].sigma_m == 0.0


def test_huber_resists_outliers() -> None:
    rng = np.random.default_rng(5)
    truth = _truth(30, 5)
    pairs = _neighbour_pairs(truth, 8.0)
    meas = _measure(truth, pairs, 0.01, rng, outliers=set(range(0, len(pairs), 9)))
    lay = solve_layout(list(truth), meas)
    ax, ay = truth["P000"]
    errs = [math.dist((lay.positions[p].x_m, lay.positions[p].y_m), (x - ax, y - ay)) for p, (x, y) in truth.items()]
    assert np.median(errs) < 0.03


def test_disconnected_components_need_geo() -> None:
    meas = [OffsetMeasurement("A", "B", 1.0, 0.0, 0.01), OffsetMeasurement("C", "D", 0.0, 2.0, 0.01)]
    lay = solve_layout(["A", "B", "C", "D"], meas)
    assert lay.components == 2 and set(lay.positions) == {"A", "B"}
    geo = [GeoAnchor("A", 10.0, 20.0, 0.5), GeoAnchor("C", 15.0, 20.0, 0.5)]
    lay = solve_layout(["A", "B", "C", "D"], meas, geo)
    assert set(lay.positions) == {"A", "B", "C", "D"}
    assert (lay.positions["D"].x_m, lay.positions["D"].y_m) == pytest.approx((5.0, 2.0))
    assert lay.positions["D"].sigma_m > 0.5  # carries the geodetic uncertainty
    assert lay.translation_m[lay.positions["A"].component] == pytest.approx((10.0, 20.0))


def test_empty_and_single() -> None:
    assert solve_layout([], []).anchor_id is None
    lay = solve_layout(["A"], [])
    assert lay.positions["A"].x_m == 0.0 and lay.residual_rms_m is None


def test_inverse_diagonal_matches_the_dense_inverse_across_blocks() -> None:
    rng = np.random.default_rng(7)
    n = 2 * INVERSE_BLOCK_COLUMNS + 17  # three blocks, the last one partial
    a = sp.random(3 * n, n, density=0.01, random_state=rng, format="csr") + sp.eye(3 * n, n)
    normal = (a.T @ a + sp.eye(n)).tocsc()
    dense = np.diag(np.linalg.inv(normal.toarray()))
    assert np.allclose(_inverse_diagonal(normal), dense, rtol=1e-10, atol=1e-12)
