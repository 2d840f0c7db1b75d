"""Damaged files that crashed, hung or leaked a plain Python error out of a reader (issue 9, §2):
each is now an armo error naming the file and what was wrong.

Files that crashed the interpreter (scipy's MAT reader, librealsense) are read in a child
process (``isolated_reads``), so a regression fails its own test with the signal instead of
taking pytest down; the others are read here.
"""

from __future__ import annotations

import re
import zipfile
from pathlib import Path

import cv2
import numpy as np
import pytest

import armo
import corrupt_files as cf
from armo.calibration import read_anipose_toml, read_opencv_intrinsics, read_opencv_stereo
from armo.errors import CalibrationFileError, KeypointFileError
from calibration_texts import ONE_CAMERA_TOML
from isolated_reads import read_isolated

BAG_V2_57 = Path(__file__).parent / "data" / "realsense_v2.57.7.bag"

# name → (damaged bytes, what the error must say); the comment says what the old reader did
MAT_CASES = {
    "double_of_type_41": (lambda: cf.mat_double_of_unknown_type(41), r"numeric data of unknown type 41"),  # SIGSEGV
    "double_of_type_8": (lambda: cf.mat_double_of_unknown_type(8), r"numeric data of unknown type 8"),  # SIGSEGV (NULL)
    "double_of_type_0": (lambda: cf.mat_double_of_unknown_type(0), r"numeric data of unknown type 0"),  # SIGSEGV (NULL)
    "cell_of_2_gi_cells": (cf.mat_cell_of_huge_dims, r"a cell array of dimensions \[2147483640, 1\] in 1200 bytes"),  # hang
    "struct_of_2_27_elements": (cf.mat_struct_of_huge_dims, r"a struct array of dimensions \[134217729, 1\] with 5 fields"),  # hang
    "cells_nested_100000_deep": (lambda: cf.mat_nested_cells(100_000), r"nested deeper than 32 levels"),  # SIGSEGV (C stack)
    "field_names_of_length_0": (cf.mat_field_names_of_length_zero, r"struct field names of length 0"),  # ZeroDivisionError
    "damaged_deflate_stream": (cf.mat_damaged_deflate, r"compressed data is damaged"),  # zlib.error
}


@pytest.fixture(scope="module")
def mat_outcomes(tmp_path_factory: pytest.TempPathFactory) -> dict[str, dict]:
    folder = tmp_path_factory.mktemp("mat")
    cases = []
    for name, (build, _) in MAT_CASES.items():
        path = folder / f"{name}.mat"
        path.write_bytes(build())
        cases.append((name, "label3d_mat", path))
    path = folder / "undamaged.mat"
    path.write_bytes(cf.label3d_mat(compress=True))
    cases.append(("undamaged", "label3d_mat", path))
    return read_isolated(cases, timeout_s=20.0)


@pytest.mark.parametrize("name", sorted(MAT_CASES))
def test_a_damaged_label3d_mat_is_a_calibration_file_error_not_a_crash(mat_outcomes: dict, name: str) -> None:
    outcome = mat_outcomes[name]
    assert outcome["outcome"] == "error", f"{name}: {outcome}"
    assert outcome["type"] == "CalibrationFileError"
    assert f"{name}.mat: a corrupt MATLAB .mat file" in outcome["message"]
    assert re.search(MAT_CASES[name][1], outcome["message"]), outcome["message"]


@pytest.mark.parametrize("size", [0, 100])
def test_a_mat_file_shorter_than_its_header_is_a_calibration_file_error(tmp_path: Path, size: int) -> None:
    # scipy raised MatReadError ("Mat file appears to be truncated"), which the reader let through
    path = tmp_path / "short.mat"
    path.write_bytes(cf.label3d_mat()[:size])
    with pytest.raises(CalibrationFileError, match=rf"short\.mat: not a MATLAB \.mat file \({size} bytes"):
        armo.CameraGroup.load(path, image_size_px=(640, 480))


