"""WGS84 ↔ local east-north metres: the one geodesy every package uses (pyproj).

Two forms of the same azimuthal equidistant mapping on the WGS84 ellipsoid:

* `LocalFrame` — a frame fixed at a yard's origin, vectorised over arrays (the planner, the
  warehouse, the simulated camera);
* `offset_to_latlon` / `latlon_to_offset` — one point moved from (or measured against) a
  reference that changes call by call, as the drone's own position does (the scanner's
  georeferencing, the simulated vehicle). They solve the geodesic problem directly
  (`pyproj.Geod`), which is what the projection does, in about a microsecond a call and
  without building a projection per reference.

Both give a point at geodesic distance d and azimuth α from the origin the coordinates
(d·sin α, d·cos α): distances from the origin are exact, and across a yard of a few kilometres
scale errors stay below 1e-6, so lengths, areas and footprints in local metres are ground truth.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pyproj
from numpy.typing import ArrayLike

_GEOD = pyproj.Geod(ellps="WGS84")


@dataclass(frozen=True)
class LocalFrame:
    """An immutable local east-north metric frame. Equal origins give equal frames."""

    origin_lat: float
    origin_lon: float
    _fwd: Any = field(init=False, repr=False, compare=False, hash=False)
    _inv: Any = field(init=False, repr=False, compare=False, hash=False)

    def __post_init__(self) -> None:
        if not (-90.0 <= self.origin_lat <= 90.0 and -180.0 <= self.origin_lon <= 180.0):
            raise ValueError(f"origin ({self.origin_lat}, {self.origin_lon}) is not a WGS84 lat/lon")
        crs = pyproj.CRS.from_proj4(
            f"+proj=aeqd +lat_0={self.origin_lat!r} +lon_0={self.origin_lon!r} "
            "+datum=WGS84 +units=m +no_defs"
        )
        wgs84 = pyproj.CRS.from_epsg(4326)
        object.__setattr__(self, "_fwd", pyproj.Transformer.from_crs(wgs84, crs, always_xy=True))
        object.__setattr__(self, "_inv", pyproj.Transformer.from_crs(crs, wgs84, always_xy=True))

    def to_local(self, lon: ArrayLike, lat: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Vectorised (lon, lat) in degrees → (x_m east, y_m north). Scalars give 0-d arrays."""
        x, y = self._fwd.transform(np.asarray(lon, dtype=float), np.asarray(lat, dtype=float))
        return np.asarray(x), np.asarray(y)

    def to_wgs84(self, x_m: ArrayLike, y_m: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Vectorised (x_m, y_m) → (lon, lat) in degrees."""
        lon, lat = self._inv.transform(np.asarray(x_m, dtype=float), np.asarray(y_m, dtype=float))
        return np.asarray(lon), np.asarray(lat)


def offset_to_latlon(lat_deg: float, lon_deg: float, east_m: float, north_m: float) -> tuple[float, float]:
    """(lat, lon) of the point `east_m`, `north_m` from (`lat_deg`, `lon_deg`).

    The same point `LocalFrame(lat_deg, lon_deg).to_wgs84(east_m, north_m)` gives.
    """
    distance_m = math.hypot(east_m, north_m)
    if distance_m == 0.0:
        return lat_deg, lon_deg
    lon, lat, _ = _GEOD.fwd(lon_deg, lat_deg, math.degrees(math.atan2(east_m, north_m)), distance_m)
    return lat, lon


def latlon_to_offset(lat0_deg: float, lon0_deg: float, lat_deg: float, lon_deg: float) -> tuple[float, float]:
    """(east_m, north_m) of (`lat_deg`, `lon_deg`) from (`lat0_deg`, `lon0_deg`); `offset_to_latlon`'s inverse."""
    if lat_deg == lat0_deg and lon_deg == lon0_deg:
        return 0.0, 0.0
    azimuth_deg, _, distance_m = _GEOD.inv(lon0_deg, lat0_deg, lon_deg, lat_deg)
    a = math.radians(azimuth_deg)
    return distance_m * math.sin(a), distance_m * math.cos(a)
