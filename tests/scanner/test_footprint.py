"""The seen area: frame footprints on the take-off plane, their batched union, its GeoJSON and
its continuation after a restart; conservative (inside what the frames covered) and monotone."""

from __future__ import annotations

import json
import math
import random

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st
from shapely.geometry import Polygon

from scanner.errors import BadTwin
from scanner.footprint import SIMPLIFY_TOLERANCE_M, SeenArea, footprint_latlon, frame_footprint_m
from scanner.model import Pose
from scanner.twin_io import validate_twin
from yardcore.camera import CameraModel
from yardcore.geodesy import latlon_to_offset, offset_to_latlon

CAM = CameraModel()
W, H = CAM.image_w_px, CAM.image_h_px
LAT0, LON0 = 51.43, 6.76
CM = 0.01


def pose_at(east_m: float, north_m: float, alt_m: float | None = 10.0, heading_deg: float | None = 0.0,
            pitch_deg: float = 0.0, roll_deg: float = 0.0) -> Pose:
    lat, lon = offset_to_latlon(LAT0, LON0, east_m, north_m)
    return Pose(lat, lon, alt_m, heading_deg, roll_deg, pitch_deg)


def local_m(geojson: dict, origin: tuple[float, float] = (LAT0, LON0)) -> shapely.Geometry:
    """A GeoJSON (lon, lat) geometry in metres east/north of `origin` (lat, lon)."""
    def to_m(coords: np.ndarray) -> np.ndarray:
        return np.array([latlon_to_offset(*origin, lat, lon) for lon, lat in coords.tolist()])

    return shapely.transform(shapely.geometry.shape(geojson), to_m)


def quad_m(pose: Pose, origin: tuple[float, float]) -> Polygon:
    """The exact footprint of a full-size frame at `pose`, in metres east/north of `origin` (lat, lon)."""
    corners = footprint_latlon(pose, W, H, CAM)
    assert corners is not None
    return Polygon([latlon_to_offset(*origin, lat, lon) for lat, lon in corners])


def test_a_nadir_frame_covers_the_camera_footprint_centred_below_the_lens() -> None:
    width_m, height_m = CAM.footprint_m(10.0)
    tl, tr, br, bl = frame_footprint_m(W, H, CAM.focal_px, 10.0, 0.0)
    assert tr[0] - tl[0] == pytest.approx(width_m, abs=CM) and tl[1] - bl[1] == pytest.approx(height_m, abs=CM)
    assert tl[0] < 0 < tl[1] and br[0] > 0 > br[1]  # image top-left is north-west
    assert (tl[0] + br[0]) / 2 == pytest.approx(0.0, abs=CM) and (tl[1] + br[1]) / 2 == pytest.approx(0.0, abs=CM)

    area = SeenArea(CAM)
    assert area.add(pose_at(30.0, -20.0), W, H)
    geom = area.geojson()
    assert geom is not None and geom["type"] == "Polygon"
    ring = local_m(geom).exterior
    xs, ys = zip(*ring.coords)
    assert max(xs) - min(xs) == pytest.approx(width_m, abs=CM) and max(ys) - min(ys) == pytest.approx(height_m, abs=CM)
    centre = ((max(xs) + min(xs)) / 2, (max(ys) + min(ys)) / 2)
    assert centre == pytest.approx((30.0, -20.0), abs=CM)
    assert area.area_m2 == pytest.approx(width_m * height_m, rel=2e-3)
    assert ring.is_ccw  # RFC 7946: exterior rings counter-clockwise
    assert all(round(v, 8) == v for xy in geom["coordinates"][0] for v in xy)


def test_heading_90_turns_the_footprint_so_the_image_top_points_east() -> None:
    width_m, height_m = CAM.footprint_m(10.0)
    tl, tr, br, bl = frame_footprint_m(W, H, CAM.focal_px, 10.0, 90.0)
    assert tl[0] > 0 and tl[1] > 0  # top-left of the image: north-east
    assert tl[0] - bl[0] == pytest.approx(height_m, abs=CM) and tl[1] - tr[1] == pytest.approx(width_m, abs=CM)
    area = SeenArea(CAM)
    area.add(pose_at(0.0, 0.0, heading_deg=90.0), W, H)
    xs, ys = zip(*local_m(area.geojson()).exterior.coords)
    assert max(xs) - min(xs) == pytest.approx(height_m, abs=CM) and max(ys) - min(ys) == pytest.approx(width_m, abs=CM)


def test_two_overlapping_frames_cover_their_union() -> None:
    gsd_m = CAM.gsd_m_px(10.0)
    width_m, height_m = (side - gsd_m for side in CAM.footprint_m(10.0))  # corners at the pixel centres
    area = SeenArea(CAM)
    area.add(pose_at(0.0, 0.0), W, H)
    area.add(pose_at(5.0, 0.0), W, H)
    assert area.area_m2 == pytest.approx((width_m + 5.0) * height_m, abs=1e-3)
    assert area.frames_added == 2 and area.geojson()["type"] == "Polygon"
    apart = SeenArea(CAM)
    apart.add(pose_at(0.0, 0.0), W, H)
    apart.add(pose_at(50.0, 0.0), W, H)
    assert apart.geojson()["type"] == "MultiPolygon"
    assert apart.area_m2 == pytest.approx(2 * width_m * height_m, abs=1e-3)