def test_the_undamaged_copy_of_the_mat_seed_still_reads(mat_outcomes: dict) -> None:
    assert mat_outcomes["undamaged"] == {"outcome": "ok"}


def test_the_real_label3d_file_passes_the_check_and_reads_as_scipy_reads_it(shared_data: Path) -> None:
    import scipy.io

    from armo.calibration.mat5_check import check_mat5

    path = shared_data / "dannce_mouse" / "label3d_dannce.mat"
    everything = [name for name, _, _ in scipy.io.whosmat(str(path))]
    check_mat5(path, path.read_bytes(), everything)  # labelData, sync, com too, walked whole
    group = armo.CameraGroup.load(path, image_size_px=(1280, 1024))
    assert len(group) == 6


# --------------------------------------------------------------------------- RealSense recordings
BAG_CASES = {
    "index_past_its_chunk": (cf.bag_index_past_its_chunk, r"the index at byte \d+ points at byte \d+ of a chunk of 106132 bytes"),  # SIGSEGV
    "connection_header_of_3_gib": (cf.bag_connection_header_of_3_gib, r"claims a header of \d+ bytes"),  # hang
    "connection_data_of_3_gib": (cf.bag_connection_data_of_3_gib, r"claims \d+ bytes of data"),  # hang
}
DB3_CASES = {
    "extrinsics_of_8_values": (cf.db3_extrinsics_of_8_values, r"librealsense [\d.]+ crashed \(signal SIGSEGV\) while opening it"),  # SIGSEGV
    "topic_of_another_name": (cf.db3_topic_of_another_name, r"librealsense [\d.]+ sent nothing for 2 s while opening it"),  # hang
    "topic_not_utf8": (cf.db3_topic_not_utf8, r"not a readable \.db3 recording \(SQLite: Could not decode to UTF-8"),  # hang
}


@pytest.fixture(scope="module")
def recording_outcomes(tmp_path_factory: pytest.TempPathFactory) -> dict[str, dict]:
    pytest.importorskip("pyrealsense2", reason="pyrealsense2 (and the system's libusb-1.0-0) not installed")
    import realsense_files as rf

    folder = tmp_path_factory.mktemp("recordings")
    cases = []
    seed = BAG_V2_57.read_bytes()
    for name, (damage, _) in BAG_CASES.items():
        path = folder / f"{name}.bag"
        path.write_bytes(damage(seed))
        cases.append((name, "recording", path))
    if rf.recording_suffix() == ".db3":
        db3 = rf.write_recording(folder / "seed.db3", rf.RecordingSpec(n_frames=3))
        for name, (edit, _) in DB3_CASES.items():
            cases.append((name, "recording", cf.db3_copy(db3, folder / f"{name}.db3", edit)))
        cases.append(("undamaged_db3", "recording", db3))
    cases.append(("undamaged_bag", "recording", BAG_V2_57))
    return read_isolated(cases, timeout_s=20.0, stall_s=2.0)


@pytest.mark.parametrize("name", sorted(BAG_CASES) + sorted(DB3_CASES))
def test_a_damaged_recording_is_a_recording_file_error_not_a_crash(recording_outcomes: dict, name: str) -> None:
    if name not in recording_outcomes:
        pytest.skip("the installed recorder writes .bag files; .db3 cases need librealsense ≥ 2.58")
    outcome = recording_outcomes[name]
    assert outcome["outcome"] == "error", f"{name}: {outcome}"
    assert outcome["type"] == "RecordingFileError"
    assert name in outcome["message"]
    expected = {**BAG_CASES, **DB3_CASES}[name][1]
    assert re.search(expected, outcome["message"]), outcome["message"]


def test_the_undamaged_recordings_still_read(recording_outcomes: dict) -> None:
    assert recording_outcomes["undamaged_bag"] == {"outcome": "ok"}
    assert recording_outcomes.get("undamaged_db3", {"outcome": "ok"}) == {"outcome": "ok"}


