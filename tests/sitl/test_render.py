"""The camera: projection geometry, tag reprojection, decodability at the planned altitude."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
import zxingcpp
from shapely.geometry import box

from sitl.errors import ScenarioError
from sitl.render import Pose, Renderer, ground_footprint_m, pixel_to_plane, project_points, rotation_world_to_camera
from sitl.scenario import place_products
from yardcore.camera import CameraModel, readable_altitude_m

CAM_1080 = CameraModel(image_w_px=1920, image_h_px=1080)
CAM_4K = CameraModel()


@pytest.fixture(scope="module")
def scenario():
    return place_products(box(0, 0, 40, 24), 6, 2, environment="indoor")


def test_rotation_is_orthonormal_and_nadir_is_north_up() -> None:
    for pose in (Pose(0, 0, 10, 0), Pose(3, 4, 10, 123, 5, -7)):
        r = rotation_world_to_camera(pose)
        assert np.allclose(r @ r.T, np.eye(3)) and math.isclose(np.linalg.det(r), 1.0)
    cam = CAM_1080
    uv, depth = project_points(cam, Pose(0, 0, 10, 0), np.array([[0, 0, 0], [0, 1, 0], [1, 0, 0]]))
    assert np.allclose(uv[0], (960, 540)) and np.allclose(depth, 10)
    assert uv[1][1] < 540 and math.isclose(uv[1][0], 960)  # north is up
    assert uv[2][0] > 960 and math.isclose(uv[2][1], 540)  # east is right
    uv, _ = project_points(cam, Pose(0, 0, 10, 90), np.array([[0, 1, 0]]))
    assert uv[0][0] < 960  # heading east: north is on the left
    # Nose up: the camera looks ahead, so the point under the vehicle moves down in the image.
    uv, _ = project_points(cam, Pose(0, 0, 10, 0, 0, 5), np.array([[0, 0, 0]]))
    assert uv[0][1] > 540
    # Right wing down: the camera axis swings to the left, so the point below appears right.
    uv, _ = project_points(cam, Pose(0, 0, 10, 0, 5, 0), np.array([[0, 0, 0]]))
    assert uv[0][0] > 960


def test_footprint_matches_the_shared_camera_model() -> None:
    fp = ground_footprint_m(CAM_4K, Pose(10, 20, 8, 0))
    w, h = CAM_4K.footprint_m(8)
    assert np.allclose(fp.max(0) - fp.min(0), (w, h), rtol=1e-9)
    pts = pixel_to_plane(CAM_4K, Pose(1, 2, 9, 33, 3, 4), np.array([[100.0, 200.0]]), 1.2)
    uv, _ = project_points(CAM_4K, Pose(1, 2, 9, 33, 3, 4), np.array([[*pts[0], 1.2]]))
    assert np.allclose(uv[0], (100, 200), atol=1e-6)


def label_centroid_px(img: np.ndarray, guess: np.ndarray, radius_px: int) -> np.ndarray:
    """Centre of the white label nearest `guess`, measured from the image alone (filled outer contour)."""
    gray = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    x0, y0 = (np.round(guess) - radius_px).astype(int)
    roi = gray[y0:y0 + 2 * radius_px, x0:x0 + 2 * radius_px]
    mask = (roi > 200).astype(np.uint8)
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    outer = max(contours, key=cv2.contourArea)
    filled = np.zeros_like(mask)
    cv2.drawContours(filled, [outer], -1, 1, -1)
    m = cv2.moments(filled, binaryImage=True)
    return np.array([m["m10"] / m["m00"] + x0, m["m01"] / m["m00"] + y0])


POSES = [(0.0, 0.0, 4.0, 0.0, 0.0, 0.0), (0.7, -0.4, 4.5, 37.0, 4.0, -3.0),
         (-0.9, 0.5, 5.0, 200.0, -6.0, 5.0), (0.3, 0.6, 3.5, 300.0, 8.0, 8.0)]


@pytest.mark.parametrize("cam", [CAM_1080, CAM_4K], ids=["1080p", "4k"])
def test_rendered_tags_reproject_to_their_true_position(scenario, cam) -> None:
    r = Renderer(scenario, cam)
    poses = POSES if cam is CAM_1080 else POSES[1:3]
    for p in scenario.products[:2]:
        for dx, dy, alt, hd, roll, pitch in poses:
            pose = Pose(p.x_m + dx, p.y_m + dy, p.height_m + alt, hd, roll, pitch)
            img = r.render(pose)
            truth = project_points(cam, pose, np.array([[p.x_m, p.y_m, p.height_m]]))[0][0]
            measured = label_centroid_px(img, truth, int(0.3 * cam.focal_px / alt))
            assert np.linalg.norm(measured - truth) < 1.0, (p.id, pose)
            found = {b.text: b for b in zxingcpp.read_barcodes(cv2.cvtColor(img, cv2.COLOR_BGR2GRAY))}
            assert p.id in found
            pos = found[p.id].position
            corners = np.array([[q.x, q.y] for q in (pos.top_left, pos.top_right, pos.bottom_right, pos.bottom_left)])
            assert np.linalg.norm(corners.mean(0) - truth) < 3.0


def test_indoor_tags_decode_at_the_planners_readable_altitude() -> None:
    """At the altitude the planner flies (4 px per module on the tallest stacks), every tag
    fully in a 4K indoor frame decodes, lower stacks included."""
    alt = readable_altitude_m(CAM_4K, 0.20, 25, 1.5)
    scenario = place_products(box(0, 0, 60, 30), 30, 11, environment="indoor")
    r = Renderer(scenario, CAM_4K)
    expected_total = 0
    decoded_total = 0
    for p in scenario.products[:3]:
        pose = Pose(p.x_m + 0.4, p.y_m - 0.3, alt, 0.0)
        img = r.render(pose)
        texts = {b.text for b in zxingcpp.read_barcodes(cv2.cvtColor(img, cv2.COLOR_BGR2GRAY))}
        inside = []
        for q in r.visible_products(pose):
            uv, _ = project_points(CAM_4K, pose, r.label_corners_m(q))
            if (uv.min(0) > 2).all() and (uv.max(0) < (CAM_4K.image_w_px - 2, CAM_4K.image_h_px - 2)).all():
                inside.append(q.id)
        assert p.id in inside
        assert set(inside) <= texts, set(inside) - texts
        expected_total += len(inside)
        decoded_total += len(set(inside) & texts)
    assert decoded_total == expected_total >= 3


def test_only_products_in_view_are_drawn(scenario) -> None:
    r = Renderer(scenario, CAM_1080)
    p = scenario.products[0]
    pose = Pose(p.stack_x_m, p.stack_y_m, 5.0, 0.0)
    assert p in r.visible_products(pose)
    far = Pose(-500.0, -500.0, 5.0, 0.0)
    assert r.visible_products(far) == []
    assert r.render(far).shape == (1080, 1920, 3)


def test_render_is_deterministic(scenario) -> None:
    r = Renderer(scenario, CAM_1080)
    p = scenario.products[1]
    pose = Pose(p.x_m, p.y_m, 5.0, 10.0, 1.0, 2.0)
    assert np.array_equal(r.render(pose), Renderer(scenario, CAM_1080).render(pose))


def test_impossible_poses_are_refused(scenario) -> None:
    r = Renderer(scenario, CAM_1080)
    with pytest.raises(ScenarioError, match="tilt"):
        r.render(Pose(0, 0, 10, 0, 40, 0))
    p = scenario.products[0]
    with pytest.raises(ScenarioError, match="stack tops in view"):
        r.render(Pose(p.stack_x_m, p.stack_y_m, p.height_m + 0.1, 0))


def test_low_flight_is_fine_away_from_the_stacks(scenario) -> None:
    r = Renderer(scenario, CAM_1080)
    assert r.render(Pose(-200.0, -200.0, 1.0, 0.0)).shape == (1080, 1920, 3)  # climbing over the dock
    with pytest.raises(ScenarioError, match="minimum"):
        r.render(Pose(-200.0, -200.0, 0.0, 0.0))


def test_a_frame_with_rings_beside_the_tags_puts_the_products_at_the_ring_centres() -> None:
    """The scanner reads the rendered markers beside their tags (Algorithm 2): every product
    whose ring is in view sits at the ring's true centre, not at its tag's."""
    from scanner.pipeline import Pipeline, PipelineConfig
    from sitl.scenario import LayoutSpec

    scenario = place_products(box(0, 0, 60, 30), 30, 11, LayoutSpec(ring_placement="beside", ring_share=1.0),
                              environment="indoor")
    r = Renderer(scenario, CAM_4K)
    alt = readable_altitude_m(CAM_4K, 0.20, 25, 1.5)
    by_id = scenario.by_id()
    pipeline = Pipeline(PipelineConfig(tag_size_m=0.20, camera=CAM_4K))
    checked = 0
    for p in scenario.products[:3]:
        pose = Pose(p.stack_x_m + 0.3, p.stack_y_m - 0.2, alt, 25.0)
        for d in pipeline.process_frame(r.render(pose)).detections:
            q = by_id[d.id]
            ring_uv = project_points(CAM_4K, pose, np.array([[q.x_m, q.y_m, q.height_m]]))[0][0]
            tag_uv = project_points(CAM_4K, pose, np.array([[*q.tag_xy_m, q.height_m]]))[0][0]
            margin = 0.2 * CAM_4K.focal_px / (alt - q.height_m)  # the marker's disc well inside
            if not (margin < ring_uv[0] < CAM_4K.image_w_px - margin and margin < ring_uv[1] < CAM_4K.image_h_px - margin):
                continue
            assert d.ring is not None, d.id
            assert np.linalg.norm(np.array(d.position_px) - ring_uv) < 1.5, (d.id, d.position_px, ring_uv)
            assert np.linalg.norm(tag_uv - ring_uv) > 1.5 * d.tag.side_px  # the position left the tag
            checked += 1
    assert checked >= 4
