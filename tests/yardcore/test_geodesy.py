from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from yardcore.geodesy import LocalFrame, latlon_to_offset, offset_to_latlon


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


@settings(max_examples=60, deadline=None, derandomize=True)
@given(lat0=st.floats(-80, 80), lon0=st.floats(-179, 179),
       east=st.floats(-3000, 3000), north=st.floats(-3000, 3000))
def test_moving_a_point_agrees_with_the_frame(lat0: float, lon0: float, east: float, north: float) -> None:
    """The per-point form (scanner, vehicle) and the frame (planner, warehouse) are one geodesy."""
    lat, lon = offset_to_latlon(lat0, lon0, east, north)
    f_lon, f_lat = LocalFrame(lat0, lon0).to_wgs84(east, north)
    assert lat == pytest.approx(float(f_lat), abs=1e-9) and lon == pytest.approx(float(f_lon), abs=1e-9)
    assert latlon_to_offset(lat0, lon0, lat, lon) == pytest.approx((east, north), abs=1e-6)


def test_a_kilometre_north_is_a_kilometre_on_the_ellipsoid() -> None:
    lat, lon = offset_to_latlon(0.0, 0.0, 0.0, 1000.0)
    assert lon == 0.0 and lat == pytest.approx(0.0090437, abs=1e-7)  # WGS84 meridian arc at the equator
    assert offset_to_latlon(51.0, 7.0, 0.0, 0.0) == (51.0, 7.0)
    assert latlon_to_offset(51.0, 7.0, 51.0, 7.0) == (0.0, 0.0)
