from __future__ import annotations

import math

import numpy as np
import pytest

from scanner.georef import georeference, ground_offset_m
from scanner.model import Pose
from yardcore.camera import CameraModel
from yardcore.geodesy import latlon_to_offset, offset_to_latlon

CAM = CameraModel()
CX, CY = 3840 / 2, 2160 / 2


@pytest.mark.parametrize("heading,pixel,expected", [
    (0.0, (CX + 100, CY), (1.0, 0.0)),      # right = east
    (0.0, (CX, CY - 100), (0.0, 1.0)),      # up = north
    (90.0, (CX, CY - 100), (1.0, 0.0)),     # flying east, up = east
    (90.0, (CX + 100, CY), (0.0, -1.0)),    # ... right = south
    (180.0, (CX + 100, CY), (-1.0, 0.0)),
])
def test_ground_offset_nadir(heading, pixel, expected) -> None:
    f = CAM.focal_px
    # distance chosen so one pixel is 1 cm
    e, n = ground_offset_m(pixel[0], pixel[1], 3840, 2160, f, 0.01 * f, heading)
    assert (e, n) == pytest.approx(expected, abs=1e-9)


def test_pitch_moves_the_centre() -> None:
    e, n = ground_offset_m(CX, CY, 3840, 2160, CAM.focal_px, 10.0, 0.0, pitch_deg=5.0)
    assert e == pytest.approx(0.0, abs=1e-9) and n == pytest.approx(10.0 * math.tan(math.radians(5.0)))
    e, n = ground_offset_m(CX, CY, 3840, 2160, CAM.focal_px, 10.0, 0.0, roll_deg=5.0)
    assert n == pytest.approx(0.0, abs=1e-9) and e == pytest.approx(-10.0 * math.tan(math.radians(5.0)))


def test_latlon_round_trip() -> None:
    lat, lon = offset_to_latlon(47.3769, 8.5417, 123.4, -56.7)
    assert latlon_to_offset(47.3769, 8.5417, lat, lon) == pytest.approx((123.4, -56.7), abs=1e-6)
    lat2, _ = offset_to_latlon(0.0, 0.0, 0.0, 1000.0)
    assert lat2 == pytest.approx(1000.0 / 110_574.0, rel=1e-3)  # ~110.57 km per degree at the equator


def test_georeference_uses_tag_scale_and_frame_size() -> None:
    pose = Pose(lat=47.0, lon=8.0, alt_m=99.0, heading_deg=0.0)
    # 1080p frame of the same lens: focal scales with width.
    lat, lon = georeference((1920 / 2 + 200, 1080 / 2), 1920, 1080, pose, CAM, scale_m_px=0.005)
    e, n = latlon_to_offset(47.0, 8.0, lat, lon)
    assert (e, n) == pytest.approx((1.0, 0.0), abs=1e-6)
    assert georeference((0, 0), 1920, 1080, Pose(heading_deg=0.0), CAM, 0.005) is None


def _project(points_ned: np.ndarray, heading: float, pitch: float, roll: float, f: float, w: int, h: int):
    """Independent pinhole projection of NED points (camera at the origin) to pixels and depths."""
    from scanner.georef import _rotation_ned

    body = points_ned @ _rotation_ned(heading, pitch, roll)  # rows: R^T p
    fwd, right, down = body[:, 0], body[:, 1], body[:, 2]
    return np.column_stack([w / 2 + f * right / down, h / 2 - f * fwd / down]), down


@pytest.mark.parametrize("heading,pitch,roll", [(0, 0, 0), (90, 0, 5), (270, -3, 2), (33, 4, -4)])
def test_tag_planes_recover_positions_under_tilt(heading, pitch, roll) -> None:
    """Tags on stacks of different heights, camera tilted: sides → planes → true offsets."""
    from scanner.georef import tag_plane_offsets_m

    rng = np.random.default_rng(1)
    n = 12
    east, north = rng.uniform(-4, 4, n), rng.uniform(-2, 2, n)
    below_m = 8.0 - rng.uniform(0.3, 1.5, n)  # lens-to-tag-plane vertical distance
    f, w, h, size = CAM.focal_px, 3840, 2160, 0.2
    centre_px, _ = _project(np.column_stack([north, east, below_m]), heading, pitch, roll, f, w, h)
    # The apparent side: the square root of the projected area of the horizontal tag.
    sides = []
    for i in range(n):
        c = np.array([[north[i] + dn, east[i] + de, below_m[i]] for dn, de in
                      [(size / 2, -size / 2), (size / 2, size / 2), (-size / 2, size / 2), (-size / 2, -size / 2)]])
        px, _ = _project(c, heading, pitch, roll, f, w, h)
        x, y = px[:, 0], px[:, 1]
        sides.append(math.sqrt(0.5 * abs(np.dot(x, np.roll(y, 1)) - np.dot(y, np.roll(x, 1)))))
    got = tag_plane_offsets_m(centre_px, np.array(sides), size, w, h, f, heading, pitch, roll)
    assert np.allclose(got[:, 0], east, atol=2e-3) and np.allclose(got[:, 1], north, atol=2e-3)
