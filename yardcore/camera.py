"""The nadir camera: ground sample distance, footprint and the altitude at which tags stay readable.

One pinhole model is shared by the planner (altitude, lane spacing), the scanner (pixel
scale, georeferencing) and the simulator's renderer, so that all three agree on what a
frame covers.

The default lens is a 24 mm-equivalent wide camera as fitted to 4K inspection
quadcopters (e.g. the DJI Mavic 3 Enterprise): horizontal FOV 2·atan(18/24) ≈ 73.7° on a
16:9 sensor read out at 3840×2160.

A calibrated camera (OpenCV's `calibrateCamera` result) keeps the same model and adds what
the calibration measured: the focal lengths fx, fy and the principal point (cx, cy) in pixels,
and the lens distortion coefficients in OpenCV's order (k1, k2, p1, p2[, k3[, k4, k5, k6]]),
which act on normalised image coordinates. Without them the camera is the ideal pinhole
above: fx = fy from the field of view, principal point (W/2, H/2), no distortion. Pixel
coordinates follow OpenCV: the centre of pixel (column i, row j) is at (i, j).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

DEFAULT_HFOV_DEG = 73.7
MIN_PX_PER_MODULE = 4.0
DISTORTION_LENGTHS = (0, 4, 5, 8)  # none; k1 k2 p1 p2; + k3; + k4 k5 k6 (OpenCV's rational model)
# Frames of another size are the same camera scaled when both sides scale alike within this:
# 1920×1088 (a codec's padding to 16 rows) still counts as 1920×1080, a 4:3 crop does not.
SCALE_ASPECT_TOLERANCE = 0.01


@dataclass(frozen=True)
class CameraModel:
    """A nadir camera: by default a pinhole with square pixels and the principal point at the
    image centre; a calibration may set fx, fy, cx, cy and the lens distortion.

    `fx_px` (focal length along x, pixels) overrides the focal length `hfov_deg` gives;
    `fy_px` defaults to fx; `cx_px`, `cy_px` default to (W/2, H/2). `distortion` holds
    OpenCV's coefficients (k1, k2, p1, p2[, k3[, k4, k5, k6]]) on normalised image
    coordinates, as `cv2.projectPoints` applies them; empty means none.
    """

    hfov_deg: float = DEFAULT_HFOV_DEG
    image_w_px: int = 3840
    image_h_px: int = 2160
    fps: float = 30.0
    fx_px: float | None = None
    fy_px: float | None = None
    cx_px: float | None = None
    cy_px: float | None = None
    distortion: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        if not 1.0 <= self.hfov_deg <= 170.0:
            raise ValueError(f"hfov_deg must lie in [1, 170], got {self.hfov_deg}")
        if self.image_w_px <= 0 or self.image_h_px <= 0:
            raise ValueError("image size must be positive")
        for name in ("fx_px", "fy_px"):
            v = getattr(self, name)
            if v is not None and not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a positive number, got {v!r}")
        for name in ("cx_px", "cy_px"):
            v = getattr(self, name)
            if v is not None and not math.isfinite(v):
                raise ValueError(f"{name} must be a finite number, got {v!r}")
        if len(self.distortion) not in DISTORTION_LENGTHS:
            raise ValueError(f"distortion needs 4, 5 or 8 coefficients (k1 k2 p1 p2 [k3 [k4 k5 k6]]), "
                             f"got {len(self.distortion)}")
        if not all(math.isfinite(k) for k in self.distortion):
            raise ValueError(f"distortion coefficients must be finite, got {self.distortion!r}")

    @property
    def focal_px(self) -> float:
        """Focal length in pixels: fx of the calibration, else from `hfov_deg` (fx = fy)."""
        if self.fx_px is not None:
            return float(self.fx_px)
        return (self.image_w_px / 2.0) / math.tan(math.radians(self.hfov_deg) / 2.0)

    @property
    def focal_y_px(self) -> float:
        """Focal length along y in pixels (fy; equals `focal_px` unless calibrated otherwise)."""
        return float(self.fy_px) if self.fy_px is not None else self.focal_px

    @property
    def principal_point_px(self) -> tuple[float, float]:
        """(cx, cy): the calibration's, else the image centre (W/2, H/2)."""
        cx = self.image_w_px / 2.0 if self.cx_px is None else float(self.cx_px)
        cy = self.image_h_px / 2.0 if self.cy_px is None else float(self.cy_px)
        return cx, cy

    @property
    def is_pinhole(self) -> bool:
        """True when the camera is the ideal pinhole: no distortion, fx = fy, principal point (W/2, H/2)."""
        return (not any(self.distortion) and self.focal_y_px == self.focal_px
                and self.principal_point_px == (self.image_w_px / 2.0, self.image_h_px / 2.0))

    def camera_matrix(self) -> np.ndarray:
        """OpenCV's 3×3 camera matrix K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] of this camera."""
        cx, cy = self.principal_point_px
        return np.array([[self.focal_px, 0.0, cx], [0.0, self.focal_y_px, cy], [0.0, 0.0, 1.0]])

    def pinhole_matrix(self) -> np.ndarray:
        """K of the ideal pinhole with this camera's focal length: fx = fy = `focal_px`, centre
        (W/2, H/2). Points undistorted into it can be treated with the plain pinhole geometry."""
        f = self.focal_px
        return np.array([[f, 0.0, self.image_w_px / 2.0], [0.0, f, self.image_h_px / 2.0], [0.0, 0.0, 1.0]])

    def scaled_to(self, width_px: int, height_px: int) -> CameraModel:
        """The same camera delivering `width_px` × `height_px` frames (same field of view).

        Calibrated values scale with the image (a principal point in OpenCV's pixel-centre
        convention maps as (c + ½)·s − ½); the distortion acts on normalised coordinates and
        does not change. Raises ValueError when the two sides do not scale alike (a crop, not
        a scaled frame).
        """
        if (width_px, height_px) == (self.image_w_px, self.image_h_px):
            return self
        if width_px <= 0 or height_px <= 0:
            raise ValueError("image size must be positive")
        sx, sy = width_px / self.image_w_px, height_px / self.image_h_px
        if abs(sx / sy - 1.0) > SCALE_ASPECT_TOLERANCE:
            raise ValueError(f"a {self.image_w_px}×{self.image_h_px} camera cannot give {width_px}×{height_px} "
                             "frames: the sides scale differently (a crop?)")
        return replace(
            self, image_w_px=width_px, image_h_px=height_px,
            fx_px=None if self.fx_px is None else self.fx_px * sx,
            fy_px=None if self.fy_px is None else self.fy_px * sy,
            cx_px=None if self.cx_px is None else (self.cx_px + 0.5) * sx - 0.5,
            cy_px=None if self.cy_px is None else (self.cy_px + 0.5) * sy - 0.5)

    @property
    def vfov_deg(self) -> float:
        return math.degrees(2.0 * math.atan((self.image_h_px / 2.0) / self.focal_y_px))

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
