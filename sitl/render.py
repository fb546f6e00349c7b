"""The camera: a pure function of pose, scenario and condition to a BGR image.

Geometry
    World: the scenario's local frame, x east, y north, z up, metres; the ground is z = 0.
    Body: FRD (forward, right, down), attitude as yaw (heading, clockwise from north), pitch
    (nose up positive) and roll (right wing down positive), applied Z-Y-X as in MAVLink.
    Camera: fixed to the body, looking straight down (no gimbal, so roll and pitch tilt the
    view); image x = body right, image y = body backward, so at heading 0 the image is
    north-up. Pinhole with the shared `yardcore.camera.CameraModel` intrinsics: fx = fy =
    `focal_px`, principal point (W/2, H/2) in OpenCV pixel coordinates (pixel centres at
    integers); the condition may add lens distortion (OpenCV's model, `lens_camera`) and a
    rolling shutter.

Rendering (painter's algorithm, nearest last)
    1. ground: a tileable procedural texture warped at half resolution with one homography,
       cast shadows multiplied in, upscaled;
    2. per visible stack, farthest first: its visible side faces, the top face drawn as a
       bundle of bars with straps, then its label (and a ring marker beside it, if it has
       one) warped with `cv2.warpPerspective` on a small ROI at the stack's height (so the
       tag's perspective is exact);
    3. glare on a local ROI;
    4. with lens distortion or a rolling shutter, one remap of that ideal image (drawn with a
       margin wide enough for the remap's sources, `Renderer._through_lens`): each output
       pixel samples the ideal image where the lens and the row's exposure time put it;
    5. whole-frame passes: motion blur, gain (light, tint, gradient, vignette, contrast),
       rain streaks, sensor noise, JPEG.

Only products whose projection meets the image are drawn. Textures, labels and noise fields
are made once per renderer and reused, so a 4K frame costs a few tens of milliseconds.
"""

from __future__ import annotations

import copy
import math
import zlib
from dataclasses import dataclass, replace
from functools import lru_cache

import cv2
import numpy as np

from sitl.conditions import PRESETS, Condition
from sitl.errors import RenderError, ScenarioError
from sitl.scenario import Product, RingSpec, Scenario, axis_unit, ring_corners_m, stack_corners_m, tag_corners_m
from sitl.texture import (
    TagImage,
    damage_label,
    ground_texture,
    label_side_m,
    make_label,
    make_marker,
    occlude_label,
    tag_pyramid,
)
from yardcore.camera import CameraModel

MAX_TILT_DEG = 30.0
BAR_DIAMETER_M = 0.04
STRAP_WIDTH_M = 0.05
SHIFT = 4  # sub-pixel bits for OpenCV drawing
ONE = 1 << SHIFT
LABEL_LIFT_M = 0.002
MIN_ALTITUDE_M = 0.5
SHADOW_REACH_M = 3.0  # stacks farther apart than this do not shade each other
STACK_CLEARANCE_M = 0.3


@dataclass(frozen=True)
class Pose:
    """Where the camera is: local position (m), altitude above ground (m), attitude (deg)."""

    x_m: float
    y_m: float
    alt_m: float
    heading_deg: float
    roll_deg: float = 0.0
    pitch_deg: float = 0.0


def intrinsics(camera: CameraModel) -> np.ndarray:
    f = camera.focal_px
    return np.array([[f, 0.0, camera.image_w_px / 2.0], [0.0, f, camera.image_h_px / 2.0], [0.0, 0.0, 1.0]])


def lens_camera(camera: CameraModel, cond: Condition) -> CameraModel:
    """The camera as `render` images under `cond`: the pinhole's intrinsics (`intrinsics`) with
    the condition's distortion coefficients, i.e. what calibrating this camera would find and
    what the scanner is given as its calibration."""
    return replace(camera, distortion=cond.distortion)


def extrinsics(pose: Pose) -> tuple[np.ndarray, np.ndarray]:
    """(rvec, tvec) of `pose` as `cv2.projectPoints` takes them (world → camera)."""
    r = rotation_world_to_camera(pose)
    rvec, _ = cv2.Rodrigues(r)
    return rvec.reshape(3), -r @ camera_centre(pose)


def project_points_lens(camera: CameraModel, cond: Condition, pose: Pose, points_m: np.ndarray) -> np.ndarray:
    """World points (N, 3) to pixels (N, 2) of the frame `render` draws under `cond`, through its
    lens distortion (`cv2.projectPoints` with `intrinsics` and `cond.distortion`). The
    rolling shutter is not included (it depends on the speed)."""
    rvec, tvec = extrinsics(pose)
    dist = np.array(cond.distortion, np.float64) if cond.distortion else None
    uv, _ = cv2.projectPoints(np.asarray(points_m, np.float64).reshape(-1, 1, 3), rvec, tvec, intrinsics(camera), dist)
    return uv.reshape(-1, 2)


_ENU_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
_BODY_CAM = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # columns: cam axes in FRD


