"""Calibration files: Anipose TOML, OpenCV FileStorage, DANNCE/Label3D .mat (armo.calibration)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import scipy.io

import armo
from armo.calibration import (
    read_anipose_toml,
    read_label3d_mat,
    read_opencv_intrinsics,
    read_opencv_stereo,
    write_opencv_stereo,
)
from armo.errors import CalibrationFileError, CalibrationFileNotFoundError
from calibration_texts import ONE_CAMERA_TOML

ANIPOSE_FILES = {
    # path under anipose_calib/: (cameras, image size, unit the file uses)
    "calib/7cam-allen-mouse/calibration.toml": (7, (1440, 1080), "mm"),
    "calib/12cam-allen-mouse/calibration.toml": (12, (1440, 1080), "mm"),
    "calib/mouse-outdoor/calibration_right_4_10_2026_adjusted.toml": (12, (640, 512), "m"),
    "calib_motobs_7cam.toml": (7, (1440, 1080), "mm"),
}


def _anipose_tables(path: Path) -> list[dict]:
    import tomllib

    document = tomllib.loads(path.read_text())
    return [document[k] for k in sorted((k for k in document if k.startswith("cam_")), key=lambda k: int(k[4:]))]


@pytest.mark.parametrize("relative", sorted(ANIPOSE_FILES))
def test_real_anipose_file_loads_and_projects_like_aniposelib(shared_data: Path, relative: str) -> None:
    path = shared_data / "anipose_calib" / relative
    n_cameras, size, unit = ANIPOSE_FILES[relative]
    group = armo.CameraGroup.load(path)
    tables = _anipose_tables(path)
    assert len(group) == n_cameras
    assert group.names == tuple(str(t["name"]) for t in tables)
    assert all(c.image_size_px == size for c in group)
    assert group.source_unit == unit and group.metadata["unit_inferred"] is True
    scale = 1e-3 if unit == "mm" else 1.0
    rng = np.random.default_rng(0)
    for c, table in enumerate(tables):
        # points each camera sees: normalised coordinates in the central part of the image, 0.3–1.5 m deep
        camera = group[c]
        depth_m = rng.uniform(0.3, 1.5, size=40)
        half_width = 0.6 * np.array(size) / 2 / np.diag(camera.matrix)[:2]
        normalised = rng.uniform(-half_width, half_width, size=(40, 2))
        in_camera = np.concatenate([normalised * depth_m[:, None], depth_m[:, None]], axis=1)
        points_m = in_camera @ camera.world_from_camera[:3, :3].T + camera.world_from_camera[:3, 3]
        # aniposelib's Camera.project: cv2.projectPoints with the file's values (file's unit)
        expected, _ = cv2.projectPoints(
            points_m / scale, np.array(table["rotation"], float), np.array(table["translation"], float),
            np.array(table["matrix"], float), np.array(table["distortions"], float),
        )
        np.testing.assert_allclose(group.project(points_m)[c], expected.reshape(-1, 2), rtol=0, atol=1e-9)


def test_explicit_unit_overrides_inference(shared_data: Path) -> None:
    path = shared_data / "anipose_calib" / "calib/7cam-allen-mouse/calibration.toml"
    in_mm = read_anipose_toml(path)
    in_m = read_anipose_toml(path, unit="m")
    assert in_m.source_unit == "m" and in_m.metadata["unit_inferred"] is False
    np.testing.assert_allclose(in_m[1].translation_camera_from_world_m, 1000 * in_mm[1].translation_camera_from_world_m, rtol=1e-15)
    assert in_mm[1].translation_camera_from_world_m[2] == pytest.approx(1.4788177605708502, rel=1e-15)


@pytest.mark.parametrize("unit", ["m", "mm"])
def test_save_then_load_round_trips(shared_data: Path, tmp_path: Path, unit: str) -> None:
    group = armo.CameraGroup.load(shared_data / "anipose_calib" / "calib/12cam-allen-mouse/calibration.toml")
    out = tmp_path / "calibration.toml"
    group.save(out, unit=unit)
    again = armo.CameraGroup.load(out)
    assert again.source_unit == unit and again.metadata["unit_inferred"] is False
    assert again.names == group.names
    for a, b in zip(group, again):
        assert a.image_size_px == b.image_size_px
        np.testing.assert_array_equal(a.matrix, b.matrix)
        np.testing.assert_array_equal(a.distortion, b.distortion)
        np.testing.assert_array_equal(a.rotvec_camera_from_world, b.rotvec_camera_from_world)
        np.testing.assert_allclose(a.translation_camera_from_world_m, b.translation_camera_from_world_m, rtol=1e-15, atol=0)
    if unit == "m":
        assert again == group


def test_outdoor_detections_triangulate_with_inliers_below_10_px(shared_data: Path) -> None:
    """The 'adjusted' mouse-outdoor calibration as stored, on detections seen by ≥ 3 cameras:
    armo's robust triangulation (15 px inlier threshold) reprojects its inlier views at a median
    of 5.7 px; over all views the median is 12.9 px (aniposelib reaches < 10 px only after its
    own bundle adjustment on these points, tests/test_calibration.py: see_mouse_outdoor_4_10)."""
    folder = shared_data / "anipose_calib" / "calib" / "mouse-outdoor"
    group = armo.CameraGroup.load(folder / "calibration_right_4_10_2026_adjusted.toml")
    p2d = np.load(folder / "points_right_4_10_2026_sub.npz")["p2d"]
    assert p2d.shape == (12, 176868, 2)
    seen = np.isfinite(p2d[..., 0]).sum(axis=0) >= 3
    chosen = np.random.default_rng(0).choice(np.flatnonzero(seen), size=4000, replace=False)
    pixels = p2d[:, chosen]
    observations = np.concatenate([pixels, np.isfinite(pixels[..., :1]).astype(float)], axis=-1)
    result = group.triangulate_with_errors(observations[None], threshold_px=15.0)
    errors = result.reprojection_errors_px[0]
    inlier_median = float(np.median(errors[result.inliers[0]]))
    all_median = float(np.median(errors[np.isfinite(pixels[..., 0])]))
    print(f"mouse-outdoor adjusted: median reprojection error {inlier_median:.2f} px (inliers), {all_median:.2f} px (all views)")
    assert np.isfinite(result.points).all()
    assert inlier_median < 10.0
    assert 10.0 < all_median < 20.0  # the stored calibration alone: above aniposelib's post-adjustment 10 px


def test_opencv_intrinsics_file_reads_camera_matrix_and_distortion(shared_data: Path) -> None:
    camera = read_opencv_intrinsics(shared_data / "stereo" / "left_intrinsics.yml", name="left")
    assert camera.image_size_px == (640, 480)
    np.testing.assert_allclose(camera.matrix[0, 0], 5.3591573396163199e02, rtol=1e-15)
    np.testing.assert_allclose(camera.matrix[:2, 2], [3.4228315473308373e02, 2.3557082909788173e02], rtol=1e-15)
    np.testing.assert_allclose(camera.distortion[:5], [-2.6637260909660682e-01, -3.8588898922304653e-02,
                                                       1.7831947042852964e-03, -2.8122100441115472e-04, 2.3839153080878486e-01])
    group = armo.CameraGroup.load(shared_data / "stereo" / "left_intrinsics.yml")
    assert len(group) == 1 and group[0].matrix[1, 1] == camera.matrix[1, 1]


def _write_stereo_like_opencv(path: Path, translation_mm: np.ndarray, *, split: bool = False) -> dict:
    """What OpenCV's stereo_calib.cpp sample stores after cv2.stereoCalibrate (M1 D1 M2 D2, R T)."""
    values = {
        "M1": np.array([[530.0, 0, 320.0], [0, 531.0, 240.0], [0, 0, 1]]),
        "D1": np.array([[-0.26, 0.05, 0.001, -0.0003, 0.1]]),
        "M2": np.array([[528.0, 0, 318.0], [0, 529.0, 242.0], [0, 0, 1]]),
        "D2": np.array([[-0.25, 0.04, 0.0, 0.0002, 0.09]]),
        "R": cv2.Rodrigues(np.array([0.01, -0.02, 0.005]))[0],
        "T": translation_mm.reshape(3, 1),
    }
    files = [path] if not split else [path, path.with_name("extrinsics.yml")]
    storage = cv2.FileStorage(str(files[0]), cv2.FILE_STORAGE_WRITE)
    storage.write("image_width", 640)
    storage.write("image_height", 480)
    for key in ("M1", "D1", "M2", "D2"):
        storage.write(key, values[key])
    if split:
        storage.release()
        storage = cv2.FileStorage(str(files[1]), cv2.FILE_STORAGE_WRITE)
    storage.write("R", values["R"])
    storage.write("T", values["T"])
    storage.release()
    return values