@pytest.mark.parametrize("pose", [
    None,
    Pose(sortie=1, waypoint=3),
    pose_at(0.0, 0.0, alt_m=None),
    pose_at(0.0, 0.0, alt_m=0.0),
    pose_at(0.0, 0.0, alt_m=-2.0),
    pose_at(0.0, 0.0, heading_deg=None),
    pose_at(0.0, 0.0, alt_m=math.nan),
    pose_at(0.0, 0.0, pitch_deg=70.0),  # the top corners' rays pass above the horizon
])
def test_a_frame_without_a_usable_pose_adds_nothing(pose: Pose | None) -> None:
    area = SeenArea(CAM)
    assert not area.add(pose, W, H)
    assert area.geojson() is None and area.area_m2 == 0.0 and area.frames_added == 0
    assert not SeenArea(None).add(pose_at(0.0, 0.0), W, H)  # no camera model: no footprint


def test_a_restart_continues_the_area_from_the_saved_geojson() -> None:
    first = [pose_at(2.0 * k, 0.0, heading_deg=90.0) for k in range(40)]
    second = [pose_at(2.0 * k, 12.0, heading_deg=270.0) for k in range(40)]
    before = SeenArea(CAM, fold_frames=16)
    for p in first:
        before.add(p, W, H)
    saved = json.loads(json.dumps(before.to_evidence()))  # as it comes back from twin.json
    after = SeenArea.from_evidence(saved, CAM, fold_frames=16)
    grid_m = 1e-3  # the GeoJSON's 1e-8° grid moves a vertex by < 1 mm
    assert after.area_m2 == pytest.approx(before.area_m2, abs=grid_m * before.geometry_m.length)
    for p in second:
        after.add(p, W, H)
    whole = SeenArea(CAM, fold_frames=16)
    for p in first + second:
        whole.add(p, W, H)
    continued, fresh = local_m(after.geojson()), local_m(whole.geojson())
    assert continued.area == pytest.approx(fresh.area, abs=2 * grid_m * fresh.length)
    assert shapely.symmetric_difference(continued, fresh).area < 2 * grid_m * fresh.length
    assert continued.buffer(CM).contains(local_m(saved))  # nothing of the first session was lost
    assert SeenArea.from_evidence(None, CAM).geojson() is None


def test_from_evidence_refuses_what_is_not_an_area() -> None:
    with pytest.raises(BadTwin, match="Point"):
        SeenArea.from_evidence({"type": "Point", "coordinates": [6.76, 51.43]}, CAM)
    with pytest.raises(BadTwin):
        SeenArea.from_evidence({"type": "Polygon"}, CAM)


def test_the_twin_schema_takes_the_seen_area_and_rejects_other_geometry() -> None:
    area = SeenArea(CAM)
    area.add(pose_at(0.0, 0.0), W, H)
    twin = {"schema": "yardscan.twin/1", "generated_at": "2024-01-01T00:00:00.000000Z",
            "source": {"kind": "daemon", "uri": None, "frames_processed": 1},
            "parameters": {"tau_px": 15.0, "tau_m": None, "tag_size_m": 0.2, "id_pattern": "", "verify_below": 1.0},
            "frame": "north-up", "layout": {"anchor_id": None, "georeferenced": False}, "products": [],
            "relations": []}
    validate_twin(twin)  # without the keys
    validate_twin({**twin, "seen_area": None, "seen_area_m2": None})
    validate_twin({**twin, "seen_area": area.geojson(), "seen_area_m2": area.area_m2})
    with pytest.raises(BadTwin, match="seen_area"):
        validate_twin({**twin, "seen_area": {"type": "Point", "coordinates": [6.76, 51.43]}})
    with pytest.raises(BadTwin, match="seen_area_m2"):
        validate_twin({**twin, "seen_area_m2": -1.0})


def random_poses(seed: int, n: int) -> list[Pose]:
    """`n` poses of a drone wandering over a 60 m patch: 4–25 m up, any heading, tilted up to 15°."""
    rng = random.Random(seed)
    return [pose_at(rng.uniform(-30, 30), rng.uniform(-30, 30), rng.uniform(4.0, 25.0), rng.uniform(0, 360),
                    rng.uniform(-15, 15), rng.uniform(-15, 15)) for _ in range(n)]


@settings(max_examples=40, deadline=None, derandomize=True)
@given(st.integers(0, 10_000), st.integers(1, 30), st.integers(1, 8))
def test_the_union_is_inside_the_frames_bounded_and_never_shrinks(seed: int, n: int, fold_frames: int) -> None:
    poses = random_poses(seed, n)
    stepwise = SeenArea(CAM, fold_frames=fold_frames)
    batched = SeenArea(CAM, fold_frames=fold_frames)
    previous_m2 = 0.0
    for p in poses:
        assert stepwise.add(p, W, H) and batched.add(p, W, H)
        assert stepwise.area_m2 >= previous_m2 - 1e-6  # adding a frame never loses ground
        previous_m2 = stepwise.area_m2
    assert stepwise.origin == batched.origin == (poses[0].lat, poses[0].lon)
    quads = [quad_m(p, stepwise.origin) for p in poses]  # in the seen area's own plane
    exact = shapely.union_all(quads)
    largest = max(quads, key=lambda q: q.area)
    for area in (stepwise, batched):
        assert area.area_m2 <= sum(q.area for q in quads) + 1e-6
        assert area.area_m2 >= largest.area - SIMPLIFY_TOLERANCE_M * largest.length - 1e-6
        assert shapely.difference(area.geometry_m, exact).area <= 1e-6  # conservative: inside the frames
        assert shapely.difference(exact, area.geometry_m).area <= SIMPLIFY_TOLERANCE_M * exact.length + 1e-6
        # the GeoJSON differs from it only by its 1e-8° grid (< 1 mm)
        seen = local_m(area.geojson(), stepwise.origin)
        assert shapely.symmetric_difference(seen, area.geometry_m).area <= 1e-3 * exact.length
