"""The area the camera saw during a flight: the union of the processed frames' ground footprints.

A frame's footprint is where its four corner pixels' rays meet a horizontal plane below the
lens (`scanner.georef.ground_offset_m`, the shared pinhole model and attitude convention), by
default the take-off plane at the pose's relative altitude. Corners are the outermost pixel
*centres* (0, 0) … (W − 1, H − 1), so a footprint never reaches past the last imaged pixel;
with a pose fully in front of the plane the footprint is the convex quadrilateral of those four
points (a homography keeps straight lines straight).

`SeenArea` accumulates footprints in a local metric plane (east, north metres from the first
footprint's pose, `yardcore.geodesy.latlon_to_offset`) and hands out WGS84 GeoJSON. The area is
meant to be *conservative*: a warehouse server declares a product missing only where this area
says the camera looked, so it must never contain ground no frame covered. Hence:

* frames are buffered and folded every `FOLD_FRAMES` (one `shapely.union_all` per batch): a
  union per frame with the growing area costs ~3× as much (measured on a 10,000-frame 4K
  sweep: ~270 against ~85 µs a frame, of which ~45 µs are the four corner rays);
* each batch's union is simplified (`SIMPLIFY_TOLERANCE_M`, drops the saw-tooth of near-equal
  frame edges) and then intersected with itself again, so the simplified piece lies inside
  what that batch saw;
* the running area itself is only ever unioned with such pieces, never simplified, so it
  never shrinks as frames are added and never grows beyond the frames;
* the WGS84 coordinates are snapped to a 1e-8° grid (≈ 1.1 mm) with `shapely.set_precision`,
  which keeps the polygons valid; that snapping (in `geojson`, so again for an area restored
  after a restart) is the only place the area can grow, by < 1 mm at its edge.

Not thread-safe: the daemon builds it in the scanner core's one worker thread.
"""

from __future__ import annotations

import logging
import math
from typing import Any, Mapping

import numpy as np
import shapely
from shapely.geometry import mapping, shape
from shapely.geometry.polygon import orient

from scanner.errors import BadTwin
from scanner.georef import focal_px_for, ground_offset_m
from scanner.model import Point, Pose
from yardcore.camera import CameraModel
from yardcore.geodesy import latlon_to_offset, offset_to_latlon

log = logging.getLogger(__name__)

FOLD_FRAMES = 64  # footprints buffered before one union; bounds the buffer at 64 quads
SIMPLIFY_TOLERANCE_M = 0.05  # per batch, then intersected back: the area only loses, by < 5 cm at its edge
GRID_DEG = 1e-8  # GeoJSON coordinate grid, ≈ 1.1 mm of latitude
COORD_DECIMALS = 8

Quad = tuple[Point, Point, Point, Point]
_POLYGONAL = (shapely.GeometryType.POLYGON, shapely.GeometryType.MULTIPOLYGON)


def frame_corners_px(width_px: int, height_px: int) -> Quad:
    """The outermost pixel centres of a `width_px` × `height_px` frame: TL, TR, BR, BL (x right, y down)."""
    return (0.0, 0.0), (width_px - 1.0, 0.0), (width_px - 1.0, height_px - 1.0), (0.0, height_px - 1.0)


def frame_footprint_m(width_px: int, height_px: int, focal_px: float, distance_m: float, heading_deg: float,
                      pitch_deg: float = 0.0, roll_deg: float = 0.0) -> Quad:
    """(east, north) metres from the point below the lens to where each frame corner's ray meets
    a horizontal plane `distance_m` below the lens; corners TL, TR, BR, BL of `frame_corners_px`.

    Raises ValueError (from `ground_offset_m`) if a corner's ray does not meet the plane.
    """
    tl, tr, br, bl = (ground_offset_m(u, v, width_px, height_px, focal_px, distance_m, heading_deg, pitch_deg,
                                      roll_deg) for u, v in frame_corners_px(width_px, height_px))
    return tl, tr, br, bl


