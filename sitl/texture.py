"""Procedural textures, made once per scenario: tileable ground and the printed tag labels.

Ground tiles are periodic by construction (FFT-filtered noise, stones placed with
wrap-around, joints at a divisor of the tile), so the renderer tiles them with
`cv2.BORDER_WRAP`. Each tile comes as a mip pyramid so that a high camera does not alias.

Tag labels are grayscale images with an alpha channel: a white square label with the QR
symbol (made by `segno`, version fixed by the module count) or, for products with a ring
around the tag, a white disc with a black ring printed around the symbol. A ring beside
the tag is a label of its own (`make_marker`): a white disc with the black ring.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np
import segno

from sitl.scenario import RingSpec, TagSpec

GROUND_TILE_PX = 2048
GROUND_M_PX = 0.005
TAG_PX_PER_MODULE = 8
PAPER_WHITE = 235
INK_BLACK = 28


@dataclass(frozen=True)
class GroundTexture:
    """A tileable BGR ground tile as a mip pyramid; level k has `m_px * 2**k` metres per pixel."""

    levels: tuple[np.ndarray, ...]
    m_px: float

    def level_for(self, gsd_m_px: float) -> tuple[np.ndarray, float]:
        """The level nearest the image's ground sample distance (never minifying by > 1.4×)."""
        k = 0
        while k + 1 < len(self.levels) and self.m_px * 2 ** (k + 1) <= 1.4 * gsd_m_px:
            k += 1
        return self.levels[k], self.m_px * 2**k


def _fbm(rng: np.random.Generator, size: int, beta: float) -> np.ndarray:
    """Periodic fractal noise with a 1/f^beta amplitude spectrum, normalised to unit variance."""
    f = np.fft.fftfreq(size)
    r = np.hypot(f[:, None], f[None, :])
    r[0, 0] = 1.0
    spectrum = (rng.standard_normal((size, size)) + 1j * rng.standard_normal((size, size))) / r**beta
    spectrum[0, 0] = 0.0
    field = np.fft.ifft2(spectrum).real.astype(np.float32)
    return field / (field.std() + 1e-9)


def _concrete(rng: np.random.Generator, size: int) -> np.ndarray:
    """Smooth floor concrete: fractal stains, fine grain, saw-cut joints every half tile."""
    gray = 150 + 9 * _fbm(rng, size, 1.4) + 5 * rng.standard_normal((size, size)).astype(np.float32)
    img = np.clip(gray, 0, 255).astype(np.uint8)
    for k in range(2):
        c = k * size // 2
        img[:, c:c + 2] = (img[:, c:c + 2] * 0.55).astype(np.uint8)
        img[c:c + 2, :] = (img[c:c + 2, :] * 0.55).astype(np.uint8)
    bgr = cv2.merge([img, img, (img * 0.98).astype(np.uint8)])
    return bgr


def _gravel(rng: np.random.Generator, size: int) -> np.ndarray:
    """Yard gravel on compacted earth: brown-grey base, thousands of stones with wrap-around."""
    base = 118 + 14 * _fbm(rng, size, 1.2)
    img = np.stack([base * 0.86, base * 0.95, base * 1.05], axis=-1)
    img = np.clip(img, 0, 255).astype(np.uint8)
    n = size * size // 90
    xs, ys = rng.integers(0, size, n), rng.integers(0, size, n)
    rs = rng.integers(2, 6, n)
    tones = rng.normal(122, 22, n).clip(50, 220)
    tints = rng.normal(1.0, 0.035, (n, 3)).clip(0.9, 1.1)
    for x, y, r, tone, tint in zip(xs, ys, rs, tones, tints):
        colour = tuple(float(min(255.0, tone * t)) for t in tint)
        for dx in (-size, 0, size):
            for dy in (-size, 0, size):
                cx, cy = x + dx, y + dy
                if -r <= cx < size + r and -r <= cy < size + r:
                    cv2.circle(img, (int(cx), int(cy)), int(r), colour, -1, cv2.LINE_AA)
    return img


