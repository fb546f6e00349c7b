"""Named imaging conditions: lighting, weather and sensor effects with documented knobs.

A `Condition` is an immutable set of knobs; the renderer applies them deterministically
under `seed` (and the frame index, for per-frame noise and rain). The presets:

============  ==============================================================================
indoor        even overhead light, no cast shadows, mild sensor noise (σ 2 DN).
outdoor       sun at azimuth 135°, elevation 58°: cast shadows (55 % darker), a brightness
              gradient (±12 %) and vignetting, specular glare on stack tops and tags, noise
              σ 3 DN and JPEG compression at quality 70.
low-light     indoor at 22 % of the light, blue-shifted, noise σ 7 DN (mean brightness ≈ ×0.25).
rain          outdoor light under overcast: contrast × 0.6 towards a haze level, rain streaks,
              no cast shadows, noise σ 4 DN.
blur          indoor plus motion blur of the planned speed over a 1/250 s exposure.
noise         indoor with heavy sensor noise (σ 12 DN).
occlusion     indoor; 40 % of tags partly covered (a strap or dirt over ~25 % of the label).
damage        indoor; 40 % of tags damaged (faded print, scratches, a torn-off corner).
glare         indoor light plus a strong specular glare spot (sun reflection) on metal and tags.
shadows       outdoor sun and cast shadows only (no glare, no gradient, no JPEG).
jpeg          indoor, then JPEG-compressed at quality 25 (8×8 block artefacts).
============  ==============================================================================
"""

from __future__ import annotations

from dataclasses import dataclass, replace

from sitl.errors import ScenarioError


@dataclass(frozen=True)
class Condition:
    """Knobs of one imaging condition. Intensities are in 8-bit digital numbers (DN)."""

    name: str
    seed: int = 0
    light: float = 1.0                     # global exposure gain
    tint_bgr: tuple[float, float, float] = (1.0, 1.0, 1.0)
    sun_azimuth_deg: float | None = None   # None: even overhead light, no cast shadows
    sun_elevation_deg: float = 50.0
    shadow_strength: float = 0.0           # fraction of light removed inside cast shadows
    gradient: float = 0.0                  # ± gain change across the frame
    gradient_angle_deg: float = 30.0       # direction of the gradient in the image
    vignette: float = 0.0                  # gain loss in the corners
    glare_dn: float = 0.0                  # peak DN added at the specular point
    glare_radius_m: float = 0.6            # 1-σ radius of the glare spot on the surface
    noise_sigma_dn: float = 2.0            # Gaussian sensor noise σ (DN)
    exposure_s: float = 0.0                # motion blur: speed × exposure / GSD pixels
    occlusion_share: float = 0.0           # share of tags partly covered
    occlusion_fraction: float = 0.25       # share of such a label covered
    damage_share: float = 0.0              # share of tags damaged
    damage_fraction: float = 0.2           # share of such a label damaged
    contrast: float = 1.0                  # < 1 pulls every pixel towards `haze_dn`
    haze_dn: float = 170.0
    rain: float = 0.0                      # rain streak density (0..1)
    jpeg_quality: int | None = None        # JPEG round trip at this quality

    def with_seed(self, seed: int) -> Condition:
        return replace(self, seed=seed)

    @property
    def has_sun(self) -> bool:
        return self.sun_azimuth_deg is not None


_OUTDOOR = Condition(
    name="outdoor", light=1.05, tint_bgr=(0.95, 1.0, 1.04), sun_azimuth_deg=135.0, sun_elevation_deg=58.0,
    shadow_strength=0.55, gradient=0.12, vignette=0.15, glare_dn=150.0, glare_radius_m=0.5,
    noise_sigma_dn=3.0, jpeg_quality=70,
)

PRESETS: dict[str, Condition] = {
    "indoor": Condition(name="indoor"),
    "outdoor": _OUTDOOR,
    "low-light": Condition(name="low-light", light=0.22, tint_bgr=(1.15, 1.0, 0.85), noise_sigma_dn=7.0),
    "rain": replace(_OUTDOOR, name="rain", light=0.8, tint_bgr=(1.02, 1.0, 0.98), sun_azimuth_deg=None,
                    shadow_strength=0.0, glare_dn=0.0, gradient=0.05, contrast=0.6, haze_dn=165.0, rain=0.6,
                    noise_sigma_dn=4.0, jpeg_quality=None),
    "blur": Condition(name="blur", exposure_s=1 / 250),
    "noise": Condition(name="noise", noise_sigma_dn=12.0),
    "occlusion": Condition(name="occlusion", occlusion_share=0.4),
    "damage": Condition(name="damage", damage_share=0.4),
    "glare": Condition(name="glare", sun_azimuth_deg=135.0, sun_elevation_deg=60.0, glare_dn=200.0,
                       glare_radius_m=0.7),
    "shadows": Condition(name="shadows", sun_azimuth_deg=135.0, sun_elevation_deg=40.0, shadow_strength=0.6),
    "jpeg": Condition(name="jpeg", jpeg_quality=25),
}


def condition(name: str, seed: int = 0) -> Condition:
    """The preset called `name`, seeded."""
    try:
        return PRESETS[name].with_seed(seed)
    except KeyError:
        raise ScenarioError(f"unknown condition {name!r}; choose one of {', '.join(PRESETS)}") from None
