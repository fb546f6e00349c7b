"""Frame-to-frame tag tracking: where the tags of the previous frame should be now.

The per-frame decode (`decode.find_tags`) needs no history: it finds every tag whose local
contrast stands out from the ground in that frame. Tracking adds a second chance for a
tag that was read in the previous frame but whose contrast dropped in this one (glare, a
shadow edge, motion blur): its box is moved by the median motion of the tags read in both
frames and decoded at full resolution. Without a tag read in both frames the motion is
the one given (the last frame's), else unknown and nothing is predicted (a frame in which
nothing decoded gets the whole-frame pass anyway).

In video the per-frame decode may search one band of the frame in turn (`search_band`),
and the strips along the edges the view moves towards (`entry_strips`), where new tags
come into view: tracking then reads the tags already found everywhere else, and a tag
that appears elsewhere (a forklift puts it down) is found within as many frames as there
are bands. A tag missed in one frame (blur, glare) is then looked for where the motion
carries it for up to that many frames less one (`coasted`), as the band that would find it
again may have just passed.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from statistics import median

from scanner.decode import Box
from scanner.errors import BadParameter
from scanner.model import Point

TRACK_HALF_SIDES = 1.2  # half-width of a predicted box, in tag sides (the symbol, rotated, is 0.71)
TRACK_SLACK_PX = 24.0  # plus this, for the spread of the motion between tags (parallax, rotation)


@dataclass(frozen=True)
class Track:
    """A tag read in one frame: its ID, centre and side (px). `missed` counts the frames since
    it was last read; its centre is then where the frame motion has carried it (`coasted`)."""

    id: str
    center_px: Point
    side_px: float
    missed: int = 0


def frame_motion_px(previous: Sequence[Track], current: Mapping[str, Point]) -> Point | None:
    """Median image motion of the tags read in both frames, or None if there is none."""
    moves = [(current[t.id][0] - t.center_px[0], current[t.id][1] - t.center_px[1])
             for t in previous if t.id in current and t.missed == 0]
    if not moves:
        return None
    return median(m[0] for m in moves), median(m[1] for m in moves)


def predicted_boxes(previous: Sequence[Track], current: Mapping[str, Point], width_px: int,
                    height_px: int, last_motion_px: Point | None = None) -> list[tuple[str, Box]]:
    """(ID, box) for each tag of `previous` not read now, moved by the frame motion (that of
    the tags read in both frames, else `last_motion_px`); boxes whose predicted tag centre
    lies outside the frame are dropped."""
    motion = frame_motion_px(previous, current) or last_motion_px
    if motion is None:
        return []
    out = []
    for t in previous:
        if t.id in current:
            continue
        cx, cy = t.center_px[0] + motion[0], t.center_px[1] + motion[1]
        if not (0 <= cx < width_px and 0 <= cy < height_px):
            continue
        half = TRACK_HALF_SIDES * t.side_px + TRACK_SLACK_PX
        box = (max(0, int(cx - half)), max(0, int(cy - half)),
               min(width_px, int(cx + half) + 1), min(height_px, int(cy + half) + 1))
        if box[2] > box[0] and box[3] > box[1]:
            out.append((t.id, box))
    return out


def coasted(previous: Sequence[Track], read: Sequence[Track], motion_px: Point | None, max_missed: int,
            width_px: int, height_px: int) -> tuple[Track, ...]:
    """The tracks to keep after a frame: the tags `read` in it, and each tag of `previous`
    not read, moved by the frame's `motion_px`, while it has been missed fewer than
    `max_missed` frames and its centre stays in the frame (none without a motion)."""
    ids = {t.id for t in read}
    kept = list(read)
    if motion_px is not None:
        mx, my = motion_px
        for t in previous:
            cx, cy = t.center_px[0] + mx, t.center_px[1] + my
            if t.id not in ids and t.missed + 1 < max_missed and 0 <= cx < width_px and 0 <= cy < height_px:
                kept.append(Track(t.id, (cx, cy), t.side_px, t.missed + 1))
    return tuple(kept)


def entry_strips(motion_px: Point, width_px: int, height_px: int, depth_px: float) -> list[Box]:
    """The strips, `depth_px` deep, along the frame's edges that the image content moves in
    from with `motion_px` (one per axis with at least 1 px of motion), their inner ends on
    multiples of 4 px: where a tag that has just come wholly into view lies."""
    mx, my = motion_px
    out: list[Box] = []
    if abs(mx) >= 1.0:
        d = min(width_px, math.ceil(depth_px / 4) * 4)
        out.append((0, 0, d, height_px) if mx > 0 else (max(0, (width_px - d) // 4 * 4), 0, width_px, height_px))
    if abs(my) >= 1.0:
        d = min(height_px, math.ceil(depth_px / 4) * 4)
        out.append((0, 0, width_px, d) if my > 0 else (0, max(0, (height_px - d) // 4 * 4), width_px, height_px))
    return out


def search_band(index: int, bands: int, width_px: int, height_px: int, overlap_px: float) -> Box:
    """Band `index` (modulo `bands`) of equal strips across the frame's longer side, widened
    by `overlap_px` on both sides, clipped to the frame, its ends on multiples of 4 px (the
    pixels of the frame's 1/2 and 1/4 copies).

    A symbol lies whole in one band or the next when `overlap_px` is at least half its
    extent: if it crosses a border by more than the overlap on one side, it lies within
    the overlap on the other.
    """
    if bands < 1:
        raise BadParameter(f"bands must be ≥ 1, got {bands}")
    long_px = max(width_px, height_px)
    k = index % bands
    lo = max(0, math.floor((k * long_px / bands - overlap_px) / 4) * 4)
    hi = min(long_px, math.ceil(((k + 1) * long_px / bands + overlap_px) / 4) * 4)
    return (lo, 0, hi, height_px) if width_px >= height_px else (0, lo, width_px, hi)
