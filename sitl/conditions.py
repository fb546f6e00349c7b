"""Named imaging conditions: lighting, weather and sensor effects with documented knobs.

A `Condition` is an immutable set of knobs; the renderer applies them deterministically
under `seed` (and the frame index, for per-frame noise and rain). The presets:

==============  ==============================================================================
indoor          even overhead light, no cast shadows, mild sensor noise (σ 2 DN).
outdoor         sun at azimuth 135°, elevation 58°: cast shadows (55 % darker), a brightness
                gradient (±12 %) and vignetting, specular glare on stack tops and tags, noise
                σ 3 DN and JPEG compression at quality 70.
low-light       indoor at 22 % of the light, blue-shifted, noise σ 7 DN (mean brightness ≈ ×0.25).
rain            outdoor light under overcast: contrast × 0.6 towards a haze level, rain streaks,
                no cast shadows, noise σ 4 DN.
blur            indoor plus motion blur of the planned speed over a 1/250 s exposure.
noise           indoor with heavy sensor noise (σ 12 DN).
occlusion       indoor; 40 % of tags partly covered (a strap or dirt over ~25 % of the label).
damage          indoor; 40 % of tags damaged (faded print, scratches, a torn-off corner).
glare           indoor light plus a strong specular glare spot (sun reflection) on metal and tags.
shadows         outdoor sun and cast shadows only (no glare, no gradient, no JPEG).
jpeg            indoor, then JPEG-compressed at quality 25 (8×8 block artefacts).
realistic       indoor light through a real 4K multicopter camera without RTK: mild barrel
                distortion, a rolling shutter, motion blur at 1/500 s, and the pose the scanner
                is handed off by GNSS, attitude and timing errors (see `REALISTIC_CAMERA`).
realistic-rtk   the same with an RTK fix (2 cm GNSS).
==============  ==============================================================================

The camera's own imperfections are knobs like the light's, and all of them default to the
ideal camera, so a condition that does not set them renders exactly as before:

* lens distortion, OpenCV's model on normalised image coordinates (x, y) = (X/Z, Y/Z):
  r² = x² + y², x_d = x(1 + k1 r² + k2 r⁴ + k3 r⁶) + 2 p1 x y + p2 (r² + 2x²), y_d likewise
  with y (1 + …) + p1 (r² + 2y²) + 2 p2 x y, as `cv2.projectPoints` applies them; the renderer
  draws the ideal pinhole image and remaps it (`sitl.render`);
* a rolling shutter, `readout_s`: the rows are exposed one after the other from top to bottom
  over that time, centred on the frame's time, so with the vehicle moving the image stretches
  or shears;
* `exposure_s`, the motion blur over the exposure (already there);
* `pose_error` (`sitl.pose_noise.PoseError`): what the scanner is told about the pose.
  The renderer always draws from the true pose; the error applies to the pose handed over
  (`sitl.poses.reported_poses`, used by `yard-sitl bench-paper`).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

from sitl.errors import ScenarioError
from sitl.pose_noise import EXACT, NO_RTK, RTK, PoseError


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
    # The camera: lens distortion (OpenCV's k1, k2, p1, p2, k3, dimensionless, on normalised
    # image coordinates; all 0 = the ideal pinhole), the rolling shutter's top-to-bottom
    # readout time in seconds (0 = a global shutter), and the error of the pose the scanner is
    # handed (default: exact).
    k1: float = 0.0
    k2: float = 0.0
    p1: float = 0.0
    p2: float = 0.0
    k3: float = 0.0
    readout_s: float = 0.0
    pose_error: PoseError = EXACT

    def __post_init__(self) -> None:
        if not 0.0 <= self.readout_s < 1.0:
            raise ScenarioError(f"readout_s must lie in [0, 1) s, got {self.readout_s!r}")
        if self.exposure_s < 0:
            raise ScenarioError(f"exposure_s must be ≥ 0, got {self.exposure_s!r}")

    def with_seed(self, seed: int) -> Condition:
        return replace(self, seed=seed)

    @property
    def has_sun(self) -> bool:
        return self.sun_azimuth_deg is not None

    @property
    def distortion(self) -> tuple[float, ...]:
        """(k1, k2, p1, p2, k3) as OpenCV takes them, or () for the ideal lens."""
        coefficients = (self.k1, self.k2, self.p1, self.p2, self.k3)
        return coefficients if any(coefficients) else ()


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

# A 4K multicopter camera as flown, without RTK; each value and why it is typical:
# * k1 = −0.10, k2 = 0.02: the mild barrel distortion of a wide (≈ 74° horizontal) rectilinear
#   lens: a 4K frame's corner shows what the pinhole would image 168 px (7.6 %) further out,
#   the middle of its left and right edges 112 px, of its top and bottom 20 px. A camera that
#   corrects its lens itself hides it; its raw frames show it.
# * readout_s = 0.030: a CMOS sensor read row by row; a 4K sensor at 30 fps must read a frame
#   in under 33 ms, and consumer sensors take most of that.
# * exposure_s = 1/500: the shutter a pilot sets to freeze motion in daylight; at the planned
#   5 m/s it still smears the ground by 1 cm, 4–5 px at the readable altitude.
# * pose_error = NO_RTK: GNSS σ 1.5 m per horizontal axis and 3 m vertical wandering over a
#   minute, attitude σ 0.3° roll/pitch and 1° heading wandering over 10 s, and the telemetry
#   30 ms late ± 10 ms (`sitl.pose_noise`).
REALISTIC_CAMERA = {"k1": -0.10, "k2": 0.02, "p1": 0.0, "p2": 0.0, "k3": 0.0, "readout_s": 0.030,
                    "exposure_s": 1 / 500, "pose_error": NO_RTK}
REALISTIC_RTK_CAMERA = {**REALISTIC_CAMERA, "pose_error": RTK}
# The camera presets `with_camera` applies over any lighting condition; "ideal" changes nothing.
CAMERAS: dict[str, dict[str, object]] = {"ideal": {}, "realistic": REALISTIC_CAMERA,
                                         "realistic-rtk": REALISTIC_RTK_CAMERA}
# The knobs a camera preset sets; the light and weather knobs stay the condition's own.
CAMERA_KNOBS = ("k1", "k2", "p1", "p2", "k3", "readout_s", "exposure_s", "pose_error")

PRESETS["realistic"] = replace(PRESETS["indoor"], name="realistic", **REALISTIC_CAMERA)  # type: ignore[arg-type]
PRESETS["realistic-rtk"] = replace(PRESETS["indoor"], name="realistic-rtk", **REALISTIC_RTK_CAMERA)  # type: ignore[arg-type]


def with_camera(cond: Condition, camera: str) -> Condition:
    """`cond`'s light and weather seen through the camera preset `camera` (a key of CAMERAS):
    its lens, shutter, exposure and pose error replace `cond`'s; "ideal" returns `cond`."""
    try:
        knobs = CAMERAS[camera]
    except KeyError:
        raise ScenarioError(f"unknown camera {camera!r}; choose one of {', '.join(CAMERAS)}") from None
    if not knobs:
        return cond
    return replace(cond, name=f"{cond.name}+{camera}", **knobs)  # type: ignore[arg-type]


def condition(name: str, seed: int = 0) -> Condition:
    """The preset called `name`, seeded."""
    try:
        return PRESETS[name].with_seed(seed)
    except KeyError:
        raise ScenarioError(f"unknown condition {name!r}; choose one of {', '.join(PRESETS)}") from None
