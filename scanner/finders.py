"""Sub-pixel tag geometry from the three QR finder patterns.

A finder pattern (7 × 7 modules: dark ring, light ring, dark 3 × 3 core) is symmetric about
its centre along both module axes. Each finder is sampled on a patch in module axes (±
`WINDOW_MODULES` about a first guess, `PATCH_PX_PER_MODULE`), and averaged into two profiles
through its core, one along each axis (the rows, and the columns, within `BAND_MODULES` of
the guess). Along each profile the four inner edges of the 1:1:3:1:1 pattern (light ring to
core and back, dark ring to light ring and back) are found where the profile crosses the
midpoint of its local light and dark levels (its maximum and minimum within
`ENVELOPE_MODULES`), interpolated between samples; the centre is their mean. If it lies far
from the guess, the patch is sampled again about it.

Why edges, and why the inner ones: a smooth change of light across a finder (glare, the soft
edge of a shadow, vignetting) scales and offsets the light and dark levels on both sides of
an edge alike, so the midpoint crossing stays put, while a darkness-weighted centroid (the
method before) is pulled towards the darker side: on `tests/scanner/test_tag_centre.py`'s
frames glare moved it by 0.6 px (median; 1.2 px at most), a shadow edge by up to 2 px, both
with motion blur by up to 3.1 px, and on the independent `hard` frames by up to 1.6 px. The inner edges are bounded by the finder's own
modules on both sides, so blur that spreads the data modules or the ground beyond the light
border into the patch does not shift them; blur, JPEG and bilinear sampling are symmetric.

The centres of the top-left, top-right and bottom-left finders lie (N − 7) modules apart on
an N-module symbol, so they give its side and (the midpoint of the TR–BL diagonal) its
centre. Measured on `tests/scanner/test_tag_centre.py`'s frames (3–6 px per module, any
rotation, blur, motion blur, JPEG, glare, shadow edges): the centre within 0.05 px, the side
within ±0.12 %; on 16 independent `hard` frames (`benchmarks/indep_frames.py`: straps,
glare, shadows, motion blur up to 2.5 modules) the centre within 0.4 px (median 0.04) and the
side within ±0.4 % (the darkness centroid: ±1.8 %).
Corner-based sides read 0.1–0.6 % short, which stretched every metric offset (the tag's
apparent side sets its distance) by as much: 1–2 cm over a 5–8 m pair.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import cv2
import numpy as np

from scanner.model import Point

WINDOW_MODULES = 4.2  # the patch's half-width: the finder (3.5) and most of its light border (4.5)
PATCH_PX_PER_MODULE = 4
BAND_MODULES = 1.0  # a profile averages the rows (columns) within this of the guess: the 3-module core
ENVELOPE_MODULES = 1.25  # local light and dark levels: an edge's two sides, not the light border beyond
MIN_EDGE_SHARE = 0.3  # an edge's local range, as a share of its profile's range (noise makes no edges)
CORE_MODULES = (1.8, 4.2)  # accepted width of the dark core (3 nominal, blur and sampling included)
RING_MODULES = (0.5, 1.6)  # accepted width of the light ring (1 nominal)
MAX_ITERATIONS = 2
RECENTRE_MODULES = 0.25  # a centre this far from the patch's is measured again on a patch about it
MIN_CONTRAST = 24.0  # grey levels between the patch's light and dark ends
MAX_SHIFT_MODULES = 0.6

_ENVELOPE_KERNEL = np.ones((1, 2 * round(ENVELOPE_MODULES * PATCH_PX_PER_MODULE) + 1), np.uint8)


def finder_geometry(gray: np.ndarray, corners_px: Sequence[Point], modules: int) -> tuple[Point, float] | None:
    """(centre, side) in pixels of the symbol whose TL, TR, BR, BL corners are `corners_px`,
    from its finder patterns; None when a finder cannot be measured (cut off, low contrast,
    its pattern not found, or too far from where the corners put it)."""
    centres = finder_centres(gray, corners_px, modules)
    return None if centres is None else geometry_from_finders(centres, modules)


def geometry_from_finders(centres: Sequence[Point], modules: int) -> tuple[Point, float]:
    """(centre, side) of an N-module symbol from its TL, TR, BL finder centres (N − 7 modules
    apart): the midpoint of the TR–BL diagonal, and the mean finder spacing × N / (N − 7)."""
    c_tl, c_tr, c_bl = centres
    span = modules - 7
    side = modules / span * 0.5 * (math.dist(c_tr, c_tl) + math.dist(c_bl, c_tl))
    return (0.5 * (c_tr[0] + c_bl[0]), 0.5 * (c_tr[1] + c_bl[1])), side


def finder_centres(gray: np.ndarray, corners_px: Sequence[Point], modules: int
                   ) -> tuple[Point, Point, Point] | None:
    """The TL, TR and BL finder centres in pixels of the symbol with corners `corners_px` (as
    `finder_geometry`), or None when one cannot be measured."""
    (x0, y0), (x1, y1), _, (x3, y3) = corners_px
    # Affine map from module coordinates (x right, y down, origin at the symbol's TL corner),
    # in plain floats: numpy on 2-vectors costs more than the maths.
    ex = ((x1 - x0) / modules, (y1 - y0) / modules)
    ey = ((x3 - x0) / modules, (y3 - y0) / modules)
    module_px = math.sqrt(abs(ex[0] * ey[1] - ex[1] * ey[0]))
    if module_px < 1.5:
        return None
    near, far = 3.5, modules - 3.5
    guesses = [(x0 + mx * ex[0] + my * ey[0], y0 + mx * ex[1] + my * ey[1])
               for mx, my in ((near, near), (far, near), (near, far))]
    centres = _finder_centres(gray, guesses, ex, ey)
    if centres is None:
        return None
    c_tl, c_tr, c_bl = centres
    return c_tl, c_tr, c_bl


def _finder_centres(gray: np.ndarray, guesses: Sequence[Point], ex: Point, ey: Point) -> list[Point] | None:
    """The finder centres from the edges of their profiles (module docstring), starting at
    `guesses`, with `ex`, `ey` the image vectors of one module along the symbol's axes; None if
    a patch leaves the frame, lacks contrast or shows no finder pattern."""
    p = PATCH_PX_PER_MODULE
    n = int(round(2 * WINDOW_MODULES * p))
    half = (n - 1) / 2.0
    band = slice(int(half) - round(BAND_MODULES * p), int(half) + round(BAND_MODULES * p) + 2)  # about `half`
    a00, a01, a10, a11 = ex[0] / p, ey[0] / p, ex[1] / p, ey[1] / p  # patch pixel (i, j) → image
    ox, oy = half * (a00 + a01), half * (a10 + a11)
    h, w = gray.shape[:2]
    reach = WINDOW_MODULES * p * max(abs(a00) + abs(a01), abs(a10) + abs(a11)) + 2
    centres = list(guesses)
    moved = [(0.0, 0.0)] * len(centres)  # (i, j) patch pixels from the guess, per finder
    profiles = np.empty((2 * len(centres), n), np.float32)  # finder k: row 2k along i, row 2k + 1 along j
    for _ in range(MAX_ITERATIONS):
        for k, (cx, cy) in enumerate(centres):
            if not (reach <= cx < w - reach and reach <= cy < h - reach):
                return None
            m = np.array([[a00, a01, cx - ox], [a10, a11, cy - oy]])
            patch = cv2.warpAffine(gray, m, (n, n), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP)
            dark, light, _, _ = cv2.minMaxLoc(patch)
            if light - dark < MIN_CONTRAST:
                return None
            profiles[2 * k] = cv2.reduce(patch[band], 0, cv2.REDUCE_AVG, dtype=cv2.CV_32F).ravel()
            profiles[2 * k + 1] = cv2.reduce(patch[:, band], 1, cv2.REDUCE_AVG, dtype=cv2.CV_32F).ravel()
        found = _profile_centres(profiles, half)
        if any(math.isnan(v) for v in found):
            return None
        step = 0.0
        for k, (cx, cy) in enumerate(centres):
            di, dj = found[2 * k] - half, found[2 * k + 1] - half
            centres[k] = (cx + a00 * di + a01 * dj, cy + a10 * di + a11 * dj)
            moved[k] = (moved[k][0] + di, moved[k][1] + dj)
            step = max(step, abs(di), abs(dj))
        if step < RECENTRE_MODULES * p:
            break
    if max(max(abs(i), abs(j)) for i, j in moved) > MAX_SHIFT_MODULES * p:
        return None
    return centres


def _profile_centres(profiles: np.ndarray, expected: float) -> list[float]:
    """Per profile (rows of `profiles`, float32), the sample position of the finder's centre:
    the mean of its inner edges (module docstring); NaN where the pattern is not found."""
    light = cv2.dilate(profiles, _ENVELOPE_KERNEL, borderType=cv2.BORDER_REPLICATE)
    dark = cv2.erode(profiles, _ENVELOPE_KERNEL, borderType=cv2.BORDER_REPLICATE)
    above = profiles - 0.5 * (light + dark)
    span = light - dark
    strong = span >= MIN_EDGE_SHARE * span.max(axis=1, keepdims=True)
    positive = above > 0
    edge = positive[:, 1:] != positive[:, :-1]
    edge &= strong[:, 1:]
    edge &= strong[:, :-1]
    rows, idx = np.nonzero(edge)
    s0, s1 = above[rows, idx], above[rows, idx + 1]
    at = (idx + s0 / (s0 - s1)).tolist()
    rising = (s1 > s0).tolist()
    out = [math.nan] * len(profiles)
    start = 0
    for row, count in enumerate(np.bincount(rows, minlength=len(profiles)).tolist()):
        out[row] = _core_centre(at[start:start + count], rising[start:start + count], expected)
        start += count
    return out


def _core_centre(at: list[float], rising: list[bool], expected: float) -> float:
    """The mean of the core's two edges and, where they are where they should be, the light
    ring's outer two, for the core (a falling then a rising edge, `CORE_MODULES` apart)
    nearest `expected`; NaN without one. Positions in samples, in increasing order."""
    p = PATCH_PX_PER_MODULE
    best = -1
    for k in range(len(at) - 1):
        if not rising[k] and rising[k + 1] and CORE_MODULES[0] * p <= at[k + 1] - at[k] <= CORE_MODULES[1] * p:
            if best < 0 or abs(at[k] + at[k + 1] - 2 * expected) < abs(at[best] + at[best + 1] - 2 * expected):
                best = k
    if best < 0:
        return math.nan
    edges = [at[best], at[best + 1]]
    if best >= 1 and best + 2 < len(at) and rising[best - 1] and not rising[best + 2]:
        lo, hi = RING_MODULES[0] * p, RING_MODULES[1] * p
        if lo <= at[best] - at[best - 1] <= hi and lo <= at[best + 2] - at[best + 1] <= hi:
            edges += [at[best - 1], at[best + 2]]
    return sum(edges) / len(edges)
