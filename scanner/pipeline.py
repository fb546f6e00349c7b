"""Per-frame pipeline (Algorithm 1, one iteration): frame + optional pose → `FrameResult`.

grey once → decode (`decode.find_tags`) → validate payloads → rings and Algorithm 2
(`rings.find_ring`) → metric scale from the tag size → Algorithm 3 on neighbouring pairs,
north-up when the heading is known → georeference when the pose and camera allow.
The frame is never copied beyond the grey conversion and one 2× downscale; every region
is a view.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from statistics import median
from typing import Sequence

import cv2
import numpy as np

from planner.camera import CameraModel

from .decode import (DecodeConfig, Decoder, FoundCode, ZxingDecoder, decode_factor, downscaled, find_tags,
                     refine_code, tag_geometry)
from .direction import DEFAULT_TAU_PX, classify, image_to_layout, rotate_north_up
from .errors import BadImage, BadParameter
from .georef import georeference
from .model import (Detection, FrameKind, FrameResult, GeoFix, Pose, Provenance, Rejected, RelationObservation,
                    Tag)
from .payload import DEFAULT_ID_PATTERN, compile_id_pattern, escape_text, validate_payload
from .rings import RingConfig, find_ring

DEFAULT_NEIGHBOURS = 8


@dataclass(frozen=True)
class PipelineConfig:
    """Everything that shapes one frame's processing.

    `tag_size_m` is the physical edge of the QR symbol; it sets the metric scale. `tau_m`
    (needs `tag_size_m`) overrides `tau_px`. `neighbours_k` limits relations to each tag's
    k nearest tags in the frame (0 = all pairs). `camera` enables georeferencing.
    """

    tau_px: float = DEFAULT_TAU_PX
    tau_m: float | None = None
    tag_size_m: float | None = None
    id_pattern: str = DEFAULT_ID_PATTERN
    neighbours_k: int = DEFAULT_NEIGHBOURS
    decode: DecodeConfig = field(default_factory=DecodeConfig)
    rings: RingConfig = field(default_factory=RingConfig)
    camera: CameraModel | None = None

    def __post_init__(self) -> None:
        if not self.tau_px > 0:
            raise BadParameter(f"tau_px must be positive, got {self.tau_px}")
        if self.tau_m is not None and not self.tau_m > 0:
            raise BadParameter(f"tau_m must be positive, got {self.tau_m}")
        if self.tag_size_m is not None and not self.tag_size_m > 0:
            raise BadParameter(f"tag_size_m must be positive, got {self.tag_size_m}")
        if self.tau_m is not None and self.tag_size_m is None:
            raise BadParameter("tau_m needs tag_size_m (the tag size converts metres to pixels)")
        if self.neighbours_k < 0:
            raise BadParameter(f"neighbours_k must be ≥ 0, got {self.neighbours_k}")
        compile_id_pattern(self.id_pattern)


def to_gray(frame: object) -> np.ndarray:
    """The frame as a 2-D uint8 grey image; BGR/BGRA are converted once, grey passes through."""
    if not isinstance(frame, np.ndarray) or frame.size == 0:
        raise BadImage("frame is not a non-empty image array")
    if frame.dtype != np.uint8:
        raise BadImage(f"frame has dtype {frame.dtype}, expected uint8")
    if frame.ndim == 2:
        return frame
    if frame.ndim == 3 and frame.shape[2] == 1:
        return frame[:, :, 0]
    if frame.ndim == 3 and frame.shape[2] == 3:
        return cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
    if frame.ndim == 3 and frame.shape[2] == 4:
        return cv2.cvtColor(frame, cv2.COLOR_BGRA2GRAY)
    raise BadImage(f"frame has shape {frame.shape}, expected HxW, HxWx3 or HxWx4")


def neighbour_pairs(points: np.ndarray, k: int) -> list[tuple[int, int]]:
    """Unordered index pairs (i < j) where j is among i's k nearest or vice versa (k = 0: all)."""
    n = len(points)
    if n < 2:
        return []
    if k == 0 or k >= n - 1:
        return [(i, j) for i in range(n) for j in range(i + 1, n)]
    d = np.hypot(points[:, None, 0] - points[None, :, 0], points[:, None, 1] - points[None, :, 1])
    np.fill_diagonal(d, np.inf)
    nearest = np.argpartition(d, k, axis=1)[:, :k]
    pairs = {(min(i, int(j)), max(i, int(j))) for i in range(n) for j in nearest[i]}
    return sorted(pairs)


def relate(detections: Sequence[Detection], heading_deg: float | None, tau_px: float,
           scale_m_px: float | None, k: int) -> tuple[RelationObservation, ...]:
    """Algorithm 3 on neighbouring pairs, both ways; north-up when `heading_deg` is known."""
    frame: FrameKind = "image" if heading_deg is None else "north-up"
    pts = np.array([d.position_px for d in detections], dtype=np.float64).reshape(-1, 2)
    out = []
    for i, j in neighbour_pairs(pts, k):
        dx, dy = float(pts[j, 0] - pts[i, 0]), float(pts[j, 1] - pts[i, 1])
        cx, cy = (dx, dy) if heading_deg is None else rotate_north_up(dx, dy, heading_deg)
        direction = classify(cx, cy, tau_px)
        lx, ly = image_to_layout(dx, dy, heading_deg)
        off = None if scale_m_px is None else (lx * scale_m_px, ly * scale_m_px)
        back = None if off is None else (-off[0], -off[1])
        a, b = detections[i].id, detections[j].id
        out.append(RelationObservation(a, b, direction, frame, (dx, dy), off))
        out.append(RelationObservation(b, a, direction.opposite, frame, (-dx, -dy), back))
    return tuple(out)