def footprint_latlon(pose: Pose, width_px: int, height_px: int, camera: CameraModel,
                     plane_height_m: float = 0.0) -> Quad | None:
    """The frame's footprint corners as (lat, lon), TL, TR, BR, BL; None if the pose cannot give one.

    Needs lat, lon, heading and an altitude above `plane_height_m` (metres above the take-off
    point; pitch and roll default to level). None too when a corner's ray misses the plane
    (tilted towards the horizon): half a footprint would claim less than the frame saw, but a
    frame that looks that far out is no evidence that products near the horizon are absent.
    """
    if pose.lat is None or pose.lon is None or pose.heading_deg is None or pose.alt_m is None:
        return None
    values = (pose.lat, pose.lon, pose.heading_deg, pose.alt_m, pose.pitch_deg or 0.0, pose.roll_deg or 0.0)
    if not all(math.isfinite(v) for v in values):
        return None
    distance_m = pose.alt_m - plane_height_m
    if not distance_m > 0:
        return None
    focal = focal_px_for(camera, width_px)
    try:
        offsets = frame_footprint_m(width_px, height_px, focal, distance_m, pose.heading_deg,
                                    pose.pitch_deg or 0.0, pose.roll_deg or 0.0)
    except ValueError:
        return None
    tl, tr, br, bl = (offset_to_latlon(pose.lat, pose.lon, e, n) for e, n in offsets)
    return tl, tr, br, bl


def _polygonal(geom: shapely.Geometry) -> shapely.Geometry:
    """The polygonal part of `geom` (an overlay may add lines or points where boundaries touch)."""
    if shapely.get_type_id(geom) in _POLYGONAL:
        return geom
    parts = [g for g in shapely.get_parts(geom) if shapely.get_type_id(g) in _POLYGONAL]
    return shapely.union_all(parts) if parts else shapely.Polygon()


def _inner_simplified(geom: shapely.Geometry, tolerance_m: float) -> shapely.Geometry:
    """`geom` simplified and cut back to `geom`: fewer vertices, and a subset of `geom`."""
    simple = shapely.simplify(geom, tolerance_m, preserve_topology=True)
    return _polygonal(shapely.intersection(simple, geom))


def _json_lists(value: Any) -> Any:
    """`mapping`'s nested tuples as lists (so a twin equals its own JSON round trip), degrees rounded."""
    if isinstance(value, Mapping):
        return {k: _json_lists(v) for k, v in value.items()}
    if isinstance(value, (tuple, list)):
        return [_json_lists(v) for v in value]
    if isinstance(value, float):
        return round(value, COORD_DECIMALS)
    return value


