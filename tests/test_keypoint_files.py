"""2D keypoints from other tools (armo.keypoint_files): readers, format detection, keypoint maps,
alignment of the cameras' files."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import armo
from armo.errors import KeypointFileError, KeypointFileNotFoundError, KeypointMapError
from armo.keypoint_files import (
    FORMATS,
    KeypointMap,
    KeypointTable,
    align_cameras,
    camera_keypoints,
    map_keypoints,
    read_keypoints,
)

import keypoint_file_writers as writers

DLC_STEM = "dlc_openfield/labeled-data/m4s1/CollectedData_Pranav"
DLC_PARTS = ("snout", "leftear", "rightear", "tailbase")


def _points(rng: np.random.Generator, *shape: int) -> np.ndarray:
    """(..., 3): x, y in a 640×480 image, confidence in (0, 1)."""
    p = np.empty(shape + (3,))
    p[..., 0] = rng.uniform(0, 640, shape)
    p[..., 1] = rng.uniform(0, 480, shape)
    p[..., 2] = rng.uniform(0.05, 1.0, shape)
    return p


def _same_points(table: KeypointTable, expected: np.ndarray) -> None:
    """Equal where present; where x is NaN in ``expected``, NaN x, y and confidence 0."""
    missing = np.isnan(expected[..., 0])
    assert np.array_equal(np.isnan(table.keypoints[..., 0]), missing)
    np.testing.assert_array_equal(table.keypoints[~missing], expected[~missing])
    assert np.all(np.isnan(table.keypoints[missing][:, :2]))
    assert np.all(table.keypoints[missing][:, 2] == 0)


# --------------------------------------------------------------------------- real DeepLabCut project
def test_real_dlc_csv_and_h5_agree_with_pandas(shared_data: Path) -> None:
    import pandas as pd

    csv_path = shared_data / f"{DLC_STEM}.csv"
    h5_path = shared_data / f"{DLC_STEM}.h5"
    from_csv = read_keypoints(csv_path)
    from_h5 = read_keypoints(h5_path)
    assert from_csv.format == "deeplabcut-csv" and from_h5.format == "deeplabcut-h5"
    assert from_csv.names == from_h5.names == DLC_PARTS
    assert from_csv.n_frames == from_h5.n_frames == 116
    np.testing.assert_array_equal(from_csv.keypoints, from_h5.keypoints)
    plain = pd.read_csv(csv_path, header=[0, 1, 2], index_col=0)
    xy = plain.to_numpy(dtype=float).reshape(116, 4, 2)
    np.testing.assert_array_equal(from_csv.keypoints[..., :2], xy)
    # human labels: no likelihood, so confidence 1 where labelled
    assert np.all(from_csv.keypoints[..., 2] == 1.0)
    # rows are labeled-data/m4s1/img0000.png ... : frame numbers from the image names
    expected_frames = [int(Path(p).stem[3:]) for p in plain.index]
    np.testing.assert_array_equal(from_csv.frame_indices, expected_frames)
    np.testing.assert_array_equal(from_h5.frame_indices, expected_frames)
    assert from_csv.fps is None and from_csv.individual is None


def test_real_dlc_files_are_recognised_by_content_not_name(shared_data: Path, tmp_path: Path) -> None:
    reference = read_keypoints(shared_data / f"{DLC_STEM}.csv")
    renamed_csv = tmp_path / "labels.txt"
    renamed_h5 = tmp_path / "labels.dat"
    shutil.copy(shared_data / f"{DLC_STEM}.csv", renamed_csv)
    shutil.copy(shared_data / f"{DLC_STEM}.h5", renamed_h5)
    for path, fmt in ((renamed_csv, "deeplabcut-csv"), (renamed_h5, "deeplabcut-h5")):
        table = read_keypoints(path)
        assert table.format == fmt
        np.testing.assert_array_equal(table.keypoints, reference.keypoints)


def test_truncated_real_files_are_errors_naming_the_file(shared_data: Path, tmp_path: Path) -> None:
    text = (shared_data / f"{DLC_STEM}.csv").read_bytes()
    # cut a few characters into a row in the middle of the file
    cut = text.index(b"\n", len(text) // 2) + 12
    short_csv = tmp_path / "cut.csv"
    short_csv.write_bytes(text[:cut])
    with pytest.raises(KeypointFileError, match="cut.csv.*truncated"):
        read_keypoints(short_csv)
    data = (shared_data / f"{DLC_STEM}.h5").read_bytes()
    short_h5 = tmp_path / "cut.h5"
    short_h5.write_bytes(data[: len(data) // 2])
    with pytest.raises(KeypointFileError, match="cut.h5"):
        read_keypoints(short_h5)


def test_dlc_labelled_data_with_three_index_columns(tmp_path: Path) -> None:
    """DeepLabCut ≥ 2.2 writes labelled data with rows indexed by (labeled-data, video, image);
    an unlabelled first image gives an empty first row, which must stay a row."""
    import pandas as pd

    rng = np.random.default_rng(3)
    points = _points(rng, 4, 2)
    points[0, :, :2] = np.nan  # first image not labelled at all
    points[2, 1, :2] = np.nan
    rows = pd.MultiIndex.from_tuples([("labeled-data", "cam0", f"img{f:04d}.png") for f in (7, 9, 30, 31)])
    frame = writers.dlc_frame(points, ["nose", "tail"], index=rows, likelihood=False, scorer="Pranav")
    path = writers.write_dlc(tmp_path / "CollectedData_Pranav.csv", frame)
    table = read_keypoints(path)
    np.testing.assert_array_equal(table.frame_indices, [7, 9, 30, 31])
    expected = points.copy()
    expected[..., 2] = 1.0
    _same_points(table, expected)
    h5 = read_keypoints(writers.write_dlc(tmp_path / "CollectedData_Pranav.h5", frame))
    np.testing.assert_array_equal(h5.keypoints, table.keypoints)
    np.testing.assert_array_equal(h5.frame_indices, table.frame_indices)


# --------------------------------------------------------------------------- multi-animal DeepLabCut
@pytest.mark.parametrize("suffix", [".csv", ".h5"])
def test_multi_animal_dlc_by_name_and_index(tmp_path: Path, rng: np.random.Generator, suffix: str) -> None:
    points = _points(rng, 8, 3, 4)  # T, individuals, body parts
    points[5, 2, 1, :2] = np.nan
    individuals = ["mus1", "mus2", "mus3"]
    frame = writers.dlc_frame(points, ["snout", "leftear", "rightear", "tailbase"], individuals=individuals)
    path = writers.write_dlc(tmp_path / f"videoDLC_resnet50_el{suffix}", frame)
    by_name = read_keypoints(path, individual="mus3")
    by_index = read_keypoints(path, individual=2)
    assert by_name.individual == by_index.individual == "mus3"
    _same_points(by_name, points[:, 2])
    np.testing.assert_array_equal(by_name.keypoints, by_index.keypoints)
    np.testing.assert_array_equal(by_name.frame_indices, np.arange(8))
    _same_points(read_keypoints(path, individual="mus1"), points[:, 0])
    with pytest.raises(KeypointFileError, match=r"3 individuals \('mus1', 'mus2', 'mus3'\)"):
        read_keypoints(path)
    with pytest.raises(KeypointFileError, match="no individual named 'mouse9'.*'mus1', 'mus2', 'mus3'"):
        read_keypoints(path, individual="mouse9")
    with pytest.raises(KeypointFileError, match="index 3 is out of range"):
        read_keypoints(path, individual=3)


def test_multi_animal_dlc_written_by_movement(tmp_path: Path, rng: np.random.Generator) -> None:
    load_poses = pytest.importorskip("movement.io.load_poses")
    save_poses = pytest.importorskip("movement.io.save_poses")
    position = rng.uniform(0, 500, (6, 2, 3, 2))  # movement: (time, space, keypoints, individuals)
    confidence = rng.uniform(0, 1, (6, 3, 2))
    ds = load_poses.from_numpy(position, confidence, individual_names=["alice", "bob"], keypoint_names=["a", "b", "c"])
    for suffix in (".h5", ".csv"):
        path = tmp_path / f"movement{suffix}"
        save_poses.to_dlc_file(ds, path, split_individuals=False)
        bob = read_keypoints(path, individual="bob")
        np.testing.assert_array_equal(bob.keypoints[..., :2], position[..., 1].transpose(0, 2, 1))
        np.testing.assert_array_equal(bob.keypoints[..., 2], confidence[..., 1])


def test_single_animal_file_refuses_an_individual(tmp_path: Path, rng: np.random.Generator) -> None:
    path = writers.write_dlc(tmp_path / "one.csv", writers.dlc_frame(_points(rng, 3, 2), ["a", "b"]))
    assert read_keypoints(path).individual is None
    with pytest.raises(KeypointFileError, match="single-animal"):
        read_keypoints(path, individual="mouse1")


# --------------------------------------------------------------------------- SLEAP
def _sleap_points(rng: np.random.Generator):
    points = _points(rng, 6, 2, 3)  # rows, tracks, nodes
    points[1, 0, 2, :2] = np.nan  # a node missing in track 0
    points[4, 1] = np.nan  # track 1 absent in that frame
    return points


def test_sleap_slp_two_tracks(tmp_path: Path, rng: np.random.Generator) -> None:
    sio = pytest.importorskip("sleap_io")
    points = _sleap_points(rng)
    frames = [0, 1, 2, 10, 11, 40]
    labels = writers.sleap_labels(points[..., :2], points[..., 2], ["nose", "ear", "tail"], ["m1", "m2"], frames=frames, user_frame=3)
    path = tmp_path / "predictions.slp"
    sio.save_slp(labels, str(path))
    table = read_keypoints(path, individual="m2")
    assert table.format == "sleap-slp" and table.names == ("nose", "ear", "tail") and table.individual == "m2"
    assert table.fps == 30.0
    np.testing.assert_array_equal(table.frame_indices, frames)
    _same_points(table, points[:, 1])
    first = read_keypoints(path, individual=0)
    expected = points[:, 0].copy()
    expected[3, :, :2] += 1.0  # the user instance wins over the prediction
    expected[3, :, 2] = 1.0  # and has no scores
    _same_points(first, expected)
    with pytest.raises(KeypointFileError, match=r"2 tracks \('m1', 'm2'\)"):
        read_keypoints(path)


def test_sleap_analysis_h5_two_tracks(tmp_path: Path, rng: np.random.Generator) -> None:
    sio = pytest.importorskip("sleap_io")
    points = _sleap_points(rng)
    frames = [0, 1, 2, 5, 6, 8]
    labels = writers.sleap_labels(points[..., :2], points[..., 2], ["nose", "ear", "tail"], ["m1", "m2"], frames=frames)
    for preset in ("matlab", "standard"):  # SLEAP's transposed layout and sleap-io's
        path = tmp_path / f"session.{preset}.analysis.h5"
        sio.save_analysis_h5(labels, str(path), preset=preset)
        table = read_keypoints(path, individual="m1")
        assert table.format == "sleap-analysis"
        np.testing.assert_array_equal(table.frame_indices, np.arange(9))  # every frame 0..last
        expected = np.full((9, 3, 3), np.nan)
        expected[frames] = points[:, 0]
        _same_points(table, expected)
        m2 = read_keypoints(path, individual="m2")
        expected[:] = np.nan
        expected[frames] = points[:, 1]
        _same_points(m2, expected)
        with pytest.raises(KeypointFileError, match="'m1', 'm2'"):
            read_keypoints(path)


def test_sleap_without_tracks_is_one_animal(tmp_path: Path, rng: np.random.Generator) -> None:
    sio = pytest.importorskip("sleap_io")
    points = _points(rng, 3, 1, 2)
    labels = writers.sleap_labels(points[..., :2], points[..., 2], ["a", "b"], ["x"], frames=[3, 4, 5])
    for lf in labels.labeled_frames:
        for inst in lf.instances:
            inst.track = None
    labels.tracks = []
    path = tmp_path / "untracked.slp"
    sio.save_slp(labels, str(path))
    table = read_keypoints(path)
    assert table.individual is None
    _same_points(table, points[:, 0])


# --------------------------------------------------------------------------- Lightning Pose
def test_lightning_pose_video_predictions(tmp_path: Path, rng: np.random.Generator) -> None:
    points = _points(rng, 7, 3)
    points[2, 0, :2] = np.nan
    path = writers.write_lightning_pose(tmp_path / "video_preds.csv", points, ["paw_l", "paw_r", "nose"])
    table = read_keypoints(path)
    assert table.format == "lightning-pose-csv"
    assert table.names == ("paw_l", "paw_r", "nose")
    np.testing.assert_array_equal(table.frame_indices, np.arange(7))
    _same_points(table, points)


def test_lightning_pose_labelled_frame_predictions(tmp_path: Path, rng: np.random.Generator) -> None:
    points = _points(rng, 4, 2)
    images = [f"labeled-data/cam0/img{f:08d}.png" for f in (12, 40, 41, 90)]
    path = writers.write_lightning_pose(tmp_path / "predictions.csv", points, ["a", "b"], model_type="heatmap_mhcrnn", image_names=images)
    table = read_keypoints(path)
    assert table.format == "lightning-pose-csv" and table.names == ("a", "b")  # the "set" column is ignored
    np.testing.assert_array_equal(table.frame_indices, [12, 40, 41, 90])
    _same_points(table, points)


def test_dlc_csv_is_not_taken_for_lightning_pose(tmp_path: Path, rng: np.random.Generator) -> None:
    path = writers.write_dlc(tmp_path / "dlc.csv", writers.dlc_frame(_points(rng, 3, 2), ["a", "b"]))
    assert read_keypoints(path).format == "deeplabcut-csv"


# --------------------------------------------------------------------------- NWB + ndx-pose
def test_nwb_ndx_pose_with_rate(tmp_path: Path, rng: np.random.Generator) -> None:
    pytest.importorskip("ndx_pose")
    points = _points(rng, 1, 9, 3)
    points[0, 4, 1, :2] = np.nan
    path = writers.write_nwb(tmp_path / "pose.nwb", points, ["snout", "ear_l", "tailbase"], rate=60.0, starting_time=0.5)
    table = read_keypoints(path)
    assert table.format == "nwb-ndx-pose" and table.names == ("snout", "ear_l", "tailbase")
    assert table.fps == 60.0
    np.testing.assert_array_equal(table.frame_indices, 30 + np.arange(9))
    _same_points(table, points[0])


def test_nwb_several_pose_estimations_and_timestamps(tmp_path: Path, rng: np.random.Generator) -> None:
    pytest.importorskip("ndx_pose")
    points = _points(rng, 2, 5, 2)
    path = writers.write_nwb(tmp_path / "two.nwb", points, ["a", "b"], rate=None, timestamps=np.arange(5) / 25.0, names=["mouse1", "mouse2"])
    with pytest.raises(KeypointFileError, match="'mouse1', 'mouse2'"):
        read_keypoints(path)
    table = read_keypoints(path, individual="mouse2")
    assert table.individual == "mouse2" and table.fps == pytest.approx(25.0)
    _same_points(table, points[1])
    _same_points(read_keypoints(path, individual=0), points[0])


def test_nwb_written_by_movement(tmp_path: Path, rng: np.random.Generator) -> None:
    load_poses = pytest.importorskip("movement.io.load_poses")
    save_poses = pytest.importorskip("movement.io.save_poses")
    from pynwb import NWBHDF5IO

    position = rng.uniform(0, 500, (5, 2, 3, 1))
    confidence = rng.uniform(0, 1, (5, 3, 1))
    ds = load_poses.from_numpy(position, confidence, individual_names=["alice"], keypoint_names=["a", "b", "c"], fps=30)
    path = tmp_path / "movement.nwb"
    with NWBHDF5IO(str(path), "w") as io:
        io.write(save_poses.to_nwb_file(ds))
    table = read_keypoints(path)
    assert table.fps == 30.0
    np.testing.assert_array_equal(table.keypoints[..., :2], position[..., 0].transpose(0, 2, 1))
    np.testing.assert_array_equal(table.keypoints[..., 2], confidence[..., 0])


# --------------------------------------------------------------------------- NumPy
def test_npy_with_and_without_confidence(tmp_path: Path, rng: np.random.Generator) -> None:
    points = _points(rng, 5, 3)
    points[1, 2, :2] = np.nan
    np.save(tmp_path / "kp.npy", points)
    table = read_keypoints(tmp_path / "kp.npy")
    assert table.format == "numpy" and table.names == ("keypoint_0", "keypoint_1", "keypoint_2")
    _same_points(table, points)
    np.save(tmp_path / "xy.npy", points[..., :2])
    xy = read_keypoints(tmp_path / "xy.npy")
    expected = points.copy()
    expected[..., 2] = 1.0
    _same_points(xy, expected)


def test_npz_keys(tmp_path: Path, rng: np.random.Generator) -> None:
    points = _points(rng, 4, 2)
    path = tmp_path / "kp.npz"
    np.savez(path, keypoints=points[..., :2], confidence=points[..., 2], names=np.array(["nose", "tail"]),
             frame_indices=np.array([10, 11, 13, 20]), fps=np.float64(50))
    table = read_keypoints(path)
    assert table.names == ("nose", "tail") and table.fps == 50.0
    np.testing.assert_array_equal(table.frame_indices, [10, 11, 13, 20])
    _same_points(table, points)
    animals = _points(rng, 4, 2, 2)
    np.savez(tmp_path / "two.npz", keypoints=animals, individuals=np.array(["a", "b"]))
    _same_points(read_keypoints(tmp_path / "two.npz", individual="b"), animals[:, 1])
    with pytest.raises(KeypointFileError, match="'a', 'b'"):
        read_keypoints(tmp_path / "two.npz")
    np.savez(tmp_path / "bad.npz", points=points)
    with pytest.raises(KeypointFileError, match="bad.npz.*'keypoints'"):
        read_keypoints(tmp_path / "bad.npz")
    np.save(tmp_path / "flat.npy", points[..., 0])
    with pytest.raises(KeypointFileError, match=r"flat.npy.*\(T, K, 3\|2\)"):
        read_keypoints(tmp_path / "flat.npy")
    np.savez(tmp_path / "nanframes.npz", keypoints=points, frame_indices=np.array([0.0, np.nan, 2.0, 3.0]))
    with pytest.raises(KeypointFileError, match="nanframes.npz.*NaN"):
        read_keypoints(tmp_path / "nanframes.npz")
    np.savez(tmp_path / "dupframes.npz", keypoints=points, frame_indices=np.array([0, 1, 1, 3]))
    with pytest.raises(KeypointFileError, match=r"dupframes.npz.*repeat: \[1\]"):
        read_keypoints(tmp_path / "dupframes.npz")
    np.savez(tmp_path / "dupnames.npz", keypoints=points, names=np.array(["a", "a"]))
    with pytest.raises(KeypointFileError, match="dupnames.npz.*repeat"):
        read_keypoints(tmp_path / "dupnames.npz")
    data = path.read_bytes()
    (tmp_path / "cut.npz").write_bytes(data[: len(data) // 2])
    with pytest.raises(KeypointFileError, match="cut.npz"):
        read_keypoints(tmp_path / "cut.npz")


# --------------------------------------------------------------------------- detection and errors
def test_unknown_files_are_clear_errors(tmp_path: Path, rng: np.random.Generator) -> None:
    noise = tmp_path / "noise.bin"
    noise.write_bytes(rng.integers(0, 256, 4096, dtype=np.uint8).tobytes())
    with pytest.raises(KeypointFileError, match="noise.bin.*known formats:.*deeplabcut-csv.*sleap-slp.*nwb-ndx-pose") as info:
        read_keypoints(noise)
    assert all(name in str(info.value) for name in FORMATS)
    text = tmp_path / "notes.csv"
    text.write_text("frame,x,y\n0,1,2\n")
    with pytest.raises(KeypointFileError, match="notes.csv.*not a DeepLabCut-style CSV"):
        read_keypoints(text)
    empty = tmp_path / "empty.h5"
    empty.write_bytes(b"")
    with pytest.raises(KeypointFileError, match="empty.h5.*empty"):
        read_keypoints(empty)
    with pytest.raises(KeypointFileError, match="unknown format 'dlc'"):
        read_keypoints(noise, format="dlc")


def test_foreign_hdf5_is_a_clear_error(tmp_path: Path) -> None:
    import h5py

    path = tmp_path / "other.h5"
    with h5py.File(path, "w") as f:
        f["images"] = np.zeros((2, 2))
    with pytest.raises(KeypointFileError, match=r"other.h5.*HDF5 file of no known keypoint format.*\['images'\]"):
        read_keypoints(path)


def test_missing_file() -> None:
    with pytest.raises(KeypointFileNotFoundError, match="nowhere.csv"):
        read_keypoints("/nonexistent/nowhere.csv")
    assert issubclass(KeypointFileNotFoundError, FileNotFoundError)
    assert issubclass(KeypointFileError, ValueError) and issubclass(KeypointFileError, armo.ArmoError)


def test_a_missing_reader_says_how_to_install_it(tmp_path: Path, rng: np.random.Generator, monkeypatch: pytest.MonkeyPatch) -> None:
    path = writers.write_dlc(tmp_path / "one.csv", writers.dlc_frame(_points(rng, 3, 2), ["a", "b"]))
    monkeypatch.setitem(sys.modules, "pandas", None)  # import pandas now raises ImportError
    with pytest.raises(KeypointFileError, match=r'pip install "armo\[io\]"'):
        read_keypoints(path)


def test_import_armo_stays_light() -> None:
    code = (
        "import armo, armo.keypoint_files, sys; "
        "print(sorted({m.split('.')[0] for m in sys.modules} & {'pandas', 'h5py', 'movement', 'sleap_io', 'pynwb', 'xarray', 'tables'}))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    assert out.stdout.strip() == "[]"


# --------------------------------------------------------------------------- keypoint maps
def _table(names, rng: np.random.Generator, frames=None, fps=None, source="cam.csv") -> KeypointTable:
    t = 5 if frames is None else len(frames)
    return KeypointTable(
        keypoints=_points(rng, t, len(names)),
        names=tuple(names),
        frame_indices=np.arange(t) if frames is None else np.asarray(frames),
        fps=fps,
        source=source,
        format="numpy",
    )


MAP_TOML = """
# keypoint_map.toml
ignore = ["tailtip_ext"]

