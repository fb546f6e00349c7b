"""The nadir camera: ground sample distance, footprint and the altitude at which tags stay readable.

One pinhole model is shared by the planner (altitude, lane spacing), the scanner (pixel
scale, georeferencing) and the simulator's renderer, so that all three agree on what a
frame covers.

The default lens is a 24 mm-equivalent wide camera as fitted to 4K inspection
quadcopters (e.g. the DJI Mavic 3 Enterprise): horizontal FOV 2·atan(18/24) ≈ 73.7° on a
16:9 sensor read out at 3840×2160.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

DEFAULT_HFOV_DEG = 73.7
MIN_PX_PER_MODULE = 4.0


@dataclass(frozen=True)
class CameraModel:
    """A nadir pinhole camera with square pixels and the principal point at the image centre."""

    hfov_deg: float = DEFAULT_HFOV_DEG
    image_w_px: int = 3840
    image_h_px: int = 2160
    fps: float = 30.0

    def __post_init__(self) -> None:
        if not 1.0 <= self.hfov_deg <= 170.0:
            raise ValueError(f"hfov_deg must lie in [1, 170], got {self.hfov_deg}")
        if self.image_w_px <= 0 or self.image_h_px <= 0:
            raise ValueError("image size must be positive")

    @property
    def focal_px(self) -> float:
        """Focal length in pixels (fx = fy)."""
        return (self.image_w_px / 2.0) / math.tan(math.radians(self.hfov_deg) / 2.0)

    @property
    def vfov_deg(self) -> float:
        return math.degrees(2.0 * math.atan((self.image_h_px / 2.0) / self.focal_px))

    def gsd_m_px(self, distance_m: float) -> float:
        """Ground sample distance (metres per pixel) on a plane `distance_m` below the lens."""
        return distance_m / self.focal_px

    def footprint_m(self, distance_m: float) -> tuple[float, float]:
        """(width, height) in metres of the image on a plane `distance_m` below the lens."""
        gsd = self.gsd_m_px(distance_m)
        return self.image_w_px * gsd, self.image_h_px * gsd

    def distance_for_gsd_m(self, gsd_m_px: float) -> float:
        """The lens-to-plane distance that gives `gsd_m_px` metres per pixel."""
        return gsd_m_px * self.focal_px


@dataclass(frozen=True)
class TagSpec:
    """The QR tags on the product stacks: side, modules across, height of the stack top above ground."""

    size_m: float = 0.20
    modules: int = 25
    height_m: float = 1.5


def readable_altitude_m(
    camera: CameraModel,
    tag_size_m: float,
    tag_modules: int,
    tag_height_m: float,
    min_px_per_module: float = MIN_PX_PER_MODULE,
) -> float:
    """Highest altitude above ground at which a tag on a stack top still shows `min_px_per_module`.

    A tag of `tag_modules` modules across `tag_size_m` metres needs a GSD of at most
    tag_size_m / (tag_modules · min_px_per_module) at its own plane, which lies
    `tag_height_m` above the ground.
    """
    if tag_size_m <= 0 or tag_modules <= 0:
        raise ValueError("tag size and module count must be positive")
    max_gsd = tag_size_m / (tag_modules * min_px_per_module)
    return camera.distance_for_gsd_m(max_gsd) + tag_height_m


def px_per_module(camera: CameraModel, altitude_m: float, tag_size_m: float, tag_modules: int,
                  tag_height_m: float) -> float:
    """Pixels per QR module for a tag on a stack top seen from `altitude_m` above ground."""
    distance_m = altitude_m - tag_height_m
    if distance_m <= 0:
        return math.inf
    return tag_size_m / tag_modules / camera.gsd_m_px(distance_m)