class SeenArea:
    """The union of frame footprints, in metres east/north of `origin`, with WGS84 GeoJSON out.

    `camera` is the pipeline's camera model (None: no frame gives a footprint, and only an area
    restored with `from_evidence` is kept). `plane_height_m` is the plane the footprints are
    projected on, in metres above the take-off point (0: the take-off plane).
    """

    def __init__(self, camera: CameraModel | None, *, plane_height_m: float = 0.0,
                 fold_frames: int = FOLD_FRAMES, tolerance_m: float = SIMPLIFY_TOLERANCE_M) -> None:
        if fold_frames < 1:
            raise ValueError(f"fold_frames must be ≥ 1, got {fold_frames}")
        if tolerance_m < 0:
            raise ValueError(f"tolerance_m must be ≥ 0, got {tolerance_m}")
        self.camera = camera
        self.plane_height_m = plane_height_m
        self.fold_frames = fold_frames
        self.tolerance_m = tolerance_m
        self.frames_added = 0  # frames that contributed a footprint (this session)
        self._origin: Point | None = None  # (lat, lon) of the local plane's (0, 0)
        self._area: shapely.Geometry = shapely.Polygon()
        self._pending: list[Quad] = []

    @property
    def origin(self) -> Point | None:
        """(lat, lon) of the local metric plane's origin: the first footprint's pose (or restored vertex)."""
        return self._origin

    def add(self, pose: Pose | None, width_px: int, height_px: int) -> bool:
        """Add a processed frame's footprint; False (nothing added) if its pose cannot give one."""
        if pose is None or self.camera is None:
            return False
        corners = footprint_latlon(pose, width_px, height_px, self.camera, self.plane_height_m)
        if corners is None:
            return False
        if self._origin is None:
            assert pose.lat is not None and pose.lon is not None
            self._origin = (pose.lat, pose.lon)
        lat0, lon0 = self._origin
        tl, tr, br, bl = (latlon_to_offset(lat0, lon0, lat, lon) for lat, lon in corners)
        self._pending.append((tl, tr, br, bl))
        self.frames_added += 1
        if len(self._pending) >= self.fold_frames:
            self._fold()
        return True

    def _fold(self) -> None:
        """Union the buffered footprints (simplified from inside) into the running area."""
        if not self._pending:
            return
        quads = shapely.polygons(np.asarray(self._pending, dtype=np.float64))
        self._pending.clear()
        piece = _inner_simplified(shapely.union_all(quads), self.tolerance_m)
        self._area = _polygonal(shapely.union(self._area, piece))

    @property
    def geometry_m(self) -> shapely.Geometry:
        """The area as a (Multi)Polygon in metres east/north of `origin` (folds pending frames first)."""
        self._fold()
        return self._area

    @property
    def area_m2(self) -> float:
        """The area in square metres on the local plane (folds pending frames first)."""
        return float(self.geometry_m.area)

    def geojson(self) -> dict[str, Any] | None:
        """The area as a GeoJSON Polygon or MultiPolygon in WGS84 (lon, lat), None if empty.

        Coordinates are snapped to `GRID_DEG` (valid after snapping) and rings follow RFC 7946
        (exterior counter-clockwise, holes clockwise).
        """
        geom = self.geometry_m
        if geom.is_empty or self._origin is None:
            return None
        lat0, lon0 = self._origin

        def to_lonlat(coords_m: np.ndarray) -> np.ndarray:
            out = np.empty_like(coords_m)
            for i, (east_m, north_m) in enumerate(coords_m.tolist()):
                lat, lon = offset_to_latlon(lat0, lon0, east_m, north_m)
                out[i] = lon, lat
            return out

        lonlat = _polygonal(shapely.set_precision(shapely.transform(geom, to_lonlat), GRID_DEG))
        if lonlat.is_empty:
            return None
        polygons = [orient(p, 1.0) for p in shapely.get_parts(lonlat)]
        oriented = polygons[0] if len(polygons) == 1 else shapely.MultiPolygon(polygons)
        return _json_lists(mapping(oriented))

    def to_evidence(self) -> dict[str, Any] | None:
        """What the twin keeps to continue the area after a restart: the GeoJSON of `geojson`."""
        return self.geojson()

    @classmethod
    def from_evidence(cls, geometry: Mapping[str, Any] | None, camera: CameraModel | None,
                      **options: Any) -> SeenArea:
        """A `SeenArea` that continues a twin's ``seen_area`` (None: a fresh one).

        The local plane's origin is the geometry's first vertex. `options` as for the constructor.
        Raises BadTwin if `geometry` is not a GeoJSON Polygon or MultiPolygon.
        """
        area = cls(camera, **options)
        if geometry is None:
            return area
        try:
            lonlat = shape(geometry)
        except (shapely.errors.ShapelyError, ValueError, TypeError, KeyError, AttributeError, IndexError) as exc:
            raise BadTwin(f"the twin's seen_area is not GeoJSON: {exc}") from None
        if shapely.get_type_id(lonlat) not in _POLYGONAL:
            raise BadTwin(f"the twin's seen_area is a {lonlat.geom_type}, not a Polygon or MultiPolygon")
        if lonlat.is_empty:
            return area
        if not lonlat.is_valid:  # not ours, or edited: repair (never grows the covered region)
            log.warning("the twin's seen_area is not a valid polygon (%s): repaired",
                        shapely.is_valid_reason(lonlat))
            lonlat = _polygonal(shapely.make_valid(lonlat))
            if lonlat.is_empty:
                return area
        lon0, lat0 = shapely.get_coordinates(lonlat)[0].tolist()
        area._origin = (lat0, lon0)

        def to_metres(coords_deg: np.ndarray) -> np.ndarray:
            out = np.empty_like(coords_deg)
            for i, (lon, lat) in enumerate(coords_deg.tolist()):
                out[i] = latlon_to_offset(lat0, lon0, lat, lon)
            return out

        area._area = _polygonal(shapely.transform(lonlat, to_metres))
        return area
