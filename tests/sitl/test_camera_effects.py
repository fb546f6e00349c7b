"""The simulated camera's imperfections: lens distortion as OpenCV models it, a rolling shutter,
and defaults that leave every render exactly as it was before these knobs existed."""

from __future__ import annotations

import hashlib
from dataclasses import replace

import numpy as np
import pytest
from shapely.geometry import box

from scanner.pipeline import Pipeline, PipelineConfig
from sitl.conditions import CAMERA_KNOBS, CAMERAS, PRESETS, Condition, condition, with_camera
from sitl.errors import ScenarioError
from sitl.pose_noise import EXACT, NO_RTK, RTK
from sitl.render import Pose, Renderer, lens_camera, project_points, project_points_lens
from sitl.scenario import Product, Scenario, place_products, tag_corners_m
from yardcore.camera import CameraModel

CAM = CameraModel(image_w_px=640, image_h_px=360)
LENS = Condition(name="lens", k1=-0.10, k2=0.02, noise_sigma_dn=0.0)
PLAIN = Condition(name="plain", noise_sigma_dn=0.0)
TOP_M = 1.0  # stack tops
TAG_Z_M = TOP_M + 0.002  # the label lies 2 mm above the top (`sitl.render.LABEL_LIFT_M`)
# Poses over the tag at (0, 0) that put it near the frame's centre, its right edge and its
# top-right corner (where a −0.1 barrel lens moves it by 7–15 px at 640×360).
POSES = [Pose(0.0, 0.0, 2.0, 0.0), Pose(-0.5, -0.2, 1.9, 0.0), Pose(-0.55, -0.25, 1.85, 0.0),
         Pose(0.45, 0.2, 1.9, 0.0), Pose(-0.35, 0.3, 1.9, 35.0, 2.0, -1.5)]


def stack(pid: str, x_m: float, y_m: float, length_m: float = 6.0, width_m: float = 1.2) -> Product:
    return Product(pid, x_m, y_m, x_m, y_m, 90.0, length_m, width_m, TOP_M, 0.0, False)


@pytest.fixture(scope="module")
def one_tag() -> tuple[Scenario, Renderer]:
    scenario = Scenario((stack("SB-000001", 0.0, 0.0), stack("SB-000002", 0.0, -5.0)), "indoor", 0)
    return scenario, Renderer(scenario, CAM)


def finder_world_m(p: Product, size_m: float = 0.20, modules: int = 25) -> np.ndarray:
    """(3, 3) world centres of the TL, TR and BL finder patterns (3.5 modules in from the corners)."""
    tl, tr, _, bl = np.column_stack([tag_corners_m(p, size_m), np.full(4, TAG_Z_M)])
    ex, ey = (tr - tl) / modules, (bl - tl) / modules
    return np.array([tl + 3.5 * (ex + ey), tl + (modules - 3.5) * ex + 3.5 * ey, tl + 3.5 * ex + (modules - 3.5) * ey])


def only_tag(result, pid: str = "SB-000001"):
    found = {d.id: d for d in result.detections}
    assert pid in found, [d.id for d in result.detections]
    return found[pid].tag


@pytest.mark.parametrize("pose", POSES, ids=["centre", "edge", "corner", "left", "tilted"])
def test_distorted_render_puts_points_where_cv2_project_points_does(one_tag, pose: Pose) -> None:
    """The renderer's remap is the inverse of `cv2.projectPoints` with the condition's
    coefficients: the three finder centres measured in the raw distorted frame lie within
    0.5 px of where OpenCV projects them."""
    scenario, r = one_tag
    img = r.render(pose, LENS)
    tag = only_tag(Pipeline(PipelineConfig(tag_size_m=0.2)).process_frame(img))
    assert tag.finders_px is not None
    expected = project_points_lens(CAM, LENS, pose, finder_world_m(scenario.products[0]))
    assert np.abs(np.array(tag.finders_px) - expected).max() < 0.5


