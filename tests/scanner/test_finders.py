"""Sub-pixel tag geometry from the finder patterns, on analytically drawn tags."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
import zxingcpp

from scanner.finders import finder_geometry
from tests.scanner.synth import TagSpec, background, draw_tag, module_matrix


def _drawn(module_px: float, angle_deg: float, blur_px: float, seed: int):
    img = background(500, 500, seed)
    payload = f"SB-{seed:06d}"
    truth = draw_tag(img, TagSpec(payload, (250.3, 249.6), module_px, angle_deg))
    img = cv2.GaussianBlur(img, (0, 0), blur_px)
    (code,) = zxingcpp.read_barcodes(img)
    p = code.position
    corners = tuple((float(q.x), float(q.y)) for q in (p.top_left, p.top_right, p.bottom_right, p.bottom_left))
    return img, corners, module_matrix(payload).shape[0], truth


@pytest.mark.parametrize(("module_px", "angle_deg", "blur_px"), [
    (3.5, 0.0, 0.5), (4.0, 17.0, 0.8), (4.0, 45.0, 0.6), (5.0, 133.0, 1.0), (6.0, 271.0, 0.4),
])
def test_side_and_centre_from_the_finders_are_unbiased(module_px, angle_deg, blur_px) -> None:
    img, corners, modules, truth = _drawn(module_px, angle_deg, blur_px, seed=int(angle_deg))
    found = finder_geometry(img, corners, modules)
    assert found is not None
    centre, side = found
    assert side == pytest.approx(truth.side_px, rel=1e-3)
    assert math.dist(centre, truth.center_px) < 0.05


@pytest.mark.parametrize(("angle_deg", "glare_dn", "shadow_share"), [
    (0.0, 120.0, 0.0), (31.0, 0.0, 0.55), (128.0, 90.0, 0.4),
])
def test_uneven_light_does_not_move_the_centre(angle_deg, glare_dn, shadow_share) -> None:
    """Glare (additive, saturating) and the soft edge of a shadow (multiplicative) across the
    finder patterns: edges stay where they are, a darkness centroid would not (0.5–2 px)."""
    img = background(500, 500, seed=7)
    truth = draw_tag(img, TagSpec("SB-271828", (250.3, 249.6), 5.0, angle_deg))
    yy, xx = np.mgrid[0:500, 0:500].astype(np.float32)
    lit = img.astype(np.float32) + glare_dn * np.exp(-((xx - 290.0) ** 2 + (yy - 215.0) ** 2) / (2 * 45.0 ** 2))
    ramp = np.clip(0.5 + (xx - yy + 30.0) / 60.0, 0.0, 1.0)
    lit *= 1.0 - shadow_share * ramp
    img = cv2.GaussianBlur(np.clip(lit, 0, 255).astype(np.uint8), (0, 0), 0.8)
    (code,) = zxingcpp.read_barcodes(img)
    p = code.position
    corners = tuple((q.x - 0.5, q.y - 0.5) for q in (p.top_left, p.top_right, p.bottom_right, p.bottom_left))
    found = finder_geometry(img, corners, module_matrix("SB-271828").shape[0])
    assert found is not None
    centre, side = found
    assert math.dist(centre, truth.center_px) < 0.1
    assert side == pytest.approx(truth.side_px, rel=2e-3)


def test_a_finder_cut_off_by_the_frame_edge_gives_none() -> None:
    img, corners, modules, _ = _drawn(4.0, 0.0, 0.5, seed=1)
    shift = corners[0][0] - 2.0  # move the symbol so its left finders touch the frame's left edge
    cut = np.ascontiguousarray(img[:, int(shift):])
    moved = tuple((x - int(shift), y) for x, y in corners)
    assert finder_geometry(cut, moved, modules) is None


def test_a_flat_region_gives_none() -> None:
    flat = np.full((300, 300), 128, np.uint8)
    corners = ((100.0, 100.0), (184.0, 100.0), (184.0, 184.0), (100.0, 184.0))
    assert finder_geometry(flat, corners, 21) is None
