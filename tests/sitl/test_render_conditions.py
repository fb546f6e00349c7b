"""Each condition preset changes the image statistics the way `sitl.conditions` documents."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from shapely.geometry import box

from sitl.conditions import PRESETS, condition
from sitl.errors import ScenarioError
from sitl.render import Pose, Renderer, project_points, sun_vector
from sitl.scenario import place_products
from yardcore.camera import CameraModel

CAM = CameraModel(image_w_px=960, image_h_px=540)


@pytest.fixture(scope="module")
def setup():
    scenario = place_products(box(0, 0, 40, 24), 12, 2, environment="outdoor")
    r = Renderer(scenario, CAM)
    p = scenario.products[0]
    pose = Pose(p.x_m + 0.5, p.y_m + 0.5, 5.0, 0.0)
    frames = {name: (r.render(pose, c, 0), r.render(pose, c, 1)) for name, c in PRESETS.items()}
    return scenario, r, pose, frames


def gray(img: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(img, cv2.COLOR_BGR2GRAY).astype(np.float32)


def temporal_noise(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.std(a.astype(np.float32) - b.astype(np.float32)) / np.sqrt(2))


def sharpness(img: np.ndarray) -> float:
    return float(cv2.Laplacian(gray(img), cv2.CV_32F).var())


def blockiness(img: np.ndarray) -> float:
    d = np.abs(np.diff(gray(img), axis=1))
    return float(d[:, 7::8].mean() / d.mean())


def test_indoor_is_even_with_mild_noise(setup) -> None:
    _, _, _, f = setup
    a, b = f["indoor"]
    assert 1.0 < temporal_noise(a, b) < 3.0
    g = gray(a)
    assert abs(g[:, :150].mean() - g[:, -150:].mean()) < 25  # no imposed gradient
    assert np.mean(g >= 250) < 1e-3


def test_low_light_darkens_and_is_noisier(setup) -> None:
    _, _, _, f = setup
    ratio = gray(f["low-light"][0]).mean() / gray(f["indoor"][0]).mean()
    assert 0.15 < ratio < 0.32
    assert temporal_noise(*f["low-light"]) > 2.5 * temporal_noise(*f["indoor"])
    b, g, r = (f["low-light"][0][:, :, k].mean() for k in range(3))
    assert b > r  # blue-shifted


def test_noise_preset_has_sigma_12(setup) -> None:
    _, _, _, f = setup
    assert 10.0 < temporal_noise(*f["noise"]) < 13.0


def test_blur_smooths_along_the_flight(setup) -> None:
    scenario, r, pose, f = setup
    assert sharpness(f["blur"][0]) < 0.5 * sharpness(f["indoor"][0])
    g, g0 = gray(f["blur"][0]), gray(f["indoor"][0])
    along = np.abs(np.diff(g, axis=0)).mean() / np.abs(np.diff(g0, axis=0)).mean()
    across = np.abs(np.diff(g, axis=1)).mean() / np.abs(np.diff(g0, axis=1)).mean()
    assert along < 0.8 * across  # the streak runs along the image's vertical (forward) axis
    still = r.render(pose, condition("blur"), speed_m_s=0.0)
    assert np.array_equal(still, f["indoor"][0])  # no speed, no blur


def test_rain_lowers_contrast_and_adds_moving_streaks(setup) -> None:
    _, _, _, f = setup
    assert gray(f["rain"][0]).std() < 0.75 * gray(f["indoor"][0]).std()
    assert temporal_noise(*f["rain"]) > 1.5 * temporal_noise(*f["indoor"])


def test_outdoor_has_shadows_gradient_glare_and_jpeg(setup) -> None:
    _, _, _, f = setup
    out, ind = gray(f["outdoor"][0]), gray(f["indoor"][0])
    assert np.mean(out < 60) > np.mean(ind < 60) + 0.03  # cast shadows
    gradient = abs(out[:, :150].mean() - out[:, -150:].mean()) + abs(out[:80].mean() - out[-80:].mean())
    assert gradient > 10
    assert blockiness(f["outdoor"][0]) > blockiness(f["indoor"][0]) + 0.2


def test_shadows_darken_without_other_effects(setup) -> None:
    _, _, _, f = setup
    sh, ind = gray(f["shadows"][0]), gray(f["indoor"][0])
    assert np.mean(sh < 60) > np.mean(ind < 60) + 0.05
    assert abs(blockiness(f["shadows"][0]) - blockiness(f["indoor"][0])) < 0.05


def test_glare_saturates_a_spot(setup) -> None:
    """With the camera placed so that the sun's reflection falls on a stack top."""
    scenario, r, _, _ = setup
    p = scenario.products[0]
    s = sun_vector(condition("glare"))
    alt = 5.0
    cz = alt - p.height_m
    pose = Pose(p.stack_x_m - cz * s[0] / s[2], p.stack_y_m - cz * s[1] / s[2], alt, 0.0)
    glare, plain = gray(r.render(pose, condition("glare"))), gray(r.render(pose, condition("indoor")))
    assert np.mean(glare >= 250) > np.mean(plain >= 250) + 0.002
    assert glare.mean() > plain.mean() + 2


