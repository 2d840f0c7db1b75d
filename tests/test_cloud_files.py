"""Cloud files (one cleaned cloud per frame, HDF5) and the ``pointcloud`` step from RealSense
recordings written by librealsense's own recorder (a software device, tests/realsense_files.py)."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import h5py
import numpy as np
import pytest

import armo
from armo.errors import ArmoError, CloudFileError, CloudFileNotFoundError
from armo.point_clouds import cloud_file
from armo.point_clouds.cloud_file import CloudFile, CloudWriter, write_clouds


def _clouds(rng: np.random.Generator, sizes) -> list[np.ndarray]:
    return [rng.normal(scale=0.1, size=(n, 3)) for n in sizes]


SIZES = [5, 0, 1, 17, 0, 0, 3, 40, 2, 9]
FRAMES = [0, 1, 2, 5, 6, 7, 100, 101, 102, 250]


@pytest.fixture
def written(tmp_path: Path, rng: np.random.Generator) -> tuple[Path, list[np.ndarray]]:
    clouds = _clouds(rng, SIZES)
    path = write_clouds(tmp_path / "clouds.h5", clouds, FRAMES, source="unit test")
    return path, clouds


# ---------------------------------------------------------------- round trip and reads


def test_round_trip_is_exact_float64_with_the_format_on_disk(written) -> None:
    path, clouds = written
    with CloudFile(path) as f:
        assert len(f) == len(SIZES)
        np.testing.assert_array_equal(f.frame_indices, FRAMES)
        assert f.source == "unit test" and f.version == 1
        assert f.n_points == sum(SIZES)
        np.testing.assert_array_equal(f.counts(), SIZES)
        back = f.read()
        assert len(back) == len(clouds)
        for a, b in zip(back, clouds):
            assert a.dtype == np.float64 and a.shape == b.shape
            np.testing.assert_array_equal(a, b)  # bit for bit
        assert [c.shape for c in f] == [c.shape for c in clouds]
    with h5py.File(path, "r") as raw:  # the documented layout
        assert raw.attrs["armo_clouds_version"] == 1
        assert raw.attrs["frame_of_reference"] == "world (calibration) frame, metres"
        assert raw["points"].dtype == np.float64 and raw["points"].shape == (sum(SIZES), 3)
        assert raw["offsets"].dtype == np.int64 and raw["frame_indices"].dtype == np.int64
        np.testing.assert_array_equal(raw["offsets"][()], np.concatenate([[0], np.cumsum(SIZES)]))
        np.testing.assert_array_equal(raw["points"][()], np.concatenate(clouds))
    assert not Path(str(path) + ".tmp").exists()


def test_float32_clouds_are_widened_exactly(tmp_path: Path) -> None:
    cloud = np.array([[0.1, 0.2, 0.3], [1e-7, -2.5, 3.0]], dtype=np.float32)
    path = write_clouds(tmp_path / "c.h5", [cloud], [3])
    with CloudFile(path) as f:
        np.testing.assert_array_equal(f.read()[0], cloud.astype(np.float64))


class _Spy:
    """Stands in for the ``points`` dataset and records every selection read from it."""

    def __init__(self, dataset) -> None:
        self.dataset, self.keys = dataset, []

    def __getitem__(self, key):
        self.keys.append(key)
        return self.dataset[key]


def test_ranged_reads_read_only_the_rows_of_the_frames_asked(written) -> None:
    path, clouds = written
    offsets = np.concatenate([[0], np.cumsum(SIZES)])
    with CloudFile(path) as f:
        spy = _Spy(f._points)
        f._points = spy
        part = f.read(3, 8)
        assert len(part) == 5
        for a, b in zip(part, clouds[3:8]):
            np.testing.assert_array_equal(a, b)
        assert spy.keys == [slice(int(offsets[3]), int(offsets[8]))]
        spy.keys.clear()
        picked = f.read_frames([9, 2, 3, 2, 0])
        for a, t in zip(picked, [9, 2, 3, 2, 0]):
            np.testing.assert_array_equal(a, clouds[t])
        rows = sorted((k.start, k.stop) for k in spy.keys)
        assert rows == [(offsets[0], offsets[1]), (offsets[2], offsets[4]), (offsets[9], offsets[10])]
        assert f.read(4, 4) == [] and f.read_frames([]) == []
        with pytest.raises(IndexError, match="outside"):
            f.read(8, 11)
        with pytest.raises(IndexError, match=r"\[10, -1\]"):
            f.read_frames([1, 10, -1])


def test_frame_positions_maps_frame_numbers_and_lists_missing_ones(written) -> None:
    path, _ = written
    with CloudFile(path) as f:
        np.testing.assert_array_equal(f.frame_positions([100, 0, 250, 5]), [6, 0, 9, 3])
        with pytest.raises(CloudFileError) as error:
            f.frame_positions([0, 3, 4, 101, 999])
        message = str(error.value)
        assert "3 of the 5 frames" in message and "[3, 4, 999]" in message and str(path) in message
        assert "10 frames, 0 to 250 with 3 gaps" in message


def test_streaming_many_frames_with_empty_clouds_writes_under_a_temporary_name(
    tmp_path: Path, rng: np.random.Generator, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(cloud_file, "_FLUSH_POINTS", 50)  # many appends to the resizable dataset
    path = tmp_path / "many.h5"
    temporary = tmp_path / "many.h5.tmp"
    n = 2000
    sizes = np.where(rng.random(n) < 0.4, 0, rng.integers(1, 12, n))
    sizes[-5:] = 0  # the last clouds empty too
    seed = 7

    def generate():
        g = np.random.default_rng(seed)
        for t, size in enumerate(sizes):
            if t % 500 == 499:  # while streaming: only the temporary file exists
                assert temporary.exists() and not path.exists()
            yield g.normal(size=(int(size), 3))

    write_clouds(path, generate(), range(0, 2 * n, 2))
    assert path.exists() and not temporary.exists()
    g = np.random.default_rng(seed)
    with CloudFile(path) as f:
        assert len(f) == n and f.n_points == int(sizes.sum())
        np.testing.assert_array_equal(f.frame_indices, np.arange(0, 2 * n, 2))
        for t, cloud in enumerate(f):  # iterates in blocks
            np.testing.assert_array_equal(cloud, g.normal(size=(int(sizes[t]), 3)))
        assert [len(c) for c in f.read(n - 5, n)] == [0] * 5


def test_zero_frames_is_a_valid_file(tmp_path: Path) -> None:
    with CloudFile(write_clouds(tmp_path / "empty.h5", [], [])) as f:
        assert len(f) == 0 and f.read() == [] and f.n_points == 0


# ---------------------------------------------------------------- writer errors


@pytest.mark.parametrize(
    "clouds, frames, match",
    [
        ([np.zeros((3, 2))], [0], r"shape \(3, 2\), expected \(P, 3\)"),
        ([np.zeros(3)], [0], r"shape \(3,\)"),
        ([np.zeros((2, 3)), np.array([[0.0, np.nan, 1.0], [0, 0, 0]])], [0, 1], r"frame 1 .*1 points have NaN.*rows \[0\]"),
        ([np.array([[0.0, 0.0, np.inf]])], [0], "NaN or infinite"),
        ([np.array([["a", "b", "c"]])], [0], "must be numbers"),
        ([np.zeros((1, 3))] * 3, [0, 1], "more clouds than the 2 frame indices"),
        ([np.zeros((1, 3))], [0, 1], "1 clouds for 2 frame indices"),
        ([np.zeros((1, 3))] * 2, [4, 4], "must increase"),
        ([np.zeros((1, 3))] * 2, [5, 2], "must increase, and the previous one is 5"),
        ([np.zeros((1, 3))], [-1], "≥ 0"),
        ([np.zeros((1, 3))], [0.5], "must be integers"),
    ],
)
def test_bad_clouds_or_frames_raise_and_leave_no_file(tmp_path: Path, clouds, frames, match) -> None:
    path = tmp_path / "bad.h5"
    with pytest.raises(CloudFileError, match=match):
        write_clouds(path, clouds, frames)
    assert list(tmp_path.iterdir()) == []


def test_a_failed_write_leaves_the_previous_file_untouched(written) -> None:
    path, clouds = written
    before = path.read_bytes()
    with pytest.raises(CloudFileError):
        write_clouds(path, [np.zeros((1, 3)), np.full((1, 3), np.nan)], [0, 1])
    assert path.read_bytes() == before
    with pytest.raises(RuntimeError):  # the producer fails half way
        with CloudWriter(path) as writer:
            writer.append(0, np.zeros((2, 3)))
            raise RuntimeError("producer failed")
    assert path.read_bytes() == before and not Path(str(path) + ".tmp").exists()


def test_unwritable_outputs_name_the_file(tmp_path: Path) -> None:
    with pytest.raises(CloudFileError, match="missing.*does not exist"):
        write_clouds(tmp_path / "missing" / "c.h5", [], [])
    (tmp_path / "folder.h5").mkdir()
    with pytest.raises(CloudFileError, match="folder.h5.*is a folder"):
        write_clouds(tmp_path / "folder.h5", [], [])
    assert isinstance(CloudFileError("x"), ArmoError) and isinstance(CloudFileError("x"), ValueError)


# ---------------------------------------------------------------- reader errors


def test_missing_file_is_file_not_found_naming_it(tmp_path: Path) -> None:
    with pytest.raises(CloudFileNotFoundError, match="nope.h5"):
        CloudFile(tmp_path / "nope.h5")
    with pytest.raises(FileNotFoundError):
        CloudFile(tmp_path / "nope.h5")


def test_a_file_that_is_not_hdf5_or_not_an_armo_cloud_file(tmp_path: Path) -> None:
    text = tmp_path / "text.h5"
    text.write_text("not hdf5\n")
    with pytest.raises(CloudFileError, match="text.h5.*cannot be opened as HDF5"):
        CloudFile(text)
    other = tmp_path / "other.h5"
    with h5py.File(other, "w") as f:
        f["tracks"] = np.zeros(3)
    with pytest.raises(CloudFileError, match=r"other.h5.*not an armo cloud file.*\['tracks'\]"):
        CloudFile(other)


def _rewrite(path: Path, **changes) -> None:
    with h5py.File(path, "r+") as f:
        for key, value in changes.items():
            if key == "version":
                f.attrs["armo_clouds_version"] = value
            else:
                del f[key]
                if value is not None:
                    f[key] = value


@pytest.mark.parametrize(
    "changes, match",
    [
        ({"version": 2}, "version is 2.*newer armo"),
        ({"offsets": np.array([0, 5, 4, 6, 23, 23, 23, 26, 66, 68, 77])}, r"not monotonic: offsets\[1\] = 5 > offsets\[2\] = 4"),
        ({"offsets": np.array([0, 5, 5, 6, 23, 23, 23, 26, 66, 68, 99])}, "last offset, 99, lies beyond the end of 'points' .77 rows"),
        ({"offsets": np.array([1, 5, 5, 6, 23, 23, 23, 26, 66, 68, 77])}, r"offsets\[0\] is 1"),
        ({"offsets": np.array([0, 77])}, "2 offsets for 10 frame indices"),
        ({"frame_indices": np.array([0, 1, 2, 5, 5, 7, 100, 101, 102, 250])}, "strictly increasing"),
        ({"offsets": None}, "dataset 'offsets' is missing"),
        ({"points": np.zeros((77, 2))}, r"shape \(77, 2\)"),
    ],
)
def test_inconsistent_files_raise_naming_the_file(written, changes, match) -> None:
    path, _ = written
    _rewrite(path, **changes)
    with pytest.raises(CloudFileError, match=match) as error:
        CloudFile(path)
    assert str(path) in str(error.value)


@pytest.mark.parametrize("keep", [0.5, 0.98])
def test_a_truncated_file_is_a_cloud_file_error(tmp_path: Path, rng: np.random.Generator, keep: float) -> None:
    path = write_clouds(tmp_path / "cut.h5", _clouds(rng, [3000] * 4), range(4))
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * keep)])
    with pytest.raises(CloudFileError, match="cut.h5") as error:
        with CloudFile(path) as f:
            f.read()
    assert "cut short" in str(error.value) or "damaged" in str(error.value)


# ---------------------------------------------------------------- from RealSense recordings

try:
    import pyrealsense2 as rs
except ImportError:  # the package, or the system's libusb-1.0-0, is missing
    rs = None
needs_realsense = pytest.mark.skipif(rs is None, reason="pyrealsense2 (and the system's libusb-1.0-0) not installed")

import realsense_files as rf  # noqa: E402
from armo.point_clouds.from_recordings import (  # noqa: E402
    PointCloudInputError,
    add_pointcloud_arguments,
    clouds_from_recordings,
    run_pointcloud,
)
from armo.realsense import RecordingNotFoundError  # noqa: E402

DEPTH_SCALE = float(np.float32(rf.DEPTH_UNITS))  # what librealsense stores and armo reads back
NO_DEPTH_COLUMNS = 8  # depth 0 (no measurement) in the first columns


def write_plane_recording(path: Path, spec: rf.RecordingSpec, raw_depth: int) -> Path:
    """A recording like ``rf.write_recording`` whose depth is a constant ``raw_depth`` (units of
    ``rf.DEPTH_UNITS``) except for ``NO_DEPTH_COLUMNS`` columns without depth on the left."""
    device, sensor, profiles = rf.software_device(spec)
    recorder = rs.recorder(str(path), device)
    sensor.open(list(profiles.values()))
    sensor.start(lambda frame: None)
    depth = np.full((rf.HEIGHT, rf.WIDTH), raw_depth, dtype=np.uint16)
    depth[:, :NO_DEPTH_COLUMNS] = 0
    for i in range(spec.n_frames):
        for name, profile in profiles.items():
            if i in spec.dropped.get(name, frozenset()):
                continue
            pixels = depth if name == "depth" else rf.infrared_pattern(i, int(name[-1]))
            frame = rs.software_video_frame()
            frame.pixels = pixels
            frame.bpp = pixels.itemsize
            frame.stride = rf.WIDTH * pixels.itemsize
            frame.timestamp = spec.timestamp_ms(i)
            frame.domain = rs.timestamp_domain.global_time
            frame.frame_number = rf.FIRST_FRAME_NUMBER + i
            frame.profile = profile.as_video_stream_profile()
            frame.depth_units = rf.DEPTH_UNITS
            sensor.on_video_frame(frame)
    sensor.stop()
    sensor.close()
    del recorder
    return path


def _looking_down(name: str, center_m) -> armo.Camera:
    """A calibration camera at ``center_m`` looking straight down (−z world); image x = world x."""
    rotation = np.diag([1.0, -1.0, -1.0])  # camera_from_world (its own inverse)
    return armo.Camera(name, (rf.WIDTH, rf.HEIGHT), np.diag([50.0, 50.0, 1.0]), np.zeros(5),
                       np.array([math.pi, 0.0, 0.0]), -rotation @ np.asarray(center_m, dtype=np.float64))


def _pixels_in_depth_frame(z_m: float) -> np.ndarray:
    """(P, 3) back-projection of the plane recording's valid pixels with the depth intrinsics."""
    k = rf.RecordingSpec().intrinsics("depth")
    v, u = np.mgrid[0 : rf.HEIGHT, NO_DEPTH_COLUMNS : rf.WIDTH]
    u, v = u.ravel().astype(float), v.ravel().astype(float)
    return np.stack([(u - k["ppx"]) / k["fx"] * z_m, (v - k["ppy"]) / k["fy"] * z_m, np.full(u.shape, z_m)], axis=1)


