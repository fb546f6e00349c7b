"""Rolling shutter removed from measured points, with the image motion between frames.

A rolling-shutter sensor exposes its rows one after another: row y of an H-row frame at
t(y) = (y / H − ½) · readout_s from the frame's time (its middle row; the time the frame's
pose is given for). While the vehicle moves, the ground moves across the image at the
image velocity v (pixels per second), so a point read on row y lies v · t(y) from where a
global shutter would have put it at the frame's time, and a tag, a ring and the offsets
between products are stretched or sheared along the motion by v · readout_s / H (3.6 % for
a 30 ms readout at 5 m/s and 6.6 m on a 4K frame).

`deskew_px` undoes that: p − v · t(y_raw), with y_raw the point's row on the sensor. v is
measured from the frames themselves (`image_velocity_px_s`): the median displacement of the
tags two frames share over the time between them. The shutter shifts a tag by nearly the
same amount in both frames (it sits on nearly the same rows), so the displacement is the
ground's motion, whatever the readout.
"""

from __future__ import annotations

from collections.abc import Mapping
from statistics import median

import numpy as np

from scanner.model import Point


def row_times_s(rows_px: np.ndarray, height_px: int, readout_s: float) -> np.ndarray:
    """When each sensor row in `rows_px` was exposed, in seconds from the frame's middle row."""
    return (np.asarray(rows_px, np.float64) / height_px - 0.5) * readout_s


def deskew_px(points_px: np.ndarray, times_s: np.ndarray, velocity_px_s: Point) -> np.ndarray:
    """(N, 2) points seen at `times_s` → where they lay at the frame's time, the image
    moving at `velocity_px_s`."""
    pts = np.asarray(points_px, np.float64).reshape(-1, 2)
    return pts - np.outer(np.asarray(times_s, np.float64), np.asarray(velocity_px_s, np.float64))


def image_velocity_px_s(before: Mapping[str, Point], before_t_s: float, now: Mapping[str, Point],
                        now_t_s: float) -> Point | None:
    """The image's motion in pixels per second from the tags two frames share (id → centre):
    the median displacement over the time between the frames; None without a shared tag or
    a positive interval."""
    dt = now_t_s - before_t_s
    shared = [k for k in now if k in before]
    if not shared or not dt > 0:
        return None
    return (median((now[k][0] - before[k][0]) / dt for k in shared),
            median((now[k][1] - before[k][1]) / dt for k in shared))