[keypoints]
snout = "nose"
leftear = "left_ear"
tailbase = "tail_base"

[keypoints.spine_mid]
joint = "spine_thoracic"

[keypoints.back_patch]
vertices = [12, 13, 14]
name = "back"
"""


def test_keypoint_map_onto_the_default_model(tmp_path: Path, model: armo.BodyModel, rng: np.random.Generator) -> None:
    path = tmp_path / "keypoint_map.toml"
    path.write_text(MAP_TOML)
    keymap = KeypointMap.load(path)
    table = _table(["snout", "leftear", "tailbase", "spine_mid", "back_patch", "tailtip_ext"], rng)
    mapped = keymap.apply(table, model)
    names = mapped.model.keypoint_names
    assert names == tuple(model.keypoint_names) + ("spine_mid", "back")
    assert mapped.names == names and mapped.keypoints.shape == (5, len(names), 3)
    definitions = {k.name: k for k in mapped.model.keypoints}
    assert definitions["spine_mid"].joint == "spine_thoracic"
    assert definitions["back"].vertices == (12, 13, 14)
    assert definitions["nose"] == {k.name: k for k in model.keypoints}["nose"]
    for part, target in [("snout", "nose"), ("leftear", "left_ear"), ("tailbase", "tail_base"), ("spine_mid", "spine_mid"), ("back_patch", "back")]:
        np.testing.assert_array_equal(mapped.keypoints[:, names.index(target)], table.keypoints[:, table.names.index(part)])
    unobserved = [names.index(n) for n in ("mouth", "right_ear", "tail_tip")]
    assert np.all(np.isnan(mapped.keypoints[:, unobserved, :2])) and np.all(mapped.keypoints[:, unobserved, 2] == 0)
    # the new keypoints are where they were defined, on the posed model
    _, joints, keypoints = mapped.model.pose(mapped.model.rest_params(n_frames=1))
    np.testing.assert_allclose(keypoints[0, names.index("spine_mid")], joints[0, model.joint_names.index("spine_thoracic")], atol=1e-12)


def test_no_map_means_the_models_names(model: armo.BodyModel, rng: np.random.Generator) -> None:
    table = _table(["tail_base", "nose"], rng)
    mapped = map_keypoints(table, model)
    assert mapped.model is model
    np.testing.assert_array_equal(mapped.keypoints[:, model.keypoint_names.index("nose")], table.keypoints[:, 1])
    with pytest.raises(KeypointMapError, match=r"\['snout'\] are not keypoints of the model.*'nose'"):
        map_keypoints(_table(["snout", "nose"], rng), model)


@pytest.mark.parametrize(
    "document, names, message",
    [
        ({"keypoints": {"snout": "nose", "paw": "left_forepaw"}}, ["snout"], r"\['paw'\] are not in cam.csv, which has \['snout'\]"),
        ({"keypoints": {"snout": "snoot"}}, ["snout"], r"\['snoot'\] are not keypoints of the model; the model has \['nose', 'mouth'"),
        ({"keypoints": {"snout": "nose"}}, ["snout", "ear", "tail"], r"\['ear', 'tail'\] of cam.csv are neither mapped nor ignored.*ignore"),
        ({"keypoints": {"snout": "nose"}, "ignore": ["tailtip"]}, ["snout"], r"ignored body parts \['tailtip'\] are not in cam.csv"),
        ({"keypoints": {"mid": {"joint": "spine"}}}, ["mid"], r"no joint 'spine'; the model's joints are \['pelvis'"),
        ({"keypoints": {"mid": {"vertices": [0, 99999]}}}, ["mid"], r"vertices \[99999\] out of range"),
        ({"keypoints": {"nose": {"joint": "head"}}}, ["nose"], r"\['nose'\] are named like keypoints the model already has"),
    ],
)
def test_keypoint_map_errors_against_file_and_model(model, rng, document, names, message) -> None:
    keymap = KeypointMap.from_dict(document, source="map.toml")
    with pytest.raises(KeypointMapError, match="map.toml: .*" + message):
        keymap.apply(_table(names, rng), model)


@pytest.mark.parametrize(
    "document, message",
    [
        ({"keypoints": {"snout": "nose", "nose_tip": "nose"}}, r"several body parts map to one keypoint: \['snout', 'nose_tip'\] -> 'nose'"),
        ({"keypoints": {"snout": 3}}, r"keypoints.snout: a target is a model keypoint name"),
        ({"keypoints": {"mid": {"joint": "head", "vertices": [1]}}}, r"keypoints.mid: a new keypoint needs exactly one of"),
        ({"keypoints": {"mid": {"vertices": []}}}, r"keypoints.mid.vertices must be a non-empty list"),
        ({"keypoints": {"mid": {"joint": "head", "colour": "red"}}}, r"keypoints.mid: unknown keys \['colour'\]"),
        ({"keypoints": {"snout": "nose"}, "ignore": "tail"}, r"'ignore' must be a list"),
        ({"keypoints": {"snout": "nose"}, "ignore": ["snout"]}, r"\['snout'\] are both mapped and ignored"),
        ({"keypoint": {"snout": "nose"}}, r"unknown keys \['keypoint'\]"),
    ],
)
def test_keypoint_map_errors_in_the_map(document, message) -> None:
    with pytest.raises(KeypointMapError, match="map.toml: .*" + message):
        KeypointMap.from_dict(document, source="map.toml")


def test_keypoint_map_bad_toml_names_the_file(tmp_path: Path) -> None:
    path = tmp_path / "broken_map.toml"
    path.write_text("[keypoints]\nsnout = \n")
    with pytest.raises(KeypointMapError, match="broken_map.toml is not valid TOML"):
        KeypointMap.load(path)
    with pytest.raises(KeypointMapError, match="absent.toml does not exist"):
        KeypointMap.load(tmp_path / "absent.toml")


# --------------------------------------------------------------------------- alignment across cameras
def test_align_exact(rng: np.random.Generator) -> None:
    a = _table(["a", "b"], rng, frames=[3, 4, 5], fps=30.0, source="cam0.csv")
    b = _table(["b", "a"], rng, frames=[3, 4, 5], source="cam1.csv")
    aligned = align_cameras([a, b])
    assert aligned.keypoints.shape == (3, 2, 2, 3) and aligned.names == ("a", "b") and aligned.fps == 30.0
    np.testing.assert_array_equal(aligned.frame_indices, [3, 4, 5])
    np.testing.assert_array_equal(aligned.keypoints[:, 0], a.keypoints)
    np.testing.assert_array_equal(aligned.keypoints[:, 1], b.keypoints[:, ::-1])


def test_align_mismatched_frames_and_rates_are_errors(rng: np.random.Generator) -> None:
    a = _table(["a"], rng, frames=[0, 1, 2, 3], source="cam0.csv")
    b = _table(["a"], rng, frames=[0, 1, 2], source="cam1.csv")
    c = _table(["a"], rng, frames=[0, 1, 5, 6], source="cam2.csv")
    with pytest.raises(KeypointFileError, match=r"cam0.csv has 4 frames.*cam1.csv: 3 frames.*cam2.csv: 4 frames \(first difference at row 2: frame 5 vs 2\).*how='intersection'"):
        align_cameras([a, b, c])
    fast = _table(["a"], rng, frames=[0, 1, 2], fps=60.0, source="cam0.csv")
    slow = _table(["a"], rng, frames=[0, 1, 2], fps=30.0, source="cam1.csv")
    for how in ("exact", "union"):
        with pytest.raises(KeypointFileError, match="different frame rates.*cam0.csv: 60 fps; cam1.csv: 30 fps"):
            align_cameras([fast, slow], how=how)
    assert align_cameras([fast, slow], ignore_fps=True).fps == 60.0
    with pytest.raises(KeypointFileError, match="same body parts"):
        align_cameras([a, _table(["b"], rng, frames=[0, 1, 2, 3])])


def test_align_union_intersection_and_offsets(rng: np.random.Generator) -> None:
    a = _table(["a", "b"], rng, frames=[0, 1, 2, 3], source="cam0.csv")
    b = _table(["a", "b"], rng, frames=[2, 3, 4], source="cam1.csv")
    inter = align_cameras([a, b], how="intersection")
    np.testing.assert_array_equal(inter.frame_indices, [2, 3])
    np.testing.assert_array_equal(inter.keypoints[:, 0], a.keypoints[2:])
    np.testing.assert_array_equal(inter.keypoints[:, 1], b.keypoints[:2])
    union = align_cameras([a, b], how="union")
    np.testing.assert_array_equal(union.frame_indices, [0, 1, 2, 3, 4])
    np.testing.assert_array_equal(union.keypoints[:4, 0], a.keypoints)
    np.testing.assert_array_equal(union.keypoints[2:, 1], b.keypoints)
    assert np.all(np.isnan(union.keypoints[4, 0, :, :2])) and np.all(union.keypoints[4, 0, :, 2] == 0)
    assert np.all(np.isnan(union.keypoints[:2, 1, :, :2])) and np.all(union.keypoints[:2, 1, :, 2] == 0)
    # camera 1 started two frames late: its frame f is common frame f - 2
    shifted = align_cameras([a, b], how="intersection", offsets=[0, -2])
    np.testing.assert_array_equal(shifted.frame_indices, [0, 1, 2])
    np.testing.assert_array_equal(shifted.keypoints[:, 1], b.keypoints)
    with pytest.raises(KeypointFileError, match="share no frame"):
        align_cameras([a, b], how="intersection", offsets=[0, 10])


def test_camera_keypoints_for_fit(model: armo.BodyModel, rng: np.random.Generator) -> None:
    keymap = KeypointMap.from_dict({"keypoints": {"snout": "nose", "mid": {"joint": "neck"}}, "ignore": ["x"]})
    tables = [_table(["snout", "mid", "x"], rng, frames=[0, 1, 2], source=f"cam{c}.csv") for c in range(3)]
    data = camera_keypoints(tables, model, keymap)
    assert data.names == data.model.keypoint_names == tuple(model.keypoint_names) + ("mid",)
    assert data.keypoints.shape == (3, 3, data.model.n_keypoints, 3)  # armo.fit takes it as is
    for c, t in enumerate(tables):
        np.testing.assert_array_equal(data.keypoints[:, c, data.names.index("nose")], t.keypoints[:, 0])
        np.testing.assert_array_equal(data.keypoints[:, c, data.names.index("mid")], t.keypoints[:, 1])
