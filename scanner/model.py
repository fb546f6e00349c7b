"""The scanner's values: frozen dataclasses passed between the pipeline stages.

Pixel coordinates are (x right, y down) in OpenCV's convention: the centre of pixel
(column i, row j) is at (i, j).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum
from typing import Literal

Point = tuple[float, float]
FrameKind = Literal["north-up", "image"]


class Direction(str, Enum):
    """Algorithm 3's nine answers. A relation A→B with direction D means B lies D of A."""

    UP = "UP"
    DOWN = "DOWN"
    LEFT = "LEFT"
    RIGHT = "RIGHT"
    UP_RIGHT = "UP-RIGHT"
    UP_LEFT = "UP-LEFT"
    DOWN_RIGHT = "DOWN-RIGHT"
    DOWN_LEFT = "DOWN-LEFT"
    SAME = "SAME"

    @property
    def opposite(self) -> Direction:
        return _OPPOSITE[self]

    @property
    def bearing_deg(self) -> float | None:
        """Compass-style angle of the direction (UP = 0, RIGHT = 90); None for SAME."""
        return _BEARING[self]


_OPPOSITE = {
    Direction.UP: Direction.DOWN, Direction.DOWN: Direction.UP,
    Direction.LEFT: Direction.RIGHT, Direction.RIGHT: Direction.LEFT,
    Direction.UP_RIGHT: Direction.DOWN_LEFT, Direction.DOWN_LEFT: Direction.UP_RIGHT,
    Direction.UP_LEFT: Direction.DOWN_RIGHT, Direction.DOWN_RIGHT: Direction.UP_LEFT,
    Direction.SAME: Direction.SAME,
}
_BEARING = {
    Direction.UP: 0.0, Direction.UP_RIGHT: 45.0, Direction.RIGHT: 90.0, Direction.DOWN_RIGHT: 135.0,
    Direction.DOWN: 180.0, Direction.DOWN_LEFT: 225.0, Direction.LEFT: 270.0, Direction.UP_LEFT: 315.0,
    Direction.SAME: None,
}


@dataclass(frozen=True)
class Pose:
    """Where the camera was when a frame was taken; every field optional.

    `alt_m` is the height of the lens above the ground, `heading_deg` the compass bearing
    of the image's top edge (clockwise from north), `roll_deg`/`pitch_deg` the attitude
    (right wing down / nose up positive). `sortie` and `waypoint` are mission provenance.
    """

    lat: float | None = None
    lon: float | None = None
    alt_m: float | None = None
    heading_deg: float | None = None
    roll_deg: float | None = None
    pitch_deg: float | None = None
    sortie: int | None = None
    waypoint: int | None = None

    @property
    def geodetic(self) -> bool:
        return self.lat is not None and self.lon is not None and self.heading_deg is not None


@dataclass(frozen=True)
class RawCode:
    """One decoder answer: text and the symbol's corners (TL, TR, BR, BL in symbol orientation).

    `valid` is False when a symbol was located (finder patterns seen) but not decoded.
    """

    text: str
    corners_px: tuple[Point, Point, Point, Point]
    valid: bool = True
    modules: int = 21


@dataclass(frozen=True)
class Tag:
    """A decoded, validated tag at full-frame resolution.

    `finders_px` are the TL, TR and BL finder-pattern centres the centre and side were
    measured from (`scanner.finders`), None when they could not be measured (the centre and
    side then come from the corners).
    """

    id: str
    corners_px: tuple[Point, Point, Point, Point]
    center_px: Point
    side_px: float
    module_px: float
    finders_px: tuple[Point, Point, Point] | None = None


@dataclass(frozen=True)
class Ring:
    center_px: Point
    radius_px: float


@dataclass(frozen=True)
class Detection:
    """A product seen in one frame: its tag, its ring (if any) and its refined position (Algorithm 2)."""

    tag: Tag
    ring: Ring | None
    position_px: Point

    @property
    def id(self) -> str:
        return self.tag.id


@dataclass(frozen=True)
class Rejected:
    """A payload that failed validation; `text` is escaped and truncated, safe to print or store."""

    reason: str
    text: str


@dataclass(frozen=True)
class Provenance:
    """Where and when an observation was made."""

    frame_index: int
    t_s: float | None = None
    sortie: int | None = None
    waypoint: int | None = None

    def sort_key(self) -> tuple:
        """A total order: timed before untimed, then time, frame, sortie, waypoint."""
        return (self.t_s is None, self.t_s or 0.0, self.frame_index,
                -1 if self.sortie is None else self.sortie, -1 if self.waypoint is None else self.waypoint)


@dataclass(frozen=True)
class RelationObservation:
    """Algorithm 3 applied to one ordered pair in one frame.

    `offset_m` is (dx, dy) of `dst` minus `src` in layout axes (x east/right, y north/up),
    None when the frame has no metric scale.
    """

    src: str
    dst: str
    direction: Direction
    frame: FrameKind
    offset_px: Point
    offset_m: Point | None


@dataclass(frozen=True)
class GeoFix:
    """A product's geodetic position estimated from one frame."""

    id: str
    lat: float
    lon: float


@dataclass(frozen=True)
class FrameResult:
    """Everything the pipeline learnt from one frame; the input to `TrustGraph.update`.

    With a calibrated camera (`PipelineConfig.camera` not a plain pinhole) the detections'
    points and lengths are those of the ideal pinhole image, the lens distortion removed
    (`scanner.undistort`); otherwise they are the raw image's.
    """

    provenance: Provenance
    width_px: int
    height_px: int
    detections: tuple[Detection, ...]
    rejected: tuple[Rejected, ...]
    relations: tuple[RelationObservation, ...]
    frame: FrameKind
    scale_m_px: float | None
    heading_deg: float | None
    tau_px: float
    geo: tuple[GeoFix, ...] = ()
    ms: float = 0.0
    decode_passes: tuple[str, ...] = field(default=())

    @property
    def min_module_px(self) -> float | None:
        """Smallest module size seen, a hint for the next frame's decode scale."""
        return min((d.tag.module_px for d in self.detections), default=None)
