"""Per-frame pipeline (Algorithm 1, one iteration): frame + optional pose → `FrameResult`.

grey once → decode (`decode.find_tags`) → validate payloads → sub-pixel tag corners →
rings around or beside each tag (`rings.frame_rings`) and Algorithm 2 across the frame
(`rings.associate`, one ring per tag) → with a calibrated camera, every measured point moved
into the ideal pinhole image (`undistort`), and with a rolling shutter to where it lay at the
frame's time (`shutter`) → each tag's own plane from its apparent size
(`georef.tag_plane_offsets_m`) → Algorithm 3 on neighbouring pairs, north-up when the
heading is known, with metric offsets → georeference when the pose and camera allow.
The frame is never copied beyond the grey conversion and two small copies (1/2 and 1/4
scale, ~2.6 MB for 4K); every region is a view.

A `Pipeline` keeps across frames: the smallest module size of the last frame with tags (it
picks the decode scale), a running estimate of ring radius over tag side for rings printed
around tags (those tags then take their apparent size from the ring), where each product's
ring beside its tag lies relative to the tag (a frame that sees the tag but not that ring,
say at the image edge, places the product there: Algorithm 2's "synthetic placeholder
position", in place of the QR centre a third of a metre away), which products showed no
ring in full view (they are not searched beside any more), the last frame's tags
(`tracking`: a tag read there but not found now by the per-frame decode is looked for where
the frame motion puts it; banded, also the tags missed for a few frames, the last motion
and the next band), and for a rolling shutter the last frame's tag centres and image
velocity.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from statistics import median
from typing import Callable, Sequence

import cv2
import numpy as np

from scanner.decode import (
    Box,
    DecodeConfig,
    Decoder,
    FoundCode,
    ZxingDecoder,
    decode_boxes,
    decode_candidate_boxes,
    decode_factor,
    downscaled,
    factor_ok,
    find_tags,
    find_tags_in,
    refine_code,
    tag_geometry,
    uses_candidates,
)
from scanner.direction import DEFAULT_TAU_PX, classify, rotate_north_up
from scanner.errors import BadImage, BadParameter
from scanner.finders import finder_centres, geometry_from_finders
from scanner.georef import focal_px_for, georeference, tag_plane_offsets_m
from scanner.model import (
    Detection,
    FrameKind,
    FrameResult,
    GeoFix,
    Point,
    Pose,
    Provenance,
    Rejected,
    RelationObservation,
    Ring,
    Tag,
)
from scanner.payload import DEFAULT_ID_PATTERN, compile_id_pattern, escape_text, validate_payload
from scanner.rings import (
    RingConfig,
    associate,
    concentric,
    frame_rings,
    offset_position,
    ring_may_be_out_of_view,
    ring_offset_sides,
)
from scanner.shutter import deskew_px, image_velocity_px_s, row_times_s
from scanner.tracking import Track, coasted, entry_strips, frame_motion_px, predicted_boxes, search_band
from scanner.undistort import frame_camera, remap_detections, undistort_detections, undistort_px
from yardcore.camera import CameraModel
from yardcore.geodesy import offset_to_latlon

DEFAULT_NEIGHBOURS = 8
RING_RATIO_GAIN = 0.05  # running-mean gain of the ring-radius/tag-side estimate
RING_SIDE_TOLERANCE = 0.05  # a ring-derived side further than this from the measured one is ignored
# How much further than the furthest ring seen beside its tag another product's unseen ring may lie.
RING_REACH_MARGIN = 1.25
# Sightings of a ring beside its tag before its offset stands for it: one false circle must
# not move a product for the rest of the flight.
MIN_RING_SIGHTINGS = 2
# Sightings with the whole search area in view and no ring at all after which a product is
# taken to have none beside its tag: the search beside it (~2–4 ms a tag) is not run again.
NO_RING_SIGHTINGS = 3
# The rolling-shutter correction measures the image velocity against a frame at most this
# old, and reuses the last one measured for as long (for a frame whose tags the last frame
# did not see): beyond it the vehicle may have turned.
MAX_VELOCITY_AGE_S = 0.5
# A band's overlap with the next, beyond the largest tag side tracked: a symbol's extent
# (its side, rotated: up to 1.41 sides) and quiet zone, halved, fit within it.
BAND_SLACK_PX = 16


@dataclass(frozen=True)
class PipelineConfig:
    """Everything that shapes one frame's processing.

    `tag_size_m` is the physical edge of the QR symbol; it sets the metric scale, and with
    it ring markers of the paper's metric size are looked for beside the tags. `tau_m`
    (needs `tag_size_m`) overrides `tau_px`. `neighbours_k` limits relations to each tag's
    k nearest tags in the frame (0 = all pairs). `camera` enables georeferencing; a camera
    with a calibration (`CameraModel.is_pinhole` False: distortion, principal point or fy/fx
    of its own) also has every measured point undistorted before any geometry. `readout_s`
    is a rolling shutter's readout time (first row to last; 0: a global shutter): with frame
    times, every measured point is moved to where it lay at the frame's time. With
    `scan_bands` > 1 (video, with `decode.track`) each frame is decoded in full in one of
    that many bands across its longer side in turn and along the edges the view moves
    towards, and tracking reads the tags found before everywhere else (`_search_regions`).
    """

    tau_px: float = DEFAULT_TAU_PX
    tau_m: float | None = None
    tag_size_m: float | None = None
    id_pattern: str = DEFAULT_ID_PATTERN
    neighbours_k: int = DEFAULT_NEIGHBOURS
    decode: DecodeConfig = field(default_factory=DecodeConfig)
    rings: RingConfig = field(default_factory=RingConfig)
    camera: CameraModel | None = None
    readout_s: float = 0.0
    scan_bands: int = 1

    def __post_init__(self) -> None:
        if not (isinstance(self.scan_bands, int) and not isinstance(self.scan_bands, bool) and self.scan_bands >= 1):
            raise BadParameter(f"scan bands must be a whole number ≥ 1, got {self.scan_bands!r}")
        if not (math.isfinite(self.readout_s) and 0 <= self.readout_s < 1):
            raise BadParameter(f"rolling shutter readout must be 0 to 1000 ms, got {self.readout_s * 1000:g} ms")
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
           ground_m: np.ndarray | None, k: int, scale_m_px: float | None = None) -> tuple[RelationObservation, ...]:
    """Algorithm 3 on neighbouring pairs, both ways; north-up when `heading_deg` is known.

    With metric positions (`ground_m`, from `ground_positions`) and the frame's scale, Δ is
    the metric offset expressed in pixels at that scale (x east, y south): free of the
    parallax between stacks of different heights, which in raw pixel offsets reaches tens
    of pixels at the image edges. Without them, Δ is the pixel offset, rotated north-up.
    A pair's `offset_m` is the difference of the metric positions (None without them).
    """
    frame: FrameKind = "image" if heading_deg is None else "north-up"
    pts = np.array([d.position_px for d in detections], dtype=np.float64).reshape(-1, 2)
    # Plain floats: per-pair numpy indexing costs more than the arithmetic.
    xy = pts.tolist()
    metric = ground_m.tolist() if ground_m is not None else None
    finite = np.isfinite(ground_m).all(axis=1).tolist() if ground_m is not None else None
    out = []
    for i, j in neighbour_pairs(pts, k):
        dx, dy = xy[j][0] - xy[i][0], xy[j][1] - xy[i][1]
        off = back = None
        if metric is not None and finite is not None and finite[i] and finite[j]:
            ox, oy = metric[j][0] - metric[i][0], metric[j][1] - metric[i][1]
            off, back = (ox, oy), (-ox, -oy)
        if off is not None and scale_m_px:
            cx, cy = off[0] / scale_m_px, -off[1] / scale_m_px
        else:
            cx, cy = (dx, dy) if heading_deg is None else rotate_north_up(dx, dy, heading_deg)
        direction = classify(cx, cy, tau_px)
        a, b = detections[i].id, detections[j].id
        out.append(RelationObservation(a, b, direction, frame, (dx, dy), off))
        out.append(RelationObservation(b, a, direction.opposite, frame, (-dx, -dy), back))
    return tuple(out)


def apparent_sides(detections: Sequence[Detection], ring_per_side: float | None,
                   rings: RingConfig = RingConfig()) -> np.ndarray:
    """Each tag's apparent side in px: measured, or for a tag with a ring around it
    `ring radius / ring_per_side`.

    A refined ring radius is ~10× more precise than a measured tag side (0.1 % against
    ~1–3 % under blur or compression); all rings printed around tags share one size, so the
    ratio of ring radius to tag side is one number, estimated from the data (`Pipeline`).
    A marker beside its tag has a size of its own (the paper's 7–15 cm), so it sets no side.
    """
    sides = []
    for d in detections:
        side = d.tag.side_px
        if d.ring is not None and ring_per_side and concentric(d.tag, d.ring, rings):
            from_ring = d.ring.radius_px / ring_per_side
            if abs(from_ring - side) < RING_SIDE_TOLERANCE * side:  # else: not this yard's ring size
                side = from_ring
        sides.append(side)
    return np.array(sides, np.float64)


def ground_positions(detections: Sequence[Detection], width_px: int, height_px: int, tag_size_m: float,
                     camera: CameraModel, pose: Pose | None, sides_px: np.ndarray | None = None) -> np.ndarray:
    """Each product's position on its own tag plane relative to the point below the lens, (N, 2) metres.

    Each tag's own plane comes from its apparent side (`georef.tag_plane_offsets_m`), so
    stacks of different heights keep their true spacing (one frame-wide scale would shrink
    or stretch offsets between a high and a low stack). Axes: east/north with a heading,
    else image right/up. NaN where a ray misses its plane.
    """
    focal = focal_px_for(camera, width_px)
    pts = np.array([d.position_px for d in detections], np.float64).reshape(-1, 2)
    sides = sides_px if sides_px is not None else np.array([d.tag.side_px for d in detections], np.float64)
    heading = pose.heading_deg if pose is not None and pose.heading_deg is not None else 0.0
    pitch = (pose.pitch_deg or 0.0) if pose is not None else 0.0
    roll = (pose.roll_deg or 0.0) if pose is not None else 0.0
    return tag_plane_offsets_m(pts, sides, tag_size_m, width_px, height_px, focal, heading, pitch, roll)


class Pipeline:
    """Holds the decoder and compiled settings; `process_frame` is the per-frame entry point.

    Not thread-safe by itself: give each worker thread its own Pipeline.
    """

    def __init__(self, config: PipelineConfig | None = None, decoder: Decoder | None = None) -> None:
        self.config = config or PipelineConfig()
        self.decoder = decoder or ZxingDecoder()
        self._policy = compile_id_pattern(self.config.id_pattern)
        self.module_px_hint: float | None = None
        self.ring_per_side: float | None = None  # running estimate of ring radius / tag side
        # Per product, the mean offset of its ring beside the tag (tag sides, the symbol's
        # axes) and the sightings it averages: a few dozen bytes per product of a yard.
        self.ring_offsets: dict[str, tuple[float, float, int]] = {}
        self.furthest_ring_sides = 0.0  # the largest of those offsets
        self.ringless: dict[str, int] = {}  # per product, sightings in full view without a ring
        self.tracks: tuple[Track, ...] = ()  # the tags of the last frame (`tracking`)
        self._frame_cameras: dict[tuple[int, int], CameraModel] = {}
        # The rolling-shutter correction's memory: the last frame's tag centres (pinhole image)
        # with its time, and the last image velocity measured.
        self._last_centres: tuple[float, dict[str, Point]] | None = None
        self._last_velocity: tuple[float, Point] | None = None
        # The image motion of the tags between the last two frames, and the next band to search.
        self._motion_px: Point | None = None
        self._band_index = 0

    def process_frame(self, frame: object, pose: Pose | None = None, frame_index: int = 0,
                      t_s: float | None = None) -> FrameResult:
        """Detect, identify, relate and georeference the tags of one frame.

        `frame` is a uint8 BGR, BGRA or grey array. The smallest module size seen becomes
        the next frame's decode-scale hint (so small tags switch decoding to full resolution).
        A tag whose position this frame cannot tell (`_placed`) is among the detections but
        in no relation and no geodetic fix.
        """
        t0 = time.perf_counter()
        cfg = self.config
        gray = to_gray(frame)
        h, w = gray.shape[:2]
        quarter = None
        if uses_candidates(w, cfg.decode):
            # One 2× and one 4× area-averaged copy (~1 ms on 4K): the candidate map and
            # the ring search's pyramid levels.
            factor = 2.0
            small = downscaled(gray, 2)
            quarter = downscaled(small, 2)
        else:
            factor = decode_factor(w, cfg.decode, self.module_px_hint)
            small = downscaled(gray, factor) if factor > 1 else None
        regions = self._search_regions(w, h)
        whole = replace(cfg.decode, refine=False)
        if regions is None:
            codes, passes = find_tags(gray, self.decoder, whole, self.module_px_hint, small, quarter)
        else:
            # A band without tags is common: only a frame where neither the regions nor tracking
            # read anything gets the whole-frame passes.
            codes, passes = find_tags_in(gray, self.decoder, regions, replace(whole, full_res_if_empty=False),
                                         self.module_px_hint, small, quarter)
            passes = ["band", *passes]
        if cfg.decode.track and self.tracks:
            codes, passes = self._tracked(gray, codes, passes, small)
        if regions is not None and not codes:
            codes, more = find_tags(gray, self.decoder, whole, self.module_px_hint, small, quarter)
            passes += more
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
        pyramid = [(small, 2)] if small is not None and factor == 2 else []
        if quarter is not None:
            pyramid.append((quarter, 4))
        measured = [_tag(code, gray) for code in accepted]
        tags_in = [tag for tag, _ in measured]
        found = frame_rings(gray, tags_in, cfg.rings, [self._beside_scale(t) for t in tags_in], pyramid,
                            [self._expected_ring(t) for t in tags_in])
        rings = associate(tags_in, found, cfg.rings.threshold_sides)
        detections = []
        for code, (tag, exact), ring in zip(accepted, measured, rings):
            if ring is None and not exact and cfg.decode.refine and code.pass_name.startswith("downscale"):
                # The tag centre is the position and sub-pixel corners failed: decode again
                # at full resolution for its corners.
                again = refine_code(gray, self.decoder, code)
                if again is not code:
                    tag, _ = _tag(again, gray)
            detections.append(Detection(tag, ring, self._position(tag, ring)))
        raw = detections
        # Geometry from here on is the ideal pinhole's at the frame's time (lens and rolling
        # shutter removed); decoding, tracking and the memory of rings beside tags keep the raw image.
        detections = list(self._to_pinhole(raw, w, h, t_s))
        tags = [d.tag for d in detections]
        scale = cfg.tag_size_m / median(t.side_px for t in tags) if cfg.tag_size_m and tags else None
        tau_px = cfg.tau_m / scale if cfg.tau_m is not None and scale else cfg.tau_px
        heading = pose.heading_deg if pose is not None else None
        ground = None
        ratios = [d.ring.radius_px / d.tag.side_px for d in detections
                  if d.ring is not None and concentric(d.tag, d.ring, cfg.rings)]
        if ratios:
            frame_ratio = float(median(ratios))
            prior = self.ring_per_side
            self.ring_per_side = frame_ratio if prior is None else prior + RING_RATIO_GAIN * (frame_ratio - prior)
        self._remember_ring_offsets(raw)
        self._remember_ringless(raw, w, h)
        placed = [d for d, r in zip(detections, raw) if self._placed(r, w, h)]
        if cfg.tag_size_m and placed:
            sides = apparent_sides(placed, self.ring_per_side, cfg.rings)
            ground = ground_positions(placed, w, h, cfg.tag_size_m, cfg.camera or CameraModel(), pose, sides)
        relations = relate(placed, heading, tau_px, ground, cfg.neighbours_k, scale)
        geo: tuple[GeoFix, ...] = ()
        if pose is not None and cfg.camera is not None and pose.geodetic:
            if ground is None:  # no tag size: the pose altitude sets the plane
                fixes = [(d.id, georeference(d.position_px, w, h, pose, cfg.camera, None)) for d in placed]
            else:
                assert pose.lat is not None and pose.lon is not None
                fixes = [(d.id, offset_to_latlon(pose.lat, pose.lon, float(e), float(n)))
                         for d, (e, n) in zip(placed, ground) if math.isfinite(e) and math.isfinite(n)]
            geo = tuple(GeoFix(pid, ll[0], ll[1]) for pid, ll in fixes if ll is not None)
        prov = Provenance(frame_index, t_s, pose.sortie if pose else None, pose.waypoint if pose else None)
        result = FrameResult(prov, w, h, tuple(detections), tuple(rejected), relations,
                             "image" if heading is None else "north-up", scale, heading, tau_px, geo,
                             (time.perf_counter() - t0) * 1000.0, tuple(passes))
        # The decode hint and the tracks describe the raw image, where the decoder looks.
        min_module_px = min((d.tag.module_px for d in raw), default=None)
        if min_module_px is not None:
            self.module_px_hint = min_module_px
        self._motion_px = frame_motion_px(self.tracks, {d.id: d.tag.center_px for d in raw})
        read = tuple(Track(d.id, d.tag.center_px, d.tag.side_px) for d in raw)
        self.tracks = coasted(self.tracks, read, self._motion_px, cfg.scan_bands, w, h)  # one band: none coast
        return result

    def _search_regions(self, width_px: int, height_px: int) -> list[Box] | None:
        """The parts of this frame to decode in full, or None for all of it: with `scan_bands`
        > 1, while the last frame had tags and their motion since the frame before is known
        (tracking reads them where that motion puts them), one band in turn and the strips
        where new tags come into view; else the whole frame, and the bands start again."""
        cfg = self.config
        if cfg.scan_bands <= 1 or not cfg.decode.track or not self.tracks or self._motion_px is None:
            self._band_index = 0
            return None
        side_px = max(t.side_px for t in self.tracks)
        band = search_band(self._band_index, cfg.scan_bands, width_px, height_px, side_px + BAND_SLACK_PX)
        self._band_index += 1
        # A tag just wholly in view lies within its extent (≤ 1.41 sides) plus one frame's motion
        depth_px = max(abs(v) for v in self._motion_px) + 1.5 * side_px + BAND_SLACK_PX
        return [band, *entry_strips(self._motion_px, width_px, height_px, depth_px)]

    def _to_pinhole(self, raw: Sequence[Detection], width_px: int, height_px: int,
                    t_s: float | None) -> tuple[Detection, ...]:
        """`raw` moved into the ideal pinhole image (with a calibrated camera) and, with a
        rolling shutter (`readout_s`) and a frame time, to where each point lay at the
        frame's time (`scanner.shutter`), each tag by its own image velocity."""
        cfg = self.config
        lens = self._frame_camera(width_px, height_px) if cfg.camera is not None and not cfg.camera.is_pinhole else None

        def lens_px(pts: np.ndarray) -> np.ndarray:
            return undistort_px(pts, lens) if lens is not None else np.asarray(pts, np.float64).reshape(-1, 2)

        velocities = self._image_velocities(raw, lens_px, t_s) if cfg.readout_s > 0 else {}
        if not velocities:
            return undistort_detections(raw, lens) if lens is not None else tuple(raw)
        out = []
        for d in raw:
            v = velocities.get(d.id)
            if v is None:
                out.extend(undistort_detections([d], lens) if lens is not None else [d])
                continue
            out.extend(remap_detections([d], lambda pts, v=v: deskew_px(
                lens_px(pts), row_times_s(pts[:, 1], height_px, cfg.readout_s), v)))
        return tuple(out)

    def _image_velocities(self, raw: Sequence[Detection], lens_px: Callable[[np.ndarray], np.ndarray],
                          t_s: float | None) -> dict[str, Point]:
        """Per product, the image velocity (px/s, pinhole image) its tag moved at since the
        last frame with tags: its own displacement if that frame saw it, else the median of
        this frame's shared tags, else the last median measured within `MAX_VELOCITY_AGE_S`."""
        if t_s is None or not raw:
            return {}
        centres = lens_px(np.array([d.tag.center_px for d in raw], np.float64))
        now = {d.id: (float(x), float(y)) for d, (x, y) in zip(raw, centres)}
        own: dict[str, Point] = {}
        common = None
        if self._last_centres is not None and 0 < t_s - self._last_centres[0] <= MAX_VELOCITY_AGE_S:
            t0, before = self._last_centres
            common = image_velocity_px_s(before, t0, now, t_s)
            if common is not None:
                dt = t_s - t0
                own = {k: ((x - before[k][0]) / dt, (y - before[k][1]) / dt) for k, (x, y) in now.items() if k in before}
        if common is not None:
            self._last_velocity = (t_s, common)
        elif self._last_velocity is not None and 0 < t_s - self._last_velocity[0] <= MAX_VELOCITY_AGE_S:
            common = self._last_velocity[1]
        self._last_centres = (t_s, now)
        if common is None:
            return {}
        return {k: own.get(k, common) for k in now}

    def _frame_camera(self, width_px: int, height_px: int) -> CameraModel:
        """The configured camera scaled to this frame size (cached; BadCalibration if it cannot be)."""
        key = (width_px, height_px)
        if key not in self._frame_cameras:
            assert self.config.camera is not None
            self._frame_cameras[key] = frame_camera(self.config.camera, width_px, height_px)
        return self._frame_cameras[key]

    def _beside_scale(self, tag: Tag) -> float | None:
        """The tag size for the search beside `tag`, or None (no search) once the product has
        shown no ring `NO_RING_SIGHTINGS` times with the whole search area in view."""
        return None if self.ringless.get(tag.id, 0) >= NO_RING_SIGHTINGS else self.config.tag_size_m

    def _remember_ringless(self, detections: Sequence[Detection], width_px: int, height_px: int) -> None:
        """Count the sightings of each product without a ring where one beside its tag would
        have been in view; a ring seen resets the count."""
        if not self.config.tag_size_m:
            return
        rings = self.config.rings
        for d in detections:
            if d.ring is not None:
                self.ringless.pop(d.id, None)
            elif d.id not in self.ring_offsets and not ring_may_be_out_of_view(
                    d.tag, width_px, height_px, rings.threshold_sides, rings, self.config.tag_size_m):
                self.ringless[d.id] = self.ringless.get(d.id, 0) + 1

    def _expected_ring(self, tag: Tag) -> Point | None:
        """Where `tag`'s ring beside it lies if it is where earlier frames saw it, or None."""
        known = self.ring_offsets.get(tag.id)
        return offset_position(tag, known[:2]) if known and known[2] >= MIN_RING_SIGHTINGS else None

    def _position(self, tag: Tag, ring: Ring | None) -> Point:
        """Algorithm 2: the ring's centre; without one, where this product's ring beside its
        tag was seen in earlier frames (`MIN_RING_SIGHTINGS` of them), relative to the tag;
        else the tag's centre."""
        if ring is not None:
            return ring.center_px
        return self._expected_ring(tag) or tag.center_px

    def _placed(self, d: Detection, width_px: int, height_px: int) -> bool:
        """Whether `d`'s position is known: not for a tag whose ring (in a yard that puts rings
        beside tags) was never seen and may lie outside this frame. Its position would be the
        tag's centre, a third of a metre from the product's, so it forms no relation and no
        fix here (it still counts as seen). A yard's markers are stuck on alike, so an unseen
        ring is looked for within `RING_REACH_MARGIN` times the furthest ring seen beside
        its tag (at most Algorithm 2's threshold). In yards with rings only around tags (no
        ring beside a tag seen `MIN_RING_SIGHTINGS` times yet) every position is known."""
        if d.ring is not None or not self.furthest_ring_sides or not self.config.tag_size_m:
            return True
        known = self.ring_offsets.get(d.id)
        if known is not None and known[2] >= MIN_RING_SIGHTINGS:
            return True
        if self.ringless.get(d.id, 0) >= NO_RING_SIGHTINGS:
            return True  # a product without a ring: its tag's centre is its position
        reach = min(self.config.rings.threshold_sides, RING_REACH_MARGIN * self.furthest_ring_sides)
        return not ring_may_be_out_of_view(d.tag, width_px, height_px, reach, self.config.rings,
                                           self.config.tag_size_m)

    def _remember_ring_offsets(self, detections: Sequence[Detection]) -> None:
        """Fold this frame's rings beside their tags into each product's mean ring offset."""
        for d in detections:
            if d.ring is None or concentric(d.tag, d.ring, self.config.rings):
                continue
            offset = ring_offset_sides(d.tag, d.ring)
            if offset is None:
                continue
            u, v, n = self.ring_offsets.get(d.id, (0.0, 0.0, 0))
            u, v = u + (offset[0] - u) / (n + 1), v + (offset[1] - v) / (n + 1)
            self.ring_offsets[d.id] = (u, v, n + 1)
            if n + 1 >= MIN_RING_SIGHTINGS:
                self.furthest_ring_sides = max(self.furthest_ring_sides, math.hypot(u, v))

    def _tracked(self, gray: np.ndarray, codes: list[FoundCode], passes: list[str],
                 small: np.ndarray | None) -> tuple[list[FoundCode], list[str]]:
        """`codes` plus the last frame's tags read again where the frame motion puts them.

        Banded, tracking reads most of the frame: its boxes are read as candidate boxes are
        (the 2× copy `small` first, retries where a symbol is located but not read), and a
        frame whose own pass read none of the tracked tags moves them by the last motion."""
        current = {c.text: tag_geometry(c.corners_px)[0] for c in codes}
        banded = self.config.scan_bands > 1
        boxes = predicted_boxes(self.tracks, current, gray.shape[1], gray.shape[0],
                                self._motion_px if banded else None)
        if not boxes:
            return codes, passes
        where = [b for _, b in boxes]
        if banded:
            half = small if factor_ok(small, gray.shape[1], self.module_px_hint) else None
            read = decode_candidate_boxes(gray, self.decoder, where, "track", half)
        else:
            read = decode_boxes(gray, self.decoder, where, "track")
        extra: dict[str, FoundCode] = {}
        for code in read:
            if code.text not in current:
                extra.setdefault(code.text, code)
        return codes + list(extra.values()), passes + ["track"]


_SUBPIX_CRITERIA = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 20, 0.01)