def test_jpeg_adds_block_artefacts(setup) -> None:
    _, _, _, f = setup
    assert blockiness(f["jpeg"][0]) > blockiness(f["indoor"][0]) + 0.5


@pytest.mark.parametrize("name", ["occlusion", "damage"])
def test_occlusion_and_damage_hit_the_documented_share_of_tags(name: str) -> None:
    scenario = place_products(box(0, 0, 100, 60), 90, 4, environment="indoor")
    cond = condition(name)
    idx = 0 if name == "occlusion" else 1
    hit = [p for p in scenario.products if Renderer.label_state(p, cond)[idx]]
    assert 0.25 < len(hit) / 90 < 0.55
    r = Renderer(scenario, CAM)
    spared = next(p for p in scenario.products if not Renderer.label_state(p, cond)[idx])
    for p, changed in ((hit[0], True), (spared, False)):
        pose = Pose(p.x_m, p.y_m, p.height_m + 2.5, 0.0)
        a, b = r.render(pose, condition("indoor")), r.render(pose, cond)
        u, v = project_points(CAM, pose, np.array([[p.x_m, p.y_m, p.height_m]]))[0][0]
        roi = (slice(int(v) - 30, int(v) + 30), slice(int(u) - 30, int(u) + 30))
        diff = np.abs(a[roi].astype(int) - b[roi].astype(int)).mean()
        assert (diff > 3) == changed, (p.id, diff)


def test_conditions_are_deterministic_and_named() -> None:
    assert condition("rain", 3) == condition("rain", 3)
    with pytest.raises(ScenarioError, match="unknown condition"):
        condition("fog")


def test_a_taller_stack_shades_its_lower_neighbours_top() -> None:
    from sitl.conditions import Condition
    from sitl.scenario import Product, Scenario

    def stack(pid: str, y_m: float, height_m: float) -> Product:
        return Product(pid, 2.0, y_m, 0.0, y_m, 90.0, 6.0, 1.2, height_m, 0.0, False)

    low, tall = stack("SB-000001", 1.7, 0.4), stack("SB-000002", 0.0, 1.5)  # tall one 0.5 m south
    scenario = Scenario((low, tall), "indoor", 0)
    sun = Condition(name="low sun", sun_azimuth_deg=180.0, sun_elevation_deg=30.0, shadow_strength=0.6,
                    noise_sigma_dn=0.0)
    r = Renderer(scenario, CAM)
    pose = Pose(-1.5, 1.7, 5.0, 0.0)  # over the low stack, away from its tag
    img = gray(r.render(pose, sun))
    no_shadow = Condition(name="no shadow", sun_azimuth_deg=180.0, sun_elevation_deg=30.0, noise_sigma_dn=0.0)
    lit = gray(r.render(pose, no_shadow))
    # The shadow reaches 1.1 m × cot(30°) − 0.5 m ≈ 1.4 m onto the 1.2 m wide low top: all of it.
    for y_m in (1.25, 2.25):  # near its south and its north edge
        u, v = project_points(CAM, pose, np.array([[-1.5, y_m, 0.4]]))[0][0]
        patch = (slice(int(v) - 3, int(v) + 4), slice(int(u) - 3, int(u) + 4))
        assert img[patch].mean() < 0.6 * lit[patch].mean()
