from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from shapely.geometry import Polygon

from planner.frame import LocalFrame


def test_origin_maps_to_zero_and_axes_point_east_north() -> None:
    f = LocalFrame(51.43, 6.76)
    x, y = f.to_local(6.76, 51.43)
    assert abs(x) < 1e-6 and abs(y) < 1e-6
    xe, ye = f.to_local(6.761, 51.43)
    xn, yn = f.to_local(6.76, 51.431)
    assert xe > 60 and abs(ye) < 0.1       # 0.001° of longitude at 51.4° N ≈ 69.5 m east
    assert yn > 110 and abs(xn) < 1e-6     # 0.001° of latitude ≈ 111.3 m north
    assert xe == pytest.approx(69.5, abs=0.3) and yn == pytest.approx(111.26, abs=0.1)


@settings(max_examples=40, deadline=None, derandomize=True)
@given(lat0=st.floats(-80, 80), lon0=st.floats(-179, 179),
       dx=st.lists(st.floats(-5000, 5000), min_size=1, max_size=20))
def test_round_trip_is_exact_to_a_millimetre(lat0: float, lon0: float, dx: list[float]) -> None:
    f = LocalFrame(lat0, lon0)
    x = np.array(dx)
    y = x[::-1].copy()
    lon, lat = f.to_wgs84(x, y)
    x2, y2 = f.to_local(lon, lat)
    assert np.allclose(x2, x, atol=1e-3) and np.allclose(y2, y, atol=1e-3)


def test_frames_are_immutable_values() -> None:
    f = LocalFrame(10.0, 20.0)
    assert f == LocalFrame(10.0, 20.0) and hash(f) == hash(LocalFrame(10.0, 20.0))
    with pytest.raises(AttributeError):
        f.origin_lat = 3.0  # type: ignore[misc]
    with pytest.raises(ValueError):
        LocalFrame(95.0, 0.0)


def test_geometry_transform_preserves_true_area() -> None:
    f = LocalFrame(48.0, 11.0)
    square = Polygon([(0, 0), (100, 0), (100, 100), (0, 100)])
    back = f.geometry_to_local(f.geometry_to_wgs84(square))
    assert back.area == pytest.approx(10_000.0, rel=1e-9)
    assert math.isclose(back.length, 400.0, rel_tol=1e-9)