def _sorted_rows(points: np.ndarray) -> np.ndarray:
    return points[np.lexsort(points.T[::-1])]


N_FRAMES = 4
DROPPED_SIDE = frozenset({2})
#: raw depth 5000 → 0.5 m from 0.8 m above the floor, 6000 → 0.6 m from 0.9 m: both the plane z = 0.3 m,
#: side by side (x −0.18 to 0.28 m and 0.37 to 0.92 m), so that no voxel merges points of both
TOP_CENTER, SIDE_CENTER = (0.02, -0.01, 0.8), (0.62, 0.03, 0.9)


@pytest.fixture(scope="module")
def plane_recordings(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    folder = tmp_path_factory.mktemp("plane")
    suffix = rf.recording_suffix()
    top = write_plane_recording(folder / f"top{suffix}", rf.RecordingSpec(n_frames=N_FRAMES, serial="111111111111"), 5000)
    side = write_plane_recording(
        folder / f"side{suffix}",
        rf.RecordingSpec(n_frames=N_FRAMES, serial="222222222222", start_ms=5001.5,
                         dropped=rf.drop(["depth", "infrared_1", "infrared_2"], DROPPED_SIDE)),
        6000,
    )
    return {"top": top, "side": side}


@pytest.fixture(scope="module")
def rig() -> armo.CameraGroup:
    return armo.CameraGroup([_looking_down("top", TOP_CENTER), _looking_down("side", SIDE_CENTER), _looking_down("unused", (0, 0, 1))])


NO_OUTLIER_TEST = {"outlier_std_ratio": None}  # keep every pixel, so the cloud is known exactly


@needs_realsense
def test_two_recordings_give_the_plane_where_the_calibration_puts_it(plane_recordings, rig, tmp_path: Path) -> None:
    out = tmp_path / "clouds.h5"
    summary = clouds_from_recordings(plane_recordings, rig, out, max_points=None, progress=False, **NO_OUTLIER_TEST)
    assert summary.n_frames == N_FRAMES and summary.drops == {"top": 0, "side": 1} and summary.n_empty == 0
    pixels = _pixels_in_depth_frame(5000 * DEPTH_SCALE)
    top = pixels * [1, -1, -1] + TOP_CENTER  # world = camera rotated by π about x, then moved
    side = _pixels_in_depth_frame(6000 * DEPTH_SCALE) * [1, -1, -1] + SIDE_CENTER
    with CloudFile(out) as f:
        np.testing.assert_array_equal(f.frame_indices, range(N_FRAMES))
        assert "top=" in f.source and "no segmentation masks" in f.source
        for t, cloud in enumerate(f.read()):
            expected = top if t in DROPPED_SIDE else np.concatenate([top, side])
            assert cloud.shape == expected.shape  # pixels 8 mm apart: one per 2 mm voxel
            np.testing.assert_allclose(cloud[:, 2], 0.3, atol=1e-6)
            np.testing.assert_allclose(_sorted_rows(cloud), _sorted_rows(expected), atol=1e-9)
            # the no-depth columns are the image's left side: world x starts right of them
            assert cloud[:, 0].min() == pytest.approx((NO_DEPTH_COLUMNS - 31.5) / 60 * 0.5 + TOP_CENTER[0], abs=1e-6)


@needs_realsense
def test_depth_registered_to_the_right_imager_uses_the_recording_extrinsics(plane_recordings, tmp_path: Path) -> None:
    # a calibration camera of infrared_2, tilted and moved
    rotvec = np.array([2.9, 0.2, -0.1])
    ir2 = armo.Camera("top", (rf.WIDTH, rf.HEIGHT), np.diag([50.0, 50.0, 1.0]), np.zeros(5), rotvec, [0.05, -0.02, 0.7])
    out = tmp_path / "ir2.h5"
    clouds_from_recordings({"top": plane_recordings["top"]}, armo.CameraGroup([ir2]), out, frames=[1],
                           max_points=None, registered_stream="infrared_2", progress=False, **NO_OUTLIER_TEST)
    spec = rf.RecordingSpec()
    r, t = spec.rotation_depth_from_infrared_2, np.asarray(spec.translation_depth_from_infrared_2_m)
    in_ir2 = (_pixels_in_depth_frame(5000 * DEPTH_SCALE) - t) @ r  # R^T (p_depth − t)
    world = (in_ir2 - ir2.translation_camera_from_world_m) @ ir2.rotation_camera_from_world  # R^T (p − t)
    with CloudFile(out) as f:
        np.testing.assert_array_equal(f.frame_indices, [1])
        np.testing.assert_allclose(_sorted_rows(f.read()[0]), _sorted_rows(world), atol=1e-6)


@needs_realsense
def test_the_crop_box_keeps_only_points_inside_and_max_points_bounds_clouds(plane_recordings, rig, tmp_path: Path) -> None:
    box = ((0.0, -1.0, 0.25), (1.0, 1.0, 0.35))
    out = tmp_path / "cropped.h5"
    clouds_from_recordings(plane_recordings, rig, out, crop_box_m=box, frames=range(2), max_points=None, progress=False,
                           **NO_OUTLIER_TEST)
    top = _pixels_in_depth_frame(5000 * DEPTH_SCALE) * [1, -1, -1] + TOP_CENTER
    side = _pixels_in_depth_frame(6000 * DEPTH_SCALE) * [1, -1, -1] + SIDE_CENTER
    everything = np.concatenate([top, side])
    inside = everything[everything[:, 0] >= 0]
    with CloudFile(out) as f:
        assert len(f) == 2
        for cloud in f.read():
            assert (cloud[:, 0] >= 0).all()
            np.testing.assert_allclose(_sorted_rows(cloud), _sorted_rows(inside), atol=1e-9)
    bounded = tmp_path / "bounded.h5"
    clouds_from_recordings(plane_recordings, rig, bounded, frames=[0], max_points=300, progress=False)
    with CloudFile(bounded) as f:
        (cloud,) = f.read()
        assert 0 < len(cloud) <= 300
        np.testing.assert_allclose(cloud[:, 2], 0.3, atol=1e-6)


@needs_realsense
def test_input_errors_name_what_is_wrong(plane_recordings, rig, tmp_path: Path) -> None:
    with pytest.raises(PointCloudInputError, match=r"'front' is not in the calibration; its cameras are \['top', 'side', 'unused'\]"):
        clouds_from_recordings({"front": plane_recordings["top"]}, rig, tmp_path / "c.h5", progress=False)
    with pytest.raises(RecordingNotFoundError, match="gone.db3"):
        clouds_from_recordings({"top": tmp_path / "gone.db3"}, rig, tmp_path / "c.h5", progress=False)
    with pytest.raises(CloudFileError, match="no_such_folder"):
        clouds_from_recordings(plane_recordings, rig, tmp_path / "no_such_folder" / "c.h5", progress=False)
    with pytest.raises(PointCloudInputError, match=r"frames \[7, 9\] are beyond the recordings' 4 matched captures"):
        clouds_from_recordings(plane_recordings, rig, tmp_path / "c.h5", frames=[1, 7, 9], progress=False)
    with pytest.raises(PointCloudInputError, match="min .* exceeds its max"):
        clouds_from_recordings(plane_recordings, rig, tmp_path / "c.h5", crop_box_m=((0, 0, 1), (1, 1, 0)), progress=False)
    assert not (tmp_path / "c.h5").exists() and not (tmp_path / "c.h5.tmp").exists()
    summary = clouds_from_recordings(plane_recordings, rig, tmp_path / "none.h5", frames=[], progress=False)
    assert summary.n_frames == 0
    with CloudFile(tmp_path / "none.h5") as f:
        assert len(f) == 0


def _parser() -> argparse.ArgumentParser:
    return add_pointcloud_arguments(argparse.ArgumentParser(prog="armo-fit pointcloud"))


@needs_realsense
def test_the_command_line_step_writes_the_file_and_reports_bad_input(plane_recordings, rig, tmp_path: Path, capsys) -> None:
    calibration = tmp_path / "calibration.toml"
    rig.save(calibration)
    out = tmp_path / "cli.h5"
    args = _parser().parse_args([
        "--calibration", str(calibration), "--recording", f"top={plane_recordings['top']}",
        "--recording", f"side={plane_recordings['side']}", "--output", str(out),
        "--crop-box=-1,-1,0.2,1,1,0.4", "--max-points", "500", "--frames", "1:3", "--no-progress",
    ])
    assert args.run is run_pointcloud and run_pointcloud(args) == 0
    assert "2 clouds" in capsys.readouterr().out
    with CloudFile(out) as f:
        np.testing.assert_array_equal(f.frame_indices, [1, 2])
        assert all(0 < len(c) <= 500 and np.allclose(c[:, 2], 0.3, atol=1e-6) for c in f.read())

    def run(*extra: str) -> None:
        run_pointcloud(_parser().parse_args(["--calibration", str(calibration), "--output", str(tmp_path / "x.h5"), *extra]))

    with pytest.raises(PointCloudInputError, match=r"'front' is not in the calibration '.*calibration.toml'; its cameras are"):
        run("--recording", f"front={plane_recordings['top']}")
    with pytest.raises(PointCloudInputError, match="CAM=PATH"):
        run("--recording", str(plane_recordings["top"]))
    with pytest.raises(PointCloudInputError, match="twice"):
        run("--recording", f"top={plane_recordings['top']}", "--recording", f"top={plane_recordings['side']}")
    with pytest.raises(RecordingNotFoundError, match="missing.db3"):
        run("--recording", f"top={tmp_path / 'missing.db3'}")
    with pytest.raises(PointCloudInputError, match="six numbers"):
        run("--recording", f"top={plane_recordings['top']}", "--crop-box", "0,0,0,1,1")
    with pytest.raises(PointCloudInputError, match="START:STOP"):
        run("--recording", f"top={plane_recordings['top']}", "--frames", "3")
    with pytest.raises(CloudFileError, match="is a folder"):
        run_pointcloud(_parser().parse_args(["--calibration", str(calibration), "--recording", f"top={plane_recordings['top']}",
                                             "--output", str(tmp_path)]))
    assert not (tmp_path / "x.h5").exists()
    help_text = _parser().format_help()
    assert "CAM=PATH" in help_text and "XMIN,YMIN,ZMIN,XMAX,YMAX,ZMAX" in help_text and "left IR" in help_text
