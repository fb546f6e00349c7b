"""Algorithm 3, table-driven over every branch and every boundary at exactly ±τ."""

from __future__ import annotations

import pytest

from scanner.direction import classify, image_to_layout, layout_to_image, rotate_north_up
from scanner.model import Direction as D

T = 15.0

TABLE = [
    # (dx, dy, expected) — the strict inequalities make |Δ| = τ fall through.
    (0, -20, D.UP), (14.9, -20, D.UP), (-14.9, -15.1, D.UP),
    (0, 20, D.DOWN), (-14.9, 100, D.DOWN),
    (20, 0, D.RIGHT), (15.1, -14.9, D.RIGHT), (15.1, 14.9, D.RIGHT),
    (-20, 0, D.LEFT), (-15.1, 14.9, D.LEFT),
    (20, -20, D.UP_RIGHT), (15.1, -15.1, D.UP_RIGHT),
    (-20, -20, D.UP_LEFT), (-15.1, -15.1, D.UP_LEFT),
    (20, 20, D.DOWN_RIGHT), (15.1, 15.1, D.DOWN_RIGHT),
    (-20, 20, D.DOWN_LEFT), (-15.1, 15.1, D.DOWN_LEFT),
    (0, 0, D.SAME), (14.9, 14.9, D.SAME), (-14.9, 14.9, D.SAME),
    # Boundaries at exactly ±τ.
    (0, -15, D.SAME), (0, 15, D.SAME), (15, 0, D.SAME), (-15, 0, D.SAME),
    (15, 15, D.SAME), (-15, -15, D.SAME), (15, -15, D.SAME), (-15, 15, D.SAME),
    (15, -20, D.SAME), (-15, 20, D.SAME), (20, 15, D.SAME), (-20, -15, D.SAME),
    (15, 20, D.SAME), (-15, -20, D.SAME), (20, -15, D.SAME), (-20, 15, D.SAME),
    (14.999, -15.001, D.UP), (15.001, -15.001, D.UP_RIGHT), (15.001, 14.999, D.RIGHT),
]


@pytest.mark.parametrize("dx,dy,expected", TABLE)
def test_algorithm_3(dx: float, dy: float, expected: D) -> None:
    assert classify(dx, dy, T) is expected


@pytest.mark.parametrize("dx,dy,expected", TABLE)
def test_algorithm_3_is_antisymmetric(dx: float, dy: float, expected: D) -> None:
    assert classify(-dx, -dy, T) is expected.opposite


def test_tau_scales_the_dead_zone() -> None:
    assert classify(20, 0, 25) is D.SAME
    assert classify(20, 0, 5) is D.RIGHT


@pytest.mark.parametrize("heading,image_offset,north_up", [
    (0, (10, 0), (10, 0)),        # image right = east
    (90, (0, -10), (10, 0)),      # flying east: image up = east
    (90, (10, 0), (0, 10)),       # ... image right = south (y down)
    (180, (10, 0), (-10, 0)),     # flying south: image right = west
    (270, (0, -10), (-10, 0)),    # flying west: image up = west
])
def test_rotate_north_up(heading: float, image_offset: tuple[float, float], north_up: tuple[float, float]) -> None:
    x, y = rotate_north_up(*image_offset, heading)
    assert x == pytest.approx(north_up[0], abs=1e-9) and y == pytest.approx(north_up[1], abs=1e-9)


@pytest.mark.parametrize("heading", [None, 0.0, 33.0, 90.0, 181.0, 359.0])
def test_layout_round_trip(heading: float | None) -> None:
    for off in [(3.0, 4.0), (-7.5, 2.0), (0.0, -1.0)]:
        x, y = image_to_layout(*off, heading)
        assert layout_to_image(x, y, heading) == pytest.approx(off)