# --------------------------------------------------------------------------- OpenCV FileStorage
STEREO_YML = (
    "%YAML:1.0\n---\nimage_width: 640\nimage_height: 480\n"
    "M1: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n   data: [ 500., 0., 320., 0., 500., 240., 0., 0., 1. ]\n"
)


@pytest.mark.parametrize(
    ("name", "text", "expected"),
    [
        # cv2.FileStorage raised SystemError (cv2.error chained): a parse error
        ("missing_comma.yml", STEREO_YML.replace("500., 0., 320.", "500. 0. 320."), r"cannot read it as a FileStorage file.*Missing , between"),
        ("tab.yml", STEREO_YML.replace("image_width", "\timage_width"), r"cannot read it as a FileStorage file.*Tabs are prohibited"),
        ("truncated.xml", '<?xml version="1.0"?>\n<opencv_storage>\n<M1 type_id="opencv-matrix"><rows>3</', r"cannot read it as a FileStorage file"),
        ("binary.yml", "\x00\x01\x02\xff", r"cannot read it as a FileStorage file"),
        # node.mat() raised cv2.error
        ("unknown_dt.yml", STEREO_YML.replace("dt: d", "dt: q"), r"cannot read M1: .*Invalid data type"),
        ("wrong_rows.yml", STEREO_YML.replace("rows: 3", "rows: 2"), r"cannot read M1: .*nelems == m.total"),
        ("no_data.yml", STEREO_YML.split("   data:")[0] + "\n", r"cannot read M1: .*data_node.empty"),
        ("no_dt.yml", STEREO_YML.replace("   dt: d\n", ""), r"cannot read M1: .*dt.empty"),
    ],
)
def test_opencv_errors_on_damaged_files_are_calibration_file_errors_naming_the_file(tmp_path: Path, name: str, text: str, expected: str) -> None:
    path = tmp_path / name
    path.write_bytes(text.encode("latin1"))
    with pytest.raises(CalibrationFileError, match=rf"{name.replace('.', r'[.]')}: OpenCV {expected}"):
        read_opencv_stereo(path)
    with pytest.raises(CalibrationFileError, match=name.replace(".", "[.]")):
        armo.CameraGroup.load(path)


@pytest.mark.parametrize("width", [".nan", ".inf", "640.5", "1e300"])
def test_an_opencv_image_size_that_is_not_a_pixel_count_is_refused(tmp_path: Path, width: str) -> None:
    storage = cv2.FileStorage(str(tmp_path / "intrinsics.yml"), cv2.FILE_STORAGE_WRITE)
    storage.write("camera_matrix", np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]]))
    storage.write("distortion_coefficients", np.zeros((1, 5)))
    storage.release()
    path = tmp_path / "intrinsics.yml"
    path.write_text(path.read_text() + f"image_width: {width}\nimage_height: 480\n")
    with pytest.raises(CalibrationFileError, match=r"intrinsics\.yml: FileStorage: .*(must be finite|must be below 2\*\*31|image_size_px must be two positive integers)"):
        read_opencv_intrinsics(path)


# --------------------------------------------------------------------------- Anipose TOML


