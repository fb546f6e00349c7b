"""Frame-to-frame tag tracking: where the tags of the previous frame should be now.

The per-frame decode (`decode.find_tags`) needs no history: it finds every tag whose local
contrast stands out from the ground in that frame. Tracking adds a second chance for a
tag that was read in the previous frame but whose contrast dropped in this one (glare, a
shadow edge, motion blur): its box is moved by the median motion of the tags read in both
frames and decoded at full resolution. Without a tag read in both frames the motion is
unknown and nothing is predicted (a frame in which nothing decoded gets the whole-frame
pass anyway).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from statistics import median

from scanner.decode import Box
from scanner.model import Point

TRACK_HALF_SIDES = 1.2  # half-width of a predicted box, in tag sides (the symbol, rotated, is 0.71)
TRACK_SLACK_PX = 24.0  # plus this, for the spread of the motion between tags (parallax, rotation)


@dataclass(frozen=True)
class Track:
    """A tag read in one frame: its ID, centre and side (px)."""

    id: str
    center_px: Point
    side_px: float


def frame_motion_px(previous: Sequence[Track], current: Mapping[str, Point]) -> Point | None:
    """Median image motion of the tags read in both frames, or None if there is none."""
    moves = [(current[t.id][0] - t.center_px[0], current[t.id][1] - t.center_px[1])
             for t in previous if t.id in current]
    if not moves:
        return None
    return median(m[0] for m in moves), median(m[1] for m in moves)


def predicted_boxes(previous: Sequence[Track], current: Mapping[str, Point], width_px: int,
                    height_px: int) -> list[tuple[str, Box]]:
    """(ID, box) for each tag of `previous` not read now, moved by the frame motion; boxes
    whose predicted tag centre lies outside the frame are dropped."""
    motion = frame_motion_px(previous, current)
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
