"""WGS84 ↔ a local metric frame centred on the yard.

The frame is an azimuthal equidistant projection (pyproj, WGS84 ellipsoid) centred on
`(origin_lat, origin_lon)`: x points east and y north, in metres. Distances from the origin
are exact and, across a yard of a few kilometres, scale errors stay below 1e-6, so every
length, area and footprint computed in this frame is a true ground metric.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pyproj
import shapely
from numpy.typing import ArrayLike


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

    def geometry_to_local(self, geom: shapely.Geometry) -> shapely.Geometry:
        """A shapely geometry in lon/lat → the same geometry in local metres."""
        return shapely.transform(geom, lambda c: np.column_stack(self.to_local(c[:, 0], c[:, 1])))

    def geometry_to_wgs84(self, geom: shapely.Geometry) -> shapely.Geometry:
        """A shapely geometry in local metres → the same geometry in lon/lat."""
        return shapely.transform(geom, lambda c: np.column_stack(self.to_wgs84(c[:, 0], c[:, 1])))