def test_the_scanner_with_the_calibration_undoes_the_lens(one_tag) -> None:
    """With the calibration (the lens's coefficients on the renderer's intrinsics) the scanner
    puts a tag near the frame's corner back within 0.5 px of its pinhole position, with the
    side of the undistorted render; without it, it is measurably off."""
    scenario, r = one_tag
    centre_m = np.array([[0.0, 0.0, TAG_Z_M]])
    calibrated = Pipeline(PipelineConfig(tag_size_m=0.2, camera=lens_camera(CAM, LENS)))
    uncalibrated = Pipeline(PipelineConfig(tag_size_m=0.2, camera=CAM))
    for pose in POSES[1:]:
        img = r.render(pose, LENS)
        pinhole = project_points(CAM, pose, centre_m)[0][0]
        fixed, raw = only_tag(calibrated.process_frame(img)), only_tag(uncalibrated.process_frame(img))
        assert np.linalg.norm(np.array(fixed.center_px) - pinhole) < 0.5
        assert np.linalg.norm(np.array(raw.center_px) - pinhole) > 5.0  # the lens moved it 7–15 px
        if pose is not POSES[2]:  # there the pinhole frame cuts the tag: no side to compare
            ideal = only_tag(uncalibrated.process_frame(r.render(pose, PLAIN)))
            assert fixed.side_px == pytest.approx(ideal.side_px, rel=0.005)


def test_the_calibrated_camera_is_the_renderers_pinhole_with_the_coefficients() -> None:
    cam = lens_camera(CAM, LENS)
    assert cam.distortion == (-0.10, 0.02, 0.0, 0.0, 0.0) and not cam.is_pinhole
    assert np.array_equal(cam.camera_matrix(), cam.pinhole_matrix())
    assert lens_camera(CAM, PLAIN).is_pinhole


def test_the_lens_map_is_built_once_per_camera_and_lens(one_tag) -> None:
    from sitl.render import _lens_map

    _, r = one_tag
    r.render(POSES[0], LENS)
    before = _lens_map.cache_info()
    r.render(POSES[1], LENS, frame_index=1)
    after = _lens_map.cache_info()
    assert after.hits == before.hits + 1 and after.misses == before.misses


def test_rolling_shutter_stretches_along_the_flight_by_the_readout() -> None:
    """Flying at v along the heading (image up), row r is exposed (r/H − ½)·readout later and
    samples the ideal image a = v·readout·f/D px further up at the bottom than at the top: an
    ideal point at row y appears at r = (y − a/2) / (1 − a/H), so the frame stretches along
    the flight by 1/(1 − a/H). Here a = 5 m/s × 10 ms × 426.7 px / 0.8 m = 26.7 px, 8 % of 360."""
    tags = (stack("SB-000011", 0.0, 0.2, 1.0, 0.2), stack("SB-000012", 0.0, -0.2, 1.0, 0.2))
    r = Renderer(Scenario(tags, "indoor", 0), CAM)
    pose = Pose(0.0, 0.0, TOP_M + 0.8, 0.0)
    shutter = Condition(name="shutter", readout_s=0.010, noise_sigma_dn=0.0)
    still = Pipeline(PipelineConfig(tag_size_m=0.2)).process_frame(r.render(pose, shutter, speed_m_s=0.0))
    moving = Pipeline(PipelineConfig(tag_size_m=0.2)).process_frame(r.render(pose, shutter, speed_m_s=5.0))
    a = 5.0 * 0.010 * CAM.focal_px / (pose.alt_m - TOP_M)
    h = CAM.image_h_px
    assert a == pytest.approx(26.7, abs=0.1)
    assert np.allclose(r.shutter_shift_px(pose, shutter, 5.0)[[0, -1]], [-a / 2, a * (0.5 - 1 / h)])
    ys = {}
    for pid in ("SB-000011", "SB-000012"):
        y_ideal, y_seen = only_tag(still, pid).center_px[1], only_tag(moving, pid).center_px[1]
        assert y_seen == pytest.approx((y_ideal - a / 2) / (1 - a / h), abs=0.3)
        assert only_tag(moving, pid).center_px[0] == pytest.approx(only_tag(still, pid).center_px[0], abs=0.2)
        ys[pid] = (y_ideal, y_seen)
    spread_ideal = ys["SB-000012"][0] - ys["SB-000011"][0]
    spread_seen = ys["SB-000012"][1] - ys["SB-000011"][1]
    assert spread_seen / spread_ideal == pytest.approx(1 / (1 - a / h), rel=0.003)  # 8.0 % longer