def _tag(code: FoundCode, gray: np.ndarray | None = None) -> tuple[Tag, bool]:
    """A Tag from decoder corners; with `gray`, centre and side from the finder patterns.

    The decoder's integer (or downscaled) corners put the centre within ~1–2 px and the side
    within ~1 %; `cv2.cornerSubPix` on the three finder-pattern corners (window ≈ 0.8 module)
    brings the corners within ~0.1 px but still reads the side 0.2–0.6 % short (pulled by the
    finder's inner edge), and the side sets each tag's distance, hence every metric offset.
    So the sub-pixel corners only seed `scanner.finders.finder_centres`, whose finder
    centroids give the side within ~0.07 % (no bias) and the centre within ~0.03 px.
    Returns the tag and whether the sub-pixel geometry succeeded.
    """
    centre, side = tag_geometry(code.corners_px)
    exact = False
    finders = None
    module_px = side / code.modules
    if gray is not None and module_px >= 2.0:
        found = finder_centres(gray, _subpixel_corners(gray, code, module_px), code.modules)
        if found is not None:
            f_centre, f_side = geometry_from_finders(found, code.modules)
            if abs(f_side - side) < 0.05 * side:
                centre, side, finders, exact = f_centre, f_side, found, True
    return Tag(code.text, code.corners_px, centre, side, side / code.modules, finders), exact