@pytest.mark.parametrize("suffix", [".yml", ".xml"])
def test_opencv_stereo_file_written_by_opencv_reads_back(tmp_path: Path, suffix: str) -> None:
    values = _write_stereo_like_opencv(tmp_path / f"stereo{suffix}", np.array([-99.5, 1.2, 0.8]))
    group = armo.CameraGroup.load(tmp_path / f"stereo{suffix}")
    assert group.source_unit == "mm" and group.names == ("left", "right")
    np.testing.assert_array_equal(group[1].matrix, values["M2"])
    np.testing.assert_allclose(group[1].distortion[:5], values["D2"][0])
    np.testing.assert_allclose(group[1].rotation_camera_from_world, values["R"], atol=1e-14)
    np.testing.assert_allclose(group[1].translation_camera_from_world_m, [-0.0995, 0.0012, 0.0008], rtol=1e-14)
    # a point projects as cv2.projectPoints does with the right camera's values (mm)
    point_mm = np.array([[30.0, -20.0, 800.0]])
    expected, _ = cv2.projectPoints(point_mm, cv2.Rodrigues(values["R"])[0], values["T"], values["M2"], values["D2"])
    np.testing.assert_allclose(group[1].project(point_mm / 1000), expected.reshape(1, 2), atol=1e-9)
    # and armo's writer gives the same values back
    write_opencv_stereo(group, tmp_path / f"again{suffix}", unit="mm")
    again = read_opencv_stereo(tmp_path / f"again{suffix}")
    np.testing.assert_allclose(again[1].translation_camera_from_world_m, group[1].translation_camera_from_world_m, rtol=1e-12)
    np.testing.assert_allclose(again[1].rotvec_camera_from_world, group[1].rotvec_camera_from_world, atol=1e-14)


