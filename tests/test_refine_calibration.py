"""armo.calibration.refine_with_detections: bundle adjustment of a rig on keypoint detections."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import armo
from armo.calibration import refine_with_detections
from armo.calibration.calibrate import _rodrigues
from armo.errors import ArmoError, CalibrationError, ShapeError


def _ring_rig(n: int = 5) -> armo.CameraGroup:
    """n cameras on a 1.2 m ring, 0.5 m up, looking at the origin."""
    cameras = []
    for i in range(n):
        angle = 2 * np.pi * i / n
        centre = np.array([1.2 * np.cos(angle), 1.2 * np.sin(angle), 0.5])
        forward = -centre / np.linalg.norm(centre)
        right = np.cross(forward, [0.0, 0.0, 1.0])
        right /= np.linalg.norm(right)
        down = np.cross(forward, right)
        rotation = np.stack([right, down, forward])  # rows: camera axes in world
        import cv2

        rotvec = cv2.Rodrigues(rotation)[0].reshape(3)
        cameras.append(
            armo.Camera(f"cam{i}", (1280, 1024), [[1000, 0, 640], [0, 1000, 512], [0, 0, 1]], [-0.1, 0.02, 0, 0, 0], rotvec, -rotation @ centre)
        )
    return armo.CameraGroup(cameras)


def _rotation_angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    r = _rodrigues(a.reshape(1, 3))[0] @ _rodrigues(b.reshape(1, 3))[0].T
    return float(np.degrees(np.arccos(np.clip((np.trace(r) - 1) / 2, -1, 1))))


def test_synthetic_perturbed_extrinsics_are_recovered() -> None:
    truth = _ring_rig()
    rng = np.random.default_rng(1)
    points = rng.uniform(-0.25, 0.25, size=(600, 3))
    pixels = truth.project(points)
    pixels[:, rng.random(600) < 0.2] = np.nan  # 20% of the points detected nowhere
    pixels[rng.integers(0, 5, 600), np.arange(600)] = np.nan  # and each point missing in one camera
    cameras = [truth[0]]
    for camera in truth[1:]:
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        delta = _rodrigues((np.radians(2.0) * axis).reshape(1, 3))[0]
        rotation = delta @ camera.rotation_camera_from_world
        import cv2

        shift = rng.normal(size=3)
        shift *= 0.005 / np.linalg.norm(shift)
        cameras.append(
            armo.Camera(camera.name, camera.image_size_px, camera.matrix, camera.distortion, cv2.Rodrigues(rotation)[0].reshape(3),
                        camera.translation_camera_from_world_m + shift)
        )
    perturbed = armo.CameraGroup(cameras)
    refined, report = refine_with_detections(perturbed, pixels, n_points=500, n_iterations=3, threshold_px=30.0, min_threshold_px=2.0)
    assert report.median_all_before_px > 2.0, str(report)
    assert report.median_all_after_px < 0.05, str(report)
    # gauge: camera 0 is kept; the scale is fixed by the mean distance of the centres from camera 0
    np.testing.assert_array_equal(refined[0].rotvec_camera_from_world, truth[0].rotvec_camera_from_world)
    np.testing.assert_array_equal(refined[0].translation_camera_from_world_m, truth[0].translation_camera_from_world_m)
    c0 = truth[0].position_m
    true_d = np.array([np.linalg.norm(c.position_m - c0) for c in truth[1:]])
    got_d = np.array([np.linalg.norm(c.position_m - c0) for c in refined[1:]])
    scale = float(true_d @ got_d / (got_d @ got_d))
    assert abs(scale - 1) < 0.01
    for want, got in zip(truth[1:], refined[1:]):
        assert _rotation_angle_deg(want.rotvec_camera_from_world, got.rotvec_camera_from_world) < 1e-3, want.name
        np.testing.assert_allclose(c0 + scale * (got.position_m - c0), want.position_m, atol=2e-4, err_msg=want.name)


def test_mouse_outdoor_refined_below_10_px(shared_data: Path) -> None:
    folder = shared_data / "anipose_calib" / "calib" / "mouse-outdoor"
    group = armo.CameraGroup.load(folder / "calibration_right_4_10_2026_adjusted.toml")
    p2d = np.load(folder / "points_right_4_10_2026_sub.npz")["p2d"]
    refined, report = refine_with_detections(group, p2d, n_points=1500, n_iterations=3, seed=0)
    message = (
        f"median reprojection error, all views: {report.median_all_before_px:.2f} → {report.median_all_after_px:.2f} px; "
        f"inliers: {report.median_inliers_before_px:.2f} → {report.median_inliers_after_px:.2f} px"
    )
    print(message)
    assert report.median_all_before_px > 10.0, message
    assert report.median_all_after_px < 10.0, message
    assert report.median_inliers_after_px < report.median_inliers_before_px, message
    assert refined.names == group.names and refined[0] == group[0]


def test_bad_input_names_the_problem() -> None:
    rig = _ring_rig(3)
    with pytest.raises(ShapeError, match=r"points_2d has shape \(2, 10, 2\), expected \(3, P, 2\)"):
        refine_with_detections(rig, np.zeros((2, 10, 2)))
    with pytest.raises(ShapeError, match="expected"):
        refine_with_detections(rig, np.zeros((3, 10, 3)))
    only_one = np.full((3, 10, 2), np.nan)
    only_one[0] = 100.0
    with pytest.raises(CalibrationError, match="detected by ≥ 2 cameras"):
        refine_with_detections(rig, only_one, min_views=2)
    with pytest.raises(CalibrationError, match="at least 2 cameras"):
        refine_with_detections(rig[:1], np.zeros((1, 10, 2)))
    with pytest.raises(ArmoError, match="min_views"):
        refine_with_detections(rig, np.zeros((3, 10, 2)), min_views=1)