@pytest.mark.parametrize(
    ("old", "new", "expected"),
    [
        # TypeError: unhashable type: 'list'
        ("", "[metadata]\ntranslation_unit = []\n", r"\[metadata\] translation_unit must be 'm' or 'mm', got \[\]"),
        ("", "[metadata]\ntranslation_unit = {a = 1}\n", r"\[metadata\] translation_unit must be 'm' or 'mm', got \{'a': 1\}"),
        # ValueError: invalid literal for int() with base 10: '²' (str.isdigit accepts it)
        ("[cam_0]", '["cam_²"]\n[cam_0]', r"\[cam_²\] lacks size"),
        # ValueError: math domain error (sin of an infinite angle, inferring the unit)
        ("rotation = [0.0, 0.0, 0.0]", "rotation = [1e300, 0.0, 0.0]", r"\[cam_0\]: rotation \[1e\+300, 0.0, 0.0\] is an angle of inf rad"),
        # RecursionError in tomllib
        ("rotation = [0.0, 0.0, 0.0]", "rotation = " + "[" * 5000 + "]" * 5000, r"not valid TOML: arrays or tables nested too deeply"),
        # accepted before: a table as the name, text and 1e300 as the image size, a camera 1e297 m away
        ('name = "a"', "name = {x = 1}", r"\[cam_0\]: name must be text, got \{'x': 1\}"),
        ("size = [640, 480]", 'size = ["640", "480"]', r"\[cam_0\]: size is not numeric, got \['640', '480'\]"),
        ("size = [640, 480]", "size = [1e300, 480]", r"\[cam_0\]: size must be below 2\*\*31 pixels, got \[1e\+300, 480\]"),
        ("translation = [0.0, 0.0, 1.0]", "translation = [1e300, 0.0, 1.0]", r"\[cam_0\]: translation .* is beyond 1e\+06 m"),
    ],
)
def test_wrong_types_and_values_in_anipose_toml_name_the_file_and_key(tmp_path: Path, old: str, new: str, expected: str) -> None:
    path = tmp_path / "calibration.toml"
    path.write_text(ONE_CAMERA_TOML.replace(old, new, 1) if old else ONE_CAMERA_TOML + new, encoding="utf-8")
    with pytest.raises(CalibrationFileError, match=r"calibration\.toml: " + expected):
        read_anipose_toml(path)


def test_a_non_ascii_camera_table_name_is_read_in_file_order(tmp_path: Path) -> None:
    path = tmp_path / "calibration.toml"
    path.write_text(ONE_CAMERA_TOML.replace("[cam_0]", '["kamera_é"]') + ONE_CAMERA_TOML.replace('"a"', '"b"'), encoding="utf-8")
    assert read_anipose_toml(path).names == ("b", "a")  # [cam_0] first, then other tables in file order


# --------------------------------------------------------------------------- NumPy keypoint files (found by the fuzzer)
def _npy_with_header(tmp_path: Path, old: str, new: str, name: str = "points.npy") -> Path:
    path = tmp_path / name
    np.save(path, np.zeros((6, 3, 3)))
    data = path.read_bytes()
    header_end = data.index(b"\n") + 1
    header = data[:header_end].decode("latin1").replace(old, new)
    header = header[:-1].rstrip().ljust(header_end - 1) + "\n"  # the same length, as NumPy pads it
    path.write_bytes(header.encode("latin1") + data[header_end:])
    return path


def test_an_npy_header_numpy_cannot_tokenize_is_a_keypoint_file_error(tmp_path: Path) -> None:
    # numpy raised tokenize.TokenError (not a ValueError) from its header parser
    path = _npy_with_header(tmp_path, "'<f8',", "'<f8'(")
    with pytest.raises(KeypointFileError, match=r"points\.npy: not a readable NumPy file.*TokenError"):
        armo.read_keypoints(path)


def test_an_npy_header_claiming_terabytes_is_refused_before_numpy_allocates_them(tmp_path: Path) -> None:
    # numpy raised MemoryError ("Unable to allocate 393. TiB"), or took the memory where it could
    path = _npy_with_header(tmp_path, "(6, 3, 3)", "(6000000000000, 3, 3)")
    with pytest.raises(KeypointFileError, match=r"points\.npy: the header claims a float64 array of shape \(6000000000000, 3, 3\)"):
        armo.read_keypoints(path)
    archive = tmp_path / "points.npz"
    with zipfile.ZipFile(archive, "w") as zipped:
        zipped.writestr("keypoints.npy", path.read_bytes())
    with pytest.raises(KeypointFileError, match=r"points\.npz: member 'keypoints\.npy' claims a float64 array"):
        armo.read_keypoints(archive)
