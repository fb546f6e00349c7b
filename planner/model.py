"""Immutable values passed between the planner's stages.

Every geometry is in the yard's local metric frame (`yardcore.geodesy.LocalFrame`, x east,
y north, metres) unless a name says `lat`/`lon`. Points are `(x_m, y_m)` tuples.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import shapely
from shapely.geometry import MultiPolygon, Polygon

from yardcore.camera import CameraModel, TagSpec
from yardcore.energy import EnergyModel
from yardcore.geodesy import LocalFrame

XY = tuple[float, float]
Area = Polygon | MultiPolygon
WaypointKind = Literal["transit", "sweep"]
FeatureRole = Literal["yard", "obstacle", "dock", "ignored"]


@dataclass(frozen=True)
class FeatureUse:
    """What the loader took one input feature as (one per feature, in file order).

    `label` places it in the file ("feature 3", "feature 0 part 1", "the geometry");
    `name` is its `properties.name` as given (a string or None: escape it before printing,
    see `planner.geojson_io.describe_feature`); `taken_as` is its use and `detail` says why,
    in plain words ('role "no-fly", clipped to the yard', 'a LineString: ...').
    """

    label: str
    name: str | None
    taken_as: FeatureRole
    detail: str


@dataclass(frozen=True)
class Yard:
    """A yard as loaded from GeoJSON (see `planner.geojson_io`).

    `boundary` is the outer outline with no holes; `obstacles` are the interior rings, the
    `no-fly` features and the polygons without a role that lie within the yard, clipped to
    the boundary; `free_area` is boundary minus obstacles (no safety margin: the planner
    shrinks it by `margin_m` to get the flyable area). `features` says what each input
    feature was taken as (empty for a yard read back from plan.json).
    """

    name: str
    frame: LocalFrame
    boundary: Area
    obstacles: tuple[Polygon, ...]
    free_area: Area
    dock_xy: XY
    dock_given: bool
    features: tuple[FeatureUse, ...] = ()

    @property
    def area_m2(self) -> float:
        return float(self.boundary.area)

    @property
    def free_area_m2(self) -> float:
        return float(self.free_area.area)

    @property
    def dock_lonlat(self) -> tuple[float, float]:
        lon, lat = self.frame.to_wgs84(self.dock_xy[0], self.dock_xy[1])
        return float(lon), float(lat)


@dataclass(frozen=True)
class Battery:
    capacity_wh: float = 77.0
    reserve: float = 0.25

    @property
    def usable_wh(self) -> float:
        """Energy a sortie may spend: capacity × (1 − reserve)."""
        return self.capacity_wh * (1.0 - self.reserve)


@dataclass(frozen=True)
class Swath:
    """One straight sweep segment, oriented along the sweep direction (a → b)."""

    index: int
    a_xy: XY
    b_xy: XY

    @property
    def length_m(self) -> float:
        return float(np.hypot(self.b_xy[0] - self.a_xy[0], self.b_xy[1] - self.a_xy[1]))


@dataclass(frozen=True)
class Waypoint:
    """A horizontal waypoint at the sweep altitude.

    `kind` is "sweep" for the ends (and cut points) of swaths and "transit" otherwise;
    `swath` is the swath index for sweep waypoints and None for transit ones. A leg between
    two consecutive waypoints is a *sweep leg* iff both carry the same swath index and the
    leg lies inside one route (see `Route`). `route_index` is the waypoint's position in the
    plan's full `Route` (None for the dock legs that only a sortie flies).
    """

    x_m: float
    y_m: float
    kind: WaypointKind
    swath: int | None = None
    route_index: int | None = None

    @property
    def xy(self) -> XY:
        return (self.x_m, self.y_m)


@dataclass(frozen=True)
class Route:
    """The ordered sweep: from the first swath's start to the last swath's end.

    Consecutive sweep waypoints of one swath form a sweep leg; anything between two swaths
    is an obstacle-free transit (its intermediate vertices are transit waypoints). Dock legs
    are not part of the route: each sortie adds its own. A route may start mid-swath (a
    remainder after an early return), which is just a route whose first waypoint is a sweep
    point inside a swath.
    """

    waypoints: tuple[Waypoint, ...]

    def __len__(self) -> int:
        return len(self.waypoints)

    @property
    def xy(self) -> np.ndarray:
        return np.array([w.xy for w in self.waypoints], dtype=float).reshape(-1, 2)

    @property
    def length_m(self) -> float:
        xy = self.xy
        return float(np.hypot(*np.diff(xy, axis=0).T).sum()) if len(xy) > 1 else 0.0

    def is_sweep_leg(self, i: int) -> bool:
        """Whether the leg from waypoint i to i+1 flies along a swath."""
        a, b = self.waypoints[i], self.waypoints[i + 1]
        return a.swath is not None and a.swath == b.swath

    def tail(self, route_index: int, start_xy: XY | None = None) -> Route:
        """The unflown remainder from waypoint `route_index` on.

        With `start_xy` (where the vehicle stopped on the leg *into* waypoint `route_index`),
        that point is prepended; it inherits the swath of the leg, so a remainder that starts
        mid-swath resumes exactly there. Waypoints keep their original `route_index`; the
        prepended point has `route_index=None`.
        """
        if not 0 <= route_index < len(self.waypoints):
            raise IndexError(f"route_index {route_index} outside 0..{len(self.waypoints) - 1}")
        rest = self.waypoints[route_index:]
        if start_xy is None:
            return Route(rest)
        nxt = rest[0]
        on_sweep = route_index > 0 and self.is_sweep_leg(route_index - 1)
        first = Waypoint(float(start_xy[0]), float(start_xy[1]),
                         "sweep" if on_sweep else "transit", nxt.swath if on_sweep else None, None)
        return Route((first, *rest))


@dataclass(frozen=True)
class Sortie:
    """One battery's flight: dock → climb → transit → part of the route → transit → land.

    `waypoints` is the horizontal path at altitude and starts and ends above the dock.
    `route_start`/`route_stop` give the slice of the plan's full route it covers
    (`route.waypoints[route_start:route_stop]`).
    """

    index: int
    waypoints: tuple[Waypoint, ...]
    route_start: int
    route_stop: int
    length_m: float
    energy_wh: float
    duration_s: float

    @property
    def xy(self) -> np.ndarray:
        return np.array([w.xy for w in self.waypoints], dtype=float).reshape(-1, 2)


@dataclass(frozen=True)
class Plan:
    """A complete sweep plan: what `plan.json` holds (see `planner.plan_io`)."""

    yard: Yard
    camera: CameraModel
    tag: TagSpec
    energy: EnergyModel
    battery: Battery
    altitude_m: float
    readable_altitude_m: float
    spacing_m: float
    angle_deg: float
    margin_m: float
    overlap_m: float
    speed_m_s: float
    corner_s: float
    swath_count: int
    route: Route
    sorties: tuple[Sortie, ...]
    coverage_ratio: float
    warnings: tuple[str, ...] = field(default_factory=tuple)

    @property
    def footprint_m(self) -> tuple[float, float]:
        """Footprint (across-track width, along-track height) on the stack-top plane, where the tags lie.

        Lane spacing and coverage use this one, not the wider footprint on the ground.
        """
        return self.camera.footprint_m(self.altitude_m - self.tag.height_m)

    @property
    def length_m(self) -> float:
        return float(sum(s.length_m for s in self.sorties))

    @property
    def energy_wh(self) -> float:
        return float(sum(s.energy_wh for s in self.sorties))

    @property
    def duration_s(self) -> float:
        return float(sum(s.duration_s for s in self.sorties))


def area_parts(area: shapely.Geometry) -> list[Polygon]:
    """The polygons of a (Multi)Polygon or GeometryCollection, empty ones dropped."""
    if area.is_empty:
        return []
    if isinstance(area, Polygon):
        return [area]
    return [g for g in getattr(area, "geoms", []) if isinstance(g, Polygon) and not g.is_empty]
