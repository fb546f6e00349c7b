"""Lens distortion removed from measured points: raw pixels → the ideal pinhole's pixels.

The scanner's geometry (`scanner.georef`, the directional relations, the metric layout) is
that of the ideal pinhole `yardcore.camera.CameraModel.pinhole_matrix`: fx = fy, principal
point (W/2, H/2), no distortion. A calibrated camera's measured points are moved into it
with `cv2.undistortPoints(..., P=pinhole K)`, so the same geometry then holds exactly,
whatever the calibration's principal point, fy/fx or distortion. Only points move: decoding,
rings and finder patterns are measured on the raw image.

Points are undistorted, then the geometry that was measured from them is measured again
(`undistort_detections`): a tag's centre from its finder centres, a ring's centre and radius
from its circle.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import replace

import cv2
import numpy as np

from scanner.decode import tag_geometry
from scanner.errors import BadCalibration
from scanner.finders import geometry_from_finders
from scanner.model import Detection, Point, Ring, Tag
from yardcore.camera import CameraModel

# OpenCV's default is a fixed 5 iterations without a convergence test, which leaves ~0.003 px
# at a 4K corner under k1 = −0.1 and more under stronger lenses; iterate to 1e-6 px instead.
UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 50, 1e-6)


def frame_camera(camera: CameraModel, width_px: int, height_px: int) -> CameraModel:
    """`camera` scaled to frames of `width_px` × `height_px`; BadCalibration when they are not
    the calibrated image scaled (another aspect ratio)."""
    try:
        return camera.scaled_to(width_px, height_px)
    except ValueError as exc:
        raise BadCalibration(f"camera calibration: {exc}") from None


def undistort_px(points_px: np.ndarray, camera: CameraModel) -> np.ndarray:
    """(N, 2) raw pixels of a frame from `camera` → where its ideal pinhole would have imaged them.

    `camera` must already be scaled to the frame (`frame_camera`). A pinhole camera returns
    the points unchanged.
    """
    pts = np.asarray(points_px, np.float64).reshape(-1, 2)
    if camera.is_pinhole or len(pts) == 0:
        return pts.copy()
    dist = np.asarray(camera.distortion, np.float64) if camera.distortion else None
    out = cv2.undistortPoints(pts.reshape(-1, 1, 2), camera.camera_matrix(), dist, P=camera.pinhole_matrix(),
                              criteria=UNDISTORT_CRITERIA)
    return out.reshape(-1, 2)


RING_SAMPLES = 16  # points of a ring's circle carried into the ideal image to find its centre and radius


def _point(a: np.ndarray) -> Point:
    return float(a[0]), float(a[1])


def _circle(centre: Point, radius_px: float) -> list[Point]:
    a = np.arange(RING_SAMPLES) * (2 * np.pi / RING_SAMPLES)
    return list(zip((centre[0] + radius_px * np.cos(a)).tolist(), (centre[1] + radius_px * np.sin(a)).tolist()))


def undistort_detections(detections: Sequence[Detection], camera: CameraModel) -> tuple[Detection, ...]:
    """The detections with their geometry moved into `camera`'s ideal pinhole image
    (`remap_detections` with `undistort_px`)."""
    if camera.is_pinhole:
        return tuple(detections)
    return remap_detections(detections, lambda pts: undistort_px(pts, camera))


def remap_detections(detections: Sequence[Detection], move: Callable[[np.ndarray], np.ndarray]
                     ) -> tuple[Detection, ...]:
    """The detections with every measured point moved by `move` ((N, 2) raw pixels → (N, 2)),
    and the geometry measured from those points measured again.

    A tag's centre and side are measured again from its moved finder centres
    (`scanner.finders.geometry_from_finders`), else from its moved corners, with the formulas
    they were measured with: a centre defined as a midpoint of two points must be the
    midpoint of the moved points, not the moved midpoint (the lens bends the diagonal between
    them, by ~0.7 px for a 90 px tag near a 640 px frame's edge under k1 = −0.1). A ring's
    circle is sampled at `RING_SAMPLES` points and moved; its centre and radius are their
    mean and mean distance. The product's position is the ring's centre, else the tag's, as
    Algorithm 2 chose, else (a placeholder where the product's ring beside its tag was seen
    before) that point moved. All points of the frame go through `move` in one call.
    """
    if not detections:
        return tuple(detections)
    pts: list[Point] = []
    for d in detections:
        pts += [*d.tag.corners_px, *(d.tag.finders_px or ())]
        if d.ring is not None:
            pts += _circle(d.ring.center_px, d.ring.radius_px)
        elif d.position_px != d.tag.center_px:
            pts.append(d.position_px)
    out = move(np.array(pts, np.float64))
    result = []
    k = 0
    for d in detections:
        t = d.tag
        modules = max(int(round(t.side_px / t.module_px)), 8)
        corners = tuple(_point(c) for c in out[k:k + 4])
        k += 4
        finders = None
        if t.finders_px is not None:
            finders = tuple(_point(c) for c in out[k:k + 3])
            k += 3
            centre, side = geometry_from_finders(finders, modules)
        else:
            centre, side = tag_geometry(corners)
        tag = Tag(t.id, corners, centre, side, side / modules, finders)  # type: ignore[arg-type]
        ring = None
        if d.ring is not None:
            circle = out[k:k + RING_SAMPLES]
            k += RING_SAMPLES
            c = circle.mean(axis=0)
            ring = Ring(_point(c), float(np.hypot(*(circle - c).T).mean()))
            position = ring.center_px
        elif d.position_px != t.center_px:
            position = _point(out[k])
            k += 1
        else:
            position = centre
        result.append(replace(d, tag=tag, ring=ring, position_px=position))
    return tuple(result)