def _subpixel_corners(gray: np.ndarray, code: FoundCode, module_px: float) -> tuple[Point, ...]:
    """The decoder's corners with TL, TR and BL moved to `cv2.cornerSubPix`'s, where it converges."""
    tl, tr, br, bl = code.corners_px
    win = max(2, int(round(0.8 * module_px)))
    h, w = gray.shape[:2]
    xs, ys = (tl[0], tr[0], bl[0]), (tl[1], tr[1], bl[1])
    if not (min(xs) > win + 1 and min(ys) > win + 1 and max(xs) < w - win - 2 and max(ys) < h - win - 2):
        return code.corners_px
    pts = np.array([tl, tr, bl], np.float32).reshape(-1, 1, 2)
    found = cv2.cornerSubPix(gray, pts, (win, win), (-1, -1), _SUBPIX_CRITERIA).reshape(-1, 2).tolist()
    ref = [(x, y) for x, y in found]
    if not all(math.dist(r, p) < 0.75 * module_px for r, p in zip(ref, (tl, tr, bl))):
        return code.corners_px
    return ref[0], ref[1], br, ref[2]


def _drop_duplicates(codes: list[FoundCode]) -> tuple[list[FoundCode], list[Rejected]]:
    """Two tags with one ID in one frame cannot both be the product: keep neither."""
    counts: dict[str, int] = {}
    for c in codes:
        counts[c.text] = counts.get(c.text, 0) + 1
    keep = [c for c in codes if counts[c.text] == 1]
    rejected = [Rejected("duplicate id in one frame", escape_text(t)) for t, c in counts.items() if c > 1]
    return keep, rejected