def rotation_world_to_camera(pose: Pose) -> np.ndarray:
    """R such that p_cam = R @ (p_world − camera_centre), world ENU, camera OpenCV axes."""
    y, p, r = (math.radians(a) for a in (pose.heading_deg, pose.pitch_deg, pose.roll_deg))
    rz = np.array([[math.cos(y), -math.sin(y), 0], [math.sin(y), math.cos(y), 0], [0, 0, 1]])
    ry = np.array([[math.cos(p), 0, math.sin(p)], [0, 1, 0], [-math.sin(p), 0, math.cos(p)]])
    rx = np.array([[1, 0, 0], [0, math.cos(r), -math.sin(r)], [0, math.sin(r), math.cos(r)]])
    r_enu_cam = _ENU_NED @ (rz @ ry @ rx) @ _BODY_CAM
    return r_enu_cam.T


def camera_centre(pose: Pose) -> np.ndarray:
    return np.array([pose.x_m, pose.y_m, pose.alt_m])


def project_points(camera: CameraModel, pose: Pose, points_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Project world points (N, 3) to pixels (N, 2); also return their depth along the axis (N,)."""
    pc = (np.asarray(points_m, float).reshape(-1, 3) - camera_centre(pose)) @ rotation_world_to_camera(pose).T
    depth = pc[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = pc[:, :2] / depth[:, None] * camera.focal_px
    uv += np.array([camera.image_w_px / 2.0, camera.image_h_px / 2.0])
    return uv, depth


def any_in_view(camera: CameraModel, pose: Pose, points_m: np.ndarray, margin_px: float = 0.0) -> bool:
    """Whether any of the (N, 3) `points_m` projects into the image, or within `margin_px` of it."""
    if len(points_m) == 0:
        return False
    uv, depth = project_points(camera, pose, points_m)
    inside = ((depth > 0) & (uv[:, 0] > -margin_px) & (uv[:, 0] < camera.image_w_px + margin_px)
              & (uv[:, 1] > -margin_px) & (uv[:, 1] < camera.image_h_px + margin_px))
    return bool(inside.any())


def plane_homography(camera: CameraModel, pose: Pose, z_m: float) -> np.ndarray:
    """H mapping (x, y, 1) on the horizontal plane at height `z_m` to homogeneous pixels."""
    r = rotation_world_to_camera(pose)
    t = r @ (np.array([0.0, 0.0, z_m]) - camera_centre(pose))
    return intrinsics(camera) @ np.column_stack([r[:, 0], r[:, 1], t])


def pixel_to_plane(camera: CameraModel, pose: Pose, uv: np.ndarray, z_m: float = 0.0) -> np.ndarray:
    """Back-project pixels (N, 2) onto the horizontal plane at height `z_m`: (N, 2) metres."""
    h_inv = np.linalg.inv(plane_homography(camera, pose, z_m))
    uvw = np.column_stack([np.asarray(uv, float).reshape(-1, 2), np.ones(len(np.asarray(uv).reshape(-1, 2)))])
    xyw = uvw @ h_inv.T
    return xyw[:, :2] / xyw[:, 2:3]


def ground_footprint_m(camera: CameraModel, pose: Pose, z_m: float = 0.0) -> np.ndarray:
    """The (4, 2) corners of the image on the plane at `z_m`, clockwise from top-left."""
    w, h = camera.image_w_px, camera.image_h_px
    return pixel_to_plane(camera, pose, np.array([[-0.5, -0.5], [w - 0.5, -0.5], [w - 0.5, h - 0.5], [-0.5, h - 0.5]]), z_m)


def sun_vector(cond: Condition) -> np.ndarray:
    """Unit ENU vector towards the sun (straight up for even overhead light)."""
    if not cond.has_sun:
        return np.array([0.0, 0.0, 1.0])
    az, el = math.radians(cond.sun_azimuth_deg), math.radians(cond.sun_elevation_deg)
    return np.array([math.sin(az) * math.cos(el), math.cos(az) * math.cos(el), math.sin(el)])


def shade(cond: Condition, normal: np.ndarray) -> float:
    """Relative brightness of a surface with ENU `normal`; horizontal surfaces in light give 1."""
    s = sun_vector(cond)
    ambient = 0.45 if cond.has_sun else 0.5
    lit = max(0.0, float(np.dot(normal, s))) / max(s[2], 1e-3)
    return min(1.6, ambient + (1.0 - ambient) * lit)


def _stable_rng(*keys: int | str) -> np.random.Generator:
    ints = [k if isinstance(k, int) else zlib.crc32(k.encode()) for k in keys]
    return np.random.default_rng(ints)


@dataclass(frozen=True)
class _Look:
    """Per-product colours, derived from its ID so they are stable across frames."""

    bar_bgr: np.ndarray
    gap_bgr: np.ndarray
    strap_bgr: np.ndarray


def _look(p: Product) -> _Look:
    rng = _stable_rng(p.id, "look")
    rust = rng.uniform(0.0, 1.0)
    bar = np.array([95 - 30 * rust, 100 - 20 * rust, 108 + 10 * rust]) * rng.uniform(0.9, 1.15)
    strap = np.array([[140, 90, 40], [40, 40, 40], [60, 140, 200]][int(rng.integers(0, 3))], float)
    return _Look(bar, bar * 0.35, strap)


class Renderer:
    """Renders frames of one scenario. Holds only caches made from the scenario; `render`
    is a deterministic function of (pose, condition, frame_index, speed_m_s)."""

    def __init__(self, scenario: Scenario, camera: CameraModel = CameraModel()) -> None:
        self.scenario = scenario
        self.camera = camera
        self.ground = ground_texture(scenario.environment, scenario.seed)
        self.products = scenario.products
        n = len(self.products)
        self._corners = np.array([stack_corners_m(p) for p in self.products]).reshape(n, 4, 2)
        self._heights = np.array([p.height_m for p in self.products])
        self._centres = np.array([[p.stack_x_m, p.stack_y_m] for p in self.products]).reshape(n, 2)
        self._radius = np.array([math.hypot(p.length_m, p.width_m) / 2 for p in self.products])
        self._looks = [_look(p) for p in self.products]
        self._labels: dict[tuple, TagImage] = {}
        self._taller_neighbours = self._neighbours(SHADOW_REACH_M)
        self._plane_z_m = float(np.median(self._heights)) if n else 0.0
        self._views: dict[tuple[int, int], Renderer] = {}

    # ------------------------------------------------------------------ public
    def render(self, pose: Pose, cond: Condition = PRESETS["indoor"], frame_index: int = 0,
               speed_m_s: float = 5.0, compress: bool = True) -> np.ndarray:
        """The BGR uint8 frame (H, W, 3) seen from `pose` under `cond`. Raises ScenarioError
        for a pose the nadir camera cannot show (tilt over 30°, below 0.5 m, or within 0.3 m
        of the top of a stack near its view).

        `speed_m_s` (along the heading) drives the motion blur of conditions with an exposure
        time and the rolling shutter's stretch. With `compress=False` the condition's JPEG
        round trip is left to the caller's own encoder (the live stream encodes at
        `cond.jpeg_quality` instead of compressing twice).
        """
        if math.hypot(pose.roll_deg, pose.pitch_deg) > MAX_TILT_DEG:
            raise ScenarioError(f"tilt {math.hypot(pose.roll_deg, pose.pitch_deg):.0f}° exceeds {MAX_TILT_DEG:.0f}°: "
                              "the horizon would be in view")
        self._check_clearance(pose)
        if cond.distortion or (cond.readout_s > 0 and speed_m_s != 0):
            img = self._through_lens(pose, cond, speed_m_s)
        else:
            img = self._scene(pose, cond)
        return self._post(img, pose, cond, frame_index, speed_m_s, compress)

    def _scene(self, pose: Pose, cond: Condition) -> np.ndarray:
        """The ideal pinhole image of the scene from `pose` (ground, stacks, labels, glare)."""
        visible, shadow_visible = self._visible(pose, cond)
        img = self._ground(pose, cond, shadow_visible)
        spec = self._spec_mask_buffer() if cond.glare_dn > 0 else None
        order = sorted(visible, key=lambda k: -math.hypot(*(self._centres[k] - (pose.x_m, pose.y_m))))
        for k in order:
            self._draw_stack(img, pose, cond, k, spec)
        if spec is not None:
            self._glare(img, pose, cond, spec)
        return img

    # ------------------------------------------------------- lens and shutter
    def shutter_shift_px(self, pose: Pose, cond: Condition, speed_m_s: float) -> np.ndarray:
        """(H,) how far up the ideal image each output row samples, in pixels, for the rolling shutter.

        Row r is exposed at t_r = (r/H − ½)·readout_s from the frame's time, when the vehicle
        was v·t_r further along its heading (image up); the ground point that row then saw
        lies v·t_r·f/D pixels further up in the ideal image of the frame's time, D being the
        depth of the scene's main plane (the median stack top, as for the glare). Exact for
        points on that plane seen from a level camera; other heights move by their own depth.
        """
        h = self.camera.image_h_px
        t_r = (np.arange(h) / h - 0.5) * cond.readout_s
        depth_m = max(pose.alt_m - self._plane_z_m, 0.1)
        return speed_m_s * t_r * self.camera.focal_px / depth_m

    def _through_lens(self, pose: Pose, cond: Condition, speed_m_s: float) -> np.ndarray:
        """The frame through the condition's lens and rolling shutter: one remap of the ideal
        image, which is drawn with a margin wide enough for every pixel the remap reads."""
        cam = self.camera
        w, h = cam.image_w_px, cam.image_h_px
        map_x, map_y, (x_lo, x_hi, y_lo, y_hi) = _lens_map(w, h, cam.focal_px, cond.distortion)
        shift = (self.shutter_shift_px(pose, cond, speed_m_s) if cond.readout_s > 0 and speed_m_s != 0
                 else np.zeros(h))
        pad_x = _margin_px(max(0.0, -x_lo, x_hi - (w - 1)))
        pad_y = _margin_px(max(0.0, -(y_lo - shift.max()), y_hi - shift.min() - (h - 1)))
        ideal = self._through(pad_x, pad_y)._scene(pose, cond)
        src_x = map_x + np.float32(pad_x)
        src_y = map_y + (pad_y - shift).astype(np.float32)[:, None]
        return cv2.remap(ideal, src_x, src_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)

    def _through(self, pad_x: int, pad_y: int) -> Renderer:
        """This renderer seen through a camera `pad_x`, `pad_y` px larger on each side, same focal
        length and optical axis; it shares the scene's caches (textures, labels)."""
        key = (pad_x, pad_y)
        view = self._views.get(key)
        if view is None:
            cam = self.camera
            view = copy.copy(self)
            view.camera = replace(cam, image_w_px=cam.image_w_px + 2 * pad_x, image_h_px=cam.image_h_px + 2 * pad_y,
                                  fx_px=cam.focal_px, fy_px=None, cx_px=None, cy_px=None, distortion=())
            view._views = {}
            self._views[key] = view
        return view

    def _check_clearance(self, pose: Pose) -> None:
        """The camera must be above the ground and above every stack near its view."""
        if pose.alt_m < MIN_ALTITUDE_M:
            raise ScenarioError(f"altitude {pose.alt_m:.2f} m is below the camera's {MIN_ALTITUDE_M} m minimum")
        if not len(self.products):
            return
        fp = ground_footprint_m(self.camera, pose)
        reach = float(np.hypot(*(fp - (pose.x_m, pose.y_m)).T).max())
        near = np.hypot(*(self._centres - (pose.x_m, pose.y_m)).T) <= reach + self._radius
        tall = near & (self._heights >= pose.alt_m - STACK_CLEARANCE_M)
        if tall.any():
            h = float(self._heights[tall].max())
            raise ScenarioError(f"altitude {pose.alt_m:.2f} m is at or below the stack tops in view ({h:.2f} m)")

    def visible_products(self, pose: Pose) -> list[Product]:
        """The products at least partly in view (what `render` draws)."""
        return [self.products[k] for k in self._visible(pose, PRESETS["indoor"])[0]]

    # ---------------------------------------------------------------- geometry
    def _visible(self, pose: Pose, cond: Condition) -> tuple[list[int], list[int]]:
        n = len(self.products)
        if n == 0:
            return [], []
        cam = self.camera
        pts = np.concatenate([
            np.concatenate([self._corners, np.zeros((n, 4, 1))], axis=2),
            np.concatenate([self._corners, np.repeat(self._heights[:, None, None], 4, axis=1)], axis=2),
        ], axis=1)
        uv, depth = project_points(cam, pose, pts.reshape(-1, 3))
        uv, depth = uv.reshape(n, 8, 2), depth.reshape(n, 8)
        w, h = cam.image_w_px, cam.image_h_px
        inside = ((uv[:, :, 0].max(1) >= -1) & (uv[:, :, 0].min(1) <= w) & (uv[:, :, 1].max(1) >= -1)
                  & (uv[:, :, 1].min(1) <= h) & (depth.min(1) > 0.05))
        shadow = []
        if cond.has_sun and cond.shadow_strength > 0:
            shadow_pts = self._shadow_polys(cond)
            suv, sdepth = project_points(cam, pose, np.concatenate(
                [shadow_pts, np.zeros((n, 8, 1))], axis=2).reshape(-1, 3))
            suv = suv.reshape(n, 8, 2)
            s_in = ((suv[:, :, 0].max(1) >= -1) & (suv[:, :, 0].min(1) <= w) & (suv[:, :, 1].max(1) >= -1)
                    & (suv[:, :, 1].min(1) <= h))
            shadow = list(np.flatnonzero(s_in))
        return list(np.flatnonzero(inside)), shadow

    def _shadow_polys(self, cond: Condition) -> np.ndarray:
        """(N, 8, 2) ground points whose convex hull is each stack's cast shadow."""
        s = sun_vector(cond)
        shift = -s[:2] / max(s[2], 0.05)
        top = self._corners + self._heights[:, None, None] * shift[None, None, :]
        return np.concatenate([self._corners, top], axis=1)

    # ------------------------------------------------------------------ ground
    def _ground(self, pose: Pose, cond: Condition, shadowed: list[int]) -> np.ndarray:
        cam = self.camera
        wh, hh = cam.image_w_px // 2, cam.image_h_px // 2
        centre_depth = pose.alt_m / max(math.cos(math.radians(math.hypot(pose.roll_deg, pose.pitch_deg))), 0.5)
        tex, m_px = self.ground.level_for(2 * cam.gsd_m_px(centre_depth))
        tile_m = tex.shape[1] * m_px
        x0 = math.floor(pose.x_m / tile_m) * tile_m
        y0 = math.ceil(pose.y_m / tile_m) * tile_m
        world_from_tex = np.array([[m_px, 0.0, x0], [0.0, -m_px, y0], [0.0, 0.0, 1.0]])
        half = np.array([[wh / cam.image_w_px, 0.0, -0.25], [0.0, hh / cam.image_h_px, -0.25], [0.0, 0.0, 1.0]])
        h_img = half @ plane_homography(cam, pose, 0.0) @ world_from_tex
        # Nearest at half resolution, then a linear upscale: 4× cheaper than linear, same look.
        ground = cv2.warpPerspective(tex, h_img, (wh, hh), flags=cv2.INTER_NEAREST, borderMode=cv2.BORDER_WRAP)
        if shadowed:
            light = np.full((hh, wh), 255, np.uint8)
            polys = self._shadow_polys(cond)
            dark = int(round(255 * (1.0 - cond.shadow_strength)))
            hp = half @ plane_homography(cam, pose, 0.0)
            for k in shadowed:
                pts = cv2.convexHull(polys[k].astype(np.float32))[:, 0, :]
                uvw = np.column_stack([pts, np.ones(len(pts))]) @ hp.T
                if (uvw[:, 2] <= 0).any():
                    continue
                uv = uvw[:, :2] / uvw[:, 2:3]
                cv2.fillConvexPoly(light, np.round(uv * ONE).astype(np.int32), dark, cv2.LINE_AA, SHIFT)
            light = cv2.blur(light, (3, 3))
            ground = cv2.multiply(ground, cv2.cvtColor(light, cv2.COLOR_GRAY2BGR), scale=1 / 255)
        return cv2.resize(ground, (cam.image_w_px, cam.image_h_px), interpolation=cv2.INTER_LINEAR)

    # ------------------------------------------------------------------ stacks
    def _neighbours(self, reach_m: float) -> list[np.ndarray]:
        """For each stack, the taller stacks whose footprints lie within `reach_m` of it."""
        d = np.hypot(*(self._centres[:, None, :] - self._centres[None, :, :]).transpose(2, 0, 1))
        near = d <= reach_m + self._radius[:, None] + self._radius[None, :]
        taller = self._heights[None, :] > self._heights[:, None] + 0.02
        return [np.flatnonzero(row) for row in near & taller]

    def _shade_top(self, img: np.ndarray, pose: Pose, cond: Condition, k: int) -> None:
        """Darken the parts of stack k's top that taller neighbours shade from the sun."""
        s = sun_vector(cond)
        shift = -s[:2] / max(s[2], 0.05)
        h = float(self._heights[k])
        top = self._corners[k].astype(np.float32)
        h_img, w_img = img.shape[:2]
        for j in self._taller_neighbours[k]:
            rise = float(self._heights[j]) - h
            pts = np.concatenate([self._corners[j], self._corners[j] + rise * shift]).astype(np.float32)
            area, overlap = cv2.intersectConvexConvex(cv2.convexHull(pts), top)
            if area <= 1e-6 or overlap is None:
                continue
            uv, depth = project_points(self.camera, pose, np.column_stack([overlap[:, 0, :], np.full(len(overlap), h)]))
            if (depth <= 0).any():
                continue
            x0, y0 = np.maximum(np.floor(uv.min(0)).astype(int), 0)
            x1, y1 = np.minimum(np.ceil(uv.max(0)).astype(int) + 1, (w_img, h_img))
            if x1 <= x0 or y1 <= y0:
                continue
            mask = np.zeros((y1 - y0, x1 - x0), np.uint8)
            cv2.fillConvexPoly(mask, np.round((uv - (x0, y0)) * ONE).astype(np.int32), 255, cv2.LINE_AA, SHIFT)
            roi = img[y0:y1, x0:x1]
            dark = cv2.convertScaleAbs(roi, alpha=1.0 - cond.shadow_strength)
            cv2.copyTo(dark, mask, roi)

    def _spec_mask_buffer(self) -> np.ndarray:
        return np.full((self.camera.image_h_px // 4, self.camera.image_w_px // 4), 50, np.uint8)

    def _draw_stack(self, img: np.ndarray, pose: Pose, cond: Condition, k: int, spec: np.ndarray | None) -> None:
        p, look = self.products[k], self._looks[k]
        cam = self.camera
        corners, h = self._corners[k], self._heights[k]
        pts = np.concatenate([np.column_stack([corners, np.zeros(4)]), np.column_stack([corners, np.full(4, h)])])
        uv, _ = project_points(cam, pose, pts)
        fixed = np.round(uv * ONE).astype(np.int32)
        eye = np.array([pose.x_m, pose.y_m])
        for i in range(4):
            j = (i + 1) % 4
            edge = corners[j] - corners[i]
            normal = np.array([edge[1], -edge[0]]) / np.linalg.norm(edge)
            if np.dot(eye - corners[i], normal) <= 0:
                continue
            colour = look.bar_bgr * 0.8 * shade(cond, np.array([normal[0], normal[1], 0.0]))
            quad = fixed[[i, j, j + 4, i + 4]]
            cv2.fillConvexPoly(img, quad, _bgr(colour), cv2.LINE_AA, SHIFT)
        top_light = shade(cond, np.array([0.0, 0.0, 1.0]))
        resolved = p.width_m / max(1, int(p.width_m / BAR_DIAMETER_M)) * cam.focal_px / (pose.alt_m - h) >= 2.0
        # Unresolved bars blend into their mean colour; resolved ones are drawn over the dark gaps.
        top = look.gap_bgr if resolved else 0.8 * look.bar_bgr + 0.2 * look.gap_bgr
        cv2.fillConvexPoly(img, fixed[4:], _bgr(top * top_light), cv2.LINE_AA, SHIFT)
        self._draw_bars(img, pose, p, h, look, top_light, resolved)
        if spec is not None:
            cv2.fillConvexPoly(spec, np.round((uv[4:] + 0.5) / 4 * ONE - ONE / 2).astype(np.int32), 200,
                               cv2.LINE_8, SHIFT)
        self._draw_label(img, pose, cond, p, top_light, spec)
        if cond.has_sun and cond.shadow_strength > 0:
            self._shade_top(img, pose, cond, k)

    def _draw_bars(self, img: np.ndarray, pose: Pose, p: Product, h: float, look: _Look, light: float,
                   resolved: bool) -> None:
        cam = self.camera
        depth = pose.alt_m - h
        px_m = cam.focal_px / depth
        ux, uy = axis_unit(p.axis_deg)
        u, v = np.array([ux, uy]), np.array([-uy, ux])
        c = np.array([p.stack_x_m, p.stack_y_m])
        n_bars = max(1, int(p.width_m / BAR_DIAMETER_M))
        pitch_m = p.width_m / n_bars
        thick = max(1, int(round(pitch_m * 0.8 * px_m)))
        half_l = p.length_m / 2 - 0.01
        offsets = (np.arange(n_bars) + 0.5) * pitch_m - p.width_m / 2
        ends = np.concatenate([c + o * v + s * half_l * u for o in offsets for s in (-1, 1)]).reshape(-1, 2)
        uv, _ = project_points(cam, pose, np.column_stack([ends, np.full(len(ends), h)]))
        fixed = np.round(uv * ONE).astype(np.int32).reshape(n_bars, 2, 2)
        body, shine = _bgr(look.bar_bgr * light), _bgr(np.minimum(look.bar_bgr * light * 1.6, 250))
        for a, b in fixed if resolved else ():
            cv2.line(img, tuple(a), tuple(b), body, thick, cv2.LINE_8, SHIFT)
        if resolved and thick >= 4:
            for a, b in fixed:
                cv2.line(img, tuple(a), tuple(b), shine, max(1, thick // 4), cv2.LINE_8, SHIFT)
        strap_thick = max(1, int(round(STRAP_WIDTH_M * px_m)))
        strap = _bgr(look.strap_bgr * light)
        for s in (-1.0, 1.0):
            mid = c + s * (p.length_m / 2 - 0.8) * u
            ends = np.array([mid - v * p.width_m / 2, mid + v * p.width_m / 2])
            suv, _ = project_points(cam, pose, np.column_stack([ends, np.full(2, h + 0.001)]))
            a, b = np.round(suv * ONE).astype(np.int32)
            cv2.line(img, tuple(a), tuple(b), strap, strap_thick, cv2.LINE_AA, SHIFT)

    # ------------------------------------------------------------------ labels
    @staticmethod
    def label_state(p: Product, cond: Condition) -> tuple[bool, bool]:
        """(occluded, damaged): whether `cond` covers or damages this product's tag."""
        rng = _stable_rng(p.id, cond.seed, "state")
        occluded = bool(rng.random() < cond.occlusion_share)
        damaged = bool(rng.random() < cond.damage_share)
        return occluded, damaged

    def _label(self, p: Product, cond: Condition, marker: bool = False) -> TagImage:
        """The tag's label (with the ring printed around it, if so) or, with `marker`, the
        label of the ring beside it; either covered and damaged as `cond` says."""
        occluded, damaged = self.label_state(p, cond)
        key = (p.id, occluded and cond.occlusion_fraction, damaged and cond.damage_fraction, cond.seed, marker)
        if key not in self._labels:
            if marker:
                gray, alpha, side_m = make_marker(self.scenario.beside_ring, self.scenario.tag)
            else:
                gray, alpha, side_m = make_label(p.id, self.scenario.tag, self._ring_around(p))
            what = "marker" if marker else ""
            if occluded:
                gray = occlude_label(gray, _stable_rng(p.id, cond.seed, "occ" + what), cond.occlusion_fraction)
            if damaged:
                gray = damage_label(gray, _stable_rng(p.id, cond.seed, "dmg" + what), cond.damage_fraction)
            self._labels[key] = tag_pyramid(gray, alpha, side_m, gray.shape[1] * self.scenario.tag.module_m / side_m)
        return self._labels[key]

    def _ring_around(self, p: Product) -> RingSpec | None:
        """The ring printed on the tag's own label: the scenario's ring if it lies around the tag."""
        return self.scenario.ring if p.has_ring and not p.ring_beside else None

    def label_corners_m(self, p: Product) -> np.ndarray:
        """(4, 3) world corners of the product's printed tag label (top-left first, clockwise);
        a ring beside the tag is a label of its own, not included."""
        side = label_side_m(self.scenario.tag, self._ring_around(p))
        xy = tag_corners_m(p, side)
        return np.column_stack([xy, np.full(4, p.height_m + LABEL_LIFT_M)])

    def _draw_label(self, img: np.ndarray, pose: Pose, cond: Condition, p: Product, light: float,
                    spec: np.ndarray | None) -> None:
        tag_img = self._label(p, cond)
        self._warp_label(img, pose, tag_img, tag_corners_m(p, tag_img.side_m), p.height_m, light, spec)
        if p.ring_beside:
            marker = self._label(p, cond, marker=True)
            self._warp_label(img, pose, marker, ring_corners_m(p, marker.side_m), p.height_m, light, spec)

    def _warp_label(self, img: np.ndarray, pose: Pose, tag_img: TagImage, corners_xy_m: np.ndarray, height_m: float,
                    light: float, spec: np.ndarray | None) -> None:
        """Blend the label `tag_img`, its corners at `corners_xy_m` on the plane at `height_m`, into `img`."""
        cam = self.camera
        corners_w = np.column_stack([corners_xy_m, np.full(4, height_m + LABEL_LIFT_M)])
        dst, depth = project_points(cam, pose, corners_w)
        if (depth <= 0).any():
            return
        px_per_module = self.scenario.tag.module_m * cam.focal_px / float(depth.mean())
        gray, alpha, _ = tag_img.level_for(px_per_module)
        h_img, w_img = img.shape[:2]
        x0, y0 = np.floor(dst.min(0)).astype(int) - 1
        x1, y1 = np.ceil(dst.max(0)).astype(int) + 2
        x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, w_img), min(y1, h_img)
        if x1 <= x0 or y1 <= y0:
            return
        s = gray.shape[1]
        src = np.array([[-0.5, -0.5], [s - 0.5, -0.5], [s - 0.5, s - 0.5], [-0.5, s - 0.5]], np.float32)
        m = cv2.getPerspectiveTransform(src, (dst - (x0, y0)).astype(np.float32))
        size = (x1 - x0, y1 - y0)
        g = cv2.warpPerspective(gray, m, size, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        a = cv2.warpPerspective(alpha, m, size, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                                borderValue=0)
        roi = img[y0:y1, x0:x1]
        af = a.astype(np.float32) * (1 / 255)
        lit = cv2.cvtColor(cv2.convertScaleAbs(g, alpha=light), cv2.COLOR_GRAY2BGR)
        roi[:] = cv2.blendLinear(lit, roi, af, 1.0 - af)
        if spec is not None:
            cv2.fillConvexPoly(spec, np.round((dst + 0.5) / 4 * ONE - ONE / 2).astype(np.int32), 255,
                               cv2.LINE_8, SHIFT)

    # ------------------------------------------------------------------- glare
    def _glare(self, img: np.ndarray, pose: Pose, cond: Condition, spec: np.ndarray) -> None:
        """Add the sun's specular spot: where the reflected view ray points at the sun."""
        s = sun_vector(cond)
        plane_z = float(np.median(self._heights)) if len(self._heights) else 0.0
        cz = pose.alt_m - plane_z
        pt = np.array([pose.x_m + cz * s[0] / s[2], pose.y_m + cz * s[1] / s[2], plane_z])
        uv_pt, depth = project_points(self.camera, pose, pt[None, :])
        uvc = uv_pt[0]
        sigma_px = cond.glare_radius_m * self.camera.focal_px / max(float(depth[0]), 0.1)
        h, w = img.shape[:2]
        r = 3 * sigma_px
        x0, y0 = int(max(0, uvc[0] - r)), int(max(0, uvc[1] - r))
        x1, y1 = int(min(w, uvc[0] + r)), int(min(h, uvc[1] + r))
        if x1 - x0 < 8 or y1 - y0 < 8:
            return
        qx0, qy0, qx1, qy1 = x0 // 4, y0 // 4, max(x0 // 4 + 1, x1 // 4), max(y0 // 4 + 1, y1 // 4)
        gy, gx = np.mgrid[qy0:qy1, qx0:qx1].astype(np.float32)
        r2 = ((gx * 4 + 1.5 - uvc[0]) ** 2 + (gy * 4 + 1.5 - uvc[1]) ** 2) / (2 * sigma_px**2)
        glow = cond.glare_dn * np.exp(-r2) * (spec[qy0:qy1, qx0:qx1].astype(np.float32) / 255)
        glow = cv2.resize(glow, (x1 - x0, y1 - y0), interpolation=cv2.INTER_LINEAR)
        glow_u8 = np.clip(glow, 0, 255).astype(np.uint8)
        roi = img[y0:y1, x0:x1]
        roi[:] = cv2.add(roi, cv2.cvtColor(glow_u8, cv2.COLOR_GRAY2BGR))

    # -------------------------------------------------------------- whole frame
    def _post(self, img: np.ndarray, pose: Pose, cond: Condition, frame_index: int, speed_m_s: float,
              compress: bool) -> np.ndarray:
        cam = self.camera
        if cond.exposure_s > 0 and speed_m_s > 0:
            blur_px = speed_m_s * cond.exposure_s / cam.gsd_m_px(pose.alt_m)
            k = int(round(blur_px))
            if k >= 2:
                img = cv2.blur(img, (1, k))  # the ground slides along the image's forward axis
        gain = _gain_map(cond, cam.image_w_px, cam.image_h_px)
        haze = (1 - cond.contrast) * cond.haze_dn
        if gain is not None:
            img = cv2.multiply(img, gain, scale=1 / 128)
            if haze > 0:
                img = cv2.convertScaleAbs(img, alpha=1.0, beta=haze)
        elif abs(cond.light * cond.contrast - 1) > 1e-9 or haze > 0:
            img = cv2.convertScaleAbs(img, alpha=cond.light * cond.contrast, beta=haze)
        rng = _stable_rng(cond.seed, frame_index, "frame")
        if cond.rain > 0:
            streaks = _rain_field(cond.rain, cam.image_w_px, cam.image_h_px, cond.seed)
            oy, ox = rng.integers(0, 256, 2)
            img = cv2.add(img, streaks[oy:oy + cam.image_h_px, ox:ox + cam.image_w_px])
        if cond.noise_sigma_dn > 0:
            noise = _noise_field(cond.noise_sigma_dn, cam.image_w_px, cam.image_h_px, cond.seed)
            oy, ox = rng.integers(0, 64, 2)
            img = cv2.addWeighted(img, 1.0, noise[oy:oy + cam.image_h_px, ox:ox + cam.image_w_px], 1.0, -128.0)
        if compress and cond.jpeg_quality is not None:
            ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, int(cond.jpeg_quality)])
            if not ok:
                raise RenderError("JPEG encoding failed")
            img = cv2.imdecode(buf, cv2.IMREAD_COLOR)
        return img


# OpenCV's default of a fixed 5 iterations leaves ~0.003 px at a 4K corner under k1 = −0.1;
# iterate to 1e-6 px so the remap is the exact inverse of `cv2.projectPoints`.
_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 50, 1e-6)
_MARGIN_STEP_PX = 16  # margins rounded up to this, so a few padded cameras serve every frame


def _margin_px(needed_px: float) -> int:
    """A margin of at least `needed_px` + 2 px (the bilinear neighbours), rounded up to a step."""
    if needed_px <= 0:
        return 0
    return int(math.ceil((needed_px + 2) / _MARGIN_STEP_PX) * _MARGIN_STEP_PX)


@lru_cache(maxsize=4)
def _lens_map(w: int, h: int, focal_px: float, distortion: tuple[float, ...]
              ) -> tuple[np.ndarray, np.ndarray, tuple[float, float, float, float]]:
    """For each pixel of a `w` × `h` frame through the lens, where it lies in the ideal pinhole
    image (K = `intrinsics`): float32 maps (H, W) for `cv2.remap` and their (x min, x max,
    y min, y max). Built once per camera and lens with `cv2.undistortPoints(..., P=K)`, the
    inverse of `cv2.projectPoints`; without distortion the identity."""
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float32)
    if distortion:
        k = np.array([[focal_px, 0.0, w / 2.0], [0.0, focal_px, h / 2.0], [0.0, 0.0, 1.0]])
        pts = np.stack([xs.ravel(), ys.ravel()], axis=1).astype(np.float64).reshape(-1, 1, 2)
        ideal = cv2.undistortPoints(pts, k, np.array(distortion, np.float64), P=k, criteria=_UNDISTORT_CRITERIA)
        xs = ideal[:, 0, 0].reshape(h, w).astype(np.float32)
        ys = ideal[:, 0, 1].reshape(h, w).astype(np.float32)
    bounds = (float(xs.min()), float(xs.max()), float(ys.min()), float(ys.max()))
    return xs, ys, bounds