@lru_cache(maxsize=4)
def ground_texture(environment: str, seed: int, size_px: int = GROUND_TILE_PX,
                   m_px: float = GROUND_M_PX) -> GroundTexture:
    """The ground tile of an environment ('indoor': concrete, 'outdoor': gravel)."""
    rng = np.random.default_rng([seed, 0x6A])
    tile = _concrete(rng, size_px) if environment == "indoor" else _gravel(rng, size_px)
    levels = [tile]
    while levels[-1].shape[0] > 64:
        prev = levels[-1]
        levels.append(cv2.resize(prev, (prev.shape[1] // 2, prev.shape[0] // 2), interpolation=cv2.INTER_AREA))
    return GroundTexture(tuple(levels), m_px)


@dataclass(frozen=True)
class TagImage:
    """A label as a pyramid of (gray, alpha) images and the label's physical side length.

    Level k has `px_per_module / 2**k` pixels per module. Pixel (0, 0)'s corner is the
    label's top-left corner; the label spans [0, side_px] in continuous pixel coordinates.
    """

    levels: tuple[tuple[np.ndarray, np.ndarray], ...]
    side_m: float
    px_per_module: float

    def level_for(self, px_per_module_needed: float) -> tuple[np.ndarray, np.ndarray, float]:
        """The coarsest level with at least the needed resolution, and its pixels per metre."""
        k = 0
        while k + 1 < len(self.levels) and self.px_per_module / 2 ** (k + 1) >= px_per_module_needed:
            k += 1
        gray, alpha = self.levels[k]
        return gray, alpha, gray.shape[1] / self.side_m


def qr_modules(payload: str, modules: int) -> np.ndarray:
    """The QR symbol of `payload` as a (modules × modules) array, 1 = dark."""
    version = (modules - 17) // 4
    qr = segno.make_qr(payload, version=version, error="m", boost_error=False)
    return np.asarray(qr.matrix, dtype=np.uint8)


def label_side_m(tag: TagSpec, ring: RingSpec | None) -> float:
    return 2 * ring.label_radius_m if ring is not None else tag.label_m


def make_label(payload: str, tag: TagSpec, ring: RingSpec | None,
               px_per_module: int = TAG_PX_PER_MODULE) -> tuple[np.ndarray, np.ndarray, float]:
    """(gray, alpha, side_m) of the printed label: symbol centred, ring around it if given."""
    module_m = tag.module_m
    side_m = label_side_m(tag, ring)
    px_m = px_per_module / module_m
    side_px = int(round(side_m * px_m))
    gray = np.full((side_px, side_px), PAPER_WHITE, np.uint8)
    sym = qr_modules(payload, tag.modules)
    sym_img = np.where(np.kron(sym, np.ones((px_per_module, px_per_module), np.uint8)) > 0,
                       INK_BLACK, PAPER_WHITE).astype(np.uint8)
    n = sym_img.shape[0]
    o = (side_px - n) // 2
    gray[o:o + n, o:o + n] = sym_img
    side_m = side_px / px_m  # exact after rounding, so the symbol stays centred
    c = (side_px - 1) / 2.0
    if ring is None:
        alpha = np.full((side_px, side_px), 255, np.uint8)
    else:
        alpha = np.zeros((side_px, side_px), np.uint8)
        shift = 4
        centre = (int(round(c * 2**shift)), int(round(c * 2**shift)))
        cv2.circle(alpha, centre, int(round(side_px / 2 * 2**shift)), 255, -1, cv2.LINE_AA, shift)
        cv2.circle(gray, centre, int(round(ring.radius_m * px_m * 2**shift)), INK_BLACK,
                   max(1, int(round(ring.width_m * px_m))), cv2.LINE_AA, shift)
    return gray, alpha, side_m


def make_marker(ring: RingSpec, tag: TagSpec, px_per_module: int = TAG_PX_PER_MODULE
                ) -> tuple[np.ndarray, np.ndarray, float]:
    """(gray, alpha, side_m) of a ring marker on its own white disc label, printed at the
    tags' resolution (`px_per_module` per module of `tag`) so one pyramid level serves both."""
    px_m = px_per_module / tag.module_m
    side_px = int(round(2 * ring.label_radius_m * px_m))
    gray = np.full((side_px, side_px), PAPER_WHITE, np.uint8)
    alpha = np.zeros((side_px, side_px), np.uint8)
    shift = 4
    c = int(round((side_px - 1) / 2.0 * 2**shift))
    cv2.circle(alpha, (c, c), int(round(side_px / 2 * 2**shift)), 255, -1, cv2.LINE_AA, shift)
    cv2.circle(gray, (c, c), int(round(ring.radius_m * px_m * 2**shift)), INK_BLACK,
               max(1, int(round(ring.width_m * px_m))), cv2.LINE_AA, shift)
    return gray, alpha, side_px / px_m


def tag_pyramid(gray: np.ndarray, alpha: np.ndarray, side_m: float, px_per_module: float) -> TagImage:
    levels = [(gray, alpha)]
    while levels[-1][0].shape[0] >= 32 and px_per_module / 2 ** len(levels) >= 0.5:
        g, a = levels[-1]
        size = (g.shape[1] // 2, g.shape[0] // 2)
        levels.append((cv2.resize(g, size, interpolation=cv2.INTER_AREA),
                       cv2.resize(a, size, interpolation=cv2.INTER_AREA)))
    return TagImage(tuple(levels), side_m, px_per_module)


def occlude_label(gray: np.ndarray, rng: np.random.Generator, fraction: float) -> np.ndarray:
    """Cover about `fraction` of the label with a strap across it or a dirt patch."""
    out = gray.copy()
    side = gray.shape[0]
    if rng.random() < 0.5:
        width = max(2, int(side * fraction))
        pos = int(rng.uniform(0.1, 0.9) * side)
        angle = rng.uniform(0, math.pi)
        d = np.array([math.cos(angle), math.sin(angle)]) * side
        c = np.array([pos, rng.uniform(0.2, 0.8) * side])
        p1, p2 = (c - d).astype(int), (c + d).astype(int)
        cv2.line(out, tuple(int(v) for v in p1), tuple(int(v) for v in p2), 55, width, cv2.LINE_AA)
    else:
        area = fraction * side * side
        for _ in range(6):
            r = math.sqrt(area / 6 / math.pi) * rng.uniform(0.6, 1.4)
            centre = (int(rng.uniform(0.2, 0.8) * side), int(rng.uniform(0.2, 0.8) * side))
            cv2.circle(out, centre, max(1, int(r)), int(rng.uniform(70, 110)), -1, cv2.LINE_AA)
    return out


def damage_label(gray: np.ndarray, rng: np.random.Generator, fraction: float) -> np.ndarray:
    """Tear off a corner, scratch and fade the print over about `fraction` of the label."""
    out = gray.astype(np.float32)
    side = gray.shape[0]
    fade = rng.uniform(0.45, 0.7)
    out = PAPER_WHITE - (PAPER_WHITE - out) * fade
    for _ in range(int(12 * fraction * 10)):
        p1 = rng.uniform(0, side, 2).astype(int)
        p2 = (p1 + rng.normal(0, side * 0.3, 2)).astype(int)
        cv2.line(out, tuple(int(v) for v in p1), tuple(int(v) for v in p2), float(PAPER_WHITE), max(1, side // 100))
    corner = int(side * math.sqrt(fraction) * 0.9)
    if corner > 0:
        tri = np.array([[side, side - corner], [side, side], [side - corner, side]], np.int32)
        cv2.fillConvexPoly(out, tri, 150.0)
    return np.clip(out, 0, 255).astype(np.uint8)
