"""What the scanner is told about a frame's pose, against what was true: GNSS, attitude, timing.

A real airframe hands its camera's frames a pose from the autopilot's estimator, which is
neither exact nor taken at the same instant as the frame. `PoseError` holds the knobs of
three independent error sources, and the functions here draw them as plain numpy arrays,
deterministic under a seed:

* **GNSS position**: a first-order Gauss–Markov process per axis (east, north, up), the
  usual model of a receiver's slowly wandering error (multipath, atmosphere, the solution's
  own filter): stationary with standard deviation σ, autocorrelation exp(−|Δt|/τ). Without
  RTK a single-frequency receiver wanders by σ ≈ 1.5 m horizontally and 3 m vertically over
  about a minute; RTK keeps it at about 2 cm.
* **Attitude**: the estimator's roll, pitch and heading error, Gauss–Markov too (τ = 0 makes
  it white, independent frame to frame). Roll and pitch are held to ≈ 0.3° by gravity;
  heading, from a magnetometer near steel, to ≈ 1°.
* **Timing**: the pose handed with a frame taken at t is the true pose at t + latency +
  N(0, σ_t): telemetry and video travel separate paths (latency), and their time stamps are
  matched with a scatter of a few milliseconds (jitter). The pose at that time is sampled from
  the flown track by `sitl.poses`.

Everything here is pure: arrays in, arrays out. Applying the errors to a pose is
`sitl.poses.reported_poses`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sitl.errors import ScenarioError


@dataclass(frozen=True)
class PoseError:
    """The error of the pose handed to the scanner. All σ are one standard deviation per axis.

    The defaults are the exact pose: every σ and the latency zero.
    """

    gnss_sigma_h_m: float = 0.0     # GNSS error σ on each horizontal axis (east, north), metres
    gnss_sigma_v_m: float = 0.0     # GNSS error σ up, metres
    gnss_tau_s: float = 60.0        # GNSS error correlation time, seconds
    attitude_sigma_deg: float = 0.0  # roll and pitch error σ, degrees
    heading_sigma_deg: float = 0.0  # heading error σ, degrees
    attitude_tau_s: float = 0.0     # attitude error correlation time, seconds (0: white)
    latency_s: float = 0.0          # the pose is the true one this much later than the frame, seconds
    jitter_sigma_s: float = 0.0     # σ of the scatter of that time offset, seconds

    def __post_init__(self) -> None:
        for name in ("gnss_sigma_h_m", "gnss_sigma_v_m", "attitude_sigma_deg", "heading_sigma_deg",
                     "jitter_sigma_s", "gnss_tau_s", "attitude_tau_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ScenarioError(f"pose error {name} must be a number ≥ 0, got {v!r}")
        if not math.isfinite(self.latency_s):
            raise ScenarioError(f"pose error latency_s must be finite, got {self.latency_s!r}")

    @property
    def exact(self) -> bool:
        """True when the scanner is handed the true pose."""
        return not any((self.gnss_sigma_h_m, self.gnss_sigma_v_m, self.attitude_sigma_deg, self.heading_sigma_deg,
                        self.latency_s, self.jitter_sigma_s))


EXACT = PoseError()
# A multiband receiver without corrections, an EKF holding attitude with gravity and a
# magnetometer, video and telemetry stamped on separate clocks.
NO_RTK = PoseError(gnss_sigma_h_m=1.5, gnss_sigma_v_m=3.0, gnss_tau_s=60.0, attitude_sigma_deg=0.3,
                   heading_sigma_deg=1.0, attitude_tau_s=10.0, latency_s=0.030, jitter_sigma_s=0.010)
# The same airframe with an RTK fix: centimetre position, the rest unchanged.
RTK = PoseError(gnss_sigma_h_m=0.02, gnss_sigma_v_m=0.03, gnss_tau_s=60.0, attitude_sigma_deg=0.3,
                heading_sigma_deg=1.0, attitude_tau_s=10.0, latency_s=0.030, jitter_sigma_s=0.010)


@dataclass(frozen=True)
class PoseErrors:
    """One pose error per frame, (N,) arrays: offsets added to the true pose sampled at `time_s + dt_s`."""

    dt_s: np.ndarray
    east_m: np.ndarray
    north_m: np.ndarray
    up_m: np.ndarray
    roll_deg: np.ndarray
    pitch_deg: np.ndarray
    heading_deg: np.ndarray


def gauss_markov(times_s: np.ndarray, sigma: float, tau_s: float, rng: np.random.Generator,
                 dims: int = 1) -> np.ndarray:
    """A stationary first-order Gauss–Markov process sampled at `times_s` (N,), (N, dims).

    x₀ ~ N(0, σ²); x_{k+1} = φ x_k + σ √(1 − φ²) w_k with φ = exp(−(t_{k+1} − t_k)/τ) and w_k
    ~ N(0, 1), which is exact for any spacing of the times: every sample has variance σ² and
    two samples Δt apart correlate by exp(−|Δt|/τ). τ = 0 gives white noise. Times must not
    decrease.
    """
    t = np.asarray(times_s, np.float64).reshape(-1)
    n = len(t)
    if n and np.any(np.diff(t) < 0):
        raise ScenarioError("Gauss–Markov sample times must not decrease")
    w = rng.standard_normal((n, dims))
    if sigma == 0 or n == 0:
        return np.zeros((n, dims))
    if tau_s == 0:
        return sigma * w
    phi = np.exp(-np.diff(t) / tau_s)
    gain = np.sqrt(1.0 - phi**2)
    x = np.empty((n, dims))
    # A recursion (each sample depends on the one before), in plain floats: numpy indexing
    # per sample costs ~20× the arithmetic.
    phis, gains = phi.tolist(), gain.tolist()
    for d in range(dims):
        col = w[:, d].tolist()
        prev = col[0]
        for k in range(1, n):
            prev = phis[k - 1] * prev + gains[k - 1] * col[k]
            col[k] = prev
        x[:, d] = col
    return sigma * x


def timing_offsets_s(n: int, latency_s: float, jitter_sigma_s: float, rng: np.random.Generator) -> np.ndarray:
    """(n,) time offsets latency + N(0, σ²): when the pose handed with each frame was true."""
    return latency_s + jitter_sigma_s * rng.standard_normal(n)


def pose_errors(times_s: np.ndarray, error: PoseError, seed: int) -> PoseErrors:
    """Every frame's pose error for frames taken at `times_s` (N,), deterministic under `seed`.

    Each source draws from its own stream of the seed, so switching one source off leaves the
    others' draws unchanged.
    """
    t = np.asarray(times_s, np.float64).reshape(-1)
    n = len(t)

    def rng(stream: int) -> np.random.Generator:
        return np.random.default_rng([seed, 0x9E5E, stream])

    horizontal = gauss_markov(t, error.gnss_sigma_h_m, error.gnss_tau_s, rng(1), dims=2)
    up = gauss_markov(t, error.gnss_sigma_v_m, error.gnss_tau_s, rng(2))[:, 0]
    tilt = gauss_markov(t, error.attitude_sigma_deg, error.attitude_tau_s, rng(3), dims=2)
    heading = gauss_markov(t, error.heading_sigma_deg, error.attitude_tau_s, rng(4))[:, 0]
    dt = timing_offsets_s(n, error.latency_s, error.jitter_sigma_s, rng(5))
    return PoseErrors(dt, horizontal[:, 0], horizontal[:, 1], up, tilt[:, 0], tilt[:, 1], heading)
