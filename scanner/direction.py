"""Algorithm 3 (direction between two products) and the north-up rotation before it.

Image axes are x right, y down, so "UP" means a smaller y. With a heading, pixel offsets
are first rotated into a north-up yard frame: x east, y south (still "down" positive), so
that "UP" means north and a boustrophedon sweep no longer flips LEFT and RIGHT on
alternate lanes.
"""

from __future__ import annotations

import math

from scanner.model import Direction, Point

DEFAULT_TAU_PX = 15.0


def classify(dx: float, dy: float, tau: float = DEFAULT_TAU_PX) -> Direction:
    """Algorithm 3 of the paper, verbatim: strict inequalities, so |Δ| = τ falls through.

    (dx, dy) = p2 − p1 in a y-down frame. The answer is where p2 lies relative to p1.
    """
    if abs(dx) < tau and dy < -tau:
        return Direction.UP
    if abs(dx) < tau and dy > tau:
        return Direction.DOWN
    if dx > tau and abs(dy) < tau:
        return Direction.RIGHT
    if dx < -tau and abs(dy) < tau:
        return Direction.LEFT
    if dx > tau and dy < -tau:
        return Direction.UP_RIGHT
    if dx < -tau and dy < -tau:
        return Direction.UP_LEFT
    if dx > tau and dy > tau:
        return Direction.DOWN_RIGHT
    if dx < -tau and dy > tau:
        return Direction.DOWN_LEFT
    return Direction.SAME


def rotate_north_up(dx_px: float, dy_px: float, heading_deg: float) -> Point:
    """Rotate an image-axes offset (x right, y down) into north-up axes (x east, y south).

    The image's top edge points along `heading_deg` (clockwise from north), so image "up"
    is the bearing `heading_deg` and image "right" the bearing `heading_deg + 90`.
    """
    h = math.radians(heading_deg)
    c, s = math.cos(h), math.sin(h)
    east = dx_px * c - dy_px * s
    north = -dx_px * s - dy_px * c
    return east, -north


def image_to_layout(dx_px: float, dy_px: float, heading_deg: float | None) -> Point:
    """An image-axes pixel offset in layout axes (x east/right, y north/up), still in pixels."""
    if heading_deg is None:
        return dx_px, -dy_px
    east, south = rotate_north_up(dx_px, dy_px, heading_deg)
    return east, -south


def layout_to_image(x: float, y: float, heading_deg: float | None) -> Point:
    """Inverse of `image_to_layout`."""
    if heading_deg is None:
        return x, -y
    h = math.radians(heading_deg)
    c, s = math.cos(h), math.sin(h)
    # Inverse rotation of (east, north) = (dx c − dy s, −dx s − dy c).
    return x * c - y * s, -x * s - y * c
