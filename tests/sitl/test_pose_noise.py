"""The pose the scanner is handed: Gauss–Markov GNSS and attitude errors, telemetry timing, and
the track sampled at the jittered time."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sitl.errors import ScenarioError
from sitl.pose_noise import NO_RTK, RTK, PoseError, gauss_markov, pose_errors, timing_offsets_s
from sitl.poses import Timeline, Track, reported_poses, sample_poses


def autocorrelation(x: np.ndarray, lag: int) -> float:
    x = x - x.mean()
    return float(np.dot(x[:-lag], x[lag:]) / np.dot(x, x))


@pytest.mark.parametrize(("sigma", "tau_s", "dt_s"), [(1.5, 60.0, 1.0), (3.0, 60.0, 2.0), (0.02, 5.0, 0.1),
                                                      (0.3, 10.0, 0.5)])
def test_gauss_markov_has_its_sigma_and_correlation_time(sigma: float, tau_s: float, dt_s: float) -> None:
    """On a long seeded sequence (≥ 1500 correlation times): σ within 6 %, and the
    autocorrelation at one step and at τ equal to exp(−Δt/τ) and e⁻¹."""
    n = 100_000
    x = gauss_markov(np.arange(n) * dt_s, sigma, tau_s, np.random.default_rng(7))[:, 0]
    assert x.std() == pytest.approx(sigma, rel=0.06)
    assert autocorrelation(x, 1) == pytest.approx(math.exp(-dt_s / tau_s), abs=0.01)
    assert autocorrelation(x, int(round(tau_s / dt_s))) == pytest.approx(math.exp(-1.0), abs=0.06)


def test_gauss_markov_is_exact_for_uneven_times_and_white_without_tau() -> None:
    rng = np.random.default_rng(3)
    times = np.cumsum(rng.choice([0.1, 0.5, 2.0], size=60_000))
    x = gauss_markov(times, 2.0, 4.0, np.random.default_rng(11))[:, 0]
    assert x.std() == pytest.approx(2.0, rel=0.06)
    gaps = np.diff(times)
    for gap in (0.1, 0.5, 2.0):  # neighbours `gap` apart correlate by exp(−gap/τ)
        pairs = np.flatnonzero(np.isclose(gaps, gap))
        corr = float(np.mean(x[pairs] * x[pairs + 1]) / 4.0)
        assert corr == pytest.approx(math.exp(-gap / 4.0), abs=0.04)
    white = gauss_markov(np.arange(50_000) * 0.1, 1.0, 0.0, np.random.default_rng(5))[:, 0]
    assert abs(autocorrelation(white, 1)) < 0.02 and white.std() == pytest.approx(1.0, rel=0.03)
    assert not gauss_markov(np.arange(10.0), 0.0, 5.0, rng).any()
    with pytest.raises(ScenarioError):
        gauss_markov(np.array([1.0, 0.5]), 1.0, 1.0, rng)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), dims=st.integers(1, 3))
def test_gauss_markov_is_deterministic_under_its_seed(seed: int, dims: int) -> None:
    t = np.linspace(0.0, 30.0, 200)
    a = gauss_markov(t, 1.0, 10.0, np.random.default_rng(seed), dims)
    b = gauss_markov(t, 1.0, 10.0, np.random.default_rng(seed), dims)
    assert a.shape == (200, dims) and np.array_equal(a, b)


def test_timing_offsets_have_the_latency_and_jitter() -> None:
    dt = timing_offsets_s(200_000, 0.030, 0.010, np.random.default_rng(1))
    assert dt.mean() == pytest.approx(0.030, abs=1e-4)
    assert dt.std() == pytest.approx(0.010, rel=0.01)
    assert np.mean(np.abs(dt - 0.030) < 0.010) == pytest.approx(0.683, abs=0.005)  # Gaussian


def test_pose_errors_follow_the_presets_and_their_seed() -> None:
    t = np.arange(40_000) * 0.1  # 4000 s
    e = pose_errors(t, NO_RTK, seed=2)
    assert np.std(e.east_m) == pytest.approx(1.5, rel=0.2) and np.std(e.up_m) == pytest.approx(3.0, rel=0.2)
    assert np.std(e.heading_deg) == pytest.approx(1.0, rel=0.1)
    assert np.std(e.roll_deg) == pytest.approx(0.3, rel=0.1) and np.std(e.pitch_deg) == pytest.approx(0.3, rel=0.1)
    assert np.std(e.dt_s) == pytest.approx(0.010, rel=0.03) and np.mean(e.dt_s) == pytest.approx(0.030, abs=2e-4)
    assert np.std(pose_errors(t, RTK, seed=2).north_m) == pytest.approx(0.02, rel=0.2)
    again = pose_errors(t, NO_RTK, seed=2)
    assert np.array_equal(again.heading_deg, e.heading_deg) and np.array_equal(again.dt_s, e.dt_s)
    # Each source has its own stream: turning the GNSS off leaves the timing draws as they were.
    no_gnss = pose_errors(t, PoseError(latency_s=0.030, jitter_sigma_s=0.010), seed=2)
    assert np.array_equal(no_gnss.dt_s, e.dt_s) and not no_gnss.east_m.any()
    assert PoseError().exact and not NO_RTK.exact
    with pytest.raises(ScenarioError):
        PoseError(gnss_sigma_h_m=-1.0)


TRACKS = (Track(1, np.array([[0.0, 0.0], [0.0, 20.0], [4.0, 20.0], [4.0, 0.0]]), 6.6),)


def test_the_timeline_is_the_flight_sample_poses_flies() -> None:
    timeline = Timeline.of(TRACKS, 5.0)
    for tp in sample_poses(TRACKS, 5.0, 7.0):
        at = timeline.at(tp.time_s)
        assert (at.x_m, at.y_m, at.alt_m) == pytest.approx((tp.pose.x_m, tp.pose.y_m, tp.pose.alt_m), abs=1e-9)
        if abs(tp.time_s - 4.0) > 1e-6 and abs(tp.time_s - 4.8) > 1e-6:  # at a waypoint either leg's heading
            assert at.heading_deg == pytest.approx(tp.pose.heading_deg)


def test_reported_poses_lag_along_the_track_and_never_turn_a_frame() -> None:
    timeline = Timeline.of(TRACKS, 5.0)
    timed = list(sample_poses(TRACKS, 5.0, 25.0))
    lag_only = PoseError(latency_s=0.030, jitter_sigma_s=0.010)
    told = reported_poses(timeline, timed, lag_only, seed=0)
    errors = pose_errors(np.array([tp.time_s for tp in timed]), lag_only, seed=0)
    for tp, seen, dt in zip(timed, told, errors.dt_s):
        assert seen.heading_deg == tp.pose.heading_deg  # kept within the frame's own leg
        ahead = math.hypot(seen.x_m - tp.pose.x_m, seen.y_m - tp.pose.y_m)
        assert ahead <= 5.0 * abs(dt) + 1e-9
    mid = [k for k, tp in enumerate(timed) if 1.0 < tp.time_s < 3.0]  # on the first leg, heading north
    assert np.allclose([told[k].y_m - timed[k].pose.y_m for k in mid], 5.0 * errors.dt_s[mid])
    assert reported_poses(timeline, timed, PoseError(), seed=0) == [tp.pose for tp in timed]
    noisy = reported_poses(timeline, timed, NO_RTK, seed=1)
    assert np.std([s.alt_m - tp.pose.alt_m for s, tp in zip(noisy, timed)]) > 0.1
