"""Georeferencing: a pixel in a posed frame to latitude/longitude on the tag's plane.

Camera: the shared pinhole `yardcore.camera.CameraModel`, nadir-mounted, image top towards
the body's nose, principal point (W/2, H/2) in OpenCV pixel coordinates (as `sitl.render`).
Attitude is applied as yaw (heading, clockwise from north), then pitch (nose up), then roll
(right wing down), in north-east-down axes. The plane's distance below the lens comes from the tag's known size
when available (so stack height does not matter), else from the pose altitude.
"""

from __future__ import annotations

import math

import numpy as np

from scanner.model import Point, Pose
from yardcore.camera import CameraModel
from yardcore.geodesy import offset_to_latlon


def focal_px_for(camera: CameraModel, width_px: int) -> float:
    """The focal length in pixels for a frame `width_px` wide (the camera scaled to the frame)."""
    return camera.focal_px * width_px / camera.image_w_px


def _rotation_ned(heading_deg: float, pitch_deg: float, roll_deg: float) -> np.ndarray:
    y, p, r = (math.radians(v) for v in (heading_deg, pitch_deg, roll_deg))
    cz, sz, cy, sy, cx, sx = math.cos(y), math.sin(y), math.cos(p), math.sin(p), math.cos(r), math.sin(r)
    rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    return rz @ ry @ rx


def _unit_plane_m(points_px: np.ndarray, width_px: int, height_px: int, focal_px: float,
                  rotation: np.ndarray) -> np.ndarray:
    """(east, north) where each pixel's ray meets a horizontal plane 1 m below the lens (NaN if never)."""
    rays = np.column_stack([-(points_px[:, 1] - height_px / 2.0) / focal_px,
                            (points_px[:, 0] - width_px / 2.0) / focal_px, np.ones(len(points_px))])
    ned = rays @ rotation.T
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(ned[:, 2] > 1e-6, 1.0 / ned[:, 2], np.nan)
    return np.column_stack([t * ned[:, 1], t * ned[:, 0]])


def tag_plane_offsets_m(points_px: np.ndarray, sides_px: np.ndarray, tag_size_m: float, width_px: int,
                        height_px: int, focal_px: float, heading_deg: float, pitch_deg: float = 0.0,
                        roll_deg: float = 0.0) -> np.ndarray:
    """(N, 2) (east, north) from below the lens of tags seen at `points_px` with apparent `sides_px`.

    A horizontal plane a distance D below the lens is the plane 1 m below scaled by D about
    the lens, so its local magnification at a pixel is m₁(u, v) / D, where m₁ (pixels per
    metre at D = 1) comes from the ray geometry. A tag's apparent side then gives its own
    plane: D = tag_size · m₁ / side, which holds under roll and pitch too (where a tilted
    plane's magnification varies across the image by several per cent). The tag is where
    its ray meets that plane.
    """
    pts = np.asarray(points_px, np.float64).reshape(-1, 2)
    rot = _rotation_ned(heading_deg, pitch_deg, roll_deg)
    base = _unit_plane_m(pts, width_px, height_px, focal_px, rot)
    du = _unit_plane_m(pts + [0.5, 0.0], width_px, height_px, focal_px, rot) - \
        _unit_plane_m(pts - [0.5, 0.0], width_px, height_px, focal_px, rot)
    dv = _unit_plane_m(pts + [0.0, 0.5], width_px, height_px, focal_px, rot) - \
        _unit_plane_m(pts - [0.0, 0.5], width_px, height_px, focal_px, rot)
    area_m2_per_px2 = np.abs(du[:, 0] * dv[:, 1] - du[:, 1] * dv[:, 0])
    with np.errstate(divide="ignore", invalid="ignore"):
        m1_px_per_m = 1.0 / np.sqrt(area_m2_per_px2)
    depth_m = tag_size_m * m1_px_per_m / np.asarray(sides_px, np.float64)
    return base * depth_m[:, None]


def ground_offset_m(u_px: float, v_px: float, width_px: int, height_px: int, focal_px: float,
                    distance_m: float, heading_deg: float, pitch_deg: float = 0.0,
                    roll_deg: float = 0.0) -> tuple[float, float]:
    """(east, north) in metres from the point below the lens to where pixel (u, v) meets the plane."""
    cx, cy = width_px / 2.0, height_px / 2.0  # as the renderer: (W/2, H/2), pixel centres at integers
    # Body axes (forward, right, down): image up is forward, image right is right.
    ray = np.array([-(v_px - cy) / focal_px, (u_px - cx) / focal_px, 1.0])
    ned = _rotation_ned(heading_deg, pitch_deg, roll_deg) @ ray
    if ned[2] <= 1e-6:
        raise ValueError("the pixel's ray does not meet the ground plane")
    t = distance_m / ned[2]
    return float(t * ned[1]), float(t * ned[0])


def georeference(position_px: Point, width_px: int, height_px: int, pose: Pose, camera: CameraModel,
                 scale_m_px: float | None) -> Point | None:
    """(lat, lon) of a product seen at `position_px`, or None if the pose is not enough.

    `scale_m_px` (metres per pixel on the tag plane, from the tag size) gives the plane's
    distance as scale · focal; without it the pose altitude is used.
    """
    if pose.lat is None or pose.lon is None or pose.heading_deg is None:
        return None
    focal = focal_px_for(camera, width_px)
    if scale_m_px is not None:
        distance = scale_m_px * focal
    elif pose.alt_m is not None and pose.alt_m > 0:
        distance = pose.alt_m
    else:
        return None
    try:
        east, north = ground_offset_m(position_px[0], position_px[1], width_px, height_px, focal, distance,
                                      pose.heading_deg, pose.pitch_deg or 0.0, pose.roll_deg or 0.0)
    except ValueError:
        return None
    return offset_to_latlon(pose.lat, pose.lon, east, north)
