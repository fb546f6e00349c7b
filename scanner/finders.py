"""Sub-pixel tag geometry from the three QR finder patterns.

A finder pattern (7 × 7 modules: dark ring, light ring, dark 3 × 3 core) sits in a light
border at least one module wide (the separator inside, the quiet zone outside), so within
4.5 modules of its centre everything that is dark belongs to it, and its darkness is
symmetric about its centre. The darkness-weighted centroid of a window of ±`WINDOW_MODULES`
about a first guess is therefore the centre itself, with blur, JPEG and bilinear sampling
all symmetric, and unbiased however far (within the light border) the guess was off; the
window is re-centred on it while it still moves, in case the guess was far.

The centres of the top-left, top-right and bottom-left finders lie (N − 7) modules apart on
an N-module symbol, so they give its side and (the midpoint of the TR–BL diagonal) its
centre. Measured on analytically drawn tags (`tests/scanner/synth.py`, 3.5–6 px per module,
any rotation), the side is within ±0.1 % without bias; corner-based estimates read 0.1–0.6 %
short, which stretched every metric offset (the tag's apparent side sets its distance) by
as much: 1–2 cm over a 5–8 m pair.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import cv2
import numpy as np

from scanner.model import Point

WINDOW_MODULES = 4.2  # < 4.5: the light border ends half a module further out
PATCH_PX_PER_MODULE = 4
MAX_ITERATIONS = 3
SETTLED_MODULES = 0.05
MIN_CONTRAST = 24.0  # grey levels between the window's light and dark ends
MAX_SHIFT_MODULES = 0.6


def finder_geometry(gray: np.ndarray, corners_px: Sequence[Point], modules: int) -> tuple[Point, float] | None:
    """(centre, side) in pixels of the symbol whose TL, TR, BR, BL corners are `corners_px`,
    from its finder patterns; None when a finder cannot be measured (cut off, low contrast,
    or too far from where the corners put it)."""
    tl, tr, _, bl = (np.asarray(c, np.float64) for c in corners_px)
    # Affine map from module coordinates (x right, y down, origin at the symbol's TL corner).
    ex, ey = (tr - tl) / modules, (bl - tl) / modules
    module_px = math.sqrt(abs(ex[0] * ey[1] - ex[1] * ey[0]))
    if module_px < 1.5:
        return None
    near, far = 3.5, modules - 3.5
    guesses = np.array([tl + mx * ex + my * ey for mx, my in ((near, near), (far, near), (near, far))])
    centres = _finder_centres(gray, guesses, ex, ey)
    if centres is None:
        return None
    c_tl, c_tr, c_bl = centres
    span = modules - 7
    side = modules / span * 0.5 * float(np.linalg.norm(c_tr - c_tl) + np.linalg.norm(c_bl - c_tl))
    return (float(c_tr[0] + c_bl[0]) / 2.0, float(c_tr[1] + c_bl[1]) / 2.0), side


def _finder_centres(gray: np.ndarray, guesses: np.ndarray, ex: np.ndarray, ey: np.ndarray) -> np.ndarray | None:
    """(3, 2) darkness centroids of the ±WINDOW_MODULES windows about `guesses`, each window
    re-centred on its centroid until it moves by less than SETTLED_MODULES."""
    n = int(round(2 * WINDOW_MODULES * PATCH_PX_PER_MODULE))
    half = (n - 1) / 2.0
    step = 1.0 / PATCH_PX_PER_MODULE
    # Patch pixel (i, j) → image point: plain floats, numpy on 2-vectors costs more than the maths.
    a00, a01, a10, a11 = float(ex[0]) * step, float(ey[0]) * step, float(ex[1]) * step, float(ey[1]) * step
    ox, oy = half * (a00 + a01), half * (a10 + a11)
    h, w = gray.shape[:2]
    reach = WINDOW_MODULES * PATCH_PX_PER_MODULE * max(abs(a00) + abs(a01), abs(a10) + abs(a11)) + 2
    out = []
    for gx, gy in guesses.tolist():
        cx, cy, moved_i, moved_j = gx, gy, 0.0, 0.0
        for _ in range(MAX_ITERATIONS):
            if not (reach <= cx < w - reach and reach <= cy < h - reach):
                return None
            m = np.array([[a00, a01, cx - ox], [a10, a11, cy - oy]])
            patch = cv2.warpAffine(gray, m, (n, n), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP)
            dark, light, _, _ = cv2.minMaxLoc(patch)
            if light - dark < MIN_CONTRAST:
                return None
            # Weight = darkness beyond a quarter of the range (background noise gets none; the
            # subtraction saturates at 0); the centroid does not depend on the weight's scale.
            mom = cv2.moments(cv2.subtract(light - 0.25 * (light - dark), patch))
            if mom["m00"] <= 0.0:
                return None
            di, dj = mom["m10"] / mom["m00"] - half, mom["m01"] / mom["m00"] - half
            cx, cy = cx + a00 * di + a01 * dj, cy + a10 * di + a11 * dj
            moved_i, moved_j = moved_i + di, moved_j + dj
            if max(abs(di), abs(dj)) * step < SETTLED_MODULES:
                break
        if max(abs(moved_i), abs(moved_j)) * step > MAX_SHIFT_MODULES:
            return None
        out.append((cx, cy))
    return np.array(out)
