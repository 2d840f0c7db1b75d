"""Calibrating a rig (armo.calibration.calibrate): synthetic boards seen by known cameras, the real
OpenCV stereo chessboard pairs, ChArUco detection in a rendered image, and ``armo-fit calibrate``."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

import armo
from armo.calibration.boards import CharucoBoard, Chessboard
from armo.calibration.calibrate import calibrate_cameras, detect_boards


def _look_at(position: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(rotvec, translation) of a camera at ``position`` looking at ``target`` (world-to-camera)."""
    forward = (target - position) / np.linalg.norm(target - position)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    rotation = np.stack([right, down, forward])
    return cv2.Rodrigues(rotation)[0].reshape(3), -rotation @ position


def _true_rig() -> armo.CameraGroup:
    cameras = []
    for i, (azimuth_deg, focal) in enumerate([(0.0, 900.0), (50.0, 1000.0), (-45.0, 950.0), (100.0, 880.0)]):
        a = np.radians(azimuth_deg)
        position = np.array([0.9 * np.sin(a), -0.9 * np.cos(a), 0.5])
        rotvec, translation = _look_at(position, np.zeros(3))
        matrix = [[focal, 0, 640.0 + 5 * i], [0, focal * 1.001, 512.0 - 3 * i], [0, 0, 1]]
        cameras.append(armo.Camera(f"cam{i}", (1280, 1024), matrix, [-0.12, 0.05, 0.0005, -0.0003, 0.0], rotvec, translation))
    return armo.CameraGroup(cameras)


def _synthetic_detections(rig: armo.CameraGroup, board: CharucoBoard, n_poses: int, noise_px: float, seed: int):
    rng = np.random.default_rng(seed)
    points = board.object_points_m()
    centre = points.mean(axis=0)
    detections = [dict() for _ in rig]
    for frame in range(n_poses):
        # board facing up (+z world) then tilted up to ~40°, near the origin
        tilt = cv2.Rodrigues(rng.normal(scale=0.5, size=3))[0]
        world = (points - centre) @ tilt.T + rng.uniform([-0.2, -0.2, -0.15], [0.2, 0.2, 0.3])
        normal = tilt @ np.array([0, 0, 1.0])
        pixels = rig.project(world)
        for c, camera in enumerate(rig):
            towards = camera.position_m - world.mean(axis=0)
            facing = abs(normal @ towards) / np.linalg.norm(towards)
            inside = np.all(np.isfinite(pixels[c]), axis=1) & np.all((pixels[c] > 0) & (pixels[c] < camera.image_size_px), axis=1)
            if facing > 0.3 and inside.all():
                detections[c][frame] = (np.arange(len(points)), pixels[c] + rng.normal(scale=noise_px, size=pixels[c].shape))
    return detections


def _relative_to_first(group: armo.CameraGroup) -> list[np.ndarray]:
    return [camera.camera_from_world @ group[0].world_from_camera for camera in group]


def test_synthetic_rig_recovers_focal_lengths_and_extrinsics() -> None:
    rig = _true_rig()
    board = CharucoBoard((8, 6), 0.03, 0.022)
    detections = _synthetic_detections(rig, board, n_poses=30, noise_px=0.1, seed=0)
    assert all(len(d) >= 8 for d in detections)
    result = calibrate_cameras(detections, board, [c.image_size_px for c in rig], names=rig.names)
    print("\n" + result.table())
    for name in rig.names:
        assert result.rms_px[name] == pytest.approx(0.1 * np.sqrt(2), rel=0.15)  # the added noise, nothing more
    for truth, found in zip(rig, result.cameras):
        np.testing.assert_allclose(np.diag(found.matrix)[:2], np.diag(truth.matrix)[:2], rtol=0.005)
    translation_errors_m, rotation_errors_deg = [], []
    for truth, found in zip(_relative_to_first(rig), _relative_to_first(result.cameras)):
        translation_errors_m.append(np.linalg.norm(found[:3, 3] - truth[:3, 3]))
        rotation_errors_deg.append(np.degrees(np.linalg.norm(cv2.Rodrigues(found[:3, :3] @ truth[:3, :3].T)[0])))
    focal_errors = [abs(f.matrix[0, 0] / t.matrix[0, 0] - 1) for t, f in zip(rig, result.cameras)]
    print(f"max errors: focal {100 * max(focal_errors):.3f} %, translation {1000 * max(translation_errors_m):.2f} mm, "
          f"rotation {max(rotation_errors_deg):.3f} deg")
    assert max(translation_errors_m) < 1.5e-3  # metres, cameras ~1.3 m apart
    assert max(rotation_errors_deg) < 0.2


