"""armo.CameraGroup.triangulate: exact, robust to outliers, and ignoring missing views."""

from __future__ import annotations

import numpy as np
import pytest

import armo
from armo.cameras import Camera, CameraGroup


def ring_of_cameras(n: int, seed: int = 0, *, radius_m: float = 0.5) -> CameraGroup:
    """n distorted cameras on a ring around the origin, looking at it."""
    rng = np.random.default_rng(seed)
    cameras = []
    for i in range(n):
        azimuth = 2 * np.pi * i / n
        elevation = rng.uniform(0.2, 0.6)
        centre = radius_m * np.array([np.cos(azimuth) * np.cos(elevation), np.sin(azimuth) * np.cos(elevation), np.sin(elevation)])
        forward = -centre / np.linalg.norm(centre)
        right = np.cross(forward, [0.0, 0.0, 1.0])
        right /= np.linalg.norm(right)
        down = np.cross(forward, right)
        rotation = np.stack([right, down, forward])  # rows: camera axes in the world
        f = rng.uniform(700, 1000)
        matrix = np.array([[f, rng.uniform(-1, 1), 640.0], [0, f, 360.0], [0, 0, 1]])
        distortion = rng.uniform(-1, 1, 8) * np.array([0.2, 0.05, 0.005, 0.005, 0.02, 0.1, 0.02, 0.01])
        table = dict(name=f"cam{i}", size=[1280, 720], matrix=matrix, distortions=distortion, rotation=rotation,
                     translation=-rotation @ centre)
        cameras.append(Camera.from_dict(table))
    return CameraGroup(cameras)


def observe(group: CameraGroup, points: np.ndarray, rng: np.random.Generator, *, noise_px: float = 0.0) -> np.ndarray:
    """(T, K, 3) points → (T, C, K, 3) observations with confidences in [0.5, 1]."""
    pixels = np.moveaxis(group.project(points), 0, 1)  # (T, C, K, 2)
    pixels = pixels + rng.normal(0.0, noise_px, pixels.shape) if noise_px else pixels
    confidence = rng.uniform(0.5, 1.0, pixels.shape[:-1] + (1,))
    return np.concatenate([pixels, confidence], axis=-1)


def test_noiseless_observations_are_triangulated_exactly():
    group = ring_of_cameras(6)
    rng = np.random.default_rng(1)
    truth = rng.uniform(-0.05, 0.05, (20, 7, 3))
    observations = observe(group, truth, rng)
    result = group.triangulate_with_errors(observations)
    assert result.points.shape == (20, 7, 3) and result.reprojection_errors_px.shape == (20, 6, 7)
    np.testing.assert_allclose(result.points, truth, rtol=0, atol=1e-10)
    assert np.all(result.reprojection_errors_px < 1e-6) and np.all(result.inliers)
    np.testing.assert_array_equal(group.triangulate(observations[0]), result.points[0])


def test_noise_and_one_gross_outlier_among_eight_views():
    group = ring_of_cameras(8, seed=2)
    rng = np.random.default_rng(3)
    truth = rng.uniform(-0.05, 0.05, (40, 5, 3))
    observations = observe(group, truth, rng, noise_px=0.5)
    bad_view = rng.integers(0, 8, (40, 5))
    t, k = np.meshgrid(np.arange(40), np.arange(5), indexing="ij")
    without_bad_view = observations.copy()
    without_bad_view[t, bad_view, k, 2] = 0.0
    clean = group.triangulate(without_bad_view, threshold_px=10.0)
    observations[t, bad_view, k, :2] += rng.uniform(80, 300, (40, 5, 2)) * rng.choice([-1, 1], (40, 5, 2))
    observations[t, bad_view, k, 2] = 1.0  # confidently wrong
    result = group.triangulate_with_errors(observations, threshold_px=10.0)
    error_m = np.linalg.norm(result.points - truth, axis=-1)
    assert error_m.max() < 1e-3, error_m.max()
    # the outlier is rejected, every other view kept, and the result is the seven-view one
    assert not result.inliers[t, bad_view, k].any()
    assert result.inliers.sum() == 40 * 5 * 7
    np.testing.assert_allclose(result.points, clean, atol=1e-9)
    assert np.all(result.reprojection_errors_px[t, bad_view, k] > 50)
    # naive all-view least squares (what no robust step gives) would be far worse
    naive = group.triangulate(observations, threshold_px=1e6)
    assert np.linalg.norm(naive - truth, axis=-1).mean() > 5 * error_m.mean()


def test_missing_views_zero_and_nan_confidences_are_ignored():
    group = ring_of_cameras(5, seed=4)
    rng = np.random.default_rng(5)
    truth = rng.uniform(-0.05, 0.05, (1, 4, 3))
    observations = observe(group, truth, rng)
    # keypoint 0: garbage pixels in views 0 and 1, but their confidence is 0 and NaN
    observations[0, 0, 0] = [5000.0, -300.0, 0.0]
    observations[0, 1, 0] = [10.0, 10.0, np.nan]
    # keypoint 1: NaN pixels (not detected) in three views, two left
    observations[0, 2:, 1, :2] = np.nan
    # keypoint 2: only one usable view → NaN
    observations[0, 1:, 2, 2] = -1.0
    # keypoint 3: nothing at all
    observations[0, :, 3] = np.nan
    result = group.triangulate_with_errors(observations)
    np.testing.assert_allclose(result.points[0, 0], truth[0, 0], atol=1e-10)
    np.testing.assert_allclose(result.points[0, 1], truth[0, 1], atol=1e-10)
    assert np.all(np.isnan(result.points[0, 2:]))
    errors, inliers = result.reprojection_errors_px[0], result.inliers[0]
    assert np.isnan(errors[:2, 0]).all() and not inliers[:2, 0].any() and inliers[2:, 0].all()
    assert np.isnan(errors[2:, 1]).all() and inliers[:2, 1].all()
    assert np.isnan(errors[:, 2:]).all() and not inliers[:, 2:].any()


def test_confidences_weight_the_estimate():
    group = ring_of_cameras(4, seed=6)
    rng = np.random.default_rng(7)
    truth = np.zeros((1, 1, 3))
    observations = observe(group, truth, rng)
    observations[0, 0, 0, :2] += 4.0  # a small error, within the threshold
    observations[..., 2] = 1.0
    trusting = group.triangulate(observations)
    observations[0, 0, 0, 2] = 0.01
    distrusting = group.triangulate(observations)
    assert np.linalg.norm(distrusting - truth) < 0.2 * np.linalg.norm(trusting - truth)


def test_results_do_not_depend_on_the_thread_count():
    group = ring_of_cameras(6, seed=8)
    rng = np.random.default_rng(9)
    observations = observe(group, rng.uniform(-0.05, 0.05, (64, 6, 3)), rng, noise_px=1.0)
    observations[rng.random(observations.shape[:-1]) < 0.2] = np.nan
    one = group.triangulate_with_errors(observations, n_threads=1)
    two = group.triangulate_with_errors(observations, n_threads=2)
    for a, b in zip(one, two):
        np.testing.assert_array_equal(a, b)


def test_bad_observation_shapes_and_thresholds_are_rejected():
    group = ring_of_cameras(3)
    with pytest.raises(armo.ShapeError, match="observations"):
        group.triangulate(np.zeros((2, 4, 5, 3)))
    with pytest.raises(armo.ShapeError, match="observations"):
        group.triangulate(np.zeros((3, 5, 2)))
    with pytest.raises(armo.InvalidValueError, match="threshold_px"):
        group.triangulate(np.zeros((3, 5, 3)), threshold_px=0.0)
