from __future__ import annotations

import math

import pytest
from shapely.geometry import Polygon

from planner.frame import geometry_to_local, geometry_to_wgs84
from yardcore.geodesy import LocalFrame


def test_geometry_transform_preserves_true_area() -> None:
    f = LocalFrame(48.0, 11.0)
    square = Polygon([(0, 0), (100, 0), (100, 100), (0, 100)])
    back = geometry_to_local(f, geometry_to_wgs84(f, square))
    assert back.area == pytest.approx(10_000.0, rel=1e-9)
    assert math.isclose(back.length, 400.0, rel_tol=1e-9)