def test_charuco_corners_found_in_a_rendered_warped_board() -> None:
    board = CharucoBoard((7, 5), 0.04, 0.03)
    image = board.generate_image((700, 500))  # 100 px per square
    # a known homography: board pixels → camera image
    homography = np.array([[0.8, 0.1, 60.0], [-0.05, 0.85, 40.0], [0.0001, 0.00005, 1.0]])
    warped = cv2.warpPerspective(image, homography, (800, 600), borderValue=255)
    ids, pixels = board.detect(warped)
    assert len(ids) >= 20
    corners_board_px = board.object_points_m()[ids, :2] / 0.04 * 100.0
    expected = cv2.perspectiveTransform(corners_board_px[None], homography)[0]
    assert np.abs(pixels - expected).max() < 0.7


@pytest.fixture(scope="module")
def stereo_detections(shared_data: Path):
    board = Chessboard((9, 6), 0.030)
    folder = shared_data / "stereo"
    detections, sizes = detect_boards([str(folder / "left*.jpg"), str(folder / "right*.jpg")], board)
    return board, detections, sizes


def test_real_stereo_pair_calibrates_like_stereo_calibrate(stereo_detections) -> None:
    board, detections, sizes = stereo_detections
    assert sizes == [(640, 480), (640, 480)]
    common = sorted(set(detections[0]) & set(detections[1]))
    assert len(common) >= 10
    result = calibrate_cameras(detections, board, sizes, names=["left", "right"])
    print("\n" + result.table())
    baseline_m = float(np.linalg.norm(result.cameras[1].position_m - result.cameras[0].position_m))
    # OpenCV on the same corners: each camera's intrinsics, then stereoCalibrate
    objects = [board.object_points_m().astype(np.float32)] * len(common)
    intrinsics = []
    for c in range(2):
        views = [detections[c][f][1].astype(np.float32) for f in sorted(detections[c])]
        _, k, d, _, _ = cv2.calibrateCamera([objects[0]] * len(views), views, sizes[c], None, None)
        intrinsics += [k, d]
    rms_cv, *_, _r, t_cv, _e, _f = cv2.stereoCalibrate(
        objects, [detections[0][f][1].astype(np.float32) for f in common], [detections[1][f][1].astype(np.float32) for f in common],
        *intrinsics, sizes[0], flags=cv2.CALIB_FIX_INTRINSIC,
    )
    baseline_cv_m = float(np.linalg.norm(t_cv))
    print(f"baseline {1000 * baseline_m:.2f} mm (armo), {1000 * baseline_cv_m:.2f} mm (cv2.stereoCalibrate, rms {rms_cv:.3f} px)")
    assert max(result.rms_px.values()) < 1.0
    assert 0.03 < baseline_m < 0.3
    assert baseline_m == pytest.approx(baseline_cv_m, rel=0.03)


def test_cli_calibrate_writes_a_calibration_that_loads(shared_data: Path, tmp_path: Path, capsys) -> None:
    from armo.cli import main

    folder = shared_data / "stereo"
    output = tmp_path / "calibration.toml"
    status = main([
        "calibrate", "--board", "chessboard", "--board-size", "9x6", "--square-mm", "30",
        "--camera", f"left={folder / 'left*.jpg'}", "--camera", f"right={folder / 'right*.jpg'}", "--output", str(output),
    ])
    assert status == 0
    printed = capsys.readouterr().out
    assert "rms_px" in printed and "left" in printed and "right" in printed
    group = armo.CameraGroup.load(output)
    assert group.names == ("left", "right") and group.source_unit == "m"
    assert 0.03 < np.linalg.norm(group[1].position_m) < 0.3