def test_opencv_stereo_split_into_intrinsics_and_extrinsics(tmp_path: Path) -> None:
    _write_stereo_like_opencv(tmp_path / "intrinsics.yml", np.array([0.1, 0.0, 0.0]), split=True)
    group = read_opencv_stereo(tmp_path / "intrinsics.yml", extrinsics_path=tmp_path / "extrinsics.yml")
    assert group.source_unit == "m"
    np.testing.assert_allclose(group[1].translation_camera_from_world_m, [0.1, 0, 0])


def _label3d_camera(rng: np.random.Generator) -> dict:
    """One camera struct in Label3D's layout (MATLAB conventions: K transposed, r transposed, mm)."""
    rotation = cv2.Rodrigues(rng.normal(scale=0.3, size=3))[0]
    k_opencv = np.array([[1200.0, 3.5, 640.5], [0, 1190.0, 512.25], [0, 0, 1]])  # skew 3.5 px
    return {
        "K": k_opencv.T,
        "RDistort": np.array([[-0.21, 0.08, -0.01]]),
        "TDistort": np.array([[0.0012, -0.0007]]),
        "r": rotation.T,
        "t": np.array([[15.0, -40.0, 950.0]]) + rng.normal(scale=20, size=(1, 3)),
    }


def _label3d_project(camera: dict, points_mm: np.ndarray) -> np.ndarray:
    """Label3D's MATLAB projection (cameraParameters + worldToImage; DANNCE's project_to_2d and
    distortPoints): row vectors, p_cam = p r + t, radial k1..k3 and tangential p1 p2 on the
    normalised point, then [x_d y_d 1] K; 1-based pixels."""
    cam = points_mm @ camera["r"] + camera["t"]
    x, y = cam[:, 0] / cam[:, 2], cam[:, 1] / cam[:, 2]
    k1, k2, k3 = camera["RDistort"].reshape(-1)
    p1, p2 = camera["TDistort"].reshape(-1)
    r2 = x * x + y * y
    radial = 1 + k1 * r2 + k2 * r2**2 + k3 * r2**3
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    homogeneous = np.stack([xd, yd, np.ones_like(xd)], axis=1) @ camera["K"]
    return homogeneous[:, :2] / homogeneous[:, 2:]


def _write_label3d(path: Path, cameras: list[dict]) -> None:
    # DANNCE's *_dannce.mat: params is a C×1 cell of structs (scipy writes an object array as a cell)
    params = np.empty((len(cameras), 1), dtype=object)
    for i, camera in enumerate(cameras):
        params[i, 0] = camera
    camnames = np.empty((1, len(cameras)), dtype=object)
    camnames[0, :] = [f"Camera{i + 1}" for i in range(len(cameras))]
    scipy.io.savemat(str(path), {"params": params, "camnames": camnames})