# SHA-256 of frames rendered by `sitl.render` as it was before the lens, shutter and pose-error
# knobs existed (commit f128a54), same scenario, pose and frame index. The renderer is
# deterministic; if OpenCV's own resampling ever changes, make these again with that renderer.
BEFORE = {"indoor": "3512f65bd4450349c882a6ee42c8b5d16cdd105a94415d01d23c5312db5baefc",
          "outdoor": "ea29b2eda94c6cf3b20912dbca37ce30c5ac1de3f6c32e09974df28b8e6258c4"}


@pytest.mark.parametrize("name", sorted(BEFORE))
def test_default_knobs_render_byte_identical_to_before(name: str) -> None:
    scenario = place_products(box(0, 0, 40, 24), 12, 2, environment="outdoor")
    r = Renderer(scenario, CameraModel(image_w_px=320, image_h_px=180))
    p = scenario.products[0]
    pose = Pose(p.x_m + 0.5, p.y_m + 0.5, 5.0, 20.0, 2.0, -1.0)
    img = r.render(pose, PRESETS[name], 3)
    assert hashlib.sha256(img.tobytes()).hexdigest() == BEFORE[name]
    zero = replace(PRESETS[name], k1=0.0, k2=0.0, p1=0.0, p2=0.0, k3=0.0, readout_s=0.0, pose_error=EXACT)
    assert np.array_equal(r.render(pose, zero, 3), img)
    # A rolling shutter without motion, and a pose error (which only the scanner sees), change nothing.
    still = replace(PRESETS[name], readout_s=0.03, pose_error=NO_RTK)
    assert np.array_equal(r.render(pose, still, 3, speed_m_s=0.0), img)


def test_realistic_presets_carry_the_documented_camera() -> None:
    real, rtk = condition("realistic"), condition("realistic-rtk")
    assert (real.k1, real.k2, real.p1, real.p2, real.k3) == (-0.10, 0.02, 0.0, 0.0, 0.0)
    assert real.readout_s == 0.030 and real.exposure_s == pytest.approx(1 / 500)
    assert real.pose_error == NO_RTK and rtk.pose_error == RTK
    assert (NO_RTK.gnss_sigma_h_m, NO_RTK.gnss_sigma_v_m, NO_RTK.gnss_tau_s) == (1.5, 3.0, 60.0)
    assert RTK.gnss_sigma_h_m == 0.02
    assert (NO_RTK.attitude_sigma_deg, NO_RTK.heading_sigma_deg) == (0.3, 1.0)
    assert (NO_RTK.latency_s, NO_RTK.jitter_sigma_s) == (0.030, 0.010)
    assert replace(rtk, name="x", pose_error=NO_RTK) == replace(real, name="x")
    assert real.noise_sigma_dn == condition("indoor").noise_sigma_dn  # indoor light otherwise


def test_a_camera_preset_keeps_the_light_it_is_applied_to() -> None:
    out = with_camera(condition("outdoor", 4), "realistic")
    assert out.name == "outdoor+realistic" and out.seed == 4
    assert (out.sun_azimuth_deg, out.jpeg_quality, out.glare_dn) == (135.0, 70, 150.0)
    assert out.distortion == condition("realistic").distortion and out.readout_s == 0.030
    assert with_camera(condition("outdoor"), "ideal") == condition("outdoor")
    assert set(CAMERAS) == {"ideal", "realistic", "realistic-rtk"}
    assert all(set(CAMERAS[c]) == set(CAMERA_KNOBS) for c in ("realistic", "realistic-rtk"))
    assert set(CAMERA_KNOBS) <= set(Condition.__dataclass_fields__)
    with pytest.raises(ScenarioError, match="unknown camera"):
        with_camera(condition("indoor"), "fisheye")
    with pytest.raises(ScenarioError, match="readout_s"):
        Condition(name="bad", readout_s=-0.01)