def test_cli_calibrate_reports_a_missing_folder(tmp_path: Path, capsys) -> None:
    from armo.cli import main

    status = main(["calibrate", "--board", "chessboard", "--board-size", "9x6", "--square-mm", "30",
                   "--camera", f"a={tmp_path / 'nope'}", "--camera", f"b={tmp_path / 'nope2'}", "--output", str(tmp_path / "c.toml")])
    assert status == 2
    assert "nope" in capsys.readouterr().err


def _sector_based_detections(folder: Path, pattern: str) -> dict:
    """findChessboardCornersSB's corners (accurate without a refinement window), by frame number."""
    found = {}
    for file in sorted(folder.glob(pattern)):
        ok, corners = cv2.findChessboardCornersSB(cv2.imread(str(file), cv2.IMREAD_GRAYSCALE), (9, 6), flags=cv2.CALIB_CB_ACCURACY)
        if ok:
            found[int("".join(ch for ch in file.stem if ch.isdigit()))] = (np.arange(54), corners.reshape(-1, 2).astype(np.float64))
    return found


@pytest.fixture(scope="module")
def sector_based(shared_data: Path) -> list:
    folder = shared_data / "stereo"
    return [_sector_based_detections(folder, "left*.jpg"), _sector_based_detections(folder, "right*.jpg")]


def test_the_corner_refinement_window_fits_the_squares_of_small_boards(sector_based, stereo_detections) -> None:
    # A window reaching the neighbouring corners drags outer corners by up to 7.7 px on these images.
    _, detections, _ = stereo_detections
    for c, reference in enumerate(sector_based):
        for frame, (_, pixels) in detections[c].items():
            if frame in reference:
                nearest_px = np.linalg.norm(pixels[:, None] - reference[frame][1][None], axis=2).min(axis=1)
                assert nearest_px.max() < 2.0, (pattern, frame, nearest_px.max())


def test_real_stereo_focal_lengths_and_baseline_agree_with_sector_based_corners(sector_based, stereo_detections) -> None:
    board, detections, sizes = stereo_detections
    reference = calibrate_cameras(sector_based, board, sizes, names=["left", "right"])
    result = calibrate_cameras(detections, board, sizes, names=["left", "right"])

    def baseline_mm(r):
        return 1000 * float(np.linalg.norm(r.cameras[1].position_m - r.cameras[0].position_m))

    for found, truth in zip(result.cameras, reference.cameras):
        assert found.matrix[0, 0] == pytest.approx(truth.matrix[0, 0], rel=0.005)  # a 23x23 window: 0.75 and 1.2 % off
    assert baseline_mm(result) == pytest.approx(baseline_mm(reference), abs=0.6)  # 23x23: 1.1 mm off
    table = result.table()
    assert "cx_px" in table and "k3" in table and f"{baseline_mm(result):.2f}" in table


def test_k3_can_be_held_at_zero(stereo_detections) -> None:
    board, detections, sizes = stereo_detections
    result = calibrate_cameras(detections, board, sizes, names=["left", "right"], fix_k3=True)
    assert all(camera.distortion[4] == 0.0 for camera in result.cameras)
    assert max(result.rms_px.values()) < 1.0


def test_the_same_images_for_two_cameras_are_refused(stereo_detections) -> None:
    board, detections, sizes = stereo_detections
    from armo.errors import CalibrationError

    with pytest.raises(CalibrationError, match="'left' and 'again' see identical images"):
        calibrate_cameras([detections[0], detections[0]], board, sizes, names=["left", "again"])


def test_a_board_size_that_does_not_fit_the_detections_is_refused(stereo_detections) -> None:
    _, detections, sizes = stereo_detections
    from armo.errors import CalibrationError

    with pytest.raises(CalibrationError, match="do not lie on a grid of the given board.*check --board-size"):
        calibrate_cameras(detections, Chessboard((6, 9), 0.030), sizes, names=["left", "right"])


def test_cli_calibrate_says_when_the_board_is_never_found(shared_data: Path, tmp_path: Path, capsys) -> None:
    from armo.cli import main

    folder = shared_data / "stereo"
    status = main([
        "calibrate", "--board", "chessboard", "--board-size", "12x9", "--square-mm", "30",
        "--camera", f"left={folder / 'left0*.jpg'}", "--camera", f"right={folder / 'right0*.jpg'}",
        "--output", str(tmp_path / "c.toml"),
    ])
    assert status == 2
    assert "found in no frame; check --board-size" in capsys.readouterr().err