def test_label3d_mat_projects_like_label3d_with_skew(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    cameras = [_label3d_camera(rng) for _ in range(3)]
    _write_label3d(tmp_path / "label3d_dannce.mat", cameras)
    group = armo.CameraGroup.load(tmp_path / "label3d_dannce.mat", image_size_px=(1280, 1024))
    assert group.names == ("Camera1", "Camera2", "Camera3") and group.source_unit == "mm"
    assert group[0].matrix[0, 1] == 3.5  # skew kept
    points_mm = rng.normal(scale=30.0, size=(20, 3))
    pixels = group.project(points_mm / 1000)
    for c, camera in enumerate(cameras):
        np.testing.assert_allclose(pixels[c] + 1.0, _label3d_project(camera, points_mm), atol=1e-9)
    zero_based = read_label3d_mat(tmp_path / "label3d_dannce.mat", image_size_px=(1280, 1024), one_based_pixels=False)
    np.testing.assert_allclose(zero_based.project(points_mm / 1000)[2], _label3d_project(cameras[2], points_mm), atol=1e-9)


# ---- bad input: an ArmoError naming the file and the field ----------------------------------


def _toml_without(tmp_path: Path, field: str) -> Path:
    lines = [line for line in ONE_CAMERA_TOML.splitlines() if not line.startswith(field + " ")]
    path = tmp_path / "bad.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


def test_missing_file_raises_not_found(tmp_path: Path) -> None:
    with pytest.raises(CalibrationFileNotFoundError, match="nope.toml"):
        armo.CameraGroup.load(tmp_path / "nope.toml")
    assert issubclass(CalibrationFileNotFoundError, FileNotFoundError) and issubclass(CalibrationFileNotFoundError, armo.ArmoError)


@pytest.mark.parametrize("field", ["matrix", "size", "translation"])
def test_table_without_field_names_file_and_field(tmp_path: Path, field: str) -> None:
    with pytest.raises(CalibrationFileError, match=rf"bad\.toml: \[cam_0\] lacks {field}"):
        read_anipose_toml(_toml_without(tmp_path, field))


@pytest.mark.parametrize(
    ("old", "new", "message"),
    [
        ("matrix = [[500.0, 0.0, 320.0], ", "matrix = [", r"\[cam_0\]: matrix has shape \(2, 3\)"),
        ("translation = [0.0, 0.0, 1.0]", "translation = [0.0, nan, 1.0]", r"\[cam_0\]: translation must be finite"),
        ("rotation = [0.0, 0.0, 0.0]", "rotation = [0.0, 0.0]", r"\[cam_0\]: rotation has shape \(2,\)"),
        ("size = [640, 480]", "size = [640, -480]", r"\[cam_0\]: camera 'a': image_size_px"),
    ],
)
def test_bad_values_name_file_and_field(tmp_path: Path, old: str, new: str, message: str) -> None:
    path = _toml_without(tmp_path, "nothing")
    path.write_text(path.read_text().replace(old, new))
    with pytest.raises(CalibrationFileError, match=r"bad\.toml: " + message):
        read_anipose_toml(path)


def test_bad_toml_syntax_and_unit(tmp_path: Path) -> None:
    path = tmp_path / "broken.toml"
    path.write_text("[cam_0\nname = 1")
    with pytest.raises(CalibrationFileError, match="broken.toml: not valid TOML"):
        read_anipose_toml(path)
    with pytest.raises(CalibrationFileError, match="unit must be"):
        read_anipose_toml(_toml_without(tmp_path, "nothing"), unit="cm")


def test_bad_opencv_and_mat_files_name_the_field(tmp_path: Path) -> None:
    storage = cv2.FileStorage(str(tmp_path / "only_m1.yml"), cv2.FILE_STORAGE_WRITE)
    storage.write("M1", np.eye(3))
    storage.release()
    with pytest.raises(CalibrationFileError, match=r"only_m1\.yml: lacks D1"):
        read_opencv_stereo(tmp_path / "only_m1.yml", image_size_px=(640, 480))
    camera = _label3d_camera(np.random.default_rng(0))
    camera["t"] = np.array([[1.0, np.nan, 3.0]])
    _write_label3d(tmp_path / "nan.mat", [camera])
    with pytest.raises(CalibrationFileError, match=r"nan\.mat: params\{1\}: t must be finite"):
        read_label3d_mat(tmp_path / "nan.mat", image_size_px=(1280, 1024))
    camera = _label3d_camera(np.random.default_rng(0))
    del camera["RDistort"]
    _write_label3d(tmp_path / "no_rdistort.mat", [camera])
    with pytest.raises(CalibrationFileError, match=r"no_rdistort\.mat: params\{1\} lacks RDistort"):
        read_label3d_mat(tmp_path / "no_rdistort.mat", image_size_px=(1280, 1024))
    with pytest.raises(CalibrationFileError, match="pass image_size_px"):
        read_label3d_mat(tmp_path / "nan.mat")