def _bgr(c: np.ndarray) -> tuple[float, float, float]:
    return tuple(float(v) for v in np.clip(c, 0, 255))


@lru_cache(maxsize=4)
def _gain_map(cond: Condition, w: int, h: int) -> np.ndarray | None:
    """Per-pixel, per-channel gain ×128 (uint8): exposure × contrast × tint × gradient ×
    vignetting; None when a single scalar gain does (no gradient, no vignetting, no tint)."""
    if cond.gradient == 0 and cond.vignette == 0 and len(set(cond.tint_bgr)) == 1 and cond.tint_bgr[0] == 1.0:
        return None
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float32)
    nx, ny = (xs - w / 2) / (w / 2), (ys - h / 2) / (h / 2)
    a = math.radians(cond.gradient_angle_deg)
    g = (1 + cond.gradient * (nx * math.cos(a) + ny * math.sin(a))) * (1 - cond.vignette * (nx**2 + ny**2) / 2)
    g = g * cond.light * cond.contrast
    return cv2.merge([np.clip(g * t * 128, 0, 255).astype(np.uint8) for t in cond.tint_bgr])


@lru_cache(maxsize=2)
def _noise_field(sigma: float, w: int, h: int, seed: int) -> np.ndarray:
    """Gaussian noise + 128 (uint8), 64 px larger than the frame, to add with an offset of −128."""
    rng = np.random.default_rng([seed, 0x4E])
    n = rng.normal(128.0, sigma, (h + 64, w + 64, 3)).astype(np.float32)
    return np.clip(np.rint(n), 0, 255).astype(np.uint8)


@lru_cache(maxsize=2)
def _rain_field(density: float, w: int, h: int, seed: int) -> np.ndarray:
    """Bright, slanted, slightly blurred rain streaks on black, 256 px larger than the frame."""
    rng = np.random.default_rng([seed, 0x5A])
    field = np.zeros((h + 256, w + 256), np.uint8)
    n = int(density * (w + 256) * (h + 256) / 2500)
    scale = w / 3840
    xs, ys = rng.uniform(0, w + 256, n), rng.uniform(0, h + 256, n)
    lengths = rng.uniform(30, 90, n) * scale
    for x, y, length, tone in zip(xs, ys, lengths, rng.uniform(25, 70, n)):
        dx, dy = 0.25 * length, length
        cv2.line(field, (int(x), int(y)), (int(x + dx), int(y + dy)), float(tone), max(1, int(2 * scale)),
                 cv2.LINE_AA)
    field = cv2.GaussianBlur(field, (0, 0), 1.2 * max(scale, 0.5))
    return cv2.cvtColor(field, cv2.COLOR_GRAY2BGR)
