"""Shapely geometries between WGS84 lon/lat and a yard's local metres (`yardcore.geodesy`)."""

from __future__ import annotations

import numpy as np
import shapely

from yardcore.geodesy import LocalFrame


def geometry_to_local(frame: LocalFrame, geom: shapely.Geometry) -> shapely.Geometry:
    """A shapely geometry in lon/lat → the same geometry in `frame`'s metres."""
    return shapely.transform(geom, lambda c: np.column_stack(frame.to_local(c[:, 0], c[:, 1])))


def geometry_to_wgs84(frame: LocalFrame, geom: shapely.Geometry) -> shapely.Geometry:
    """A shapely geometry in `frame`'s metres → the same geometry in lon/lat."""
    return shapely.transform(geom, lambda c: np.column_stack(frame.to_wgs84(c[:, 0], c[:, 1])))
