"""armo.realsense on genuine recordings written by librealsense's recorder (no camera needed).

Recording from devices cannot be exercised without a D435; the tests cover what does not need
one: the per-camera settings and file names, the sync roles, the no-device error.
"""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pyrealsense2", reason="pyrealsense2 (and the system's libusb-1.0-0) not installed")

import armo  # noqa: E402
import realsense_files as rf  # noqa: E402
from armo.realsense import (  # noqa: E402
    ClockMismatchError,
    NoDeviceError,
    Recording,
    RecordingFileError,
    RecordingNotFoundError,
    StreamNotFoundError,
    match_frames,
    plan_recording,
    recording_suffix,
)

BAG_V2_57 = Path(__file__).parent / "data" / "realsense_v2.57.7.bag"
DROPPED_B = frozenset({3, 4, 17})
DROPPED_IR2_A = frozenset({9})


@pytest.fixture(scope="module")
def recordings(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    folder = tmp_path_factory.mktemp("realsense")
    suffix = rf.recording_suffix()
    full = rf.write_recording(folder / f"full{suffix}", rf.RecordingSpec())
    a = rf.write_recording(folder / f"a{suffix}", rf.RecordingSpec(serial="111111111111", dropped={"infrared_2": DROPPED_IR2_A}))
    b = rf.write_recording(
        folder / f"b{suffix}",
        rf.RecordingSpec(serial="222222222222", start_ms=5000.0 + 1.5, dropped=rf.drop(["depth", "infrared_1", "infrared_2"], DROPPED_B)),
    )
    hw = rf.write_recording(folder / f"hw{suffix}", rf.RecordingSpec(serial="333333333333", domain="hardware_clock", n_frames=5))
    return {"full": full, "a": a, "b": b, "hw": hw}


def test_installed_recorder_writes_db3_from_2_58_and_bag_before(recordings):
    assert recordings["full"].suffix == recording_suffix()
    assert recordings["full"].stat().st_size > 0


def test_import_armo_and_armo_realsense_do_not_import_pyrealsense2():
    code = "import sys, armo, armo.realsense; print('pyrealsense2' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"


def test_metadata_reads_back_serial_streams_intrinsics_depth_scale(recordings):
    with Recording(recordings["full"]) as recording:
        spec = rf.RecordingSpec()
        assert recording.serial == rf.SERIAL
        assert recording.device_name == "Intel RealSense D435"
        assert set(recording.streams) == {"depth", "infrared_1", "infrared_2"}
        depth = recording.streams["depth"]
        assert (depth.width, depth.height, depth.fps, depth.format) == (rf.WIDTH, rf.HEIGHT, rf.FPS, "z16")
        assert recording.streams["infrared_2"].format == "y8" and recording.streams["infrared_2"].index == 2
        assert recording.depth_scale == float(np.float32(rf.DEPTH_UNITS))  # librealsense keeps float32
        for name in recording.streams:
            intr, expected = recording.intrinsics[name], spec.intrinsics(name)
            assert (intr.width, intr.height, intr.model) == (rf.WIDTH, rf.HEIGHT, "brown_conrady")
            assert (intr.fx, intr.fy, intr.ppx, intr.ppy) == (expected["fx"], expected["fy"], expected["ppx"], expected["ppy"])
            assert intr.coeffs == tuple(float(np.float32(c)) for c in expected["coeffs"])
            np.testing.assert_array_equal(intr.matrix, [[expected["fx"], 0, expected["ppx"]], [0, expected["fy"], expected["ppy"]], [0, 0, 1]])


def test_extrinsics_read_back_as_rotation_matrix_and_metres_in_both_directions(recordings):
    spec = rf.RecordingSpec()
    with Recording(recordings["full"]) as recording:
        forward = recording.extrinsics[("infrared_2", "depth")]
        np.testing.assert_allclose(forward.rotation, spec.rotation_depth_from_infrared_2, atol=1e-6)
        np.testing.assert_allclose(forward.translation_m, spec.translation_depth_from_infrared_2_m, atol=1e-6)
        backward = recording.extrinsics[("depth", "infrared_2")]
        point = np.array([0.1, -0.2, 0.7])
        np.testing.assert_allclose(backward.apply(forward.apply(point)), point, atol=1e-6)
        np.testing.assert_allclose(recording.extrinsics[("infrared_1", "depth")].rotation, np.eye(3), atol=1e-7)
        np.testing.assert_allclose(recording.extrinsics[("infrared_1", "depth")].translation_m, 0, atol=1e-7)


def test_every_frame_reads_back_with_its_number_timestamp_and_exact_pixels(recordings):
    spec = rf.RecordingSpec()
    with Recording(recordings["full"]) as recording:
        if recordings["full"].suffix == ".db3":
            assert len(recording) == spec.n_frames
            assert recording.frame_counts == {"depth": 30, "infrared_1": 30, "infrared_2": 30}
        framesets = list(recording)
    assert [f.frame_number for f in framesets] == [rf.FIRST_FRAME_NUMBER + i for i in range(spec.n_frames)]
    for i, frames in enumerate(framesets):
        assert frames.timestamp_s == pytest.approx(spec.timestamp_ms(i) / 1000, abs=1e-9)
        assert frames.timestamp_domain == "global_time"
        assert frames.streams == ("depth", "infrared_1", "infrared_2")
        assert frames.depth_raw.dtype == np.uint16 and frames.infrared(1).dtype == np.uint8
        np.testing.assert_array_equal(frames.depth_raw, rf.depth_pattern(i))
        np.testing.assert_array_equal(frames.infrared(1), rf.infrared_pattern(i, 1))
        np.testing.assert_array_equal(frames.infrared(2), rf.infrared_pattern(i, 2))
        assert frames.depth_m.dtype == np.float64 and frames.depth_m.shape == (rf.HEIGHT, rf.WIDTH)
        np.testing.assert_array_equal(frames.depth_m, rf.depth_pattern(i) * float(np.float32(rf.DEPTH_UNITS)))


def test_iterating_twice_restarts_and_breaking_early_stops_cleanly(recordings):
    with Recording(recordings["full"]) as recording:
        for frames in recording:
            break
        assert frames.frame_number == rf.FIRST_FRAME_NUMBER
        assert sum(1 for _ in recording) == 30


def test_a_slow_consumer_still_gets_every_frame(recordings):
    """Playback runs in non-real-time mode: it waits instead of dropping frames."""
    numbers = []
    with Recording(recordings["full"]) as recording:
        for frames in recording:
            time.sleep(0.01)
            numbers.append(frames.frame_number)
    assert numbers == [rf.FIRST_FRAME_NUMBER + i for i in range(30)]


def test_a_dropped_stream_frame_is_absent_from_its_frameset_not_filled_in(recordings):
    with Recording(recordings["a"]) as recording:
        framesets = list(recording)
    assert len(framesets) == 30
    for i, frames in enumerate(framesets):
        assert ("infrared_2" in frames) == (i not in DROPPED_IR2_A)
    with pytest.raises(StreamNotFoundError, match="infrared_2"):
        framesets[9].infrared(2)


def test_camera_group_has_both_imagers_in_the_depth_frame(recordings):
    spec = rf.RecordingSpec()
    with Recording(recordings["full"]) as recording:
        cameras = recording.camera_group()
    assert isinstance(cameras, armo.CameraGroup)
    assert [c.name for c in cameras] == [f"{rf.SERIAL}_infrared_1", f"{rf.SERIAL}_infrared_2"]
    right = cameras[1]
    assert right.image_size_px == (rf.WIDTH, rf.HEIGHT)
    assert right.matrix[0, 0] == spec.intrinsics("infrared_2")["fx"]
    np.testing.assert_allclose(right.distortion[:5], spec.intrinsics("infrared_2")["coeffs"], atol=1e-7)
    # world = depth frame: the right imager's centre is at depth_from_infrared_2's translation
    rotation = right.rotvec_camera_from_world
    angle = np.linalg.norm(rotation)
    assert angle == pytest.approx(0.1, abs=1e-6)
    np.testing.assert_allclose(rotation / angle, [0, -1, 0], atol=1e-6)  # inverse of +0.1 rad about y


def test_a_live_device_is_described_like_its_recording(recordings):
    """describe_device reads a live device (here a software device) the way Recording reads a file."""
    import pyrealsense2 as rs

    from armo.realsense import describe_device

    spec = rf.RecordingSpec()
    device, _, _ = rf.software_device(spec)
    live = describe_device(rs, device, width=rf.WIDTH, height=rf.HEIGHT, fps=spec.fps)
    with Recording(recordings["full"]) as recording:
        assert live.serial == recording.serial
        assert dict(live.streams) == dict(recording.streams)
        assert dict(live.intrinsics) == dict(recording.intrinsics)
        for key, transform in recording.extrinsics.items():
            np.testing.assert_allclose(live.extrinsics[key].rotation, transform.rotation, atol=1e-6)
            np.testing.assert_allclose(live.extrinsics[key].translation_m, transform.translation_m, atol=1e-6)
        assert live.camera_group().names == recording.camera_group().names
    # A profile filter that matches nothing describes no stream.
    assert not describe_device(rs, device, width=rf.WIDTH + 1).streams


def test_camera_group_load_reads_a_recording_like_recording_camera_group(recordings):
    with Recording(recordings["full"]) as recording:
        expected = recording.camera_group()
    assert armo.CameraGroup.load(recordings["full"]) == expected


def test_bag_written_by_librealsense_2_57_reads_back():
    spec = rf.RecordingSpec(n_frames=5)
    with Recording(BAG_V2_57) as recording:
        assert recording.serial == rf.SERIAL and recording.frame_counts is None
        with pytest.raises(TypeError, match="not known"):
            len(recording)
        framesets = list(recording)
    assert [f.frame_number for f in framesets] == [rf.FIRST_FRAME_NUMBER + i for i in range(5)]
    for i, frames in enumerate(framesets):
        assert frames.timestamp_s == pytest.approx(spec.timestamp_ms(i) / 1000, abs=1e-9)
        np.testing.assert_array_equal(frames.depth_raw, rf.depth_pattern(i))
        np.testing.assert_array_equal(frames.infrared(2), rf.infrared_pattern(i, 2))


def test_missing_file_raises_file_not_found_naming_it(tmp_path):
    path = tmp_path / "nowhere.db3"
    with pytest.raises(RecordingNotFoundError, match="nowhere.db3") as raised:
        Recording(path)
    assert isinstance(raised.value, FileNotFoundError) and isinstance(raised.value, armo.ArmoError)


@pytest.mark.parametrize("content", [b"not a recording at all", b""])
def test_a_file_that_is_not_a_recording_raises_recording_file_error_with_path(tmp_path, content):
    path = tmp_path / "junk.db3"
    path.write_bytes(content)
    with pytest.raises(RecordingFileError, match="junk.db3"):
        Recording(path)


def test_sync_matches_by_time_and_reports_each_dropped_frame(recordings):
    a, b = Recording(recordings["a"]), Recording(recordings["b"])  # b starts 1.5 ms later, drops 3, 4, 17
    matcher = match_frames([a, b])
    assert matcher.tolerance_s == pytest.approx(0.5 / rf.FPS)
    matched = list(matcher)
    assert len(matched) == 30
    for i, m in enumerate(matched):
        assert m.frames["111111111111"].frame_number == rf.FIRST_FRAME_NUMBER + i
        other = m.frames["222222222222"]
        if i in DROPPED_B:
            assert other is None and m.missing == ("222222222222",) and not m.complete
        else:
            assert other.frame_number == rf.FIRST_FRAME_NUMBER + i  # never shifted to a neighbour
            assert m.complete
    assert [(d.camera, d.index) for d in matcher.drops] == [("222222222222", i) for i in sorted(DROPPED_B)]
    assert matcher.drop_counts() == {"111111111111": 0, "222222222222": 3}
    assert "222222222222: 3 dropped" in matcher.summary()


def test_sync_with_a_tight_tolerance_reports_offset_frames_as_drops_on_both_sides(recordings):
    matcher = match_frames([Recording(recordings["full"]), Recording(recordings["b"])], tolerance_s=0.001)
    matched = list(matcher)
    assert all(not m.complete for m in matched)  # 1.5 ms apart > 1 ms: nothing matches
    assert matcher.drop_counts() == {rf.SERIAL: 27, "222222222222": 30}


def test_sync_refuses_hardware_clock_timestamps_of_different_devices(recordings):
    with pytest.raises(ClockMismatchError, match="hardware_clock"):
        list(match_frames([Recording(recordings["full"]), Recording(recordings["hw"])]))


def test_plan_recording_names_files_by_serial_with_master_then_slaves(tmp_path):
    plans = plan_recording(["333", "111", "222"], tmp_path, suffix=".db3")
    assert [p.path for p in plans] == [tmp_path / "111.db3", tmp_path / "222.db3", tmp_path / "333.db3"]
    assert [p.sync_mode for p in plans] == [1, 2, 2]
    assert all((p.width, p.height, p.fps, p.emitter) == (640, 480, 60, True) for p in plans)
    assert plans[0].streams() == [("depth", 0, "z16"), ("infrared", 1, "y8"), ("infrared", 2, "y8")]
    assert plan_recording(["111"], tmp_path, suffix=".bag")[0].sync_mode is None  # one camera: no sync role
    assert [p.sync_mode for p in plan_recording(["1", "2"], tmp_path, suffix=".db3", hardware_sync=False)] == [None, None]


def test_device_settings_build_a_pipeline_config(tmp_path):
    import pyrealsense2 as rs

    config = plan_recording(["111"], tmp_path, suffix=".db3")[0].config(rs)
    assert isinstance(config, rs.config)
    assert not config.can_resolve(rs.pipeline_wrapper(rs.pipeline()))  # no such device here


def test_suffix_follows_librealsense_version():
    assert recording_suffix("2.57.7.10387") == ".bag"
    assert recording_suffix("2.58.0") == ".db3"
    assert recording_suffix("3.0.1") == ".db3"


def test_no_device_error_says_to_connect_one(tmp_path):
    with pytest.raises(NoDeviceError, match="no RealSense device found; connect"):
        plan_recording([], tmp_path, suffix=".db3")
    import pyrealsense2 as rs

    if len(rs.context().query_devices()) == 0:
        with pytest.raises(NoDeviceError, match="no RealSense device found"):
            armo.realsense.record(tmp_path, duration_s=0.1, progress=False)


def test_cli_record_without_devices_exits_2_with_the_connect_message(tmp_path, capsys):
    import pyrealsense2 as rs

    from armo.cli import main

    if len(rs.context().query_devices()) != 0:
        pytest.skip("a RealSense device is connected")
    assert main(["record", "--duration", "0.1", "--output", str(tmp_path / "rec")]) == 2
    assert "no RealSense device found; connect" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("message", "expected"),
    [
        ("libusb-1.0.so.0: cannot open shared object file: No such file or directory", "apt-get install -y libusb-1.0-0"),
        ("No module named 'pyrealsense2'", "pip install pyrealsense2"),
    ],
)
def test_a_failed_import_says_which_command_installs_what_is_missing(monkeypatch, message, expected):
    import builtins

    from armo.realsense import RealSenseUnavailableError
    from armo.realsense._import import import_pyrealsense2

    real_import = builtins.__import__

    def failing_import(name, *args, **kwargs):
        if name == "pyrealsense2":
            raise ImportError(message)
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", failing_import)
    with pytest.raises(RealSenseUnavailableError, match=expected) as raised:
        import_pyrealsense2()
    assert isinstance(raised.value, ImportError) and isinstance(raised.value, armo.ArmoError)