class Pipeline:
    """Holds the decoder and compiled settings; `process_frame` is the per-frame entry point.

    Not thread-safe by itself: give each worker thread its own Pipeline.
    """

    def __init__(self, config: PipelineConfig | None = None, decoder: Decoder | None = None) -> None:
        self.config = config or PipelineConfig()
        self.decoder = decoder or ZxingDecoder()
        self._policy = compile_id_pattern(self.config.id_pattern)
        self.module_px_hint: float | None = None

    def process_frame(self, frame: object, pose: Pose | None = None, frame_index: int = 0,
                      t_s: float | None = None) -> FrameResult:
        """Detect, identify, relate and georeference the tags of one frame.

        `frame` is a uint8 BGR, BGRA or grey array. The smallest module size seen becomes
        the next frame's decode-scale hint (so small tags switch decoding to full resolution).
        """
        t0 = time.perf_counter()
        cfg = self.config
        gray = to_gray(frame)
        h, w = gray.shape[:2]
        factor = decode_factor(w, cfg.decode, self.module_px_hint)
        small = downscaled(gray, factor) if factor > 1 else None
        codes, passes = find_tags(gray, self.decoder, replace(cfg.decode, refine=False), self.module_px_hint, small)
        accepted: list[FoundCode] = []
        rejected: list[Rejected] = []
        for code in codes:
            verdict = validate_payload(code.text, self._policy)
            if isinstance(verdict, Rejected):
                rejected.append(verdict)
            else:
                accepted.append(code)
        accepted, dupes = _drop_duplicates(accepted)
        rejected.extend(dupes)
        pyramid = (small, factor) if small is not None else None
        detections = []
        exact_sides = []
        for code in accepted:
            ring = find_ring(gray, _tag(code), cfg.rings, pyramid)
            if ring is None and cfg.decode.refine:
                code = refine_code(gray, self.decoder, code)  # the tag centre is the position
            tag = _tag(code, gray)
            if not code.pass_name.startswith("downscale") or code.pass_name.endswith("+refine"):
                exact_sides.append(tag.side_px)
            detections.append(Detection(tag, ring, ring.center_px if ring else tag.center_px))
        tags = [d.tag for d in detections]
        # Metric scale from the tag sides measured at full resolution where there are any.
        sides = exact_sides or [t.side_px for t in tags]
        scale = cfg.tag_size_m / median(sides) if cfg.tag_size_m and sides else None
        tau_px = cfg.tau_m / scale if cfg.tau_m is not None and scale else cfg.tau_px
        heading = pose.heading_deg if pose is not None else None
        relations = relate(detections, heading, tau_px, scale, cfg.neighbours_k)
        geo = ()
        if pose is not None and cfg.camera is not None and pose.geodetic:
            fixes = []
            for d in detections:
                ll = georeference(d.position_px, w, h, pose, cfg.camera, scale)
                if ll is not None:
                    fixes.append(GeoFix(d.id, ll[0], ll[1]))
            geo = tuple(fixes)
        prov = Provenance(frame_index, t_s, pose.sortie if pose else None, pose.waypoint if pose else None)
        result = FrameResult(prov, w, h, tuple(detections), tuple(rejected), relations,
                             "image" if heading is None else "north-up", scale, heading, tau_px, geo,
                             (time.perf_counter() - t0) * 1000.0, tuple(passes))
        if result.min_module_px is not None:
            self.module_px_hint = result.min_module_px
        return result


_SUBPIX_CRITERIA = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 20, 0.01)


def _tag(code: FoundCode, gray: np.ndarray | None = None) -> Tag:
    """A Tag from decoder corners; with `gray`, the centre comes from sub-pixel finder corners.

    `cv2.cornerSubPix` on the three finder-pattern corners (window ≈ 0.8 module) puts the
    centre within ~0.1 px, against ~1–2 px for the decoder's integer (or downscaled)
    corners. The side (metric scale) keeps the decoder's corners: the refined ones are
    pulled inwards by the finder pattern's inner edge.
    """
    centre, side = tag_geometry(code.corners_px)
    module = side / code.modules
    if gray is not None and module >= 2.0:
        tl, tr, _, bl = code.corners_px
        pts = np.array([tl, tr, bl], np.float32).reshape(-1, 1, 2)
        win = max(2, int(round(0.8 * module)))
        h, w = gray.shape[:2]
        if pts[:, 0, 0].min() > win + 1 and pts[:, 0, 1].min() > win + 1 and \
                pts[:, 0, 0].max() < w - win - 2 and pts[:, 0, 1].max() < h - win - 2:
            ref = cv2.cornerSubPix(gray, pts.copy(), (win, win), (-1, -1), _SUBPIX_CRITERIA).reshape(-1, 2)
            if np.all(np.hypot(*(ref - pts.reshape(-1, 2)).T) < 0.75 * module):
                centre = (float(ref[1, 0] + ref[2, 0]) / 2.0, float(ref[1, 1] + ref[2, 1]) / 2.0)
    return Tag(code.text, code.corners_px, centre, side, module)


def _drop_duplicates(codes: list[FoundCode]) -> tuple[list[FoundCode], list[Rejected]]:
    """Two tags with one ID in one frame cannot both be the product: keep neither."""
    counts: dict[str, int] = {}
    for c in codes:
        counts[c.text] = counts.get(c.text, 0) + 1
    keep = [c for c in codes if counts[c.text] == 1]
    rejected = [Rejected("duplicate id in one frame", escape_text(t)) for t, c in counts.items() if c > 1]
    return keep, rejected

